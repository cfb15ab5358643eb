"""The MuJoCo backend and transfer: expert and naive movers, demos, training and planning on each arm, carrying a
cost across simulators and rates, the transfer tables, and refusals. (The API tests over both backends are in
test_envs.py.)"""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import tirl_envs  # noqa: F401
from tirl_bench import grid as bench
from tirl_bench import presets
from tirl_envs import demos, kinematics, protocol, robot
from tirl_envs.expert import expert_plan
from tirl_envs.naive import NAIVE_MOVERS, naive_plan
from tirl_envs.rollout import PlanFollower
from tirl_irl import rules
from tirl_irl.data import from_demos
from tirl_irl.evaluate import evaluate
from tirl_irl.fit import fit
from tirl_irl.plan import plan
from tirl_irl.rules import settings_for

ENV_IDS = sorted(tirl_envs.ENVS)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_expert_succeeds_and_naive_movers_fail_in_mujoco(env_id):
    tasks = protocol.test_tasks(env_id, 0)[::37]  # 5 tasks over every duration and bin
    env = gym.make(env_id, backend="mujoco")
    try:
        for task in tasks:
            expert = expert_plan(env_id, task.duration, task.goal_offset, backend="mujoco")[0]
            assert protocol.execute(env_id, task, expert, env=env).success, task
            for mover in NAIVE_MOVERS:
                q = naive_plan(env_id, mover, task.duration, task.goal_offset, backend="mujoco")
                assert not protocol.execute(env_id, task, q, env=env).success, (mover, task)
    finally:
        env.close()


def test_a_blocked_object_slips_and_is_let_go_in_mujoco():
    """The Cartesian line drags the box into the bin's wall: the grasp yields, then lets go (a free body falls)."""
    task = protocol.Task(2.0, (0.0, 0.0), 0.0)
    env = gym.make("TIRL-Place-v0", backend="mujoco")
    q = naive_plan("TIRL-Place-v0", "cartesian-line", 2.0, backend="mujoco")
    r = protocol.execute("TIRL-Place-v0", task, q, env=env)
    assert not r.final_info["grasp_intact"]
    env.reset()  # a reset grasps again
    _, _, _, _, info = env.step(np.zeros(7))
    assert info["grasp_intact"]
    env.close()


def test_a_tilted_peg_is_turned_upright_by_the_hole_in_mujoco_too():
    from tests.envs.test_demos_protocol import _tilted_insertions

    for success, held, tilt in _tilted_insertions(0.19, "mujoco"):
        assert success and held and tilt < 0.15, (success, held, tilt)


@pytest.fixture(scope="module")
def mujoco_demos():
    return demos.collect("TIRL-Place-v0", "b", 0, backend="mujoco")


def test_mujoco_demos_record_their_backend_and_are_deterministic(mujoco_demos):
    assert all(d.success and d.backend == "mujoco" and d.env_kwargs["backend"] == "mujoco" for d in mujoco_demos)
    np.testing.assert_allclose(mujoco_demos[0].joint_positions[0], robot.arm("mujoco").start_q, atol=1e-9)
    again = demos.expert_demo("TIRL-Place-v0", mujoco_demos[0].duration, seed=0, backend="mujoco")
    np.testing.assert_array_equal(
        again.keypoints,
        demos.expert_demo("TIRL-Place-v0", mujoco_demos[0].duration, seed=0, backend="mujoco").keypoints,
    )
    pyb = demos.collect("TIRL-Place-v0", "b", 0)
    assert "backend" not in pyb[0].env_kwargs  # PyBullet demos are written as before
    with pytest.raises(ValueError, match="several backends"):
        from_demos(mujoco_demos[:1] + pyb[:1])


def test_a_cost_trained_in_mujoco_plans_for_either_arm(mujoco_demos):
    cost, _ = fit("lambda-rbf", mujoco_demos, settings_for("lambda-rbf", epochs=3))
    assert cost.training_info["backend"] == "mujoco"
    goal = mujoco_demos[0].goal[None]
    home = plan(cost, goal=goal, duration=3.0)
    other = plan(cost, goal=goal, duration=3.0, backend="pybullet")
    np.testing.assert_allclose(home.joint_positions[0, 0], robot.arm("mujoco").start_q)
    np.testing.assert_allclose(other.joint_positions[0, 0], robot.START_Q)
    # each plan's keypoints are its own arm's FK
    np.testing.assert_allclose(
        kinematics.keypoints_np(other.joint_positions[0], "pybullet"), other.keypoints[0], atol=1e-5
    )
    # the other arm follows its own plan in its own simulator, and refuses the wrong arm's plan
    PlanFollower(other.joint_positions[0], 0.4, backend="pybullet")
    with pytest.raises(ValueError, match="mujoco arm's START_Q"):
        PlanFollower(other.joint_positions[0], 0.4, backend="mujoco")
    res = evaluate(
        cost,
        "TIRL-Place-v0",
        [protocol.Task(3.0, (0.0, 0.0), 0.0)],
        env_kwargs={"backend": "pybullet", "control_hz": 10.0},
    )
    assert len(res[0].keypoints) == 31 and np.isfinite(res[0].final_distance)


def test_carry_pose_keeps_the_flange_pose():
    q = robot.START_Q + np.array([0.2, 0.1, -0.1, 0.2, 0.0, -0.1, 0.3])
    carried = rules.carry_pose(q, "pybullet", "mujoco")
    a = kinematics.ee_pose(torch.as_tensor(q), "pybullet")
    b = kinematics.ee_pose(torch.as_tensor(carried), "mujoco")
    np.testing.assert_allclose(a[0].numpy(), b[0].numpy(), atol=1e-4)
    np.testing.assert_allclose(a[1].numpy(), b[1].numpy(), atol=1e-3)
    assert np.abs(carried - q).max() > 1e-3  # a different arm needs other joints
    np.testing.assert_array_equal(rules.carry_pose(q, "mujoco", "mujoco"), q)


