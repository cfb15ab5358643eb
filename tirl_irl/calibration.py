"""Grey-box calibration of the arm (ours): the known kinematic chain with the mismatch's parameters fitted.

On the model-mismatch split the physics arm differs from the description every method plans with
(``tirl_envs.perturbations``: encoder offsets, changed links, a servo lag). A ``Calibration`` holds those
parameters: ``joint_offset`` (7,) rad (what the encoders read minus the true angle), ``link_change`` (7,) m
(``tirl_envs.kinematics``' ``link_change``) and ``lag_s`` (the servo's time constant). It is fitted from a few
rollouts on the arm itself, from what a real cell measures: the commanded joints, the encoders' readings and
the held object's keypoints (a camera's view; the env's ``info["keypoints"]``):

* the lag, by least squares of the readings against the commands passed through a first-order lag (held
  for each control step, as ``tirl_envs.expert.lead_for_lag`` inverts it);
* the offsets and links, by least squares of the keypoints against the chain's at the readings minus the
  offsets, with a weak prior towards the description (``PRIOR``), since a few motions cannot pin down all 13
  numbers.

``KinematicModel(calibration=...)`` plans with it (the trainer and planner take it as any model), and
``commands_for`` turns a plan into the commands that bring the lagged servo onto it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tirl_envs import kinematics, robot

#: the prior's scales: offsets of a few degrees and links of a few millimetres are plausible; a residual of
#: one such scale costs as much as 1 mm of keypoint error
PRIOR = {"offset_rad": np.radians(3.0), "link_m": 0.01, "keypoint_m": 0.001}
#: the links a calibration may change: those of joints 2-7 (joint 1's base column is the base's mounting)
CHANGEABLE = np.arange(1, robot.N_JOINTS)


@dataclass(frozen=True, eq=False)
class Calibration:
    joint_offset: np.ndarray = field(default_factory=lambda: np.zeros(robot.N_JOINTS))
    link_change: np.ndarray = field(default_factory=lambda: np.zeros(robot.N_JOINTS))
    lag_s: float = 0.0

    @classmethod
    def from_perturbations(cls, drawn: dict) -> "Calibration":
        """The true parameters of an episode (``env.unwrapped.perturbations``): the ceiling's model."""
        return cls(
            np.asarray(drawn.get("encoder-offset", {}).get("offset_rad", np.zeros(robot.N_JOINTS)), dtype=np.float64),
            np.asarray(drawn.get("link-length", {}).get("change_m", np.zeros(robot.N_JOINTS)), dtype=np.float64),
            float(drawn.get("servo-lag", {}).get("time_constant_s", 0.0)),
        )

    def keypoints(self, q_read: np.ndarray, backend: str = "pybullet") -> np.ndarray:
        """Keypoints (..., K, 3) m of the calibrated arm whose encoders read ``q_read`` (..., 7)."""
        return kinematics.keypoints_np(np.asarray(q_read) - self.joint_offset, backend, link_change=self.link_change)


def lagged(commands: np.ndarray, lag_s: float, control_hz: float) -> np.ndarray:
    """What a first-order lag of ``lag_s`` makes of commands (T+1, 7) held for a control step each, at the
    control steps: y_0 = u_0, y_{k+1} = u_{k+1} + e (y_k - u_{k+1}), e = exp(-1 / (control_hz lag_s))."""
    u = np.asarray(commands, dtype=np.float64)
    if lag_s <= 0:
        return u.copy()
    e = float(np.exp(-1.0 / (control_hz * lag_s)))
    y = [u[0]]
    for k in range(1, len(u)):
        y.append(u[k] + e * (y[-1] - u[k]))
    return np.stack(y)


def commands_for(plan: np.ndarray, calibration: Calibration, control_hz: float) -> np.ndarray:
    """The commands (T+1, 7) that bring the calibrated lag onto ``plan``'s joints at the control steps."""
    from tirl_envs.expert import lead_for_lag

    return lead_for_lag(np.asarray(plan, dtype=np.float64), calibration.lag_s, control_hz)


