"""Inner update rules: the settings each rule trains with, and the solver it builds. One place for both.

* ``paper`` — the paper's plain gradient step on the actions (``inner.GradientDescent``, or any
  ``torch.optim`` optimiser through higher with ``inner_optimizer``).
* ``gn`` (ours, the default) — a damped Gauss-Newton step (``inner.GaussNewton``): the cost's gradient in
  keypoint space is mapped to joints by ``(J^T J + mu I)^-1 J^T``, J the keypoint Jacobian at a *reference
  pose*, the mean mid-trajectory joint configuration of the training demos; ``mu = damping * max eig(J^T J)``.

Why: at the start pose the squared singular values of J span 0 ... 8000 (cm/rad)^2, so a gradient step
J^T dC/dz moves the keypoints mostly along the two or three stiff directions and hardly at all along the
rest (the held object's tilt, and part of the forward response): a 1 cm forward goal change gets ~2.7 cm of
forward and ~1.8 cm of vertical tip motion. The Gauss-Newton step moves the keypoints along -dC/dz itself,
so one step from zero actions answers a goal change with a matching change of the planned keypoints.

A cost's settings (``tirl_irl.settings.TrainSettings``) go into ``cost.training_info`` and its checkpoint,
so the planner rebuilds exactly the solver that the cost was trained with.
"""

from __future__ import annotations

import numpy as np
import torch

from tirl_envs import kinematics, robot
from tirl_irl import inner
from tirl_irl.costs import DEFAULT_FEATURE_SCALE, is_structured
from tirl_irl.data import DemoBatch
from tirl_irl.dynamics import UNITS_PER_METRE
from tirl_irl.names import COST_NAMES, DEFAULT_RULE, INNER_RULES, SETTINGS_PROFILES
from tirl_irl.settings import TrainSettings


def check_rule(rule: str) -> str:
    if rule not in INNER_RULES:
        raise ValueError(
            f"unknown inner rule {rule!r}; known: {', '.join(INNER_RULES)} "
            f"(gn = Gauss-Newton, ours and the default; paper = the paper's gradient step)"
        )
    return rule


def default_profile(rule: str) -> str:
    """``gn`` trains with our tuned settings; ``paper`` with the paper's own, so ``inner="paper"`` alone
    reproduces the paper's setting."""
    return "tuned" if check_rule(rule) == "gn" else "paper"


def settings_for(cost_name: str, inner: str = DEFAULT_RULE, profile: str | None = None, **changes) -> TrainSettings:
    """The training settings of a cost under an inner rule and a settings profile, with ``changes``
    (non-None values) applied and checked.

    ``paper``: the paper's settings: 1000 epochs at outer lr 1e-3 (one batched outer step per epoch);
    RBF costs 1 inner step, MLP costs 5 (lr 0.3 under the paper rule). The RBF inner lr 1e-3 is the earlier
    code's (the paper is silent). Under ``gn`` the same epochs and outer lr with the Gauss-Newton step
    (size 8 for RBF costs, 3 with line search for MLP costs).
    ``tuned`` (ours): chosen per cost and rule from training-loss curves on training demos only (context c,
    seed 0, both envs); ``python -m benchmarks.train_curves`` makes the curves.
    """
    check_rule(inner)
    profile = default_profile(inner) if profile is None else profile
    if profile not in SETTINGS_PROFILES:
        raise ValueError(f"unknown settings profile {profile!r}; known: {', '.join(SETTINGS_PROFILES)}")
    if cost_name not in COST_NAMES:
        raise ValueError(f"unknown cost {cost_name!r}; known costs: {', '.join(COST_NAMES)}")
    kind = "structured" if is_structured(cost_name) else "mlp"
    row = dict(_SETTINGS[(inner, profile, kind) if profile == "paper" else (inner, profile, cost_name)])
    if inner == "paper":
        row.setdefault("inner_optimizer", "sgd")
    if kind == "mlp":
        row.setdefault("feature_scale", DEFAULT_FEATURE_SCALE)
    if cost_name == "dtw-rbf":
        row.setdefault("dtw_reference", "slowest")
    return TrainSettings(inner_rule=inner, profile=profile, **row).replace(**changes).check(cost_name)


_GN = {"damping": 1e-3, "line_search": False}
_PAPER_STRUCTURED = {"epochs": 1000, "inner_steps": 1, "inner_lr": 1e-3, "outer_lr": 1e-3, "lr_decay": 1.0}
_PAPER_MLP = {"epochs": 1000, "inner_steps": 5, "inner_lr": 0.3, "outer_lr": 1e-3, "lr_decay": 1.0}


