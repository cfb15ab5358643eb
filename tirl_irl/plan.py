"""Planning with a cost through the model: the paper's Algorithm 1, batched over tasks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from tirl_envs import kinematics, robot
from tirl_envs.envs.base import check_control_hz, check_duration, horizon_for
from tirl_envs.kinematics import tensor_cache
from tirl_irl import rules
from tirl_irl.costs import Cost
from tirl_irl.dynamics import UNITS_PER_METRE, DynamicsModel, KinematicModel
from tirl_irl.goal_exact import DEFAULT_WEIGHTING, check_finish, pin_to_goal
from tirl_irl.inner import Problem
from tirl_irl.threads import DEFAULT_THREADS, torch_threads


def held_start(model: DynamicsModel, q0: torch.Tensor, n_steps: int):
    """``model.linearise`` of zero actions from q0: the arm stays at q0, so its keypoints (B, T+1, D) and
    Jacobians (B, T+1, D, 7) are those of q0 held for ``n_steps`` + 1 states, from one forward kinematics of
    B configurations. None if the model has no ``linearise`` or q0 is at a joint limit."""
    linearise = getattr(model, "linearise", None)
    if linearise is None:
        return None
    with torch.no_grad():
        lin = linearise(q0, q0.new_zeros(len(q0), 0, robot.N_JOINTS))
    return _held(lin, len(q0), n_steps)


def _held(lin, rows: int, n_steps: int):
    """A linearisation of single states (rows or 1, 1, ...) expanded to ``rows`` x (n_steps + 1) states."""
    if lin is None:
        return None
    z, jac = lin
    return z.expand(rows, n_steps + 1, -1), jac.expand(rows, n_steps + 1, -1, -1)


@tensor_cache(maxsize=16)
def _start_pose_linearisation(backend: str, dtype: torch.dtype):
    """``held_start`` of the arm's start configuration, one row and one state (read only: it is shared)."""
    model = KinematicModel(dtype=dtype, backend=backend)
    return held_start(model, model.start(1), 0)


def optimise(
    cost: Cost,
    model: DynamicsModel,
    solver,
    q0: torch.Tensor,
    goals: torch.Tensor,
    horizons: torch.Tensor,
    mask: torch.Tensor,
    *,
    create_graph: bool,
    start=None,
):
    """Inner loop from zero actions; returns planned keypoints (B, T+1, D), joints (B, T+1, 7), actions.

    ``start``: ``held_start(model, q0, T)``, if the caller has it (the trainer computes it once, since it
    does not change between epochs); otherwise it is computed here."""
    B, T = mask.shape
    if start is None:
        start = held_start(model, q0, T)
    elif tuple(start[0].shape[:2]) != (B, T + 1):
        raise ValueError(
            f"start holds {tuple(start[0].shape[:2])} (trajectories, states); this problem has "
            f"{(B, T + 1)}: make it with held_start(model, q0, {T}) for these demos or tasks"
        )
    phase = cost.phase(horizons, T).to(goals.dtype)
    step_scale = cost.step_scale(horizons).to(goals.dtype)  # lambda for lambda-costs, else 1

    bound = cost.bind(phase, goals, mask)  # the cost's parts that are fixed for this problem, once
    linearise = getattr(model, "linearise", None)
    attach = getattr(model, "attach", None) if linearise is not None else None
    last = {}  # planning: the latest rollout, which is often the plan's own (a line search's accepted trial)

    def rollout(u):
        out = model.rollout(q0, u)
        if not create_graph:
            last.update(u=u, out=out)
        return out

    problem = Problem(
        rollout=rollout,
        cost=lambda z: bound.total(z[:, 1:]),
        linearise=None if linearise is None else (lambda u: linearise(q0, u)),
        cost_grad=lambda z, create_graph: bound.total_grad(z[:, 1:], create_graph=create_graph),
        start=start,
        attach=None if attach is None else (lambda u, lin: attach(q0, u, lin)),
        tangent=None if attach is None else (lambda u: linearise(q0, u, at_limits=True)),
        returned=lambda u, lin: last.update(returned=(u, lin)),
    )
    u0 = torch.zeros(B, T, robot.N_JOINTS, dtype=goals.dtype)
    u = solver.solve(problem, u0, step_scale, create_graph=create_graph)
    if not create_graph:  # planning only: the final rollout needs no graph
        u = u.detach()
        seen = last.get("u")
        if seen is not None and seen.shape == u.shape and torch.equal(seen, u):
            z, q = last["out"]
        else:
            with torch.no_grad():
                z, q = model.rollout(q0, u)
        return z, q, u
    if attach is None:
        z, q = model.rollout(q0, u)
        return z, q, u
    # the outer loss differentiates the final rollout once, so its keypoints can carry the actions' graph
    # through their analytic Jacobians (``attach``): the same values and first derivatives as autograd
    # through the FK, without the FK's backward pass
    u_lin = last.get("returned")
    if u_lin is None or u_lin[0].shape != u.shape or not torch.equal(u_lin[0], u.detach()):
        with torch.no_grad():
            u_lin = (None, linearise(q0, u.detach(), at_limits=True))
    return attach(q0, u, u_lin[1]), model.joints(q0, u), u


