"""Inner solvers: a few optimisation steps on the action sequence under the current cost.

``problem.value(u)`` returns each trajectory's cost (B,); trajectories are independent, so the step on their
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


@dataclass(frozen=True)
class Problem:
    """An inner problem: ``rollout(u) -> (z (B, T+1, D), q)`` through the model, ``cost(z) -> (B,)``.

    ``linearise(u) -> (z, J)`` (optional) gives the rollout's keypoints and their Jacobians dz_t/dq_t
    (B, T+1, D, 7) without a graph, or None where it does not apply (a joint limit reached).
    ``start`` (optional) is ``linearise(u0)`` for the initial actions u0 handed to the solver: it does not
    depend on the cost, so a caller that solves from the same u0 again and again (the trainer, once per
    epoch) computes it once. Solvers use it for their first step.
    ``attach(u, lin) -> z`` (optional) gives keypoints equal to ``lin[0]``, the linearisation at u's values,
    that carry u's graph through ``lin[1]``: the rollout of u for one backward pass, without its FK again.
    ``tangent(u) -> (z, J)`` (optional, with ``attach``): ``linearise`` that never returns None; at a joint
    limit it linearises at the clamped rollout's joints, which ``attach`` can use (it takes dq/du from the
    clamp), so a line search that reaches a limit needs no second rollout with a graph.
    """

    rollout: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
    cost: Callable[[torch.Tensor], torch.Tensor]
    linearise: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor] | None] | None = None
    #: dC/dz of states 1..T (B, T, D) in closed form, ``cost_grad(z, create_graph)`` for keypoints z
    #: (B, T+1, D); None: autograd on ``cost``
    cost_grad: Callable[..., torch.Tensor] | None = None
    start: tuple[torch.Tensor, torch.Tensor] | None = None
    attach: Callable[[torch.Tensor, tuple[torch.Tensor, torch.Tensor]], torch.Tensor] | None = None
    tangent: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]] | None = None
    #: ``returned(u, lin)`` (optional): a solver that knows the linearisation of the actions it returns hands
    #: it over, so the caller's final rollout can ``attach`` to it
    returned: Callable[[torch.Tensor, tuple[torch.Tensor, torch.Tensor]], None] | None = None

    def trial(self, u: torch.Tensor, *, linearised: bool) -> tuple[torch.Tensor, tuple | None]:
        """Keypoints (B, T+1, D) at constant actions u, no graph, and (when ``linearised`` and available)
        their linearisation ``(z, J)`` for ``attach``; else None."""
        with torch.no_grad():
            if linearised and self.attach is not None:
                lin = (
                    self.tangent(u)
                    if self.tangent is not None
                    else None
                    if self.linearise is None
                    else self.linearise(u)
                )
                if lin is not None:
                    return lin[0], lin
            return self.rollout(u)[0], None

    def grad_z(self, z: torch.Tensor, *, create_graph: bool) -> torch.Tensor:
        """dC/dz_t of states t = 1..T (B, T, D) at keypoints z (B, T+1, D), kept differentiable w.r.t. the
        cost's parameters when asked. The start z_0 is fixed, so it has no gradient to give."""
        if self.cost_grad is not None:
            return self.cost_grad(z, create_graph=create_graph)
        with torch.enable_grad():
            z = z if z.requires_grad else z.detach().requires_grad_(True)
            (g,) = torch.autograd.grad(self.cost(z).sum(), z, create_graph=create_graph)
        return g[:, 1:]

    def value(self, u: torch.Tensor) -> torch.Tensor:
        return self.cost(self.rollout(u)[0])

    def action_gradient(self, u: torch.Tensor, *, create_graph: bool, at_start: bool = False) -> torch.Tensor | None:
        """dC/du at actions u in closed form, or None.

        q_t = q_0 + u_0 + ... + u_{t-1} (no limit reached), so dC/du_s = sum_{t > s} J(q_t)^T dC/dz_t: no
        backward pass through the rollout; dC/dz comes from ``grad_z`` (kept differentiable w.r.t. the
        cost's parameters when ``create_graph``). Equal to autograd's dC/du (tests check it). Where u
        depends on the cost's parameters (a later inner step while training), z and J keep u's graph (the
        analytic Jacobian is differentiable), so the outer gradient goes through J's first derivative, the
        same as autograd's double backward through the FK. ``at_start``: u is the solver's initial actions,
        so ``start`` (if given) is their linearisation.
        """
        if self.linearise is None or (u.requires_grad and not create_graph):
            return None
        if at_start and self.start is not None and not u.requires_grad:
            lin = self.start
        else:
            with torch.set_grad_enabled(u.requires_grad):
                lin = self.linearise(u)
        if lin is None:
            return None
        z, jac = lin
        gz = self.grad_z(z, create_graph=create_graph)
        return sum_over_later_steps((gz[:, :, None, :] @ jac[:, 1:])[:, :, 0])  # J(q_t)^T dC/dz_t, (B, T, 7)


