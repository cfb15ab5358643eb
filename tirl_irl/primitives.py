"""Movement primitives fitted to the same demos: the baselines a roboticist reaches for first.

Built on ``movement-primitives`` (the ``primitives`` extra): its ``DMP.imitate`` fits a DMP's forcing
weights to one demo and its ``ForcingTerm`` evaluates them; its ``ProMP`` fits and conditions a ProMP.

* ``dmp``: a joint-space DMP (Ijspeert et al. 2013). One DMP is imitated per demo, from the demo's commanded
  joint targets; the forcing weights are averaged over the demos. Its goal is the IK of the task's target (the
  expert's own final configuration) and its time constant tau the commanded duration.
* ``dmp-cartesian``: a DMP of the held object's tip (3 numbers), IK each step with the flange held at
  ``robot.EE_DOWN``, as the expert does. Its goal is the goal keypoints' tip: it is told what the λ planner
  is told.
* ``promp``: a joint-space ProMP (Paraschos et al. 2013) on normalised time, conditioned on the start and the
  goal joints.

The DMP is integrated here (semi-implicit Euler, ``int_dt`` substeps, as the library's ``euler`` step), on
a phase that is *integrated* rather than a closed-form function of absolute time: the library's phase
``exp(-alpha t / tau)`` jumps when tau changes mid-motion. Here the progress s (0 -> 1) runs at 1 / tau, the
phase is ``z = exp(-alpha_z s)``, and with a constant tau the motion equals the library's own ``open_loop``
(tested). Online (``PrimitiveController``) the goal follows the observation's ``desired_goal`` and a speed
change sets tau so that the rest of s ends at the env's new end: the phase rate changes, the phase does not
jump. Optional phase stopping (Ijspeert et al. 2013, Sec. 2.1.5) slows time by ``1 + gain * error^2`` under
a tracking error.

Their settings (basis functions, resampling rate) are chosen per training set by leave-one-demo-out on the
training demos alone (``select_settings``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import asdict, dataclass, replace
from typing import Sequence

import numpy as np

from tirl_envs import kinematics, robot, same_task
from tirl_envs.envs.base import check_control_hz, check_duration, horizon_for
from tirl_irl.names import PRIMITIVE_NAMES

#: The DMP's phase at the end of its execution time (the library's ``canonical_system_alpha(0.01, ...)``).
FINAL_PHASE = 0.01
#: The library's defaults for the transformation system and the basis functions' overlap.
ALPHA_Y, BETA_Y, OVERLAP = 25.0, 6.25, 0.8
#: The candidates of ``select_settings``: basis functions per dimension x the rate the 5 Hz demos are
#: resampled to before imitation (their own rate, or 100 Hz by a clamped cubic spline).
#: The ProMP's weight covariance is the demos' plus this times the identity (rad²): 12 demos cannot span its
#: n_weights x 7 dimensions, and a goal outside their span needs some freedom to be conditioned on.
PROMP_PRIOR = 1e-6
CANDIDATES = {"n_weights": (10, 20, 30), "sample_hz": (5.0, 100.0)}
#: The obstacle coupling's gain: the library's default (``OBSTACLE_GAINS`` are ``OBSTACLE_RULE``'s candidates).
DEFAULT_OBSTACLE_GAIN = 1000.0


def _library():
    try:
        import movement_primitives  # noqa: F401
        import pytransform3d  # noqa: F401  (the library imports it without declaring it)
    except ImportError:
        from tirl_envs import MissingExtraError

        raise MissingExtraError(
            'the movement primitives need movement-primitives and pytransform3d: pip install -e ".[primitives]"'
        ) from None
    from movement_primitives.dmp import DMP
    from movement_primitives.promp import ProMP

    return DMP, ProMP


@dataclass(frozen=True)
class PrimitiveSettings:
    """How a primitive is fitted and run. ``n_weights``: basis functions per dimension; ``sample_hz``: the
    rate the demos are resampled to before imitation; ``int_dt``: the DMP's Euler substep (s); ``combine``:
    how the demos are combined (DMPs: their forcing weights averaged; ProMP: its weight distribution).
    The phase-stopping gain is not a fitting setting: ``phase_stop_gain_from_demos`` sets it."""

    n_weights: int = 20
    sample_hz: float = 100.0
    int_dt: float = 0.001
    combine: str = "mean-weights"

    def check(self) -> "PrimitiveSettings":
        if isinstance(self.n_weights, bool) or not isinstance(self.n_weights, int) or self.n_weights < 2:
            raise ValueError(f"n_weights must be a whole number >= 2, got {self.n_weights!r}")
        if not (np.isfinite(self.sample_hz) and self.sample_hz > 0):
            raise ValueError(f"sample_hz must be a rate > 0, got {self.sample_hz!r}")
        if not (np.isfinite(self.int_dt) and 0 < self.int_dt <= 0.05):
            raise ValueError(f"int_dt must be in (0, 0.05] s, got {self.int_dt!r}")
        if self.combine not in ("mean-weights", "distribution"):
            raise ValueError(f"combine must be 'mean-weights' or 'distribution', got {self.combine!r}")
        return self

    def to_dict(self) -> dict:
        return asdict(self)

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


def check_kind(kind: str) -> str:
    if kind not in PRIMITIVE_NAMES:
        raise ValueError(f"unknown primitive {kind!r}; known: {', '.join(PRIMITIVE_NAMES)}")
    return kind


# -- the demos, as each primitive sees them ------------------------------------------------------------
def _commanded(demo) -> np.ndarray:
    """The joint targets the demo commanded (T+1, 7): its start plus the applied deltas."""
    return demo.joint_positions[0] + np.concatenate([np.zeros((1, 7)), np.cumsum(demo.actions, axis=0)])


def _tip(q: np.ndarray, backend: str) -> np.ndarray:
    return kinematics.keypoints_np(q, backend)[..., -1, :]


def _signal(kind: str, demo) -> np.ndarray:
    """What the primitive imitates (T+1, n): commanded joints, or the tip of the commanded joints' keypoints."""
    q = _commanded(demo)
    return _tip(q, demo.backend) if kind == "dmp-cartesian" else q


