"""The headroom splits, the start-pose option, the model-mismatch perturbations and the new measures."""

import gymnasium as gym
import numpy as np
import pytest

import tirl_envs  # noqa: F401
from tirl_envs import measures, protocol, robot, splits
from tirl_envs.expert import ExpertPolicy, expert_plan, lead_for_lag
from tirl_envs.perturbations import EncoderOffset, LinkLength, ServoLag


def test_splits_are_deterministic_by_seed_and_hold_what_their_names_say():
    for name in splits.SPLITS:
        a = splits.split_tasks("TIRL-Place-v0", name, 0, goals_per_bin=2)
        assert a == splits.split_tasks("TIRL-Place-v0", name, 0, goals_per_bin=2)
        assert a != splits.split_tasks("TIRL-Place-v0", name, 1, goals_per_bin=2)
    assert len(splits.split_tasks("TIRL-PegHole-v1", "far-goals", 0)) == 150 // 3 * 2
    assert {t.bin_cm for t in splits.split_tasks("TIRL-Place-v0", "far-goals", 0)} == {6.5, 8.0}
    assert {t.duration for t in splits.split_tasks("TIRL-Place-v0", "extreme-durations", 0)} == {1.5, 9.0}
    mism = splits.split_tasks("TIRL-Place-v0", "model-mismatch", 0, goals_per_bin=1)
    assert all(t.perturbations == splits.MISMATCH for t in mism)
    starts = np.array([t.start_offset for t in splits.split_tasks("TIRL-Place-v0", "start-poses", 0)])
    d = np.linalg.norm(starts, axis=1)
    assert d.min() >= 0.03 and d.max() <= 0.08 and len(np.unique(starts, axis=0)) == 150
    assert np.all(starts[:, 2] >= -np.sin(np.radians(30)) * d - 1e-12)
    with pytest.raises(ValueError, match="unknown split 'near-goals'"):
        splits.split_tasks("TIRL-Place-v0", "near-goals")


@pytest.mark.parametrize("backend", robot.BACKENDS)
def test_every_start_pose_of_the_split_is_reachable_flange_down_on_each_arm(backend):
    from tirl_envs import kinematics

    for t in splits.split_tasks("TIRL-PegHole-v1", "start-poses", 0):
        q = protocol.start_q_for(t.start_offset, backend)  # raises if IK cannot reach it
        flange = kinematics.ee_pose(__import__("torch").as_tensor(q[None]), backend)[0].numpy()[0]
        np.testing.assert_allclose(flange, robot.START_EE_POSITION + np.array(t.start_offset), atol=1e-3)


@pytest.mark.parametrize("backend", robot.BACKENDS)
def test_start_q_option_starts_there_and_a_bad_one_is_refused_before_any_change(backend):
    env = gym.make("TIRL-Place-v0", backend=backend)
    q = protocol.start_q_for((0.0, 0.05, 0.0), backend)
    obs, info = env.reset(seed=0, options={"start_q": q})
    np.testing.assert_allclose(info["joint_positions"], q, atol=1e-9)
    for bad, says in (([0.0] * 6, "7 finite"), ([9.0] * 7, "outside"), (["x"] * 7, "joint angles")):
        with pytest.raises(ValueError, match=says):
            env.reset(options={"start_q": bad})
    _, info = env.reset(seed=0)  # no option: the usual start again
    np.testing.assert_allclose(info["joint_positions"], robot.arm(backend).start_q, atol=1e-9)
    env.close()


@pytest.mark.parametrize("backend", robot.BACKENDS)
def test_encoder_offsets_shift_the_readings_not_the_physics_and_draw_by_seed(backend):
    env = gym.make("TIRL-Place-v0", backend=backend)
    _, info = env.reset(seed=3, options={"perturbations": [EncoderOffset()]})
    off = np.array(env.unwrapped.perturbations["encoder-offset"]["offset_rad"])
    assert np.all((np.abs(off) >= np.radians(0.5) - 1e-12) & (np.abs(off) <= np.radians(1.5) + 1e-12))
    start = robot.arm(backend).start_q
    np.testing.assert_allclose(info["joint_positions"], start, atol=1e-9)  # homed: it reads the start pose
    true_q = env.unwrapped._backend.joint_state()[0]
    np.testing.assert_allclose(true_q, start - off, atol=1e-9)
    from tirl_envs import kinematics

    np.testing.assert_allclose(info["keypoints"], kinematics.keypoints_np(start - off, backend), atol=2e-3)
    env.reset(seed=3, options={"perturbations": [EncoderOffset()]})
    assert env.unwrapped.perturbations["encoder-offset"]["offset_rad"] == off.tolist()
    env.close()