@dataclass(frozen=True)
class Rollout:
    """One calibration rollout: commanded joints (T+1, 7), encoder readings (T+1, 7), keypoints (T+1, K, 3)."""

    commands: np.ndarray
    readings: np.ndarray
    keypoints: np.ndarray


def replay(env, demo, seed: int, perturbations=()) -> Rollout:
    """A calibration rollout: a demo's commanded joints replayed on the env's arm (reset with ``seed`` and
    ``perturbations``, so the same drawn mismatch as an episode of that seed), recording the commands, the
    encoders' readings and the keypoints."""
    from tirl_envs.tasks import task_for

    u = env.unwrapped
    offset = np.asarray(demo.goal)[-1, :2] - task_for(demo.env_id).goal_centre
    options = {"duration": demo.duration, "goal_offset": offset, "perturbations": tuple(perturbations)}
    _, info = env.reset(seed=seed, options=options)
    cmd, reads, kps = [u.episode_start_q], [info["joint_positions"]], [info["keypoints"]]
    for a in demo.actions:
        _, _, _, _, info = env.step(a)
        cmd.append(u.arm.clamp(cmd[-1] + np.clip(a, -u.max_delta, u.max_delta)))  # as the env commands it
        reads.append(info["joint_positions"])
        kps.append(info["keypoints"])
    return Rollout(np.stack(cmd), np.stack(reads), np.stack(kps))


def fit_lag(rollouts, control_hz: float) -> float:
    """The servo lag (s) that best explains the readings of ``rollouts`` given their commands (0: none)."""
    from scipy.optimize import minimize_scalar

    pairs = [(np.asarray(r.commands, dtype=np.float64), np.asarray(r.readings, dtype=np.float64)) for r in rollouts]

    def lag_error(tau):
        return sum(float(np.sum((lagged(c, tau, control_hz)[1:] - q[1:]) ** 2)) for c, q in pairs)

    lag = minimize_scalar(lag_error, bounds=(0.0, 1.0), method="bounded", options={"xatol": 1e-4}).x
    return 0.0 if lag_error(0.0) <= lag_error(lag) else float(lag)


def fit_calibration(rollouts, control_hz: float, backend: str = "pybullet") -> Calibration:
    """The calibration that best explains ``rollouts`` (a non-empty list of ``Rollout``)."""
    from scipy.optimize import least_squares

    rollouts = list(rollouts)
    if not rollouts:
        raise ValueError("fit_calibration needs at least one rollout")
    cmd = [np.asarray(r.commands, dtype=np.float64) for r in rollouts]
    read = [np.asarray(r.readings, dtype=np.float64) for r in rollouts]
    seen = np.concatenate([np.asarray(r.keypoints, dtype=np.float64) for r in rollouts])
    for c, q, r in zip(cmd, read, rollouts, strict=True):
        if c.shape != q.shape or c.ndim != 2 or c.shape[1] != robot.N_JOINTS or len(r.keypoints) != len(c):
            raise ValueError("a rollout needs commands and readings (T+1, 7) and keypoints (T+1, K, 3) of one length")

    lag = fit_lag(rollouts, control_hz)
    q_all = np.concatenate(read)
    n_links = len(CHANGEABLE)

    def unpack(theta):
        change = np.zeros(robot.N_JOINTS)
        change[CHANGEABLE] = theta[robot.N_JOINTS :]
        return theta[: robot.N_JOINTS], change

    def residuals(theta):
        offset, change = unpack(theta)
        kp = kinematics.keypoints_np(q_all - offset, backend, link_change=change)
        prior = np.concatenate([offset / PRIOR["offset_rad"], theta[robot.N_JOINTS :] / PRIOR["link_m"]])
        return np.concatenate([((kp - seen) / PRIOR["keypoint_m"]).ravel(), prior])

    # soft_l1: a keypoint pushed by a contact (the bin, the hole) is an outlier of the kinematics
    fit = least_squares(
        residuals, np.zeros(robot.N_JOINTS + n_links), x_scale="jac", loss="soft_l1", f_scale=1.0, max_nfev=100
    )
    offset, change = unpack(fit.x)
    return Calibration(offset, change, lag)