def _grad_mode(cost: Cost, solver):
    """Autograd off (``torch.inference_mode``, ~0.86x the time of a plan) where the solver plans without it
    and the cost's dC/dz is closed-form; else on, for the paper's step at a joint limit or a cost whose
    gradient autograd takes. The plan is the same either way (tested)."""
    closed_form = type(cost).total_grad is not Cost.total_grad
    return (
        torch.inference_mode()
        if closed_form and getattr(solver, "plans_without_autograd", False)
        else torch.enable_grad()
    )


@dataclass
class Plan:
    joint_positions: np.ndarray  # (B, T+1, 7) rad; execute with tirl_envs.protocol.execute
    keypoints: np.ndarray  # (B, T+1, K, 3) m, as the model predicts them
    actions: np.ndarray  # (B, T, 7) rad


def planning_settings(
    cost: Cost,
    *,
    inner: str | None = None,
    force_inner: bool = False,
    steps: int | None = None,
    lr: float | None = None,
) -> dict:
    """The inner settings to plan with: those the cost was trained with (``cost.training_info``).

    Planning under another rule than the training one is refused unless ``force_inner=True``; then that
    rule's defaults apply (for ``gn``, with the reference pose stored in the checkpoint, if any).
    """
    info = dict(cost.training_info or {})
    if "inner_lr" not in info:
        raise ValueError("this cost has no recorded training settings (it was never trained); train it with fit()")
    trained = rules.check_rule(info.get("inner_rule"))
    if inner is not None and rules.check_rule(inner) != trained:
        if not force_inner:
            raise ValueError(
                f"this cost was trained with the {trained!r} inner rule; planning it with {inner!r} "
                f"is refused unless you say so (force_inner=True, or --force-inner on the CLI)"
            )
        d = rules.settings_for(cost.name, inner).to_dict()
        info = {
            **info,
            "inner_rule": inner,
            **{k: d[k] for k in ("inner_steps", "inner_lr")},
            **({"damping": d["damping"], "line_search": d["line_search"]} if inner == "gn" else {}),
        }
    info.update({k: v for k, v in (("inner_steps", steps), ("inner_lr", lr)) if v is not None})
    return info


