"""Learnable costs C_phi. One narrow interface for all five.

    cost(phase (B, T), z (B, T, D), goal (B, D), mask (B, T)) -> per-step cost (B, T)
    cost.total(...)  -> masked mean over t, (B,)
    cost.bind(phase, goal, mask) -> .total(z), .total_grad(z): the same for one problem, whose constant
                                    parts are computed once (the inner loop evaluates a cost ~10 times)

``z`` and ``goal`` are keypoints in cm (``tirl_irl.dynamics``). ``phase`` is the cost's time input,
made by ``cost.phase(horizons, n_steps)`` for steps x = 1..T of each trajectory:

* time-invariant costs (``lambda-rbf``, ``lambda-mlp``) get lambda * x with lambda = |tau_base| / |tau|;
* the baselines (``rbf``, ``dtw-rbf``) get the absolute step index x; ``mlp`` ignores time.

|tau_base| (``base_horizon``) is the mean horizon, in steps, of the training demos, stored with the cost.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from tirl_irl.names import COST_NAMES  # noqa: F401  (re-exported)

#: the MLP costs' scale on the squared errors (cm^2) when nothing else is said (the paper profile's, and MLP's)
DEFAULT_FEATURE_SCALE = 1e-3


def check_feature_scale(value) -> float:
    """A positive, finite number, else a ValueError that says so."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ValueError(
            f"feature_scale must be a positive finite number (the MLP's scale on squared errors in "
            f"cm^2, e.g. 3e-4), got {value!r}"
        )
    return float(value)


def step_index(horizons: torch.Tensor, n_steps: int) -> torch.Tensor:
    """x = 1..n_steps for every row, (B, n_steps)."""
    return torch.arange(1, n_steps + 1, dtype=torch.get_default_dtype()).expand(len(horizons), n_steps)


class Cost(nn.Module):
    """Base of all costs: the phase rule, the masked mean and the metadata a checkpoint stores."""

    name: str = ""
    uses_lambda: bool = False

    def __init__(self, *, keypoint_dim: int, base_horizon: float) -> None:
        super().__init__()
        if keypoint_dim < 1:
            raise ValueError(f"keypoint_dim must be >= 1, got {keypoint_dim}")
        if not (math.isfinite(base_horizon) and base_horizon > 0):
            raise ValueError(f"base_horizon must be a positive number of steps, got {base_horizon}")
        self.keypoint_dim = int(keypoint_dim)
        self.base_horizon = float(base_horizon)
        self.env_id: str | None = None
        self.training_info: dict = {}

    def hyperparameters(self) -> dict:
        return {}

    def phase(self, horizons: torch.Tensor, n_steps: int) -> torch.Tensor:
        x = step_index(horizons, n_steps).to(horizons.device)
        if not self.uses_lambda:
            return x
        lam = self.base_horizon / horizons.to(x.dtype)
        return lam[:, None] * x

    def step_scale(self, horizons: torch.Tensor) -> torch.Tensor:
        """Per-trajectory factor on the inner gradient step (B,): lambda for time-invariant costs, 1 otherwise.

        With joint-delta actions, one gradient step of a mean-over-t cost moves the arm by an amount that
        grows with the horizon T; scaling by lambda = |tau_base| / T makes the motion depend on the phase
        only. It is part of the lambda mechanism (our choice; the paper does not discuss step sizes), so the
        baselines keep the paper's plain step and never see lambda.
        """
        if not self.uses_lambda:
            return torch.ones(len(horizons))
        return self.base_horizon / horizons.to(torch.get_default_dtype())

    def project_(self) -> None:
        """Called after every outer step: puts the parameters back in their allowed set (none here)."""

    def check_inputs(self, phase, z, goal, mask) -> None:
        B, T = phase.shape
        if z.shape != (B, T, self.keypoint_dim):
            raise ValueError(f"z must have shape (B={B}, T={T}, D={self.keypoint_dim}), got {tuple(z.shape)}")
        if goal.shape != (B, self.keypoint_dim):
            raise ValueError(f"goal must have shape (B={B}, D={self.keypoint_dim}), got {tuple(goal.shape)}")
        if mask.shape != (B, T):
            raise ValueError(f"mask must have shape (B={B}, T={T}), got {tuple(mask.shape)}")

    def total(self, phase, z, goal, mask) -> torch.Tensor:
        """The scalar cost of each trajectory: masked mean over t, (B,)."""
        per_step = self(phase, z, goal, mask)
        return (per_step * mask).sum(1) / mask.sum(1).clamp_min(1)

    def total_grad(self, phase, z, goal, mask, *, create_graph: bool = False) -> torch.Tensor:
        """d total / d z, (B, T, D), differentiable w.r.t. the parameters when ``create_graph``.

        This default differentiates ``total`` by autograd; the built-in costs override it with their closed
        forms (fewer operations, and the outer gradient then needs no double backward; tests check both
        against autograd in float64)."""
        with torch.enable_grad():
            z = z if z.requires_grad else z.detach().requires_grad_(True)
            (g,) = torch.autograd.grad(self.total(phase, z, goal, mask).sum(), z, create_graph=create_graph)
        return g

    def bind(self, phase, goal, mask) -> "Bound":
        """``total`` and ``total_grad`` for one problem (its phase, goals and mask), as functions of z only.
        The built-in costs compute what does not depend on z once (at the current parameters, with their
        graph: bind again after a parameter update). Equal to the unbound methods (tests check it)."""
        return Bound(self, phase, goal, mask)

    @staticmethod
    def _step_weights_of_mean(mask) -> torch.Tensor:
        """mask / (number of steps), (B, T, 1): the masked mean's weight on each step."""
        return (mask / mask.sum(1, keepdim=True).clamp_min(1))[..., None]


