"""API tests over every registered TIRL env id (in the style of Gymnasium's tests/envs/test_envs.py)."""

import gymnasium as gym
import numpy as np
import pybullet as p
import pytest
from gymnasium.utils.env_checker import check_env

import tirl_envs
from tirl_envs import kinematics, robot

ENV_IDS = sorted(tirl_envs.ENVS)
BACKENDS = robot.BACKENDS


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("duration", [1.0, 2.0, 6.0])
def test_check_env(env_id, duration, backend):
    env = gym.make(env_id, duration=duration, backend=backend)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.unwrapped.horizon == round(duration * 5.0)
    env.close()


def _rollout(env_id, seed, n=8, backend="pybullet"):
    env = gym.make(env_id, duration=2.0, backend=backend)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs["observation"]]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(rng.uniform(-0.1, 0.1, 7))
        out.append(np.concatenate([obs["observation"], [r]]))
    env.close()
    return out


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_same_rollout(env_id, backend):
    a, b = _rollout(env_id, 3, backend=backend), _rollout(env_id, 3, backend=backend)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_truncates_at_horizon_and_info_keys_are_stable(env_id, backend):
    env = gym.make(env_id, duration=1.0, backend=backend)
    _, info0 = env.reset()
    keys = set(info0)
    for t in range(5):
        _, _, term, trunc, info = env.step(np.zeros(7))
        assert set(info) == keys and not term
        assert trunc == (t == 4)
    assert {"is_success", "distance", "grasp_intact"} <= keys
    env.close()


def test_task_terms_in_info():
    env = gym.make("TIRL-PegHole-v1")
    _, info = env.reset()
    assert "insertion_depth" in info and info["insertion_depth"] == 0.0
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reset_options_override_duration_and_goal(env_id):
    env = gym.make(env_id, duration=4.0)
    obs, _ = env.reset(options={"duration": 2.0, "goal_offset": (0.03, 0.0)})
    assert env.unwrapped.horizon == 10
    obs2, _ = env.reset()
    assert env.unwrapped.horizon == 20
    np.testing.assert_allclose(obs["desired_goal"][0] - obs2["desired_goal"][0], 0.03, atol=1e-6)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_compute_reward_is_vectorised_and_matches_step(env_id):
    env = gym.make(env_id)
    env.reset()
    ach, des, rew = [], [], []
    for _ in range(3):
        obs, r, *_ = env.step(np.full(7, 0.05))
        ach.append(obs["achieved_goal"]), des.append(obs["desired_goal"]), rew.append(r)
    batch = env.unwrapped.compute_reward(np.array(ach), np.array(des), {})
    assert batch.shape == (3,)
    np.testing.assert_allclose(batch, rew, atol=1e-6)
    env.close()


def test_envs_in_one_process_do_not_interfere():
    solo = _rollout("TIRL-Place-v0", 1)
    a = gym.make("TIRL-Place-v0", duration=2.0)
    b = gym.make("TIRL-Place-v0", duration=2.0)
    oa, _ = a.reset(seed=1)
    b.reset(seed=2)
    rng = np.random.default_rng(1)
    got = [oa["observation"]]
    for _ in range(8):
        b.step(np.full(7, -0.2))  # interleave a different episode in the other env
        oa, r, *_ = a.step(rng.uniform(-0.1, 0.1, 7))
        got.append(np.concatenate([oa["observation"], [r]]))
    for x, y in zip(got, solo):
        np.testing.assert_array_equal(x, y)
    client = a.unwrapped._backend._client
    a.close()
    assert not p.isConnected(client)
    b.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_render_rgb_array(backend):
    imgs = []
    for _ in range(2):  # a second env renders too (MuJoCo: the shared GL context survives the first env)
        env = gym.make("TIRL-Place-v0", render_mode="rgb_array", backend=backend)
        env.reset()
        imgs.append(env.render())
        env.close()
    for img in imgs:
        assert img.shape == (240, 320, 3) and img.dtype == np.uint8 and img.std() > 5
    np.testing.assert_array_equal(imgs[0], imgs[1])