def plan(
    cost: Cost,
    model: DynamicsModel | None = None,
    q0=None,
    goal=None,
    duration: float = 4.0,
    control_hz: float = robot.CONTROL_HZ,
    steps: int | None = None,
    lr: float | None = None,
    inner: str | None = None,
    force_inner: bool = False,
    threads: int = DEFAULT_THREADS,
    backend: str | None = None,
    finish: str = "plain",
    weighting: str | None = None,
    obstacles=None,
) -> Plan:
    """Plan joint trajectories for goals (B, K, 3) or (B, K*3) in metres (the env's ``desired_goal``).

    ``backend``: whose arm to plan for (its kinematic model, start configuration and, under gn, the reference
    pose carried to it by ``rules.carry_pose``); default the arm the cost was trained on. q0 (B, 7) or (7,)
    defaults to that arm's start configuration. The inner rule (``"gn"`` or ``"paper"``), ``steps`` and
    ``lr`` default to the training settings; see ``planning_settings``. ``threads``: torch threads while
    planning (see ``tirl_irl.threads``). ``finish``: ``"plain"`` (the paper's plan) or ``"goal-exact"`` (ours:
    the plan moved so that its last keypoints are the goal, ``tirl_irl.goal_exact``; ``weighting`` picks how
    the correction is spread, default the study's choice). ``obstacles``: one post (x, y) m or None per goal
    (``tirl_envs.obstacles``): the plan is then composed with the obstacle hinge (ours, ``tirl_irl.avoid``).
    """
    check_finish(finish)
    settings = planning_settings(cost, inner=inner, force_inner=force_inner, steps=steps, lr=lr)
    backend = robot.check_backend(backend or settings.get("backend", "pybullet"))
    solver = rules.solver_for(settings, backend=backend)
    dtype = next(cost.parameters()).dtype
    if model is not None and getattr(model, "backend", backend) != backend:
        raise ValueError(f"model is for the {model.backend!r} arm, the plan is for {backend!r}")
    own_model = model is None
    model = model or KinematicModel(dtype=dtype, backend=backend)
    if goal is None:
        raise ValueError("goal is required: target keypoints (B, K, 3) or (B, K*3) in metres")
    g = np.asarray(goal, dtype=np.float64)
    if g.ndim >= 2 and g.shape[-1] == 3:
        g = g.reshape(*g.shape[:-2], -1)  # (..., K, 3) -> (..., K*3)
    g = np.atleast_2d(g)
    if g.ndim != 2 or g.shape[1] != cost.keypoint_dim or not np.all(np.isfinite(g)):
        raise ValueError(
            f"goal must be finite keypoints with {cost.keypoint_dim} numbers each, got shape {np.shape(goal)}"
        )
    B = len(g)
    start = robot.arm(backend).start_q
    q = np.broadcast_to(start if q0 is None else np.asarray(q0, dtype=np.float64), (B, robot.N_JOINTS))
    hz, _ = check_control_hz(control_hz)
    T = horizon_for(check_duration(duration), hz)
    horizons = torch.full((B,), T)
    # from the start pose, every plan begins with the same linearisation: computed once per arm
    held = _held(_start_pose_linearisation(backend, dtype), B, T) if q0 is None and own_model else None
    with _grad_mode(cost, solver), torch_threads(threads):
        z, qs, u = optimise(
            cost,
            model,
            solver,
            torch.as_tensor(q.copy(), dtype=dtype),
            torch.as_tensor(g * UNITS_PER_METRE, dtype=dtype),
            horizons,
            torch.ones(B, T, dtype=dtype),
            create_graph=False,
            start=held,
        )
    joints = qs.detach().numpy().astype(np.float64)
    if finish == "goal-exact":
        cal, fk = getattr(model, "calibration", None), getattr(model, "keypoints_and_jacobian_m", None)
        joints = pin_to_goal(joints, g, backend, weighting or DEFAULT_WEIGHTING, cal, fk)
    posts = None if obstacles is None or all(o is None for o in obstacles) else list(obstacles)
    if posts is not None:
        from tirl_irl.avoid import clear_post

        joints = clear_post(joints, posts, backend)
    if finish == "goal-exact" or posts is not None:
        if own_model:
            kp = kinematics.keypoints_np(joints, backend)
        else:  # the plan's keypoints in its own model, in float64
            with torch.no_grad():
                kp = model.keypoints(torch.as_tensor(joints)).numpy() / UNITS_PER_METRE
            kp = kp.reshape(*joints.shape[:2], -1, 3)
        return Plan(joints, kp, np.diff(joints, axis=1).astype(u.detach().numpy().dtype))
    kp = z.detach().numpy().astype(np.float64) / UNITS_PER_METRE
    return Plan(joints, kp.reshape(B, T + 1, -1, 3), u.detach().numpy())