class Bound:
    """A cost bound to one problem's phase (B, T), goals (B, D) and mask (B, T): ``total(z)`` (B,) and
    ``total_grad(z, create_graph=False)`` (B, T, D) for keypoints z (B, T, D). This generic one calls the
    cost's own methods."""

    def __init__(self, cost: Cost, phase, goal, mask) -> None:
        cost.check_inputs(phase, goal.new_zeros(*phase.shape, cost.keypoint_dim), goal, mask)
        self.cost, self.phase, self.goal, self.mask = cost, phase, goal, mask
        self.shape = (*phase.shape, cost.keypoint_dim)

    def check(self, z) -> None:
        if z.shape != self.shape:
            raise ValueError(f"z must have shape {self.shape} (B, T, D), got {tuple(z.shape)}")

    def total(self, z) -> torch.Tensor:
        return self.cost.total(self.phase, z, self.goal, self.mask)

    def total_grad(self, z, *, create_graph: bool = False) -> torch.Tensor:
        return self.cost.total_grad(self.phase, z, self.goal, self.mask, create_graph=create_graph)


class _BoundRBF(Bound):
    # total_grad = 2 (K w) m (z - g): the factor 2 (K w) m is computed once
    def __init__(self, cost: "RBFCost", phase, goal, mask) -> None:
        super().__init__(cost, phase, goal, mask)
        self.step_weights = cost.step_weights(phase)  # (B, T, D), with the weights' graph
        self.mean_weights = mask / mask.sum(1, keepdim=True).clamp_min(1)  # (B, T)
        self.slope = 2 * self.step_weights * self.mean_weights[..., None]
        self.target = goal[:, None]

    def total(self, z):
        self.check(z)
        return ((self.step_weights * (z - self.target) ** 2).sum(-1) * self.mean_weights).sum(1)

    def total_grad(self, z, *, create_graph: bool = False):
        self.check(z)
        with torch.set_grad_enabled(create_graph):
            return self.slope * (z - self.target)