#: the tuned profile's epoch budgets, per (rule, kind of cost). The choice rule (``benchmarks.train_curves``)
#: takes the full budget when the loss still falls by > 10% over its last two thirds. At a 3000-epoch budget
#: every chosen curve but the paper rule's MLP still fell, so the budget was raised to 9000; the structured
#: costs' curves and λ-MLP's under gn still fall there. MLP under gn gets the same budget. The paper rule's
#: λ-MLP (ablation only) keeps 3000. Over 9000 epochs λ-MLP fits its 1 cm training range ever better and wider
#: goals worse, which a loss on rotated copies of the training demos sees
#: (benchmarks/studies/lambda_mlp_epochs); so the MLP costs under gn return the parameters of their lowest
#: rotated-copy loss (``select_epoch="rotated"``). MLP under gn/tuned then takes a quarter of the budget, 2250
#: epochs, at 4x its outer lr (0.12 for 3e-2): a rule fixed before the runs (benchmarks/studies/mlp_budget) found
#: its median rotated-copy loss no worse on both envs (Place 12.34 against 13.45, PegHole 18.28 against 17.95,
#: within the rule's 5%); λ-MLP failed the same rule (PegHole 2.29-2.65 against 1.47) and keeps 9000.
TUNED_EPOCHS = {("paper", "structured"): 9000, ("gn", "structured"): 9000, ("paper", "mlp"): 3000, ("gn", "mlp"): 9000}


def _tuned(rule: str, base: dict, **changes) -> dict:
    kind = "structured" if base["inner_steps"] == 1 else "mlp"
    return {**base, "epochs": TUNED_EPOCHS[rule, kind], **changes}


#: (rule, profile, cost) -> settings. "tuned" rows are the choices printed by ``benchmarks.train_curves``
#: (context c, seed 0, training loss only); "paper" rows are the paper's.
#: λ-MLP under gn/tuned scales its squared errors by 3e-4 instead of 1e-3 (``costs.MLPCost``): of 3e-4 and 1e-4,
#: fixed before the runs (benchmarks/studies/feature_scale), 3e-4 gave a lower median rotated-copy loss on both
#: envs (Place 0.394 against 0.641 cm², PegHole 1.468 against 3.128) at a training loss within 2x.
_SETTINGS = {
    ("paper", "paper", "structured"): _PAPER_STRUCTURED,
    ("paper", "paper", "mlp"): _PAPER_MLP,
    ("gn", "paper", "structured"): {**_PAPER_STRUCTURED, "inner_lr": 8.0, **_GN},
    ("gn", "paper", "mlp"): {**_PAPER_MLP, "inner_lr": 3.0, **_GN, "line_search": True},
    ("paper", "tuned", "rbf"): _tuned("paper", _PAPER_STRUCTURED),
    ("paper", "tuned", "dtw-rbf"): _tuned("paper", _PAPER_STRUCTURED),
    ("paper", "tuned", "lambda-rbf"): _tuned("paper", _PAPER_STRUCTURED),
    ("paper", "tuned", "mlp"): {**_PAPER_MLP, "outer_lr": 1e-2},
    ("paper", "tuned", "lambda-mlp"): _tuned("paper", _PAPER_MLP),
    ("gn", "tuned", "rbf"): _tuned("gn", _PAPER_STRUCTURED, inner_lr=4.0, **_GN),
    ("gn", "tuned", "dtw-rbf"): _tuned("gn", _PAPER_STRUCTURED, inner_lr=4.0, **_GN),
    ("gn", "tuned", "lambda-rbf"): _tuned("gn", _PAPER_STRUCTURED, inner_lr=4.0, **_GN),
    ("gn", "tuned", "mlp"): _tuned(
        "gn",
        _PAPER_MLP,
        inner_lr=3.0,
        outer_lr=0.12,
        epochs=2250,
        **{**_GN, "line_search": True},
        select_epoch="rotated",
    ),
    ("gn", "tuned", "lambda-mlp"): _tuned(
        "gn",
        _PAPER_MLP,
        inner_lr=8.0,
        outer_lr=1e-2,
        **{**_GN, "line_search": True},
        select_epoch="rotated",
        feature_scale=3e-4,
    ),
}


def reference_pose(batch: DemoBatch) -> torch.Tensor:
    """Mean over the training demos of the joint configuration at each demo's middle step, (7,)."""
    if batch.joints is None:
        raise ValueError("the Gauss-Newton rule needs the demos' joint positions (DemoBatch.joints)")
    mid = torch.div(batch.horizons, 2, rounding_mode="floor")
    return batch.joints[torch.arange(len(batch)), mid].double().mean(0)


