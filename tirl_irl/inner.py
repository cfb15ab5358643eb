"""Inner solvers: a few optimisation steps on the action sequence under the current cost.

``objective(u)`` returns each trajectory's cost (B,); trajectories are independent, so the step on their
sum is a step on each. With ``create_graph=True`` the steps stay differentiable w.r.t. the cost's
parameters (the bi-level outer gradient flows through them).

``step_scale`` (B,) multiplies each trajectory's gradient: ``Cost.step_scale`` gives lambda =
|tau_base| / T for the time-invariant costs and 1 for the baselines (see its docstring for why).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import higher
import torch

Objective = Callable[[torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class GradientDescent:
    """Plain gradient descent via ``torch.autograd.grad`` (the fast path)."""
    steps: int = 1
    lr: float = 0.01

    def __post_init__(self):
        _check(self.steps, self.lr)

    def solve(self, objective: Objective, u0: torch.Tensor, step_scale: torch.Tensor, *,
              create_graph: bool) -> torch.Tensor:
        u = u0 if u0.requires_grad else u0.clone().requires_grad_(True)
        scale = step_scale.to(u.dtype).reshape(-1, *[1] * (u.ndim - 1))
        for _ in range(self.steps):
            (g,) = torch.autograd.grad(objective(u).sum(), u, create_graph=create_graph)
            u = u - self.lr * scale * g
            if not create_graph:
                u = u.detach().requires_grad_(True)
        return u


@dataclass(frozen=True)
class TorchOptimInner:
    """Any ``torch.optim`` optimiser made differentiable by ``higher`` (e.g. Adam)."""
    optimizer: type[torch.optim.Optimizer] = torch.optim.SGD
    steps: int = 1
    lr: float = 0.01
    kwargs: dict = field(default_factory=dict)

    def __post_init__(self):
        _check(self.steps, self.lr)

    def solve(self, objective: Objective, u0: torch.Tensor, step_scale: torch.Tensor, *,
              create_graph: bool) -> torch.Tensor:
        u = u0.detach().clone().requires_grad_(True)
        opt = self.optimizer([u], lr=self.lr, **self.kwargs)
        diffopt = higher.optim.get_diff_optim(opt, [u], track_higher_grads=create_graph)
        scale = step_scale.to(u.dtype).reshape(-1, *[1] * (u.ndim - 1))
        params = [u]
        for _ in range(self.steps):
            params = diffopt.step(objective(params[0]).sum(), params=params,
                                  grad_callback=lambda grads: [g * scale for g in grads])
        return params[0]


def _check(steps: int, lr: float) -> None:
    if int(steps) != steps or steps < 1:
        raise ValueError(f"inner steps must be an integer >= 1, got {steps!r}")
    if not (lr > 0):
        raise ValueError(f"inner lr must be > 0, got {lr!r}")


def make(name: str, *, steps: int, lr: float) -> GradientDescent | TorchOptimInner:
    """'sgd' (fast autograd path) or the name of a torch.optim optimiser, e.g. 'adam' (through higher)."""
    if name.lower() in ("sgd", "gd"):
        return GradientDescent(steps=steps, lr=lr)
    opts = {n.lower(): getattr(torch.optim, n) for n in ("Adam", "AdamW", "RMSprop", "Adagrad", "SGD")}
    if name.lower() not in opts:
        raise ValueError(f"unknown inner optimiser {name!r}; known: sgd, {', '.join(k for k in opts if k != 'sgd')}")
    return TorchOptimInner(optimizer=opts[name.lower()], steps=steps, lr=lr)