class _BoundMLP(Bound):
    # the hidden layer's pre-activation is (s e^2) W_z^T + bias, where bias holds b1 and (for lambda-MLP) the
    # phase's column, both fixed for the problem: computed once
    def __init__(self, cost: "MLPCost", phase, goal, mask) -> None:
        super().__init__(cost, phase, goal, mask)
        first, _, last = cost.net
        D = cost.keypoint_dim
        self.target, self.scale = goal[:, None], cost.feature_scale
        self.w_z, self.bias = first.weight[:, :D], first.bias
        if cost.uses_lambda:
            self.bias = self.bias + (phase[..., None] / cost.base_horizon) * first.weight[:, D]  # (B, T, H)
        self.last = last
        self.mean_weights = mask / mask.sum(1, keepdim=True).clamp_min(1)  # (B, T)
        self.grad_factor = (2 * cost.feature_scale) * self.mean_weights[..., None]  # (B, T, 1)

    def _hidden(self, err):
        return torch.sigmoid(nn.functional.linear(self.scale * (err * err), self.w_z) + self.bias)

    def total(self, z):
        self.check(z)
        per_step = nn.functional.linear(self._hidden(z - self.target), self.last.weight, self.last.bias)[..., 0]
        return (per_step * self.mean_weights).sum(1)

    def total_grad(self, z, *, create_graph: bool = False):
        self.check(z)
        with torch.set_grad_enabled(create_graph):
            err = z - self.target
            h = self._hidden(err)
            d_features = ((h - h * h) * self.last.weight[0]) @ self.w_z  # (B, T, D)
            return d_features * (err * self.grad_factor)


class RBFCost(Cost):
    """C = mean_t sum_d (K w)[t, d] (z - g)^2[t, d], Gaussian kernels K over the time input.

    Centres are linearly spaced over [0, |tau_base|]; the width sigma equals the centre spacing, so each
    kernel overlaps its neighbours (a kernel is at exp(-1/2) ~ 0.61 at its neighbour's centre).
    Weights start at 0.01 (as in the earlier code) and are not constrained positive.
    """

    name = "rbf"
    #: dC/dz is linear in the weights, so a one-step plan is linear in them (``tirl_irl.linear_plan``)
    gradient_linear_in_parameters = True

    def __init__(
        self, *, keypoint_dim: int, base_horizon: float, n_kernels: int = 10, init_weight: float = 0.01
    ) -> None:
        super().__init__(keypoint_dim=keypoint_dim, base_horizon=base_horizon)
        if n_kernels < 2:
            raise ValueError(f"n_kernels must be >= 2, got {n_kernels}")
        self.n_kernels, self.init_weight = int(n_kernels), float(init_weight)
        self.register_buffer("centres", torch.linspace(0.0, self.base_horizon, n_kernels))
        self.width = self.base_horizon / (n_kernels - 1)
        self.weights = nn.Parameter(torch.full((n_kernels, keypoint_dim), init_weight))

    def hyperparameters(self) -> dict:
        return {"n_kernels": self.n_kernels, "init_weight": self.init_weight}

    def kernels(self, phase: torch.Tensor) -> torch.Tensor:
        """(B, T, n_kernels) kernel activations."""
        return torch.exp(-0.5 * ((phase[..., None] - self.centres) / self.width) ** 2)

    def step_weights(self, phase: torch.Tensor) -> torch.Tensor:
        """Per-step, per-coordinate weights (K w), (B, T, D)."""
        return self.kernels(phase) @ self.weights

    def forward(self, phase, z, goal, mask):
        self.check_inputs(phase, z, goal, mask)
        return (self.step_weights(phase) * (z - goal[:, None]) ** 2).sum(-1)

    def bind(self, phase, goal, mask) -> Bound:
        return _BoundRBF(self, phase, goal, mask)

    def total_grad(self, phase, z, goal, mask, *, create_graph: bool = False) -> torch.Tensor:
        self.check_inputs(phase, z, goal, mask)
        with torch.set_grad_enabled(create_graph):
            return 2 * self.step_weights(phase) * (z - goal[:, None]) * self._step_weights_of_mean(mask)


class LambdaRBFCost(RBFCost):
    """lambda-RBF (the paper's Eq. 2): the RBF cost with its kernels over the phase lambda * x."""

    name = "lambda-rbf"
    uses_lambda = True


class DTWRBFCost(RBFCost):
    """DTW-RBF: the RBF cost trained on demos aligned by DTW to a reference (see ``tirl_irl.align``)."""

    name = "dtw-rbf"

    def __init__(
        self,
        *,
        keypoint_dim: int,
        base_horizon: float,
        n_kernels: int = 10,
        init_weight: float = 0.01,
        reference: str = "slowest",
    ) -> None:
        super().__init__(
            keypoint_dim=keypoint_dim, base_horizon=base_horizon, n_kernels=n_kernels, init_weight=init_weight
        )
        if reference not in ("slowest", "cv"):
            raise ValueError(f"dtw reference must be 'slowest' or 'cv', got {reference!r}")
        self.reference = reference

    def hyperparameters(self) -> dict:
        return {**super().hyperparameters(), "reference": self.reference}