def sum_over_later_steps(per_state: torch.Tensor) -> torch.Tensor:
    """(B, T, 7) joint terms of states 1..T -> the direction of each action: action s moves every later
    state, so its direction is the sum of the terms of states s+1..T."""
    return torch.flip(torch.cumsum(torch.flip(per_state, [1]), 1), [1])


@dataclass(frozen=True)
class GradientDescent:
    """Plain gradient descent on the actions: dC/du in closed form through the analytic Jacobians
    (``Problem.action_gradient``; while training, its later steps keep the actions' graph), else, where a
    joint limit is reached, by ``torch.autograd.grad`` through the rollout."""

    steps: int = 1
    lr: float = 0.01

    def __post_init__(self):
        _check(self.steps, self.lr)

    @property
    def linear_in_cost_gradient(self) -> bool:
        """One step from fixed actions moves them linearly in dC/dz (J at the fixed actions is constant)."""
        return self.steps == 1

    def solve(
        self, problem: Problem, u0: torch.Tensor, step_scale: torch.Tensor, *, create_graph: bool
    ) -> torch.Tensor:
        u = u0
        scale = step_scale.to(u.dtype).reshape(-1, *[1] * (u.ndim - 1))
        for k in range(self.steps):
            # closed form while u is a constant
            g = problem.action_gradient(u, create_graph=create_graph, at_start=k == 0)
            if g is None:
                if not u.requires_grad:
                    u = u.detach().requires_grad_(True)
                (g,) = torch.autograd.grad(problem.value(u).sum(), u, create_graph=create_graph)
            u = u - self.lr * scale * g
            if not create_graph:
                u = u.detach()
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

    def solve(
        self, problem: Problem, u0: torch.Tensor, step_scale: torch.Tensor, *, create_graph: bool
    ) -> torch.Tensor:
        u = u0.detach().clone().requires_grad_(True)
        opt = self.optimizer([u], lr=self.lr, **self.kwargs)
        diffopt = higher.optim.get_diff_optim(opt, [u], track_higher_grads=create_graph)
        scale = step_scale.to(u.dtype).reshape(-1, *[1] * (u.ndim - 1))
        params = [u]
        for _ in range(self.steps):
            params = diffopt.step(
                problem.value(params[0]).sum(), params=params, grad_callback=lambda grads: [g * scale for g in grads]
            )
        return params[0]


