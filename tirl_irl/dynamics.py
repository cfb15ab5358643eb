"""The known kinematic model of the arm, differentiable and batched.

    q[t+1] = clamp(q[t] + u[t], joint limits),   z[t] = keypoints(FK(q[t]))

FK is ``tirl_envs.kinematics`` on the backend's robot description (``tirl_envs.robot.arm(backend)``) with the
keypoint offsets of ``tirl_envs.robot`` (one source of truth). Keypoints are returned in **centimetres** (``UNITS_PER_METRE = 100``), as in the
earlier model-based IRL code: squared distances of a few cm then have magnitude ~1-1000, which keeps the
inner-loop gradients and the IRL loss well scaled for the paper's learning rates.

The trainer and the planner receive a model object, so a learned dynamics model with the same
``rollout`` signature can be dropped in (``linearise``, the analytic Jacobians along a rollout, is optional:
without it the solvers differentiate ``rollout`` by autograd).
"""

from __future__ import annotations

from typing import Protocol

import torch

from tirl_envs import kinematics, robot

UNITS_PER_METRE = 100.0


class DynamicsModel(Protocol):
    keypoint_dim: int

    def rollout(self, q0: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """q0 (B, 7), actions (B, T, 7) -> keypoints (B, T+1, D) in cm and joints (B, T+1, 7)."""


class KinematicModel:
    """Joint-delta kinematics of the Kuka iiwa with the held object's keypoints as the state z."""

    keypoint_dim: int = robot.KEYPOINT_DIM

    def __init__(self, *, dtype: torch.dtype = torch.float32, backend: str = "pybullet", calibration=None) -> None:
        """``calibration`` (``tirl_irl.calibration.Calibration``): the model of an arm whose encoders read its
        joints ``joint_offset`` off and whose links differ by ``link_change`` (its lag acts on execution:
        ``calibration.commands_for``); joints are then the encoders' readings."""
        self.dtype = dtype
        self.calibration = calibration
        self._offset = None if calibration is None else torch.as_tensor(calibration.joint_offset, dtype=dtype)
        self._links = None if calibration is None else kinematics.link_key(calibration.link_change)
        self.backend = robot.check_backend(backend)
        arm = robot.arm(backend)
        self.lower = torch.as_tensor(arm.joint_lower, dtype=dtype)
        self.upper = torch.as_tensor(arm.joint_upper, dtype=dtype)
        self._start_q = arm.start_q
        self._units = torch.tensor(UNITS_PER_METRE, dtype=dtype)  # a tensor factor: no Python scalar to wrap

    def start(self, batch: int) -> torch.Tensor:
        """The env's start configuration, (B, 7)."""
        return torch.as_tensor(self._start_q, dtype=self.dtype).expand(batch, robot.N_JOINTS).clone()

    def joints(self, q0: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Joint trajectory (B, T+1, 7). Clamping zeroes the gradient at a limit, as torch.where would."""
        free = self._free_joints(q0, actions)
        return free if self._within_limits(free) else self._clamped_joints(q0, actions)

    @staticmethod
    def _free_joints(q0, actions):
        return torch.cat([q0[:, None], q0[:, None] + torch.cumsum(actions, dim=1)], dim=1)

    def _within_limits(self, q) -> bool:
        # no limit reached: the free sum has identical values and gradients to the clamped recursion, faster
        return bool(((q > self.lower) & (q < self.upper)).all())

    def _clamped_joints(self, q0, actions):
        return torch.stack(self._clamp_steps(q0, actions)[0], dim=1)

    def _clamp_steps(self, q0, actions):
        """The clamped recursion's joints q_0 .. q_T and each step's input q_t + u_t, as lists of (B, 7)."""
        qs, inputs = [q0], []
        for t in range(actions.shape[1]):
            inputs.append(qs[-1] + actions[:, t])
            qs.append(torch.clamp(inputs[-1], self.lower, self.upper))
        return qs, inputs

    def clamped_joints_and_passes(self, q0: torch.Tensor, actions: torch.Tensor):
        """The clamped rollout's joints (B, T+1, 7), no graph, and where each step's clamp passes its input
        through (B, T, 7), bool: dq_{t+1} = passes_t * (dq_t + du_t). A clamp passes its input where it
        leaves it unchanged, the limits themselves included, as the gradient of ``torch.clamp`` does, so a
        closed form through it equals autograd through ``joints``."""
        self._check(actions)
        with torch.no_grad():
            qs, inputs = self._clamp_steps(q0, actions)
            q = torch.stack(qs, dim=1)
            return q, q[:, 1:] == torch.stack(inputs, dim=1)

    def keypoints(self, q: torch.Tensor) -> torch.Tensor:
        """Keypoints (..., D) in cm for joints (..., 7)."""
        kp = kinematics.keypoints(self._true(q), self.backend, link_change=self._links)
        return UNITS_PER_METRE * kp.reshape(*kp.shape[:-2], -1)

    def _true(self, q: torch.Tensor) -> torch.Tensor:
        return q if self._offset is None else q - self._offset.to(q.dtype)

    def linearise(
        self, q0: torch.Tensor, actions: torch.Tensor, *, at_limits: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Keypoints (B, T+1, D) in cm and their Jacobians dz_t/dq_t (B, T+1, D, 7) in cm/rad along the
        rollout, analytic. None if a joint limit is reached, where dq/du is no longer the running sum that
        the closed-form action gradient assumes; with ``at_limits``, the linearisation at the clamped
        rollout's joints instead, never None: what ``attach`` needs (it takes dq/du from the clamp itself)."""
        self._check(actions)
        q = self._free_joints(q0, actions)
        if not self._within_limits(q):
            if not at_limits:
                return None
            q = self._clamped_joints(q0, actions)
        return self._linearised(q)

    def linearise_joints(self, q: torch.Tensor, *, at_limits: bool = False) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Keypoints (..., D) in cm and their Jacobians (..., D, 7) at joints q (..., 7), or None if a joint
        is at or beyond its limit (where a rollout would have clamped it); with ``at_limits``, never None."""
        return self._linearised(q) if at_limits or self._within_limits(q) else None

    def _linearised(self, q):
        kp, jac = kinematics.keypoints_and_jacobian(self._true(q), self.backend, link_change=self._links)
        kp, jac = kp.reshape(*kp.shape[:-2], -1), jac.reshape(*jac.shape[:-3], -1, jac.shape[-1])
        return kp * self._units, jac * self._units

    def attach(self, q0: torch.Tensor, actions: torch.Tensor, lin: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        """Keypoints (B, T+1, D) equal to ``lin[0]``, the keypoints of ``linearise(q0, actions,
        at_limits=True)``, with the actions' graph through its Jacobians: for a backward pass, the rollout
        without its FK. Forward values are exactly ``lin[0]`` (plus zeros); the first derivatives are J dq/du,
        the rollout's own (dq/du through the clamp where a limit is reached); higher ones treat J as a
        constant, so only for callers that differentiate once."""
        z, jac = lin
        q = self.joints(q0, actions)
        dq = q - q.detach()  # zeros that carry the graph
        return z + (jac * dq[..., None, :]).sum(-1)

    def _check(self, actions: torch.Tensor) -> None:
        if actions.ndim != 3 or actions.shape[-1] != robot.N_JOINTS:
            raise ValueError(f"actions must have shape (B, T, {robot.N_JOINTS}), got {tuple(actions.shape)}")

    def rollout(self, q0: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        self._check(actions)
        q = self.joints(q0, actions)
        return self.keypoints(q), q