class MLPCost(Cost):
    """sigma_phi((z - g)^2): one hidden layer of 16 with a sigmoid, a scalar per step (the paper's MLP).

    The squared errors enter as ``feature_scale`` x cm^2, a choice of ours (the paper is silent). 1e-3 (the
    default, and the paper profile's) was chosen on training loss so the paper's inner lr 0.3 is stable and the
    sigmoid is not saturated by errors of tens of cm. A smaller scale keeps a goal's squared errors, which grow
    ~25x from a 1 cm to a 5 cm goal, from moving the hidden units across their sigmoids, so the cost's slope on
    each error extrapolates as the RBF costs' does; λ-MLP's gn/tuned profile takes 3e-4 by a rule on the
    training demos (``tirl_irl.rules``).

    The network starts from PyTorch's default initialisation.
    """

    name = "mlp"

    def __init__(
        self, *, keypoint_dim: int, base_horizon: float, hidden: int = 16, feature_scale: float = DEFAULT_FEATURE_SCALE
    ) -> None:
        super().__init__(keypoint_dim=keypoint_dim, base_horizon=base_horizon)
        self.hidden = int(hidden)
        self.feature_scale = check_feature_scale(feature_scale)
        self.net = nn.Sequential(
            nn.Linear(keypoint_dim + int(self.uses_lambda), hidden), nn.Sigmoid(), nn.Linear(hidden, 1)
        )

    def hyperparameters(self) -> dict:
        return {"hidden": self.hidden, "feature_scale": self.feature_scale}

    def features(self, phase, z, goal) -> torch.Tensor:
        return self.feature_scale * (z - goal[:, None]) ** 2

    def hidden_layer(self, features: torch.Tensor) -> torch.Tensor:
        # the layers' functions called directly: a module call costs more than these tiny products
        first = self.net[0]
        return torch.sigmoid(nn.functional.linear(features, first.weight, first.bias))

    def forward(self, phase, z, goal, mask):
        self.check_inputs(phase, z, goal, mask)
        last = self.net[2]
        return nn.functional.linear(self.hidden_layer(self.features(phase, z, goal)), last.weight, last.bias)[..., 0]

    def bind(self, phase, goal, mask) -> Bound:
        return _BoundMLP(self, phase, goal, mask)

    def total_grad(self, phase, z, goal, mask, *, create_graph: bool = False) -> torch.Tensor:
        self.check_inputs(phase, z, goal, mask)
        first, _, last = self.net
        with torch.set_grad_enabled(create_graph):
            err = z - goal[:, None]
            h = self.hidden_layer(self.features(phase, z, goal))
            d_features = (h * (1 - h) * last.weight[0]) @ first.weight[:, : self.keypoint_dim]  # (B, T, D)
            return d_features * (2 * self.feature_scale) * err * self._step_weights_of_mean(mask)


class LambdaMLPCost(MLPCost):
    """lambda-MLP (the paper's Eq. 3): lambda * x appended to the MLP's input (size D + 1).

    lambda * x enters divided by |tau_base| (so it runs over [0, 1]); a fixed scale, our choice.
    """

    name = "lambda-mlp"
    uses_lambda = True

    def features(self, phase, z, goal):
        return torch.cat([super().features(phase, z, goal), phase[..., None] / self.base_horizon], dim=-1)


_COSTS: dict[str, type[Cost]] = {c.name: c for c in (RBFCost, DTWRBFCost, LambdaRBFCost, MLPCost, LambdaMLPCost)}


def make(name: str, **kwargs) -> Cost:
    """Build a cost by name: one of ``COST_NAMES``."""
    return cost_class(name)(**kwargs)


def is_structured(cost: Cost | str) -> bool:
    """True for the RBF (linear-in-weights) costs; takes a cost or a cost name."""
    if isinstance(cost, str):
        return issubclass(cost_class(cost), RBFCost)
    return isinstance(cost, RBFCost)


def cost_class(name: str) -> type[Cost]:
    if name not in _COSTS:
        raise ValueError(f"unknown cost {name!r}; known costs: {', '.join(COST_NAMES)}")
    return _COSTS[name]
