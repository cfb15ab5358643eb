"""Goal-exact plans: the last keypoints are the goal in the model, the start and the plain plan unchanged."""

import gymnasium as gym
import numpy as np
import pytest

from tirl_envs import demos, kinematics, robot
from tirl_envs.perturbations import GoalShift
from tirl_envs.rollout import run_episode
from tirl_envs.tasks import keypoint_distance, task_for
from tirl_irl import goal_exact
from tirl_irl.closed_loop import Replanner
from tirl_irl.fit import fit
from tirl_irl.plan import plan
from tirl_irl.rules import settings_for

ENV = "TIRL-Place-v0"


@pytest.fixture(scope="module")
def cost():
    trained, _ = fit("lambda-rbf", demos.collect(ENV, "b", 0), settings_for("lambda-rbf", epochs=100))
    return trained


def _goals(*offsets):
    return np.stack([task_for(ENV).desired_keypoints(o) for o in offsets])


@pytest.mark.parametrize("weighting", goal_exact.WEIGHTINGS)
def test_a_goal_exact_plan_ends_on_the_goal_and_starts_where_the_plain_one_does(cost, weighting):
    goals = _goals((0.05, 0.0), (-0.03, 0.04))
    plain = plan(cost, goal=goals, duration=3.0)
    exact = plan(cost, goal=goals, duration=3.0, finish="goal-exact", weighting=weighting)
    assert keypoint_distance(plain.keypoints[:, -1], goals).min() > 1e-3  # a short training: it ends off
    assert keypoint_distance(exact.keypoints[:, -1], goals).max() < 1e-6
    np.testing.assert_array_equal(exact.joint_positions[:, 0], plain.joint_positions[:, 0])
    np.testing.assert_allclose(exact.keypoints, kinematics.keypoints_np(exact.joint_positions), atol=1e-12)
    np.testing.assert_allclose(exact.actions, np.diff(exact.joint_positions, axis=1), atol=1e-12)
    w = goal_exact.weights(plain.joint_positions, weighting, "pybullet")
    assert np.all(np.diff(w, axis=1) >= 0) and np.all(w[:, 0] == 0) and np.allclose(w[:, -1], 1)


def test_the_plain_plan_is_the_default_and_unchanged(cost):
    goals = _goals((0.02, -0.01))
    a, b = plan(cost, goal=goals, duration=4.0), plan(cost, goal=goals, duration=4.0, finish="plain")
    np.testing.assert_array_equal(a.joint_positions, b.joint_positions)
    np.testing.assert_array_equal(a.keypoints, b.keypoints)


def test_keypoint_ik_moves_little_and_stays_in_the_limits():
    q = np.stack([robot.START_Q, robot.START_Q + 0.05])
    goals = kinematics.keypoints_np(q + 0.02).reshape(2, -1)
    got = goal_exact.keypoint_ik(q, goals, "pybullet")
    assert keypoint_distance(kinematics.keypoints_np(got).reshape(2, -1), goals).max() < 1e-8
    assert np.abs(got - q).max() < 0.05
    arm = robot.arm("pybullet")
    assert np.all(got >= arm.joint_lower) and np.all(got <= arm.joint_upper)


def test_the_replanner_with_goal_exact_plans_follows_a_goal_shift(cost):
    with gym.make(ENV) as env:
        options = {"duration": 4.0, "perturbations": [GoalShift(at=(0.4, 0.4), distance=(0.03, 0.03))]}
        traj = run_episode(env, Replanner(cost, finish="goal-exact"), seed=1, options=options)
    assert traj.final_info["is_success"] and traj.final_info["distance"] < 1e-3


def test_a_bad_finish_or_weighting_is_refused(cost):
    with pytest.raises(ValueError, match="finish must be one of"):
        plan(cost, goal=_goals((0.0, 0.0)), finish="exact")
    with pytest.raises(ValueError, match="weighting must be one of"):
        plan(cost, goal=_goals((0.0, 0.0)), finish="goal-exact", weighting="cubic")
    with pytest.raises(ValueError, match="finish must be one of"):
        Replanner(cost, finish="goal")
