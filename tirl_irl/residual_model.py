"""A residual model of the arm (ours): the known chain plus a learned correction of its keypoints.

The second candidate of learned dynamics beside the grey-box calibration (``tirl_irl.calibration``): where
the calibration fits the mismatch's physical parameters, this fits what the chain gets wrong, keypoints
z(q) = chain(q) + A (q - q_ref) + b, by ridge regression on the same calibration rollouts (encoder readings
against the camera's keypoints; ``RIDGE``). It is affine, not a network: a few rollouts hold about a hundred
states, which a network of any useful width would fit to their noise. Its servo lag is the calibration's
(``fit_residual_model`` fits both), since a state-free correction cannot hold a lag. It has the
``DynamicsModel`` interface and ``linearise`` (the chain's Jacobian plus A), so the trainer and the planner
take it as any model; ``keypoints_and_jacobian_m`` is what goal-exact pinning needs.
"""

from __future__ import annotations

import numpy as np
import torch

from tirl_envs import kinematics, robot
from tirl_irl.dynamics import UNITS_PER_METRE, KinematicModel

#: the ridge penalty on A, in m² of keypoint error per rad² of joint motion
RIDGE = 1e-6


class ResidualKinematics:
    """``KinematicModel``'s joints with keypoints chain(q) + A (q - q_ref) + b (A (D, 7), b (D,) in m)."""

    def __init__(self, A, b, q_ref, *, lag_s: float = 0.0, dtype=torch.float32, backend: str = "pybullet") -> None:
        self.base = KinematicModel(dtype=dtype, backend=backend)
        self.backend, self.dtype, self.keypoint_dim = backend, dtype, self.base.keypoint_dim
        self.A = np.asarray(A, dtype=np.float64)
        self.b = np.asarray(b, dtype=np.float64)
        self.q_ref = np.asarray(q_ref, dtype=np.float64)
        self.lag_s = float(lag_s)
        self.calibration = None
        self.start, self.joints = self.base.start, self.base.joints

    def _correction(self, q: torch.Tensor):
        A = torch.as_tensor(self.A, dtype=q.dtype) * UNITS_PER_METRE
        b = torch.as_tensor(self.b, dtype=q.dtype) * UNITS_PER_METRE
        return (q - torch.as_tensor(self.q_ref, dtype=q.dtype)) @ A.T + b, A

    def keypoints(self, q: torch.Tensor) -> torch.Tensor:
        return self.base.keypoints(q) + self._correction(q)[0]

    def rollout(self, q0, actions):
        q = self.base.joints(q0, actions)
        return self.keypoints(q), q

    def _corrected(self, lin, q):
        if lin is None:
            return None
        z, jac = lin
        dz, A = self._correction(q)
        return z + dz, jac + A

    def linearise(self, q0, actions, *, at_limits: bool = False):
        lin = self.base.linearise(q0, actions, at_limits=at_limits)
        return self._corrected(lin, self.base.joints(q0, actions).detach()) if lin is not None else None

    def linearise_joints(self, q, *, at_limits: bool = False):
        return self._corrected(self.base.linearise_joints(q, at_limits=at_limits), q)

    def attach(self, q0, actions, lin):
        z, jac = lin
        q = self.joints(q0, actions)
        return z + (jac * (q - q.detach())[..., None, :]).sum(-1)

    def keypoints_and_jacobian_m(self, q: torch.Tensor):
        """Keypoints (B, K, 3) and Jacobians (B, K, 3, 7) in m, for ``goal_exact.keypoint_ik``."""
        kp, jac = kinematics.keypoints_and_jacobian(q, self.backend)
        dz, A = self._correction(q)
        B = q.shape[0]
        return kp + (dz / UNITS_PER_METRE).reshape(B, -1, 3), jac + (A / UNITS_PER_METRE).reshape(
            1, -1, 3, robot.N_JOINTS
        )


def fit_residual_model(rollouts, control_hz: float, *, dtype=torch.float32, backend: str = "pybullet"):
    """The residual model of ``rollouts`` (``tirl_irl.calibration.Rollout``), with the calibration's lag."""
    from tirl_irl.calibration import fit_lag

    q = np.concatenate([np.asarray(r.readings, dtype=np.float64) for r in rollouts])
    seen = np.concatenate([np.asarray(r.keypoints, dtype=np.float64) for r in rollouts]).reshape(len(q), -1)
    err = seen - kinematics.keypoints_np(q, backend).reshape(len(q), -1)  # (N, D): what the chain gets wrong
    q_ref = q.mean(0)
    X = np.concatenate([q - q_ref, np.ones((len(q), 1))], axis=1)
    reg = RIDGE * len(q) * np.diag([1.0] * robot.N_JOINTS + [0.0])  # the offset b unpenalised
    W = np.linalg.solve(X.T @ X + reg, X.T @ err)  # (8, D)
    return ResidualKinematics(W[:-1].T, W[-1], q_ref, lag_s=fit_lag(rollouts, control_hz), dtype=dtype, backend=backend)
