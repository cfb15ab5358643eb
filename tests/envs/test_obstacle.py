"""The obstacle split: the post, its observation and reset option, touching as failure, and the expert around it."""

import copy

import gymnasium as gym
import numpy as np
import pytest

import tirl_envs  # noqa: F401
from tirl_envs import obstacles, protocol, robot, splits
from tirl_envs.expert import ExpertPolicy, expert_plan
from tirl_envs.tasks import start_keypoints, task_for

PLACE = "TIRL-Place-v0"


@pytest.mark.parametrize("backend", robot.BACKENDS)
def test_the_obstacle_env_passes_the_api_checks_and_reports_its_post(backend):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(PLACE, backend=backend, obstacle=True)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped)
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs["obstacle"], obstacles.observed(obstacles.PARKED_XY))
    assert info["obstacle_touched"] is False and obstacles.observed_post(obs) is None
    obs, info = env.reset(seed=0, options={"obstacle": (0.52, 0.01)})
    np.testing.assert_allclose(obs["obstacle"], [0.52, 0.01, obstacles.POST_TOP], atol=1e-7)
    assert env.unwrapped.obstacle_xy == (0.52, 0.01)
    clone = copy.copy(env)  # rebuilt from the constructor's arguments: with its post
    assert "obstacle" in clone.observation_space.spaces
    clone.close()
    env.close()


def test_bad_obstacle_options_are_refused_before_any_change():
    env = gym.make(PLACE, obstacle=True)
    env.reset(seed=0, options={"obstacle": (0.52, 0.0), "duration": 3.0})
    for bad in ((0.5,), ("a", "b"), (np.nan, 0.0), (9.0, 0.0)):
        with pytest.raises(ValueError, match="obstacle must be the post's"):
            env.reset(options={"obstacle": bad, "duration": 5.0})
    assert env.unwrapped.obstacle_xy == (0.52, 0.0) and env.unwrapped.episode_duration == 3.0
    env.close()
    plain = gym.make(PLACE)
    with pytest.raises(ValueError, match="needs an env made with obstacle=True"):
        plain.reset(options={"obstacle": (0.52, 0.0)})
    assert "obstacle" not in plain.observation_space.spaces
    plain.close()
    with pytest.raises(ValueError, match="obstacle must be True"):
        gym.make(PLACE, obstacle="yes")


def test_the_split_puts_a_post_on_every_route_for_place_only():
    tasks = splits.split_tasks(PLACE, "obstacle", 0, goals_per_bin=2)
    assert tasks == splits.split_tasks(PLACE, "obstacle", 0, goals_per_bin=2)
    assert [t.obstacle for t in tasks] != [
        t.obstacle for t in splits.split_tasks(PLACE, "obstacle", 1, goals_per_bin=2)
    ]
    start = start_keypoints()[-1, :2]
    for t in tasks:
        route = task_for(PLACE).target_xy(t.goal_offset) - start
        along = route / np.linalg.norm(route)
        rel = np.asarray(t.obstacle) - start
        side = abs(rel[0] * along[1] - rel[1] * along[0])
        assert 0.06 - 1e-12 <= rel @ along <= 0.07 + 1e-12 and 0.003 - 1e-12 <= side <= 0.01 + 1e-12
    assert splits.applies(PLACE, "obstacle") and not splits.applies("TIRL-PegHole-v1", "obstacle")
    with pytest.raises(ValueError, match="'obstacle' split is place's only"):
        splits.split_tasks("TIRL-PegHole-v1", "obstacle")


@pytest.mark.parametrize("backend", robot.BACKENDS)
def test_the_demos_route_touches_the_post_and_fails_and_the_expert_goes_around(backend):
    task = splits.split_tasks(PLACE, "obstacle", 0, goals_per_bin=1)[2]
    demos_route, _ = expert_plan(PLACE, task.duration, task.goal_offset, backend=backend)
    blind = protocol.execute(PLACE, task, demos_route, backend=backend)
    assert blind.final_info["obstacle_touched"] and not blind.success
    around = protocol.execute(PLACE, task, policy=ExpertPolicy(PLACE), backend=backend)
    assert not around.final_info["obstacle_touched"] and around.success and around.final_distance < 0.002


def test_clearance_and_push_on_hand_computed_cases():
    post = (0.5, 0.0)
    low, high = obstacles.POST_TOP - 0.01, obstacles.POST_TOP + obstacles.TOP_MARGIN + 0.01
    path = np.array([[0.4, 0.03, low], [0.6, 0.03, low]])  # passes 3 cm beside the axis
    assert obstacles.path_clearance(path, post) == pytest.approx(0.03)
    assert obstacles.path_clearance(np.c_[path[:, :2], [high, high]], post) == np.inf  # above the post
    corner = np.array([[0.4, 0.0, low], [0.5, 0.1, low]])  # the chord's nearest point is its midpoint
    assert obstacles.path_clearance(corner, post, samples=2) == pytest.approx(np.hypot(0.05, 0.05))
    way = obstacles.around_waypoints(np.array([0.4, 0.0, 0.29]), np.array([0.65, 0.0, 0.29]), (0.52, -0.005))
    assert np.all(way[1:-1, 1] > 0)  # the route leans to +y of the post: it passes on that side
    assert obstacles.path_clearance(way, (0.52, -0.005), samples=50) >= obstacles.CLEAR_RADIUS
