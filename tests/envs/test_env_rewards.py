"""The envs' reward types: each step reward equals compute_reward exactly, single and batched (HER's call)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import tirl_envs
from tirl_envs.envs.base import REWARD_TYPES
from tirl_envs.expert import expert_plan
from tirl_envs.rollout import PlanFollower


def _episode(env_id: str, reward_type: str, policy: str):
    """(achieved, desired, infos, rewards) of one 2 s episode: the expert's plan, or a drop (random)."""
    env = gym.make(env_id, duration=2.0, reward_type=reward_type)
    try:
        obs, info = env.reset(seed=0)
        follow = PlanFollower(expert_plan(env_id, 2.0)[0], env.unwrapped.max_delta)
        rng = np.random.default_rng(0)
        ach, des, infos, rews = [], [], [], []
        done = False
        while not done:
            a = follow(obs) if policy == "expert" else rng.uniform(-0.4, 0.4, 7)
            obs, r, term, trunc, info = env.step(a)
            done = term or trunc
            ach.append(obs["achieved_goal"])
            des.append(obs["desired_goal"])
            infos.append(info)
            rews.append(r)
        return env.unwrapped, np.array(ach), np.array(des), infos, np.array(rews)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", sorted(tirl_envs.ENVS))
@pytest.mark.parametrize("reward_type", REWARD_TYPES)
def test_step_reward_equals_compute_reward_single_and_batched(env_id, reward_type):
    for policy in ("expert", "random"):
        env, ach, des, infos, rews = _episode(env_id, reward_type, policy)
        single = [float(env.compute_reward(a, d, i)) for a, d, i in zip(ach, des, infos)]
        assert single == rews.tolist()
        assert env.compute_reward(ach, des, np.array(infos, dtype=object)).tolist() == rews.tolist()  # as HER
        assert env.compute_reward(ach, des, infos).tolist() == rews.tolist()
        # relabelled goals (HER's "future" strategy): the final achieved goal as the desired one
        relabelled = env.compute_reward(ach, np.repeat(ach[-1:], len(ach), 0), infos)
        assert relabelled.shape == (len(ach),)
        if reward_type == "sparse":
            assert set(np.unique(rews)) <= {-1.0, 0.0}
            if policy == "expert":
                assert rews[-1] == 0.0 and infos[-1]["is_success"]
                assert relabelled[-1] == 0.0  # the last state reaches its own achieved goal
            else:
                assert rews[-1] == -1.0
        if reward_type == "dense-grasp" and policy == "expert":
            assert rews[-1] == pytest.approx(-infos[-1]["distance"] + 1.0, abs=1e-6)


def test_a_lost_grasp_is_penalised_and_never_a_success():
    env = gym.make("TIRL-Place-v0", reward_type="dense-grasp").unwrapped
    a = np.zeros((2, 6))
    d = np.zeros((2, 6))
    infos = [{"grasp_intact": True}, {"grasp_intact": False}]
    assert env.compute_reward(a, d, infos).tolist() == [1.0, -1.0]  # at the goal: held, or dropped there
    sparse = gym.make("TIRL-PegHole-v1", reward_type="sparse").unwrapped
    task = sparse.task
    goal = task.desired_keypoints((0.0, 0.0)).ravel()
    assert sparse.compute_reward(goal, goal, {"grasp_intact": True}) == 0.0
    assert sparse.compute_reward(goal, goal, {"grasp_intact": False}) == -1.0
    env.close()
    sparse.close()


def test_goal_test_matches_the_task_success_on_the_true_goal():
    for env_id in sorted(tirl_envs.ENVS):
        _, ach, des, infos, _ = _episode(env_id, "dense", "expert")
        got = tirl_envs.tasks.task_for(env_id).goal_reached(ach, des)
        want = np.array([i["is_success"] for i in infos])
        assert got.tolist() == want.tolist() and want[-1]


def test_bad_reward_type_and_missing_info_are_refused():
    with pytest.raises(ValueError, match="reward_type must be one of"):
        gym.make("TIRL-Place-v0", reward_type="shaped")
    env = gym.make("TIRL-Place-v0", reward_type="sparse").unwrapped
    with pytest.raises(ValueError, match="needs info\\['grasp_intact'\\]"):
        env.compute_reward(np.zeros(6), np.zeros(6), None)
    assert gym.make("TIRL-Place-v0").unwrapped.compute_reward(np.zeros(6), np.ones(6), None) < 0  # dense: no info
    env.close()


@pytest.mark.parametrize("env_id", sorted(tirl_envs.ENVS))
def test_staged_reward_pays_each_stage_of_the_expert_more_and_a_naive_mover_less(env_id):
    from tirl_envs.naive import NAIVE_MOVERS, naive_plan

    _, _, _, infos, expert = _episode(env_id, "staged", "expert")
    assert np.all(np.diff(expert) > -1e-3) and expert[-1] == pytest.approx(2.0, abs=0.01) and infos[-1]["is_success"]
    env = gym.make(env_id, duration=2.0, reward_type="staged")
    try:
        for mover in NAIVE_MOVERS:
            obs, _ = env.reset(seed=0)
            follow = PlanFollower(naive_plan(env_id, mover, 2.0), env.unwrapped.max_delta)
            rews = [env.step(follow(obs))[1] for _ in range(env.unwrapped.horizon)]
            assert sum(rews) < 0.8 * expert.sum() and rews[-1] < 1.0, mover  # no success bonus
    finally:
        env.close()


def test_staged_reward_opens_the_descent_only_above_the_target_and_pays_nothing_without_the_grasp():
    env = gym.make("TIRL-Place-v0", reward_type="staged").unwrapped
    task = env.task
    goal = task.desired_keypoints((0.0, 0.0))
    above = goal + np.array([0.0, 0.0, task.approach_height])
    low_behind_wall = goal + np.array([-0.06, 0.0, 0.05])  # closer to the goal than `above`, but not over it
    kp = np.stack([above, low_behind_wall, goal]).reshape(3, -1)
    held = [{"grasp_intact": True}] * 3
    r = env.compute_reward(kp, np.repeat(goal.reshape(1, -1), 3, 0), held)
    assert r[1] < 0.5 <= r[0] < 1.0 and r[2] == pytest.approx(2.0)
    assert env.compute_reward(kp, np.repeat(goal.reshape(1, -1), 3, 0), [{"grasp_intact": False}] * 3).tolist() == [
        0.0,
        0.0,
        0.0,
    ]
    env.close()