def _resample(y: np.ndarray, duration: float, hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Times and samples of a trajectory (T+1, n) over [0, duration] at ``hz``: as recorded when the rate is
    the recording's, else by a cubic spline clamped to zero velocity at both ends (demos start and end at rest)."""
    t = np.linspace(0.0, duration, len(y))
    n = max(2, int(round(duration * hz)) + 1)
    if n == len(y):
        return t, y
    from scipy.interpolate import CubicSpline

    ts = np.linspace(0.0, duration, n)
    return ts, CubicSpline(t, y, axis=0, bc_type="clamped")(ts)


def _demo_time(demo) -> float:
    return demo.horizon / demo.control_hz


# -- the DMP, integrated on its own phase ------------------------------------------------------------
class DMPState:
    """One DMP execution: position y, scaled velocity v = tau * dy/dt, and progress s in [0, 1]
    (phase z = FINAL_PHASE ** s). ``advance(dt, tau, goal)`` integrates ``dt`` seconds."""

    def __init__(self, forcing, y0: np.ndarray, int_dt: float) -> None:
        self.forcing, self.int_dt = forcing, int_dt
        self.alpha_z = forcing.alpha_z
        self.y = np.array(y0, dtype=np.float64)
        self.v = np.zeros_like(self.y)
        self.s = 0.0

    def advance(self, dt: float, tau: float, goal: np.ndarray, coupling=None) -> np.ndarray:
        """The library's semi-implicit Euler substeps, v += h (alpha_y (beta_y (g - y) - v) + f + c) / tau, then
        y += h v / tau, run as the second-order linear recurrence they are in e = y - g (one ``lfilter``
        call instead of a Python loop over the substeps; equal to the loop up to rounding, tested).
        ``coupling(y, dy/dt) -> c``: a coupling term's acceleration (the obstacle's), added as the library adds
        its ``coupling_term``; the substeps are then a loop, since c depends on the state."""
        from scipy.signal import lfilter

        n = max(1, int(math.ceil(dt / self.int_dt - 1e-9)))
        h = dt / n
        s = self.s + h / tau * np.arange(1, n + 1)  # the library evaluates the forcing term after each substep
        f = self.forcing.forcing_term(np.exp(-self.alpha_z * s))  # (dims, n)
        if coupling is not None:
            y, v = self.y.copy(), self.v.copy()
            for k in range(n):
                v = v + h * (ALPHA_Y * (BETA_Y * (goal - y) - v) + f[:, k] + coupling(y, v / tau)) / tau
                y = y + h * v / tau
            self.y, self.v, self.s = y, v, float(s[-1])
            return self.y
        c, d = h / tau, h * ALPHA_Y / tau  # e_{k+1} = (2 - d - c d beta) e_k - (1 - d) e_{k-1} + c^2 f_k
        a = [1.0, -(2.0 - d - c * d * BETA_Y), 1.0 - d]
        e0 = self.y - goal
        e_prev = e0 - c * self.v  # the e_{-1} that gives v_0 = (e_0 - e_{-1}) / c
        # the filter's state for the first output e_1 = a1' e_0 + a2' e_{-1} + c^2 f_0
        zi = np.stack([-a[1] * e0 - a[2] * e_prev, -a[2] * e0], axis=-1)  # (dims, 2)
        e, _ = lfilter([c * c], a, f, axis=-1, zi=zi)
        e_last, e_before = e[:, -1], (e[:, -2] if n > 1 else e0)
        self.v = (e_last - e_before) / c
        self.y = e_last + goal
        self.s = float(s[-1])
        return self.y


@dataclass
class Primitive:
    """A fitted primitive. ``plan(goal, duration)`` gives an open-loop joint plan; ``controller()`` an online
    policy. ``goal``: the env's goal keypoints (K, 3) or (K*3,), metres."""

    kind: str
    settings: PrimitiveSettings
    backend: str
    weights: np.ndarray  # DMPs: forcing weights (dims, n_weights); ProMP: weight mean
    weight_cov: np.ndarray | None = None  # ProMP only
    env_id: str | None = None  # the env of the training demos

    # -- goals --------------------------------------------------------------------------------------
    def goal_state(self, goal, backend: str, seed_q: np.ndarray | None = None, calibration=None) -> np.ndarray:
        """The primitive's goal for goal keypoints: the tip (cartesian), or the IK of the tip's flange pose
        (through the ``calibration``'s chain where given: ``tirl_irl.calibration``)."""
        tip = np.asarray(goal, dtype=np.float64).reshape(-1, 3)[-1]
        if self.kind == "dmp-cartesian":
            return tip
        start = robot.arm(backend).start_q
        return _ik(_flange(tip)[None], start if seed_q is None else seed_q, backend, calibration)[0]

    def start_state(self, backend: str, start_q: np.ndarray | None = None) -> np.ndarray:
        q = robot.arm(backend).start_q if start_q is None else np.asarray(start_q, dtype=np.float64)
        return _tip(q, backend) if self.kind == "dmp-cartesian" else q.copy()

    # -- the motion ---------------------------------------------------------------------------------
    def forcing_term(self, tau: float):
        DMP, _ = _library()
        dmp = DMP(len(self.weights), execution_time=tau, n_weights_per_dim=self.settings.n_weights)
        dmp.forcing_term.weights_ = self.weights.copy()
        return dmp.forcing_term

    def promp(self, start: np.ndarray, goal: np.ndarray):
        """The ProMP conditioned on the start (t = 0) and the goal (t = 1)."""
        _, ProMP = _library()
        p = ProMP(robot.N_JOINTS, self.settings.n_weights)
        p.from_weight_distribution(self.weights, self.weight_cov)
        tiny = 1e-10 * np.eye(robot.N_JOINTS)  # exact conditioning, kept invertible
        return p.condition_position(start, tiny, t=0.0).condition_position(goal, tiny, t=1.0)

    def targets(
        self,
        goal,
        duration: float,
        control_hz: float = robot.CONTROL_HZ,
        backend: str | None = None,
        start_q=None,
        obstacle=None,
        obstacle_gain: float = DEFAULT_OBSTACLE_GAIN,
        calibration=None,
    ):
        """The primitive's states at the control steps (T+1, dims), open loop: its own space. ``start_q``: the
        episode's start joints (default: the arm's start pose). ``obstacle``: a post's (x, y) m, which the DMPs
        steer around by the library's obstacle coupling term at gain ``obstacle_gain`` (``obstacle_coupling``);
        the ProMP has none. ``calibration``: the goal's IK through that arm's chain."""
        backend = backend or self.backend
        hz, _ = check_control_hz(control_hz)
        T = horizon_for(check_duration(duration), hz)
        g, y0 = self.goal_state(goal, backend, calibration=calibration), self.start_state(backend, start_q)
        if self.kind == "promp":
            return self.promp(y0, g).mean_trajectory(np.linspace(0.0, 1.0, T + 1))
        state = DMPState(self.forcing_term(T / hz), y0, self.settings.int_dt)
        out = [y0]
        for _ in range(T):
            c = None if obstacle is None else obstacle_coupling(self.kind, state.y, obstacle, backend, obstacle_gain)
            out.append(state.advance(1.0 / hz, T / hz, g, c).copy())
        return np.stack(out)

    def plan(
        self,
        goal,
        duration: float,
        control_hz: float = robot.CONTROL_HZ,
        backend: str | None = None,
        start_q=None,
        obstacle=None,
        obstacle_gain: float = DEFAULT_OBSTACLE_GAIN,
        calibration=None,
    ):
        """An open-loop joint plan (T+1, 7) for ``protocol.execute``, from ``start_q`` (default: the start pose);
        ``obstacle``, ``obstacle_gain``, ``calibration``: as ``targets`` (and the cartesian DMP's IK each step
        through the calibration's chain)."""
        backend = backend or self.backend
        y = self.targets(goal, duration, control_hz, backend, start_q, obstacle, obstacle_gain, calibration)
        q = to_joints(self.kind, y, backend, start_q, calibration)
        q[0] = robot.arm(backend).start_q if start_q is None else start_q
        return q

    def controller(
        self, *, phase_stop_gain: float = 0.0, feedback: bool = False, obstacle_gain: float = DEFAULT_OBSTACLE_GAIN
    ) -> "PrimitiveController":
        return PrimitiveController(
            self, phase_stop_gain=phase_stop_gain, feedback=feedback, obstacle_gain=obstacle_gain
        )


def obstacle_coupling(kind: str, y: np.ndarray, post_xy, backend: str, gamma: float = DEFAULT_OBSTACLE_GAIN):
    """The library's obstacle coupling term for a post (Hoffmann et al. 2009, ``movement_primitives.dmp.
    obstacle_avoidance_acceleration_3d``, its gain ``gamma``, its default beta) acting on the held object's tip, as a function
    ``(y, dy/dt) -> acceleration`` of the DMP's state. The point obstacle is the post's axis point at the
    tip's height (below the top). ``dmp-cartesian``: the tip is the state. ``dmp`` (joints): the tip and its
    velocity through the tip's Jacobian J at ``y``, held over the control step, and the acceleration mapped
    back by J's damped pseudo-inverse (ours: the library's term is Cartesian). ``promp``: None."""
    if kind == "promp":
        return None
    import torch
    from movement_primitives.dmp import obstacle_avoidance_acceleration_3d as avoid

    from tirl_envs.obstacles import POST_TOP

    px, py = (float(v) for v in post_xy)

    def point(tip):
        return np.array([px, py, min(max(float(tip[2]), 0.0), POST_TOP)])

    if kind == "dmp-cartesian":
        return lambda y_, yd: avoid(y_, yd, point(y_), gamma=gamma)
    kp, jac = kinematics.keypoints_and_jacobian(torch.as_tensor(np.asarray(y, dtype=np.float64)), backend)
    tip0, J = kp[-1].numpy(), jac[-1].numpy()  # (3,), (3, 7)
    pinv = J.T @ np.linalg.inv(J @ J.T + 1e-6 * np.eye(3))
    y0 = np.array(y, dtype=np.float64)

    def joint_coupling(q, qd):
        tip = tip0 + J @ (q - y0)
        return pinv @ avoid(tip, J @ qd, point(tip), gamma=gamma)

    return joint_coupling


def _flange(tip: np.ndarray) -> np.ndarray:
    return np.asarray(tip) - robot.EE_DOWN @ robot.KEYPOINT_OFFSETS[-1]


def to_joints(kind: str, y: np.ndarray, backend: str, seed_q: np.ndarray | None = None, calibration=None) -> np.ndarray:
    """Joint configurations (N, 7) for primitive states (N, dims): IK of the tip's flange for the cartesian
    DMP (seeded at the start configuration, as the expert; through the ``calibration``'s chain where given),
    else the states themselves."""
    if kind != "dmp-cartesian":
        return np.array(y, dtype=np.float64)
    seed = robot.arm(backend).start_q if seed_q is None else seed_q
    return _ik(_flange(y), seed, backend, calibration)


def _ik(flange: np.ndarray, seed_q: np.ndarray, backend: str, calibration=None) -> np.ndarray:
    """IK of flange positions (N, 3) pointing down, in the encoders' frame of a calibrated arm where given."""
    if calibration is None:
        return kinematics.solve_ik(flange, robot.EE_DOWN, seed_q, backend=backend)
    off = np.asarray(calibration.joint_offset, dtype=np.float64)
    true = kinematics.solve_ik(
        flange, robot.EE_DOWN, np.asarray(seed_q) - off, backend=backend, link_change=calibration.link_change
    )
    return true + off


# -- fitting -------------------------------------------------------------------------------------------
def demo_weights(kind: str, demos: Sequence, settings: PrimitiveSettings) -> np.ndarray:
    """Each demo's own weights (n_demos, ...): a DMP imitated by the library per demo (its forcing weights),
    or the library's ridge regression of the ProMP's basis functions on the demo in normalised time."""
    check_kind(kind)
    settings = settings.check()
    if not demos:
        raise ValueError("fitting a primitive needs at least one demo")
    backends = {d.backend for d in demos}
    if len(backends) != 1:
        raise ValueError(f"demos come from several backends {sorted(backends)}; fit one primitive per backend")
    DMP, ProMP = _library()
    samples = [_resample(_signal(kind, d), _demo_time(d), settings.sample_hz) for d in demos]
    if kind == "promp":
        n = max(len(y) for _, y in samples)
        u = np.linspace(0.0, 1.0, n)
        p = ProMP(robot.N_JOINTS, settings.n_weights)
        # a copy of u each time: the library normalises the times it is given in place
        return np.stack(
            [
                p.weights(u.copy(), np.stack([np.interp(u, t / t[-1], y[:, j]) for j in range(y.shape[1])], 1))
                for t, y in samples
            ]
        )
    weights = []
    for t, y in samples:
        dmp = DMP(y.shape[1], execution_time=t[-1], n_weights_per_dim=settings.n_weights, int_dt=settings.int_dt)
        dmp.imitate(t, y)
        weights.append(dmp.forcing_term.weights_.copy())
    return np.stack(weights)


def combine(kind: str, weights: np.ndarray, demos: Sequence, settings: PrimitiveSettings) -> Primitive:
    """The primitive of the demos from their own weights: the DMPs' mean forcing weights, or the ProMP's
    Gaussian over the weights (Paraschos et al. 2013; the library's EM ``imitate`` takes seconds per fit,
    and the settings' rule fits 72 times)."""
    env_id, backend = demos[0].env_id, demos[0].backend
    if kind != "promp":
        return Primitive(kind, settings, backend, weights.mean(0), None, env_id)
    cov = np.cov(weights, rowvar=False) if len(weights) > 1 else np.zeros((weights.shape[1],) * 2)
    cov = cov + PROMP_PRIOR * np.eye(len(cov))
    return Primitive(kind, replace(settings, combine="distribution"), backend, weights.mean(0), cov, env_id)


def fit_primitive(kind: str, demos: Sequence, settings: PrimitiveSettings) -> Primitive:
    """Fit a primitive of ``kind`` to the demos with fixed settings."""
    return combine(kind, demo_weights(kind, demos, settings), demos, settings)


def loo_error(kind: str, demos: Sequence, settings: PrimitiveSettings) -> float:
    """Leave-one-demo-out error: fit on all demos but one, generate the held-out demo's goal and duration,
    and take the RMS distance to its commanded trajectory at its control steps (rad in joint space, m for
    the tip); the mean over the folds. Each demo's weights are its own, so they are imitated once."""
    if len(demos) < 2:
        raise ValueError("leave-one-demo-out needs at least two demos")
    weights = demo_weights(kind, demos, settings)
    errs = []
    for i, held in enumerate(demos):
        keep = [j for j in range(len(demos)) if j != i]
        p = combine(kind, weights[keep], [demos[j] for j in keep], settings)
        target = _signal(kind, held)
        goal = kinematics.keypoints_np(_commanded(held)[-1], held.backend)
        y = p.targets(goal, _demo_time(held), held.control_hz, held.backend)
        errs.append(float(np.sqrt(np.mean(np.sum((y - target) ** 2, axis=-1)))))
    return float(np.mean(errs))


def select_settings(kind: str, demos: Sequence, candidates: dict = CANDIDATES) -> tuple[PrimitiveSettings, list]:
    """The rule, fixed before any test task is read: the candidate (``CANDIDATES``) of the lowest
    leave-one-demo-out error on the training demos (``loo_error``); ties go to fewer basis functions, then
    the lower rate. Returns the settings and every candidate's score."""
    check_kind(kind)
    scores = []
    for nw in sorted(candidates["n_weights"]):
        for hz in sorted(candidates["sample_hz"]):
            s = PrimitiveSettings(n_weights=nw, sample_hz=float(hz)).check()
            scores.append({"n_weights": nw, "sample_hz": float(hz), "loo_error": loo_error(kind, demos, s)})
    best = min(scores, key=lambda r: (r["loo_error"], r["n_weights"], r["sample_hz"]))
    return PrimitiveSettings(n_weights=best["n_weights"], sample_hz=best["sample_hz"]), scores


def _promp_at(promp, s: float) -> np.ndarray:
    """The ProMP's mean at normalised time s: the library divides the times it is given by their maximum
    (in place), so one time alone would always be read as the end."""
    return promp.mean_trajectory(np.array([s, 1.0]))[0]


#: How ``online-stop`` sets its gain: phase stopping must leave the demos' own execution alone.
OBSTACLE_GAINS = (1e3, 1e4, 1e5, 3e5, 1e6, 3e6)
OBSTACLE_RULE = (
    "of the library's gamma x (1, 10, 100, 300, 1000, 3000), the one under which most training demos, each given a "
    "post placed by the obstacle split's rule (seed 17), are planned open loop both clear of it and ending within "
    "Place's success radius (2 cm) of their goal; the smallest such gain on a tie"
)


def obstacle_gain_from_demos(primitive: "Primitive", demos: Sequence) -> float:
    """The obstacle coupling's gain from the training demos alone (``OBSTACLE_RULE``); 0 for the ProMP, which
    has no coupling term. The demos had no post: each gets one, drawn as the split draws its posts but from
    its own seed, and a path clears it when ``obstacles.path_clearance`` is at least ``CLEAR_RADIUS``. The
    coupling steers by the angle to the obstacle alone (it does not fade with distance), so a gain large
    enough to clear also pulls the motion off its goal: the rule weighs both."""
    from tirl_envs import obstacles
    from tirl_envs.tasks import task_for

    if primitive.kind == "promp":
        return 0.0
    radius = task_for(demos[0].env_id).success_radius  # the obstacle split is Place's
    rng = np.random.default_rng(17)
    cases = [(d, obstacles.draw_post(rng, np.asarray(d.goal)[-1, :2])) for d in demos]  # at the goal's tip
    scores = []
    for gamma in OBSTACLE_GAINS:
        good = 0
        for d, post in cases:
            y = primitive.targets(d.goal, _demo_time(d), d.control_hz, obstacle=post, obstacle_gain=gamma)
            tip = y if primitive.kind == "dmp-cartesian" else kinematics.keypoints_np(y, primitive.backend)[:, -1]
            clear = obstacles.path_clearance(tip, post) >= obstacles.CLEAR_RADIUS
            good += bool(clear and np.linalg.norm(tip[-1] - np.asarray(d.goal)[-1]) <= radius)
        scores.append(good)
    return float(min(g for g, n in zip(OBSTACLE_GAINS, scores) if n == max(scores)))


PHASE_STOP_RULE = "time slows by at most 5% at the 95th percentile of the demos' own tracking error"


def phase_stop_gain_from_demos(kind: str, demos: Sequence) -> float:
    """The phase-stopping gain from the training demos alone (``PHASE_STOP_RULE``): the demos' tracking error
    is the distance between what they measured and what they commanded at each step (rad in joint space, cm
    for the tip), and the gain slows time by 5% at its 95th percentile."""
    errs = []
    for d in demos:
        cmd = _commanded(d)
        if kind == "dmp-cartesian":
            errs.append(100.0 * np.linalg.norm(d.keypoints[:, -1] - _tip(cmd, d.backend), axis=-1))
        else:
            errs.append(np.linalg.norm(d.joint_positions - cmd, axis=-1))
    e95 = float(np.percentile(np.concatenate(errs), 95))
    return 0.05 / max(e95, 1e-9) ** 2


# -- online ------------------------------------------------------------------------------------------
class PrimitiveController:
    """The textbook online execution: a policy obs -> joint delta with ``begin(env, obs, info)`` at reset.

    Every step it reads the goal from ``desired_goal`` (a changed goal moves the DMP's attractor, or
    re-conditions the ProMP at its present state and phase) and the time left from the env; tau is set so
    that the rest of the progress s ends at the env's end, so a speed change changes the phase rate and
    never the phase. With ``phase_stop_gain`` > 0, time runs slower by ``1 + gain * e^2`` for a tracking
    error e between the measured state and the primitive's (Ijspeert et al. 2013). The arm is commanded
    along the primitive's states, tracking the commanded target as ``PlanFollower`` does, so that unperturbed
    the actions are the open-loop plan's (tested); with ``feedback=True`` each action is the delta from the
    *measured* joints to the next state instead, as ``tirl_irl.closed_loop.Replanner`` commands: it corrects
    actuation noise and pays under latency, as the replanner does.
    """

    def __init__(
        self,
        primitive: Primitive,
        *,
        phase_stop_gain: float = 0.0,
        feedback: bool = False,
        obstacle_gain: float = DEFAULT_OBSTACLE_GAIN,
    ) -> None:
        if not (np.isfinite(phase_stop_gain) and phase_stop_gain >= 0):
            raise ValueError(f"phase_stop_gain must be >= 0, got {phase_stop_gain!r}")
        if not (np.isfinite(obstacle_gain) and obstacle_gain >= 0):
            raise ValueError(f"obstacle_gain must be >= 0, got {obstacle_gain!r}")
        self.obstacle_gain = float(obstacle_gain)
        self.primitive, self.phase_stop_gain, self.feedback = primitive, float(phase_stop_gain), bool(feedback)
        self._env = None
        self.phases: list[float] = []  # s after each step, for tests and plots

    def begin(self, env, obs, info) -> None:
        p, self._env = self.primitive, env.unwrapped
        backend = self._env.backend
        self._backend, self._hz = backend, self._env.control_hz
        self._cmd = self._env.episode_start_q
        self._q_target = self._cmd.copy()
        self._goal_key, self._goal = None, None
        self._y0 = p.start_state(backend, self._cmd)
        from tirl_envs.obstacles import observed_post

        self._post = observed_post(obs)  # obs["obstacle"], when the env has a post
        self._read_goal(obs)
        tau = self._env.horizon / self._hz
        if p.kind == "promp":
            self._promp, self._s, self._y = p.promp(self._y0, self._goal), 0.0, self._y0.copy()
        else:
            self._state = DMPState(p.forcing_term(tau), self._y0, p.settings.int_dt)
        self.phases = [0.0]

    @property
    def progress(self) -> float:
        return self._s if self.primitive.kind == "promp" else self._state.s

    def __call__(self, obs) -> np.ndarray:
        if self._env is None:
            raise RuntimeError("PrimitiveController.begin(env, obs, info) must run at reset (run_episode does it)")
        env, p = self._env, self.primitive
        self._read_goal(obs)
        left = (env.horizon - env.elapsed_steps) / self._hz  # s of the episode left, after a speed change too
        s = self.progress
        if left > 0 and s < 1.0:
            tau = left / (1.0 - s)
            if self.phase_stop_gain > 0:
                tau *= 1.0 + self.phase_stop_gain * self._tracking_error() ** 2
            dt = min(1.0 / self._hz, tau * (1.0 - s))  # never past s = 1
            if p.kind == "promp":
                self._s = min(1.0, s + dt / tau)
                y = _promp_at(self._promp, self._s)
            else:
                c = (
                    None
                    if self._post is None
                    else obstacle_coupling(p.kind, self._state.y, self._post, self._backend, self.obstacle_gain)
                )
                y = self._state.advance(dt, tau, self._goal, c)
            self._q_target = to_joints(p.kind, y[None], self._backend, self._q_target)[0]
        self.phases.append(self.progress)
        if self.feedback:
            q, _ = env.measured_state()
            return np.clip(self._q_target - q, -env.max_delta, env.max_delta)
        a = np.clip(self._q_target - self._cmd, -env.max_delta, env.max_delta)
        self._cmd = env.arm.clamp(self._cmd + a)
        return a

    def _tracking_error(self) -> float:
        q, kp = self._env.measured_state()
        if self.primitive.kind == "dmp-cartesian":
            return 100.0 * float(np.linalg.norm(kp[-1] - _tip(self._q_target, self._backend)))  # cm
        return float(np.linalg.norm(q - self._q_target))

    def _read_goal(self, obs) -> None:
        goal = np.asarray(obs["desired_goal"], dtype=np.float64)
        key = goal.tobytes()
        if key == self._goal_key:
            return
        first = self._goal_key is None
        self._goal_key = key
        self._goal = self.primitive.goal_state(goal, self._backend)
        if self.primitive.kind == "promp" and not first:  # keep the present state at the present phase
            tiny = 1e-10 * np.eye(robot.N_JOINTS)
            base = self.primitive.promp(self._y0, self._goal)
            y_now = _promp_at(self._promp, self._s)
            self._promp = base if self._s <= 0 else base.condition_position(y_now, tiny, t=self._s)


# -- execution on protocol tasks ---------------------------------------------------------------------------
PRIMITIVE_CONTROLLERS = ("open-loop", "online", "online-feedback", "online-stop")


def execute_primitive(
    primitive: Primitive,
    env_id: str,
    tasks,
    *,
    env_kwargs: dict | None = None,
    perturbations=(),
    controller: str = "open-loop",
    phase_stop_gain: float = 0.0,
    obstacle_gain: float = DEFAULT_OBSTACLE_GAIN,
):
    """Run a primitive on protocol tasks in physics: ``open-loop`` plans (``Primitive.plan``) executed blind,
    or ``online`` / ``online-feedback`` / ``online-stop`` (``PrimitiveController``: tracking the commanded
    targets, acting from the measured joints, or with phase stopping at ``phase_stop_gain``); a task's post
    is avoided by the obstacle coupling at ``obstacle_gain``. The plan
    is for the arm of ``env_kwargs["backend"]`` (default: the demos') at ``env_kwargs["control_hz"]``."""
    from tirl_envs.protocol import start_of
    from tirl_envs.tasks import task_for
    from tirl_irl.evaluate import execute_plans, execute_policies

    if controller not in PRIMITIVE_CONTROLLERS:
        raise ValueError(f"a primitive's controller is one of {PRIMITIVE_CONTROLLERS}, got {controller!r}")
    if primitive.env_id is not None and not same_task(primitive.env_id, env_id):
        raise ValueError(f"this primitive was fitted on {primitive.env_id!r}; running it on {env_id!r} is refused")
    env_kwargs = dict(env_kwargs or {})
    env_kwargs.setdefault("backend", primitive.backend)
    if env_kwargs["backend"] == "pybullet":
        del env_kwargs["backend"]
    if controller == "open-loop":
        task, hz = task_for(env_id), env_kwargs.get("control_hz", robot.CONTROL_HZ)
        backend = env_kwargs.get("backend", "pybullet")
        plans = [
            primitive.plan(
                task.desired_keypoints(t.goal_offset),
                t.duration,
                hz,
                backend,
                start_of(t, backend),
                t.obstacle,
                obstacle_gain,
            )
            for t in tasks
        ]
        return execute_plans(env_id, tasks, plans, env_kwargs=env_kwargs, perturbations=perturbations)
    gain = phase_stop_gain if controller == "online-stop" else 0.0
    feedback = controller == "online-feedback"
    return execute_policies(
        env_id,
        tasks,
        lambda d: primitive.controller(phase_stop_gain=gain, feedback=feedback, obstacle_gain=obstacle_gain),
        env_kwargs=env_kwargs,
        perturbations=perturbations,
    )


# -- files: JSON metadata and safetensors arrays; loading never unpickles ---------------------------------
FORMAT, FORMAT_VERSION = "tirl-primitive", 1
ARRAYS, META = "primitive.safetensors", "primitive.json"


def save_primitive(primitive: Primitive, directory, *, phase_stop_gain: float = 0.0):
    """Write ``primitive.safetensors`` and then ``primitive.json`` (with the arrays' SHA-256), atomically."""
    from pathlib import Path

    from safetensors.numpy import save as st_save

    from tirl_envs.demos import atomic_write_bytes
    from tirl_envs.version import provenance

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    arrays = {"weights": np.ascontiguousarray(primitive.weights, dtype=np.float64)}
    if primitive.weight_cov is not None:
        arrays["weight_cov"] = np.ascontiguousarray(primitive.weight_cov, dtype=np.float64)
    blob = st_save(arrays)
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        **provenance(),
        "kind": primitive.kind,
        "settings": primitive.settings.to_dict(),
        "backend": primitive.backend,
        "env_id": primitive.env_id,
        "phase_stop_gain": float(phase_stop_gain),
        "arrays_sha256": hashlib.sha256(blob).hexdigest(),
    }
    atomic_write_bytes(d / ARRAYS, blob)
    atomic_write_bytes(d / META, json.dumps(meta, indent=2).encode())
    return d