# --- the robot facts and the kinematic model -----------------------------------------------------
def test_robot_facts_match_urdf():
    c = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(robot.URDF_PATH, useFixedBase=True, physicsClientId=c)
        infos = [p.getJointInfo(body, j, physicsClientId=c) for j in range(robot.N_JOINTS)]
        assert tuple(i[1].decode() for i in infos) == robot.JOINT_NAMES
        assert infos[robot.EE_LINK_INDEX][12].decode() == robot.EE_LINK
        np.testing.assert_allclose([i[8] for i in infos], robot.JOINT_LOWER, atol=1e-9)
        np.testing.assert_allclose([i[9] for i in infos], robot.JOINT_UPPER, atol=1e-9)
    finally:
        p.disconnect(c)


def test_robot_facts_match_mjcf():
    import mujoco

    arm = robot.arm("mujoco")
    m = mujoco.MjModel.from_xml_path(arm.description_path)
    np.testing.assert_allclose(
        np.array([m.joint(n).range for n in arm.joint_names]),
        np.stack([arm.joint_lower, arm.joint_upper], 1),
        atol=1e-9,
    )
    assert m.body(arm.ee_link).id > 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_start_configuration_fk(backend):
    import torch

    pos, rot = kinematics.ee_pose(torch.as_tensor(robot.arm(backend).start_q), backend)
    np.testing.assert_allclose(pos.numpy(), robot.START_EE_POSITION, atol=1e-6)
    np.testing.assert_allclose(rot.numpy(), robot.EE_DOWN, atol=1e-6)


def test_the_two_arms_differ():
    """The MuJoCo arm is robosuite's iiwa 7, not PyBullet's iiwa 14: the same joints put the flange elsewhere."""
    import torch

    q = torch.as_tensor(robot.START_Q)
    a, b = kinematics.ee_pose(q, "pybullet")[0], kinematics.ee_pose(q, "mujoco")[0]
    assert float((a - b).norm()) > 0.02


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_fk_model_matches_simulator_keypoints_in_free_motion(env_id, backend):
    env = gym.make(env_id, duration=3.0, backend=backend)
    _, info = env.reset()
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(15):
        _, _, _, _, info = env.step(rng.uniform(-0.08, 0.08, 7) + np.array([0, 0, 0, 0.05, 0, -0.05, 0]))
        model = kinematics.keypoints_np(info["joint_positions"], backend)
        worst = max(worst, np.linalg.norm(model - info["keypoints"], axis=-1).max())
        assert info["grasp_intact"]
    assert worst < 1e-3, f"FK model differs from the simulator by {worst * 1000:.2f} mm"
    env.close()


# --- bad input -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"duration": 0.0}, "duration"),
        ({"duration": -1.0}, "duration"),
        ({"duration": float("nan")}, "duration"),
        ({"duration": 11.0}, r"\[1.0, 10.0\]"),
        ({"duration": "fast"}, "duration"),
        ({"goal_offset": (0.1,)}, "shape"),
        ({"goal_offset": (0.0, 0.0, 0.0)}, "shape"),
        ({"goal_offset": (0.09, 0.0)}, "0.08"),
        ({"goal_offset": (np.nan, 0.0)}, "finite"),
        ({"control_hz": 7.0}, "whole number"),
        ({"control_hz": 0.0}, "whole number"),
        ({"backend": "bullet"}, r"backend must be one of \['pybullet', 'mujoco'\]"),
        ({"backend": None}, "backend"),
    ],
)
def test_bad_constructor_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("TIRL-Place-v0", **kwargs)


def test_bad_render_mode():
    from tirl_envs.envs.place import PlaceEnv

    with pytest.raises(ValueError, match="render_mode"):
        PlaceEnv(render_mode="human")


def test_bad_reset_options():
    env = gym.make("TIRL-Place-v0")
    with pytest.raises(ValueError, match="duration"):
        env.reset(options={"duration": 0.5})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"speed": 2})
    env.close()