def test_backend_disagreements_are_refused():
    task = protocol.Task(2.0, (0.0, 0.0), 0.0)
    q = expert_plan("TIRL-Place-v0", 2.0)[0]
    env = gym.make("TIRL-Place-v0")
    with pytest.raises(ValueError, match="disagree"):
        protocol.execute("TIRL-Place-v0", task, q, env=env, backend="mujoco")
    with pytest.raises(ValueError, match="asks for 'mujoco'"):
        demos.expert_demo("TIRL-Place-v0", 2.0, env=env, backend="mujoco")
    env.close()
    with pytest.raises(ValueError, match="backend must be one of"):
        demos.collect("TIRL-Place-v0", "b", backend="isaac")
    with pytest.raises(ValueError, match="backend must be one of"):
        robot.arm("gazebo")


def test_missing_mujoco_extra_names_the_extra(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "robosuite" else real(name, *a))
    with pytest.raises(tirl_envs.MissingExtraError, match=r"pip install -e .\.\[mujoco\]."):
        robot.robosuite_iiwa_path()


def test_transfer_preset_cells_and_tables(tmp_path):
    p = presets.override(
        presets.get("micro"),
        costs=("lambda-rbf",),
        variants=(presets.Variant(),),
        baselines=(),
        primitives=("dmp",),
        naive=False,
        backends=("pybullet", "mujoco"),
        transfer=(("other", 5.0), ("home", 10.0)),
    )
    records = bench.run(p, tmp_path, workers=1, progress=False, plots=False)
    assert [r["key"] for r in records] == [
        "TIRL-Place-v0__lambda-rbf__b__s0__gn-tuned",
        "TIRL-Place-v0__dmp__b__s0__primitive",
        "TIRL-Place-v0__lambda-rbf__b__s0__gn-tuned__mujoco",
        "TIRL-Place-v0__dmp__b__s0__primitive__mujoco",
    ]
    rows = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    n = len(p.durations) * len(p.bins_cm) * p.goals_per_bin
    where = lambda r: (r["trained_on"], r["backend"], r["control_hz"], r["split"])
    from collections import Counter

    assert Counter(where(r) for r in rows if r["split"] != "train") == {  # the cost and the dmp, each
        ("pybullet", "pybullet", 5.0, "test"): 2 * n,
        ("pybullet", "mujoco", 5.0, "transfer"): 2 * n,
        ("pybullet", "pybullet", 10.0, "transfer"): 2 * n,
        ("mujoco", "mujoco", 5.0, "test"): 2 * n,
        ("mujoco", "pybullet", 5.0, "transfer"): 2 * n,
        ("mujoco", "mujoco", 10.0, "transfer"): 2 * n,
    }
    dmp = [r for r in rows if r["cost"] == "dmp" and r["split"] != "train"]
    assert all(r["success"] for r in dmp)  # a DMP lands on the goal wherever it is run
    lb = json.loads((tmp_path / "leaderboard.json").read_text())
    tr = lb["envs"]["TIRL-Place-v0"]["transfer"]
    assert tr["lambda-rbf [gn/tuned] (mujoco)"]["trained_on"] == "mujoco"
    home = [
        r["final_distance"]
        for r in rows
        if where(r) == ("mujoco", "pybullet", 5.0, "transfer") and r["cost"] == "lambda-rbf"
    ]
    assert tr["lambda-rbf [gn/tuned] (mujoco)"]["pybullet 5 Hz"][0] == pytest.approx(100 * np.mean(home))
    assert "## Transfer" in (tmp_path / "leaderboard.md").read_text()
    with pytest.raises(ValueError, match="transfer target"):
        presets.override(p, transfer=(("elsewhere", 5.0),))
    with pytest.raises(ValueError, match="backends"):
        presets.override(p, backends=("bullet",))


def test_mujoco_demos_round_trip_through_minari(mujoco_demos, tmp_path, monkeypatch):
    from tirl_envs import datasets

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    m = datasets.to_minari(mujoco_demos[:2], "tirl/place-mujoco-b-v0", context="b", seed=0)
    back = datasets.from_minari("tirl/place-mujoco-b-v0")
    assert [d.backend for d in back] == ["mujoco", "mujoco"]
    np.testing.assert_array_equal(back[1].keypoints, mujoco_demos[1].keypoints)
    env = m.recover_environment()
    assert env.unwrapped.backend == "mujoco"
    env.close()


def test_plan_wrappers_plan_for_the_env_arm(mujoco_demos):
    """The residual agent and the tracking reward plan for the arm of the env they wrap (a PyBullet-trained cost
    on a MuJoCo env plans with the MuJoCo arm)."""
    from tirl_irl.residual import PlanResidual
    from tirl_irl.rewards import LearnedCostReward

    cost, _ = fit("lambda-rbf", demos.collect("TIRL-Place-v0", "b", 0), settings_for("lambda-rbf", epochs=2))
    env = PlanResidual(gym.make("TIRL-Place-v0", backend="mujoco"), cost=cost)
    env.reset(seed=0)
    np.testing.assert_allclose(env.episode_plan[0], robot.arm("mujoco").start_q)
    assert np.isfinite(env.step(np.zeros(7))[1])
    env.close()
    tracking = LearnedCostReward(gym.make("TIRL-Place-v0", backend="mujoco"), cost=cost, mode="tracking")
    tracking.reset(seed=0)
    assert np.isfinite(tracking.step(np.zeros(7))[1])
    tracking.close()
