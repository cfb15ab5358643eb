"""The GAIL comparison reward (tirl_irl.gail): discriminator, reward wrapper, SB3."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

pytest.importorskip("torchrl")

from tirl_envs import demos  # noqa: E402
from tirl_irl.gail import Discriminator, GAILReward  # noqa: E402

ENV = "TIRL-Place-v0"


@pytest.fixture(scope="module")
def train():
    return demos.collect(ENV, "b", 0)


def _expert_batch(d):
    T = d.horizon
    obs = {k: v[:-1] for k, v in demos.observations(d).items()}
    return obs, d.actions, np.full(T, T), np.full(T, d.duration)


def test_discriminator_learns_to_tell_the_demos_from_other_actions_deterministically(train):
    obs, acts, hs, ds = _expert_batch(train[0])
    other = np.random.default_rng(0).uniform(-0.1, 0.1, acts.shape)
    a, b = Discriminator(train, seed=1), Discriminator(train, seed=1)
    for disc in (a, b):
        for _ in range(10):
            disc.update(obs, other, hs, ds, steps=10)
    assert all(torch.equal(x, y) for x, y in zip(a.net.parameters(), b.net.parameters()))
    assert a.losses[-1] < a.losses[0]
    assert a.reward(obs, acts, hs, ds).mean() > 2 * a.reward(obs, other, hs, ds).mean()


def test_gail_reward_runs_through_sb3_and_keeps_the_env_reward(train, tmp_path):
    from tirl_bench.rl import RLPreset, train_agent

    p = RLPreset(
        name="t",
        timesteps=300,
        costs=(),
        eval_durations=(2.0,),
        eval_goals=1,
        eval_every=150,
        curve_goals=1,
        gail_every=100,
        gail_steps=2,
    )
    out = train_agent(p, "gail", 0, tmp_path)
    assert out["reward"] == "gail" and np.isfinite(out["eval"]["2.0"]["final_distance_cm"])
    assert [c["steps"] for c in out["learning_curve"]] == [0, 150, 300]  # the curve starts before training
    disc = Discriminator(train, seed=0)
    env = GAILReward(gym.make(ENV, duration=2.0), disc)
    env.reset(seed=0)
    _, r, _, _, info = env.step(np.zeros(7))
    assert r > 0 and "original_env_rew" in info and info["original_env_rew"] < 0
    env.close()
    with pytest.raises(ValueError, match="needs algo='sac'"):
        RLPreset(name="t", algo="ppo").validate()