@dataclass(frozen=True)
class GaussNewton:
    """Gauss-Newton steps in keypoint space, mapped to joints by a fixed damped pseudo-inverse M (7, D).

    With g_t = dC/dz_t (B, T, D) at the current actions, the joint-space direction of step t's state is
    M g_t, M = (J^T J + mu I)^-1 J^T for the keypoint Jacobian J (D, 7) at a reference pose (see
    ``tirl_irl.rules``); an action u_s moves every later state, so its direction is the sum of those of
    steps s+1..T. The update is ``u <- u - lr * s * direction``. A plain gradient step uses J(q_t)^T in place
    of M, which moves the keypoints mostly along J's stiff directions; M moves them along -dC/dz itself.
    M is fixed, so the step is linear in dC/dz and the hypergradient flows through it.

    ``line_search``: per trajectory the step is halved (up to ``max_halvings`` times) until the objective
    does not increase; the chosen factor is a constant for the outer gradient. It keeps a multi-step loop
    stable on costs that are not quadratic. While training (``create_graph``) the accepted trial's
    linearisation stands in for the next step's rollout (``Problem.attach``): the same keypoints, and one FK
    per step instead of two.
    """

    pinv: torch.Tensor = field(compare=False)
    steps: int = 1
    lr: float = 8.0
    line_search: bool = False
    max_halvings: int = 6
    #: planning (no ``create_graph``) with a closed-form ``cost_grad`` never differentiates: the step needs
    #: dC/dz only, and M is fixed, so the planner may run it without autograd (``torch.inference_mode``)
    plans_without_autograd = True

    def __post_init__(self):
        _check(self.steps, self.lr)
        if self.pinv.ndim != 2 or self.pinv.shape[0] != 7:
            raise ValueError(f"pinv must be (7, D), got {tuple(self.pinv.shape)}")

    @property
    def linear_in_cost_gradient(self) -> bool:
        """One step with a fixed M and no line search is linear in dC/dz."""
        return self.steps == 1 and not self.line_search

    def solve(
        self, problem: "Problem", u0: torch.Tensor, step_scale: torch.Tensor, *, create_graph: bool
    ) -> torch.Tensor:
        u = u0
        lr_scale = self.lr * step_scale.to(u.dtype).reshape(-1, *[1] * (u.ndim - 1))
        M_T = self.pinv.to(u.dtype).T
        # the rollout at hand: the initial actions' (``problem.start``), then, when planning with line
        # search, the accepted trial's
        known = None if problem.start is None else problem.start[0]
        value = None  # the objective at ``known``, when the line search has it
        # training: the accepted trial's linearisation, for ``problem.attach``
        carry = create_graph and self.line_search and problem.attach is not None
        known_lin = None
        for _ in range(self.steps):
            # the step needs dC/dz only: when u does not depend on the cost (the first step from fixed
            # actions) the rollout is a constant and needs no graph
            if known is not None:
                z, known = known, None
            elif known_lin is not None:
                z, known_lin = problem.attach(u, known_lin), None
            else:
                with torch.set_grad_enabled(u.requires_grad):
                    z, _ = problem.rollout(u)
            gz = problem.grad_z(z, create_graph=create_graph)
            gq = gz @ M_T  # (B, T, 7): joint direction of states 1..T
            step = lr_scale * sum_over_later_steps(gq)
            if self.line_search:
                if value is None:
                    with torch.no_grad():
                        value = problem.cost(z)
                factors, known, value, known_lin = self._factors(problem, u.detach(), step.detach(), value, carry)
                if factors is not None:  # None: the full step, taken by every trajectory
                    step = step * factors
                if create_graph:
                    known = None
                    value = None if known_lin is None else value  # the attached keypoints are the trial's
            u = u - step
            if not create_graph:
                u = u.detach()
        if known_lin is not None and problem.returned is not None:
            problem.returned(u.detach(), known_lin)
        return u

    def _factors(self, problem, u, step, value, linearised=False):
        """Per-trajectory step factors 2^-k (B, 1, 1): the largest tried that does not raise the objective;
        then the keypoints of the accepted trials, their objective and (``linearised``) their linearisation
        (all None if a trajectory used up its halvings untried; the last also where a trial had none). The
        factors are None when every trajectory takes the full step (the usual case, tried first without the
        bookkeeping of the halvings)."""
        with torch.no_grad():
            z, lin = problem.trial(u - step, linearised=linearised)
            trial = problem.cost(z)
            ok = trial <= value
            if bool(ok.all()):
                return None, z, trial, lin
            factor = torch.where(ok, 1.0, 0.5).to(u.dtype)
            todo = ~ok
            accepted, accepted_value, accepted_lin = z, trial, lin
            for _ in range(self.max_halvings - 1):
                z, lin = problem.trial(u - factor[:, None, None] * step, linearised=linearised)
                trial = problem.cost(z)
                ok = trial <= value
                take = todo & ok
                accepted = torch.where(take[:, None, None], z, accepted)
                accepted_value = torch.where(take, trial, accepted_value)
                accepted_lin = (
                    None
                    if lin is None or accepted_lin is None
                    else (accepted, torch.where(take[:, None, None, None], lin[1], accepted_lin[1]))
                )
                todo = todo & ~ok
                if not todo.any():
                    break
                factor = torch.where(todo, factor * 0.5, factor)
        if bool(todo.any()):
            return factor[:, None, None], None, None, None
        return factor[:, None, None], accepted, accepted_value, accepted_lin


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
