"""The names the CLI and the presets list, kept free of heavy imports so that ``tirl --help`` stays fast.

``tirl_irl.costs`` and ``tirl_irl.rules`` take their names from here (one source of truth)."""

COST_NAMES = ("rbf", "dtw-rbf", "lambda-rbf", "mlp", "lambda-mlp")
INNER_RULES = ("gn", "paper")
DEFAULT_RULE = "gn"
SETTINGS_PROFILES = ("tuned", "paper")
#: Non-IRL baselines trained on the same demos (``tirl_irl.bc``).
BASELINE_NAMES = ("bc",)
#: How ``fit`` picks the parameters it returns: those of the last epoch, or (ours) those with the lowest IRL
#: loss on rotated copies of the training demos (``tirl_irl.augment``), scored along training.
EPOCH_SELECTIONS = ("last", "rotated")
#: How the MLP costs start (``costs.MLPCost``): PyTorch's default, or (ours) every squared error's slope >= 0.
MLP_INITS = ("torch", "attractor")
