"""Movement primitives: built on movement-primitives, integrated on their own phase, adapted online."""

import json

import gymnasium as gym
import numpy as np
import pytest

from tirl_envs import demos, protocol, robot
from tirl_envs.perturbations import GoalShift, SpeedChange
from tirl_envs.rollout import run_episode
from tirl_envs.tasks import task_for
from tirl_irl import primitives as P

ENV = "TIRL-Place-v0"


@pytest.fixture(scope="module")
def train():
    return demos.collect(ENV, "c", 0)


@pytest.fixture(scope="module")
def dmp(train):
    return P.fit_primitive("dmp", train, P.PrimitiveSettings())


def _goal(offset):
    return task_for(ENV).desired_keypoints(offset)


def test_the_integrated_phase_equals_the_librarys_euler_open_loop(dmp):
    from movement_primitives.dmp import DMP

    tau, goal = 3.2, robot.START_Q + np.linspace(-0.2, 0.3, 7)
    lib = DMP(7, execution_time=tau, dt=0.2, n_weights_per_dim=dmp.settings.n_weights, int_dt=0.001)
    lib.forcing_term.weights_[:] = dmp.weights
    lib.configure(start_y=robot.START_Q, goal_y=goal)
    _, ys = lib.open_loop(step_function="euler")
    state = P.DMPState(dmp.forcing_term(tau), robot.START_Q, 0.001)
    ours = np.stack([robot.START_Q] + [state.advance(0.2, tau, goal).copy() for _ in range(16)])
    np.testing.assert_allclose(ours, ys[:17], atol=1e-9)


def test_the_filter_equals_the_euler_loop_it_replaces(dmp):
    tau, goal, h = 2.0, robot.START_Q + 0.1, 0.001
    state = P.DMPState(dmp.forcing_term(tau), robot.START_Q, h)
    state.v = np.linspace(-0.3, 0.3, 7)
    y, v, s0 = state.y.copy(), state.v.copy(), state.s
    got = state.advance(0.05, tau, goal)
    f = state.forcing.forcing_term(np.exp(-state.alpha_z * (s0 + h / tau * np.arange(1, 51))))
    for k in range(50):
        v = v + h * (P.ALPHA_Y * (P.BETA_Y * (goal - y) - v) + f[:, k]) / tau
        y = y + h * v / tau
    np.testing.assert_allclose(got, y, atol=1e-12)
    np.testing.assert_allclose(state.v, v, atol=1e-9)


@pytest.mark.parametrize("kind", P.PRIMITIVE_NAMES)
def test_each_primitive_lands_on_a_goal_it_never_saw(train, kind):
    p = P.fit_primitive(kind, train, P.PrimitiveSettings(n_weights=10, sample_hz=5.0))
    task = protocol.Task(6.0, (0.03, -0.02), 3.6)
    result = protocol.execute(ENV, task, p.plan(_goal(task.goal_offset), task.duration))
    assert result.success and result.final_distance < 2e-3  # 10 basis functions at 5 Hz: within 2 mm


def test_online_without_perturbations_follows_the_open_loop_plan(dmp):
    task = protocol.Task(3.0, (0.01, 0.0), 1.0)
    joints = dmp.plan(_goal(task.goal_offset), task.duration)
    with gym.make(ENV) as env:
        ctl = dmp.controller()
        traj = run_episode(env, ctl, options={"duration": task.duration, "goal_offset": task.goal_offset})
    np.testing.assert_allclose(robot.START_Q + np.cumsum(traj.actions, axis=0), joints[1:], atol=1e-9)


def test_a_speed_change_changes_the_phase_rate_and_ends_at_the_new_end(dmp):
    with gym.make(ENV) as env:
        ctl = dmp.controller()
        options = {"duration": 6.0, "goal_offset": (0.02, 0.0), "perturbations": [SpeedChange(at=0.5, duration=2.0)]}
        traj = run_episode(env, ctl, seed=0, options=options)
        steps = len(traj.actions)
    s = np.array(ctl.phases)
    assert steps == 15 + 5  # half of 30 steps, then the rest at the pace of a 2 s motion: 5 steps
    assert s[-1] == 1.0 and np.all(np.diff(s) > 0)
    # the change acts before step 15, whose action was chosen on the observation before it: the controller sees
    # it one step later, and then spreads what is left of s over the 4 steps left, without a jump
    np.testing.assert_allclose(np.diff(s)[:16], 1 / 30, atol=1e-12)
    np.testing.assert_allclose(np.diff(s)[16:], (1 - 16 / 30) / 4, atol=1e-12)
    assert traj.final_info["distance"] < 5e-4


def test_the_goal_follows_the_observation_online(train):
    for kind in ("dmp", "promp"):
        p = P.fit_primitive(kind, train, P.PrimitiveSettings(n_weights=10, sample_hz=5.0))
        with gym.make(ENV) as env:
            options = {"duration": 4.0, "perturbations": [GoalShift(at=(0.4, 0.4), distance=(0.03, 0.03))]}
            traj = run_episode(env, p.controller(), seed=3, options=options)
        assert traj.final_info["is_success"] and traj.final_info["distance"] < 2e-3, kind