@pytest.mark.parametrize(
    "action, match",
    [
        (np.zeros(6), "shape"),
        (np.zeros((7, 1)), "shape"),
        (np.array([np.nan] + [0.0] * 6), "finite"),
        (np.array([np.inf] + [0.0] * 6), "finite"),
    ],
)
def test_bad_actions_are_rejected_and_env_stays_usable(action, match):
    env = gym.make("TIRL-PegHole-v1", duration=1.0)
    env.reset(seed=0)
    env.step(np.zeros(7))
    with pytest.raises(ValueError, match=match):
        env.step(action)
    _, _, _, _, info = env.step(np.zeros(7))  # the rejected action did not count as a step
    assert np.isfinite(info["distance"]) and env.unwrapped._t == 2
    env.close()


def _simulator_flange_positions(backend, qs):
    """The simulator's own forward kinematics of the flange for joint rows qs."""
    a = robot.arm(backend)
    out = []
    if backend == "pybullet":
        import pybullet as p

        cid = p.connect(p.DIRECT)
        try:
            rid = p.loadURDF(a.description_path, useFixedBase=True, physicsClientId=cid)
            for q in qs:
                for j, v in enumerate(q):
                    p.resetJointState(rid, j, v, physicsClientId=cid)
                out.append(
                    p.getLinkState(rid, robot.EE_LINK_INDEX, computeForwardKinematics=True, physicsClientId=cid)[4]
                )
        finally:
            p.disconnect(cid)
    else:
        import mujoco

        m = mujoco.MjModel.from_xml_path(a.description_path)
        d = mujoco.MjData(m)
        body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, a.ee_link)
        for q in qs:
            d.qpos[:7] = q
            mujoco.mj_kinematics(m, d)
            out.append(d.xpos[body].copy())
    return np.array(out)


@pytest.mark.parametrize("backend", BACKENDS)
def test_serial_fk_matches_the_simulator_and_is_twice_differentiable(backend):
    import torch

    if backend == "mujoco":
        pytest.importorskip("mujoco")
    q = (torch.rand(32, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) - 0.5) * 4
    ours = kinematics.ee_pose(q, backend)[0].numpy()
    # MuJoCo computes in float64 (agrees to ~1e-15); PyBullet's own FK is good to ~1e-7 m
    np.testing.assert_allclose(
        ours, _simulator_flange_positions(backend, q.numpy()), rtol=0, atol=1e-12 if backend == "mujoco" else 1e-6
    )
    q0 = torch.as_tensor(robot.arm(backend).start_q)[None].requires_grad_(True)
    assert torch.autograd.gradgradcheck(lambda q: kinematics.keypoints(q, backend), (q0,))


@pytest.mark.parametrize("backend", BACKENDS)
def test_analytic_jacobians_equal_autograd_and_finite_differences(backend):
    import torch

    q = (torch.rand(6, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) - 0.5) * 3
    kp, jac = kinematics.keypoints_and_jacobian(q, backend)
    assert torch.equal(kp, kinematics.keypoints(q, backend))
    for i in range(len(q)):
        auto = torch.autograd.functional.jacobian(lambda x: kinematics.keypoints(x, backend), q[i])
        torch.testing.assert_close(jac[i], auto, atol=1e-12, rtol=0)
    # the flange Jacobian: linear rows by central differences, angular rows as the rotation's rate
    ee = kinematics.ee_jacobian(q, backend)
    h = 1e-6
    for j in range(7):
        dq = torch.zeros(7, dtype=torch.float64)
        dq[j] = h
        (p1, r1), (p0, r0) = kinematics.ee_pose(q + dq, backend), kinematics.ee_pose(q - dq, backend)
        torch.testing.assert_close(ee[:, :3, j], (p1 - p0) / (2 * h), atol=1e-8, rtol=0)
        w = (r1 - r0) / (2 * h) @ kinematics.ee_pose(q, backend)[1].transpose(-1, -2)  # skew(omega)
        torch.testing.assert_close(
            ee[:, 3:, j], torch.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], -1), atol=1e-8, rtol=0
        )