@pytest.mark.parametrize("backend", robot.BACKENDS)
def test_changed_links_move_the_physics_arm_as_the_changed_chain_predicts_and_then_go_back(backend):
    from tirl_envs import kinematics

    a = np.full(7, 0.05)

    def run(env, options):
        env.reset(seed=3, options=options)
        infos = [env.step(a)[4] for _ in range(3)]
        return np.array([i["keypoints"] for i in infos]), infos[-1]["joint_positions"]

    fresh = gym.make("TIRL-Place-v0", backend=backend)
    plain, _ = run(fresh, None)
    fresh.close()
    env = gym.make("TIRL-Place-v0", backend=backend)
    kp, q = run(env, {"perturbations": [LinkLength()]})
    change = np.array(env.unwrapped.perturbations["link-length"]["change_m"])
    moved = np.abs(change) > 0
    assert 2 <= moved.sum() <= 3 and not moved[0]
    assert np.all((np.abs(change[moved]) >= 0.001 - 1e-12) & (np.abs(change[moved]) <= 0.005 + 1e-12))
    changed_err = np.abs(kinematics.keypoints_np(q, backend, link_change=change) - kp[-1]).max()
    nominal_err = np.abs(kinematics.keypoints_np(q, backend) - kp[-1]).max()
    assert changed_err < 2e-4 and nominal_err > 3 * changed_err  # physics follows the changed chain
    again, _ = run(env, {"perturbations": [LinkLength()]})
    np.testing.assert_array_equal(again, kp)  # same seed, same draw
    back, _ = run(env, None)
    np.testing.assert_array_equal(back, plain)  # the described arm again, bit for bit as a fresh env
    env.close()
    for bad in ({"millimetres": (3.0, 1.0)}, {"links": (0, 2)}, {"links": 2.5}):
        with pytest.raises(ValueError, match="LinkLength"):
            LinkLength(**bad)


def test_the_changed_chain_lengthens_exactly_the_links_named():
    from tirl_envs import description, kinematics

    c = kinematics.serial_chain("pybullet")
    change = np.array([0.0, 0.004, 0.0, -0.003, 0.0, 0.0, 0.0])
    d = description.with_link_change(c, change)
    before, after = np.linalg.norm(c.fixed[:, :3, 3], axis=1), np.linalg.norm(d.fixed[:, :3, 3], axis=1)
    np.testing.assert_allclose(after - before, change, atol=1e-15)
    np.testing.assert_array_equal(d.fixed[:, :3, :3], c.fixed[:, :3, :3])
    with pytest.raises(ValueError, match="7 finite lengths"):
        kinematics.keypoints_np(robot.START_Q, link_change=[0.0] * 6)


@pytest.mark.parametrize("backend", robot.BACKENDS)
def test_a_servo_lag_delays_the_motion_and_a_zero_lag_changes_nothing(backend):
    a = np.full(7, 0.05)

    def first_steps(perturbations):
        env = gym.make("TIRL-Place-v0", backend=backend)
        env.reset(seed=0, options={"perturbations": perturbations})
        qs = [env.step(a)[4]["joint_positions"] for _ in range(3)]
        env.close()
        return np.array(qs)

    plain, lagged = first_steps([]), first_steps([ServoLag(seconds=0.15)])
    start = robot.arm(backend).start_q
    assert np.all(np.abs(lagged[0] - start) < np.abs(plain[0] - start))  # behind after one step
    np.testing.assert_array_equal(first_steps([ServoLag(seconds=0.0)]), plain)


def test_lead_for_lag_brings_the_lag_to_the_plan_at_every_control_step():
    plan = np.cumsum(np.random.default_rng(0).normal(size=(6, 7)) * 0.05, axis=0)
    u, tau, hz = lead_for_lag(plan, 0.1, 5.0), 0.1, 5.0
    y = plan[0].copy()
    for k in range(len(plan) - 1):  # the exact first-order lag over a held command
        y = u[k + 1] + (y - u[k + 1]) * np.exp(-1 / (hz * tau))
        np.testing.assert_allclose(y, plan[k + 1], atol=1e-12)


