"""The replanning controller: the open-loop plan when nothing happens, and a plan that follows the env."""

import gymnasium as gym
import numpy as np
import pytest

from tirl_envs import demos, protocol
from tirl_envs.perturbations import GoalShift, SpeedChange
from tirl_envs.rollout import run_episode
from tirl_envs.tasks import task_for
from tirl_irl.closed_loop import Replanner
from tirl_irl.fit import fit
from tirl_irl.plan import plan
from tirl_irl.rules import settings_for

ENV = "TIRL-Place-v0"


@pytest.fixture(scope="module")
def context_b():
    return demos.collect(ENV, "b", 0)


@pytest.fixture(scope="module")
def cost(context_b):
    trained, _ = fit("lambda-rbf", context_b, settings_for("lambda-rbf", epochs=200))
    return trained


def _open_loop(cost, task, **kw):
    goal = task_for(ENV).desired_keypoints(task.goal_offset)[None]
    return plan(cost, goal=goal, duration=task.duration, **kw).joint_positions[0]


def test_without_perturbations_replanning_is_the_open_loop_plan(cost):
    task = protocol.Task(3.0, (0.01, -0.005), 1.1)
    joints = _open_loop(cost, task)
    env = gym.make(ENV)
    obs, info = env.reset(options={"duration": task.duration, "goal_offset": task.goal_offset})
    policy = Replanner(cost)
    policy.begin(env, obs, info)
    np.testing.assert_array_equal(policy._joints, joints)
    np.testing.assert_allclose(
        policy(obs), np.clip(joints[1] - joints[0], -env.unwrapped.max_delta, env.unwrapped.max_delta), atol=1e-6
    )  # from the measured joints, which PyBullet's reset leaves 3e-8 rad from the start
    open_loop = protocol.execute(ENV, task, joints, env=env)
    closed = protocol.execute(ENV, task, policy=policy, env=env)
    assert len(policy.replan_times) == 1  # nothing changed: the one plan is kept
    np.testing.assert_allclose(closed.keypoints, open_loop.keypoints, atol=2e-3)
    env.close()


def test_a_goal_shift_and_a_speed_change_are_replanned_for(cost):
    task = protocol.Task(4.0, (0.0, 0.0), 0.0)
    env = gym.make(ENV)
    shift = [GoalShift(at=0.4, distance=0.02)]
    blind = protocol.execute(ENV, task, _open_loop(cost, task), env=env, perturbations=shift, seed=0)
    policy = Replanner(cost)
    closed = protocol.execute(ENV, task, policy=policy, env=env, perturbations=shift, seed=0)
    assert len(policy.replan_times) == 2 and closed.final_distance < blind.final_distance - 0.005
    faster = [SpeedChange(at=0.4, duration=2.0)]
    blind = protocol.execute(ENV, task, _open_loop(cost, task), env=env, perturbations=faster)
    closed = protocol.execute(ENV, task, policy=Replanner(cost), env=env, perturbations=faster)
    assert len(closed.keypoints) == 15  # 8 steps at the 4 s pace, then 6 at the 2 s pace
    assert closed.final_distance < blind.final_distance - 0.02
    env.close()


@pytest.mark.parametrize("kwargs", [{"control_hz": 10.0}, {"backend": "mujoco"}])
def test_the_controller_runs_at_10_hz_and_in_mujoco(cost, kwargs):
    task = protocol.Task(2.0, (0.01, 0.0), 1.0)
    env = gym.make(ENV, **kwargs)
    policy = Replanner(cost, every=2)
    result = protocol.execute(ENV, task, policy=policy, env=env, perturbations=["noise"], seed=1)
    steps = round(2.0 * env.unwrapped.control_hz)
    assert len(result.keypoints) == steps + 1 and result.final_distance < 0.05
    assert len(policy._joints) == steps + 1
    env.close()


def test_bad_controller_settings_are_refused(cost):
    with pytest.raises(ValueError, match="every .* must be a whole number >= 1"):
        Replanner(cost, every=0)
    with pytest.raises(ValueError, match="trained with the 'gn' inner rule"):
        Replanner(cost, inner="paper")
    with pytest.raises(RuntimeError, match="begin"):
        Replanner(cost)({})


@pytest.mark.parametrize("rule", ["gn", "paper"])
@pytest.mark.parametrize("name", ["rbf", "dtw-rbf", "lambda-rbf", "mlp", "lambda-mlp"])
def test_every_cost_and_rule_replans_and_reproduces_its_open_loop_plan(name, rule, context_b):
    trained, _ = fit(name, context_b[:2], settings_for(name, rule, epochs=3))
    task = protocol.Task(3.0, (0.0, 0.01), 1.0)
    env = gym.make(ENV)
    obs, info = env.reset(options={"duration": task.duration, "goal_offset": task.goal_offset})
    policy = Replanner(trained)
    policy.begin(env, obs, info)
    np.testing.assert_array_equal(policy._joints, _open_loop(trained, task))
    result = protocol.execute(ENV, task, policy=policy, env=env, perturbations=["goal-shift"], seed=0)
    assert len(result.keypoints) == 16 and len(policy.replan_times) == 2 and np.isfinite(result.final_distance)
    env.close()


def test_an_extreme_speed_change_is_replanned_at_the_nearest_duration(cost):
    with gym.make(ENV) as env:
        options = {"duration": 10.0, "perturbations": [SpeedChange(at=0.5, duration=1.0)]}
        traj = run_episode(env, Replanner(cost), seed=0, options=options)
    assert traj.phases[-1] == 1.0 and len(traj.actions) == 25 + 2  # half of 50 steps, then round(2.5) at a 1 s pace


def test_a_replanner_refuses_an_env_its_cost_was_not_trained_on(cost):
    with gym.make("TIRL-PegHole-v1") as env:
        obs, info = env.reset(seed=0)
        with pytest.raises(ValueError, match="trained on 'TIRL-Place-v0'; replanning it on 'TIRL-PegHole-v1'"):
            Replanner(cost).begin(env, obs, info)