@pytest.mark.parametrize(
    "bad, match",
    [
        (
            '<robot><joint name="j" type="prismatic"><parent link="a"/><child link="b"/></joint><link name="a"/>'
            '<link name="b"/></robot>',
            "prismatic",
        ),
        ('<robot><link name="a"/></robot>', "no link 'b'"),
        (
            '<robot><joint name="j" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0 0"/></joint>'
            '<link name="a"/><link name="b"/></robot>',
            "expected 3 numbers",
        ),
    ],
)
def test_robot_descriptions_outside_the_supported_subset_are_refused(bad, match):
    from tirl_envs import description

    with pytest.raises(ValueError, match=match):
        description.from_urdf(bad, "b")
    with pytest.raises(ValueError, match="euler"):
        description.from_mjcf(
            '<mujoco><worldbody><body name="b" euler="0 0 1"><joint name="j"/></body></worldbody></mujoco>', "b"
        )


# --- hardening: resources, copies, bad input ------------------------------------------------------
def test_unclosed_envs_free_their_physics_clients_when_collected():
    import gc

    clients = []
    for _ in range(20):
        env = gym.make("TIRL-Place-v0")
        clients.append(env.unwrapped._backend._client)
        del env
    gc.collect()
    assert not any(p.isConnected(physicsClientId=c) for c in clients)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("how", ["copy", "deepcopy", "pickle"])
def test_copies_of_what_gym_make_returns_are_independent_envs(how, backend):
    import copy
    import pickle

    env = gym.make("TIRL-Place-v0", duration=2.0, goal_offset=(0.01, 0.0), backend=backend)
    env.reset(seed=0)
    before = env.unwrapped._backend.joint_state()[0]
    other = {"copy": copy.copy, "deepcopy": copy.deepcopy, "pickle": lambda e: pickle.loads(pickle.dumps(e))}[how](env)
    assert other.unwrapped._backend is not env.unwrapped._backend
    assert other.duration == 2.0 and tuple(other.goal_offset) == (0.01, 0.0) and other.backend == backend
    assert other.spec is not None and other.spec.id == "TIRL-Place-v0"
    other.reset(seed=0)
    other.step(np.full(7, 0.2))
    other.close()
    np.testing.assert_array_equal(env.unwrapped._backend.joint_state()[0], before)  # untouched by the copy
    env.step(np.zeros(7))  # and still open: closing the copy did not close it
    env.close()


def test_step_before_reset_and_after_the_horizon_needs_a_reset():
    env = gym.make("TIRL-Place-v0", duration=1.0)
    with pytest.raises(gym.error.ResetNeeded, match="before reset"):
        env.step(np.zeros(7))
    env.reset(seed=0)
    for _ in range(env.unwrapped.horizon):
        *_, truncated, _ = env.step(np.zeros(7))
    assert truncated
    with pytest.raises(gym.error.ResetNeeded, match="episode ended"):
        env.step(np.zeros(7))
    env.close()


def test_a_refused_reset_then_a_good_one_steps_under_gym_make():
    """gymnasium 1.4's PassiveEnvChecker breaks here (see the Wrappers section of the env card); gym.make adds
    none, so the default path works, and the explicit checker still shows the upstream failure."""
    env = gym.make("TIRL-Place-v0")
    with pytest.raises(ValueError, match="duration"):
        env.reset(options={"duration": -1})
    env.reset(seed=0)
    env.step(np.zeros(7))
    env.close()
    checked = gym.make("TIRL-Place-v0", disable_env_checker=False)
    with pytest.raises(ValueError, match="duration"):
        checked.reset(options={"duration": -1})
    checked.reset(seed=0)
    with pytest.raises(TypeError, match="cannot unpack non-iterable NoneType"):  # upstream: fails once fixed there
        checked.step(np.zeros(7))
    checked.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"duration": 1.0, "control_hz": 0.5}, "gives 0 control steps"),
        ({"duration": 1.0, "control_hz": 1e-9}, "gives 0 control steps"),
        ({"control_hz": 7.0}, "whole number of 240 Hz physics substeps"),
        ({"duration": "3"}, "duration must be a real number"),
        ({"duration": True}, "duration must be a real number"),
        ({"goal_offset": ("0.01", "0")}, "goal_offset must be two real numbers"),
        ({"compliant": 1}, "compliant must be True"),
    ],
)
def test_bad_constructor_arguments_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("TIRL-Place-v0", **kwargs)


