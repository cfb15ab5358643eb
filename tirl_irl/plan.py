"""Planning with a cost through the model: the paper's Algorithm 1, batched over tasks."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from tirl_envs import robot
from tirl_envs.envs.base import check_control_hz, check_duration, horizon_for
from tirl_irl.costs import Cost, is_structured
from tirl_irl.dynamics import UNITS_PER_METRE, DynamicsModel, KinematicModel
from tirl_irl.inner import GradientDescent

#: The paper's test-time inner steps: 1 for the structured (RBF) costs, 5 for the MLP costs.
PAPER_STEPS_STRUCTURED = 1
PAPER_STEPS_MLP = 5


def optimise(cost: Cost, model: DynamicsModel, solver, q0: torch.Tensor, goals: torch.Tensor,
             horizons: torch.Tensor, mask: torch.Tensor, *, create_graph: bool):
    """Inner loop from zero actions; returns planned keypoints (B, T+1, D), joints (B, T+1, 7), actions."""
    B, T = mask.shape
    phase = cost.phase(horizons, T).to(goals.dtype)
    step_scale = cost.step_scale(horizons).to(goals.dtype)  # lambda for lambda-costs, else 1

    def objective(u):
        z, _ = model.rollout(q0, u)
        return cost.total(phase, z[:, 1:], goals, mask)

    u0 = torch.zeros(B, T, robot.N_JOINTS, dtype=goals.dtype)
    u = solver.solve(objective, u0, step_scale, create_graph=create_graph)
    if not create_graph:  # planning only: the final rollout needs no graph
        u = u.detach()
        with torch.no_grad():
            z, q = model.rollout(q0, u)
        return z, q, u
    z, q = model.rollout(q0, u)
    return z, q, u


@dataclass
class Plan:
    joint_positions: np.ndarray  # (B, T+1, 7) rad; execute with tirl_envs.protocol.execute
    keypoints: np.ndarray  # (B, T+1, K, 3) m, as the model predicts them
    actions: np.ndarray  # (B, T, 7) rad


def default_solver(cost: Cost, steps: int | None = None, lr: float | None = None) -> GradientDescent:
    """The settings the cost was trained with (stored in ``cost.training_info``), else the paper's steps."""
    info = cost.training_info or {}
    steps = steps if steps is not None else info.get(
        "inner_steps", PAPER_STEPS_STRUCTURED if is_structured(cost) else PAPER_STEPS_MLP)
    lr = lr if lr is not None else info.get("inner_lr")
    if lr is None:
        raise ValueError("this cost has no recorded inner lr (it was never trained); pass lr explicitly")
    return GradientDescent(steps=int(steps), lr=float(lr))


def plan(cost: Cost, model: DynamicsModel | None = None, q0=None, goal=None, duration: float = 4.0,
         control_hz: float = robot.CONTROL_HZ, steps: int | None = None, lr: float | None = None) -> Plan:
    """Plan joint trajectories for goals (B, K, 3) or (B, K*3) in metres (the env's ``desired_goal``).

    q0 (B, 7) or (7,) defaults to ``robot.START_Q``. ``steps`` and ``lr`` default to the training settings.
    """
    dtype = next(cost.parameters()).dtype
    model = model or KinematicModel(dtype=dtype)
    if goal is None:
        raise ValueError("goal is required: target keypoints (B, K, 3) or (B, K*3) in metres")
    g = np.asarray(goal, dtype=np.float64)
    if g.ndim >= 2 and g.shape[-1] == 3:
        g = g.reshape(*g.shape[:-2], -1)  # (..., K, 3) -> (..., K*3)
    g = np.atleast_2d(g)
    if g.ndim != 2 or g.shape[1] != cost.keypoint_dim or not np.all(np.isfinite(g)):
        raise ValueError(f"goal must be finite keypoints with {cost.keypoint_dim} numbers each, got shape {np.shape(goal)}")
    B = len(g)
    q = np.broadcast_to(robot.START_Q if q0 is None else np.asarray(q0, dtype=np.float64), (B, robot.N_JOINTS))
    hz, _ = check_control_hz(control_hz)
    T = horizon_for(check_duration(duration), hz)
    horizons = torch.full((B,), T)
    with torch.enable_grad():
        z, qs, u = optimise(cost, model, default_solver(cost, steps, lr), torch.as_tensor(q.copy(), dtype=dtype),
                            torch.as_tensor(g * UNITS_PER_METRE, dtype=dtype), horizons,
                            torch.ones(B, T, dtype=dtype), create_graph=False)
    kp = z.detach().numpy().astype(np.float64) / UNITS_PER_METRE
    return Plan(qs.detach().numpy().astype(np.float64), kp.reshape(B, T + 1, -1, 3), u.detach().numpy())