def is_primitive_dir(directory) -> bool:
    return os.path.isfile(os.path.join(directory, META))


def load_primitive(directory) -> tuple[Primitive, float]:
    """A primitive saved by ``save_primitive`` and its phase-stopping gain; a damaged folder is refused."""
    from pathlib import Path

    from safetensors.numpy import load as st_load

    d = Path(directory)
    try:
        meta = json.loads((d / META).read_text())
        blob = (d / ARRAYS).read_bytes()
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{d}: not a readable primitive ({type(e).__name__}: {e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{d / META}: not a {FORMAT} v{FORMAT_VERSION} file")
    if hashlib.sha256(blob).hexdigest() != meta.get("arrays_sha256"):
        raise ValueError(f"{d / ARRAYS}: its SHA-256 differs from the one {META} records (damaged or foreign)")
    try:
        arrays = st_load(blob)
        settings = PrimitiveSettings(**meta["settings"]).check()
        p = Primitive(
            check_kind(meta["kind"]),
            settings,
            robot.check_backend(meta["backend"]),
            arrays["weights"],
            arrays.get("weight_cov"),
            meta.get("env_id"),
        )
        gain = float(meta.get("phase_stop_gain", 0.0))
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{d}: a damaged primitive ({e})") from None
    dims = 3 if p.kind == "dmp-cartesian" else robot.N_JOINTS
    want = (dims * settings.n_weights,) if p.kind == "promp" else (dims, settings.n_weights)
    if p.weights.shape != want or not np.all(np.isfinite(p.weights)):
        raise ValueError(f"{d}: weights must be finite with shape {want}, got {p.weights.shape}")
    if p.kind == "promp" and (p.weight_cov is None or p.weight_cov.shape != want * 2):
        raise ValueError(f"{d}: a ProMP needs a weight covariance of shape {want * 2}")
    return p, gain