def test_a_refused_reset_leaves_the_env_as_it_was():
    env = gym.make("TIRL-Place-v0", duration=4.0, control_hz=0.5, goal_offset=(0.0, 0.0))
    env.reset()
    with pytest.raises(ValueError, match="gives 0 control steps"):
        env.reset(options={"duration": 1.0})
    with pytest.raises(ValueError, match="norm <= 0.08"):
        env.reset(options={"duration": 2.0, "goal_offset": (1, 1)})
    assert env.unwrapped.episode_duration == 4.0 and env.unwrapped.horizon == 2
    env.close()


@pytest.mark.parametrize("action", ["left", {"a": 1}, np.ones(7, dtype=bool), np.ones(7) * 1j, None])
def test_non_numeric_actions_are_refused_and_do_not_count(action):
    env = gym.make("TIRL-Place-v0", duration=1.0)
    env.reset()
    with pytest.raises(ValueError, match="action must be 7 real numbers"):
        env.step(action)
    assert env.unwrapped.elapsed_steps == 0
    env.close()


def test_a_closed_env_says_so():
    env = gym.make("TIRL-Place-v0")
    env.reset()
    env.close()
    for call in (env.reset, lambda: env.step(np.zeros(7)), env.unwrapped.render):
        with pytest.raises(gym.error.ClosedEnvironmentError, match="closed PlaceEnv"):
            call()
    env.close()  # closing twice is harmless


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_env_checker_and_exact_compute_reward(env_id, backend):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, backend=backend)
    with pytest.warns(UserWarning):  # SB3 recommends a [-1, 1] action box; ours is in rad per step
        sb3_check_env(env)  # what gym.make returns: no wrapper hides compute_reward
    obs, info = env.reset()
    ach, des, rew = [], [], []
    for _ in range(4):
        obs, r, *_, info = env.step(np.full(7, 0.05))
        assert env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info) == r
        ach.append(obs["achieved_goal"]), des.append(obs["desired_goal"]), rew.append(r)
    np.testing.assert_array_equal(env.unwrapped.compute_reward(np.array(ach), np.array(des), {}), rew)
    env.close()


