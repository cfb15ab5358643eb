"""Measures of an executed episode beyond final distance and success (each row of the hard preset has them).

* ``flange_jerk``: the flange's mean squared jerk (m^2/s^6), from the measured joints at the control steps
  (the kinematic model's flange, as a robot's joint log would give it): third finite differences over
  1 / control_hz. Smoother motions score lower; a stop-and-go plan scores high.
* ``arrival_error``: when the episode's success first holds for good (s after the start: the first control
  step from which every later step is successful), minus the commanded end (``horizon / control_hz``).
  Negative: early; NaN: the episode did not end successful.
* the peak contact force between the held object and the fixtures (N) is the env's
  ``peak_contact_force``, read by ``protocol.execute``.
"""

from __future__ import annotations

import numpy as np

from tirl_envs import kinematics


def flange_jerk(joint_positions: np.ndarray, control_hz: float, backend: str = "pybullet") -> float:
    """Mean over the episode of |d^3 p / dt^3|^2 (m^2/s^6) for the flange positions p of joints (T+1, 7); NaN
    for fewer than 4 states."""
    q = np.asarray(joint_positions, dtype=np.float64)
    if len(q) < 4:
        return float("nan")
    import torch

    pos, _ = kinematics.ee_pose(torch.as_tensor(q), backend)
    return positions_jerk(pos.numpy(), control_hz)


def positions_jerk(positions: np.ndarray, control_hz: float) -> float:
    """Mean squared third finite difference (units/s^3)^2 of positions (T+1, D) sampled at ``control_hz``."""
    p = np.asarray(positions, dtype=np.float64)
    if len(p) < 4:
        return float("nan")
    jerk = np.diff(p, n=3, axis=0) * float(control_hz) ** 3
    return float(np.mean(np.sum(jerk**2, axis=-1)))


def arrival_error(successes, control_hz: float) -> float:
    """(first step from which ``successes`` (T+1,) stays True) / control_hz minus T / control_hz, in s."""
    ok = np.asarray(successes, dtype=bool)
    if len(ok) == 0 or not ok[-1]:
        return float("nan")
    failed = np.flatnonzero(~ok)
    first = 0 if len(failed) == 0 else int(failed[-1]) + 1
    return (first - (len(ok) - 1)) / float(control_hz)
