"""The names the CLI and the presets list, kept free of heavy imports so that ``tirl --help`` stays fast.

``tirl_irl.costs``, ``tirl_irl.rules`` and ``tirl_irl.settings`` take their names from here (one source)."""

COST_NAMES = ("rbf", "dtw-rbf", "lambda-rbf", "mlp", "lambda-mlp")
INNER_RULES = ("gn", "paper")
DEFAULT_RULE = "gn"
SETTINGS_PROFILES = ("tuned", "paper")
#: Non-IRL baselines trained on the same demos (``tirl_irl.bc``).
BASELINE_NAMES = ("bc",)
#: Movement primitives fitted to the same demos (``tirl_irl.primitives``, on ``movement-primitives``).
PRIMITIVE_NAMES = ("dmp", "dmp-cartesian", "promp")
#: How ``fit`` picks the parameters it returns: those of the last epoch, or (ours) those with the lowest IRL
#: loss on rotated copies of the training demos (``tirl_irl.rotations``), scored along training.
EPOCH_SELECTIONS = ("last", "rotated")
#: The paper rule's inner optimisers: plain gradient steps (``sgd``, the fast path) or torch.optim through higher.
INNER_OPTIMIZERS = ("sgd", "adam", "adamw", "rmsprop", "adagrad")
#: dtw-rbf's reference demo: the slowest, or chosen by 2-fold cross-validation on the IRL loss.
DTW_REFERENCES = ("slowest", "cv")