def keypoint_jacobian(q: torch.Tensor, backend: str = "pybullet") -> torch.Tensor:
    """Jacobian (D, 7) of the backend arm's keypoints (cm) at joints q (7,), float64 (analytic)."""
    _, jac = kinematics.keypoints_and_jacobian(torch.as_tensor(q, dtype=torch.float64)[None], backend)
    return UNITS_PER_METRE * jac[0].reshape(-1, robot.N_JOINTS)


def damped_pinv(q_ref, damping: float, backend: str = "pybullet") -> torch.Tensor:
    """(J^T J + mu I)^-1 J^T at ``q_ref``, mu = damping * largest eigenvalue of J^T J: (7, D) float64."""
    if not damping > 0:
        raise ValueError(f"damping must be > 0, got {damping!r}")
    q = tuple(float(v) for v in torch.as_tensor(q_ref, dtype=torch.float64).reshape(-1))
    return _damped_pinv(q, float(damping), robot.check_backend(backend)).clone()


@kinematics.tensor_cache(maxsize=64)
def _damped_pinv(q_ref: tuple, damping: float, backend: str) -> torch.Tensor:
    # cached: a planner rebuilds its solver for every call, and the same checkpoint plans many tasks
    J = keypoint_jacobian(torch.tensor(q_ref, dtype=torch.float64), backend)
    jtj = J.T @ J
    mu = damping * torch.linalg.eigvalsh(jtj).max()
    return torch.linalg.solve(jtj + mu * torch.eye(jtj.shape[0], dtype=torch.float64), J.T)


def check_settings(settings: dict, *, where: str = "training settings") -> None:
    """Refuse settings a planner could not rebuild a solver from, with a message naming the field."""
    rule = settings.get("inner_rule")
    if rule not in INNER_RULES:
        raise ValueError(f"{where}: unknown inner rule {rule!r}; known: {', '.join(INNER_RULES)}")
    for key in ("inner_steps", "inner_lr"):
        v = settings.get(key)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not v > 0:
            raise ValueError(f"{where}: {key!r} must be a positive number, got {v!r}")
    if "backend" in settings and settings["backend"] not in robot.BACKENDS:
        raise ValueError(f"{where}: 'backend' must be one of {list(robot.BACKENDS)}, got {settings['backend']!r}")
    if rule == "gn":
        q = settings.get("reference_q")
        if not isinstance(q, list) or len(q) != 7 or not all(isinstance(v, (int, float)) for v in q):
            raise ValueError(f"{where}: 'reference_q' must be 7 joint angles (rad), got {q!r}")
        if not isinstance(settings.get("damping"), (int, float)) or not settings["damping"] > 0:
            raise ValueError(f"{where}: 'damping' must be a positive number, got {settings.get('damping')!r}")


def carry_pose(q, source: str, target: str) -> np.ndarray:
    """A joint configuration of the ``source`` arm carried to the ``target`` arm: the target's IK solution for
    the same flange pose (seeded at its start configuration). The identity when the arms are the same."""
    q = np.asarray(q, dtype=np.float64)
    if source == target:
        return q
    pos, rot = (t.numpy() for t in kinematics.ee_pose(torch.as_tensor(q), source))
    return kinematics.solve_ik(pos[None], rot, robot.arm(target).start_q, iters=200, backend=target)[0]


def solver_for(settings: dict, *, backend: str | None = None):
    """The inner solver described by a settings dict (``cost.training_info``), for the arm of ``backend``
    (default: the one the cost was trained on, ``settings["backend"]``). For another arm, the Gauss-Newton
    reference pose is carried over by ``carry_pose`` (the same flange pose, that arm's joints)."""
    rule = check_rule(settings.get("inner_rule"))
    steps, lr = int(settings["inner_steps"]), float(settings["inner_lr"])
    if rule == "paper":
        return inner.make(settings.get("inner_optimizer", "sgd"), steps=steps, lr=lr)
    if "reference_q" not in settings:
        raise ValueError("Gauss-Newton settings need 'reference_q' (the reference pose from the training demos)")
    trained_on = settings.get("backend", "pybullet")
    backend = robot.check_backend(backend or trained_on)
    q_ref = carry_pose(settings["reference_q"], trained_on, backend)
    return inner.GaussNewton(
        damped_pinv(q_ref, float(settings["damping"]), backend),
        steps=steps,
        lr=lr,
        line_search=bool(settings.get("line_search", False)),
    )