_ROLLOUT_IN_A_PROCESS = """
import sys, numpy as np, gymnasium as gym
import tirl_envs
from tirl_envs.wrappers import RandomTaskReset
env = RandomTaskReset(gym.make(sys.argv[1], backend=sys.argv[3]))
out = []
for seed in (int(sys.argv[2]), None):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    out.append(obs["desired_goal"]); out.append([env.unwrapped.horizon])
    for _ in range(4):
        obs, r, *_ = env.step(rng.uniform(-0.1, 0.1, 7))
        out.append(obs["observation"]); out.append([r])
sys.stdout.write(np.concatenate([np.ravel(o) for o in out]).astype(np.float64).tobytes().hex())
"""


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_seeded_tasks_and_rollouts_are_identical_across_processes(env_id, backend):
    """The seed drives something observable (the task drawn by RandomTaskReset: goal and horizon), and two
    fresh interpreters given the same seed produce the same bytes; another seed gives another task."""
    import subprocess
    import sys

    run = lambda seed: (
        subprocess.run(
            [sys.executable, "-c", _ROLLOUT_IN_A_PROCESS, env_id, str(seed), backend],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    )
    a, b, c = run(3), run(3), run(4)
    assert a == b and len(a) > 100
    assert a != c


@pytest.mark.parametrize("env_id", list(tirl_envs.ENVS))
def test_every_env_card_has_a_version_history_whose_latest_entry_is_the_ids_version(env_id):
    import importlib
    import re

    module, cls = tirl_envs.ENVS[env_id].split(":")
    card = getattr(importlib.import_module(module), cls).__doc__
    assert "## Version History" in card, env_id
    history = card.split("## Version History", 1)[1]
    entries = re.findall(r"^\s*\* (v\d+) \(tirl (\d+\.\d+\.\d+)", history, flags=re.M)
    assert entries, env_id
    from packaging.version import Version

    latest, release = entries[0]
    if tirl_envs.ENVS[env_id].endswith("V0Env"):  # an id kept for old results: its card says what replaced it
        latest, release = entries[-1]
    assert env_id.endswith(f"-{latest}"), env_id
    # an id's version names the release that made it (a dev build of that release may carry it)
    assert Version(release) <= Version(Version(tirl_envs.__version__).base_version)
    assert "bumps the id" in history  # the rule for the next change that moves results


def test_a_fresh_interpreter_makes_the_envs_by_module_prefix_without_importing_tirl_envs():
    import subprocess
    import sys

    code = (
        "import sys, gymnasium as gym\n"
        "assert 'tirl_envs' not in sys.modules\n"
        "env = gym.make('tirl_envs:TIRL-PegHole-v1', duration=2.0)\n"
        "obs, info = env.reset(seed=0)\n"
        "env.close()\n"
        "print(env.spec.id, info['horizon'])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-2:] == ["TIRL-PegHole-v1", "10"]


def test_pybullets_import_banner_is_silenced():
    import subprocess
    import sys

    run = lambda code: subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert "build time" in run("import pybullet").stdout + run("import pybullet").stderr  # what it prints alone
    quiet = run("import tirl_envs.backends.pybullet_backend as b; b.p.connect(b.p.DIRECT); print('ok')")
    assert quiet.stdout.strip() == "ok" and quiet.stderr == ""


def test_peghole_v1_counts_a_dropped_peg_as_a_failure_and_v0_keeps_its_old_rule():
    from tirl_envs.expert import expert_plan
    from tirl_envs.rollout import PlanFollower, run_episode

    finals, keypoints = {}, {}
    for env_id in ("TIRL-PegHole-v1", "TIRL-PegHole-v0"):
        # the stiff grasp, aimed 8 mm off the axis: the peg jams on the chamfer, slips out and drops in
        env = gym.make(env_id, duration=2.0, compliant=False)
        plan, _ = expert_plan(env_id, 2.0, (0.008, 0.0))
        traj = run_episode(env, PlanFollower(plan, env.unwrapped.max_delta), seed=0)
        finals[env_id], keypoints[env_id] = traj.final_info, traj.keypoints
        env.close()
    v1, v0 = finals["TIRL-PegHole-v1"], finals["TIRL-PegHole-v0"]
    np.testing.assert_array_equal(keypoints["TIRL-PegHole-v1"], keypoints["TIRL-PegHole-v0"])  # same physics
    assert v1["inserted"] and v0["inserted"] and not v1["grasp_intact"]
    assert not v1["is_success"] and v0["is_success"]


def test_the_boards_run_the_newest_version_of_each_task_and_every_id_stays_registered():
    from tirl_bench.presets import PRESETS

    assert tirl_envs.LATEST_ENVS == ("TIRL-Place-v0", "TIRL-PegHole-v1")
    assert set(tirl_envs.LATEST_ENVS) < set(tirl_envs.ENVS)
    assert all(set(p.envs) <= set(tirl_envs.LATEST_ENVS) for p in PRESETS.values())
    assert tirl_envs.same_task("TIRL-PegHole-v0", "TIRL-PegHole-v1")
    assert not tirl_envs.same_task("TIRL-Place-v0", "TIRL-PegHole-v0")