def test_promp_at_reads_one_phase_not_the_end(train):
    p = P.fit_primitive("promp", train, P.PrimitiveSettings(n_weights=10, sample_hz=5.0))
    cond = p.promp(robot.START_Q, robot.START_Q + 0.2)
    mid = cond.mean_trajectory(np.linspace(0, 1, 11))[5]
    np.testing.assert_allclose(P._promp_at(cond, 0.5), mid, atol=1e-12)
    assert np.abs(P._promp_at(cond, 0.5) - P._promp_at(cond, 1.0)).max() > 1e-3


def test_phase_stopping_slows_time_under_a_tracking_error(dmp):
    class Env:  # the controller's view of an env whose arm is held 0.1 rad away
        backend, control_hz, horizon, elapsed_steps, max_delta = "pybullet", 5.0, 20, 0, 0.3
        arm = robot.arm("pybullet")
        episode_start_q = robot.START_Q.copy()

        def measured_state(self):
            return robot.START_Q + 0.1, None

        @property
        def unwrapped(self):
            return self

    obs = {"desired_goal": _goal((0.0, 0.0)).ravel()}
    rates = []
    for gain in (0.0, 100.0):
        ctl = dmp.controller(phase_stop_gain=gain)
        ctl.begin(Env(), obs, {})
        ctl(obs)
        rates.append(ctl.progress)
    assert rates[0] == pytest.approx(1 / 20) and rates[1] < rates[0] / 2


def test_the_phase_stop_gain_comes_from_the_demos_tracking_error(train):
    g = P.phase_stop_gain_from_demos("dmp", train)
    errs = np.concatenate([np.linalg.norm(d.joint_positions - P._commanded(d), axis=-1) for d in train])
    assert g * np.percentile(errs, 95) ** 2 == pytest.approx(0.05)


def test_select_settings_takes_the_lowest_leave_one_out_error(train, monkeypatch):
    real, _ = P.select_settings("dmp", train[:4], {"n_weights": (5, 10), "sample_hz": (5.0,)})
    assert real.n_weights in (5, 10)
    errors = {(10, 5.0): 3.0, (10, 100.0): 1.0, (20, 5.0): 1.0, (20, 100.0): 2.0}
    monkeypatch.setattr(P, "loo_error", lambda kind, demos, s: errors[(s.n_weights, s.sample_hz)])
    chosen, scores = P.select_settings("dmp", train, {"n_weights": (20, 10), "sample_hz": (100.0, 5.0)})
    assert (chosen.n_weights, chosen.sample_hz) == (10, 100.0)  # a tie goes to fewer basis functions
    assert len(scores) == 4


def test_save_and_load_round_trip_and_refuse_damage(train, tmp_path):
    p = P.fit_primitive("promp", train, P.PrimitiveSettings(n_weights=10, sample_hz=5.0))
    P.save_primitive(p, tmp_path / "p", phase_stop_gain=2.5)
    q, gain = P.load_primitive(tmp_path / "p")
    assert gain == 2.5 and q.kind == "promp" and q.env_id == ENV
    np.testing.assert_array_equal(q.plan(_goal((0.01, 0.0)), 3.0), p.plan(_goal((0.01, 0.0)), 3.0))
    blob = (tmp_path / "p" / P.ARRAYS).read_bytes()
    (tmp_path / "p" / P.ARRAYS).write_bytes(blob[:-8] + b"\0" * 8)
    with pytest.raises(ValueError, match="SHA-256"):
        P.load_primitive(tmp_path / "p")
    P.save_primitive(p, tmp_path / "p")
    meta = json.loads((tmp_path / "p" / P.META).read_text())
    meta["settings"]["n_weights"] = 11
    (tmp_path / "p" / P.META).write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="shape"):
        P.load_primitive(tmp_path / "p")


def test_bad_settings_and_kinds_are_refused(train):
    with pytest.raises(ValueError, match="unknown primitive"):
        P.fit_primitive("spline", train, P.PrimitiveSettings())
    with pytest.raises(ValueError, match="n_weights"):
        P.PrimitiveSettings(n_weights=1).check()
    with pytest.raises(ValueError, match="controller"):
        P.execute_primitive(P.fit_primitive("dmp", train[:2], P.PrimitiveSettings()), ENV, [], controller="replan")
    with pytest.raises(ValueError, match="fitted on"):
        P.execute_primitive(P.fit_primitive("dmp", train[:2], P.PrimitiveSettings()), "TIRL-PegHole-v1", [])


def test_the_cartesian_dmp_imitates_the_tip(train):
    p = P.fit_primitive("dmp-cartesian", train, P.PrimitiveSettings(n_weights=10, sample_hz=5.0))
    y = p.targets(_goal((0.0, 0.0)), 4.0)
    assert y.shape == (21, 3)
    assert np.linalg.norm(y[-1] - _goal((0.0, 0.0))[-1]) < 2e-3


def test_online_feedback_acts_from_the_measured_joints_and_corrects_actuation_noise(dmp):
    from tirl_envs.perturbations import ActuationNoise

    task = protocol.Task(4.0, (0.02, 0.0), 2.0)
    kw = {"perturbations": [ActuationNoise(std=0.01)]}
    plain, fed = (
        P.execute_primitive(dmp, ENV, [task], controller=c, **kw)[0].final_distance
        for c in ("online", "online-feedback")
    )
    assert fed < plain / 2  # the commanded target drifts under noise; the measured joints tell
    same = P.execute_primitive(dmp, ENV, [task], controller="online-feedback")[0]
    assert same.success and same.final_distance < 2e-4