@pytest.mark.parametrize("env_id", ["TIRL-Place-v0", "TIRL-PegHole-v1"])
def test_the_privileged_expert_solves_the_mismatch_the_known_model_expert_misses(env_id):
    tasks = splits.split_tasks(env_id, "model-mismatch", 0, goals_per_bin=1)[:3]
    priv = [protocol.execute(env_id, t, policy=ExpertPolicy(env_id), seed=i) for i, t in enumerate(tasks)]
    blind = [
        protocol.execute(env_id, t, policy=ExpertPolicy(env_id, privileged=False), seed=i) for i, t in enumerate(tasks)
    ]
    assert all(r.success for r in priv) and max(r.final_distance for r in priv) < 0.002
    assert np.mean([r.final_distance for r in blind]) > 5 * np.mean([r.final_distance for r in priv])


def test_the_start_pose_expert_plans_from_the_task_start():
    t = splits.split_tasks("TIRL-PegHole-v1", "start-poses", 0, goals_per_bin=1)[0]
    plan, kp = expert_plan("TIRL-PegHole-v1", t.duration, t.goal_offset, start_q=protocol.start_q_for(t.start_offset))
    np.testing.assert_allclose(plan[0], protocol.start_q_for(t.start_offset))
    r = protocol.execute("TIRL-PegHole-v1", t, plan)
    assert r.success
    with pytest.raises(ValueError, match="episode's start_q"):  # a plan from the usual start is refused
        protocol.execute("TIRL-PegHole-v1", t, expert_plan("TIRL-PegHole-v1", t.duration, t.goal_offset)[0])


def test_measures_on_hand_computed_cases():
    hz = 5.0
    t = np.arange(11) / hz
    cubic = np.stack([2.0 * t**3, np.zeros_like(t), t], axis=1)  # jerk (12, 0, 0) m/s^3 everywhere
    assert measures.positions_jerk(cubic, hz) == pytest.approx(144.0)
    assert measures.positions_jerk(cubic[:, 1:], hz) == pytest.approx(0.0)
    assert np.isnan(measures.positions_jerk(cubic[:3], hz))
    assert measures.arrival_error([False, False, True, True, True], hz) == pytest.approx(-0.4)
    assert measures.arrival_error([False, True, False, True, True], hz) == pytest.approx(-0.2)  # for good
    assert measures.arrival_error([True] * 5, hz) == pytest.approx(-0.8)
    assert np.isnan(measures.arrival_error([True, True, False], hz))


@pytest.mark.parametrize("backend", robot.BACKENDS)
def test_contact_force_of_a_box_resting_on_the_bin_floor_is_its_weight(backend):
    from tirl_envs import kinematics
    from tirl_envs.backends.pybullet_backend import HELD_MASS
    from tirl_envs.tasks import task_for

    env = gym.make("TIRL-Place-v0", backend=backend)
    env.reset(seed=0)
    assert env.unwrapped.peak_contact_force == 0.0  # in the air
    # the box upright 2 mm above the bin's floor at the target, then let go: it settles on the floor
    desired = task_for("TIRL-Place-v0").desired_keypoints((0.0, 0.0))
    flange = desired[0] + np.array([0.0, 0.0, -0.001]) - robot.EE_DOWN @ robot.KEYPOINT_OFFSETS[0]
    q = kinematics.solve_ik(flange[None], robot.EE_DOWN, robot.arm(backend).start_q, backend=backend)[0]
    env.reset(seed=0, options={"start_q": q})
    b = env.unwrapped._backend
    if backend == "pybullet":
        b._release()
    else:
        for k in b._grasp_servo:
            getattr(b.model, k)[b._grasp_act] = 0.0
    b.step(480)
    assert b.contact_force() == pytest.approx(HELD_MASS * 9.81, rel=0.05)
    assert env.unwrapped.peak_contact_force >= b.contact_force()
    env.close()


def test_a_cell_reruns_when_a_split_definition_changes(monkeypatch):
    names = splits.SPLITS
    a = splits.fingerprint("TIRL-Place-v0", names, 0, 2)
    assert a == splits.fingerprint("TIRL-Place-v0", names, 0, 2) != splits.fingerprint("TIRL-Place-v0", names, 1, 2)
    assert splits.fingerprint("TIRL-PegHole-v1", names, 0, 2) == splits.fingerprint(
        "TIRL-PegHole-v1", [n for n in names if n != "obstacle"], 0, 2
    )
    monkeypatch.setattr(splits, "MISMATCH", (EncoderOffset(), ServoLag()))
    assert splits.fingerprint("TIRL-Place-v0", names, 0, 2) != a
