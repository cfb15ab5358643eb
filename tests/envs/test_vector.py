"""HybridVecEnv: env 0 in this process, the rest in workers; the same transitions as DummyVecEnv."""

import gc

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from tirl_envs.vector import HybridVecEnv

ENV = "tirl_envs:TIRL-Place-v0"  # the module prefix registers the env in the workers


def _fns(n):
    return [lambda: gym.make(ENV, duration=1.0)] * n  # 5 steps per episode, so auto-resets happen


def _run(venv, steps=12):
    venv.seed(3)
    obs = [venv.reset()]
    rng = np.random.default_rng(0)
    out = []
    for _ in range(steps):
        o, r, d, infos = venv.step(rng.uniform(-0.05, 0.05, (venv.num_envs, 7)).astype(np.float32))
        out.append(
            (
                o,
                r,
                d,
                [{k: v for k, v in i.items() if k != "terminal_observation"} for i in infos],
                [i.get("terminal_observation") for i in infos],
            )
        )
    return obs, out


def _assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _assert_same(x, y)
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        np.testing.assert_array_equal(a, b)
        assert np.asarray(a).dtype == np.asarray(b).dtype
    else:
        assert a == b


@pytest.mark.parametrize("spin_s", [0.0, 0.002])
def test_hybrid_vec_env_steps_as_dummy_vec_env_with_resets_and_seeds(spin_s):
    hybrid = HybridVecEnv(_fns(2), spin_s=spin_s)
    try:
        got = _run(hybrid)
        assert any(d.any() for _, _, d, _, _ in got[1])  # the run crossed an auto-reset
    finally:
        hybrid.close()
    dummy = DummyVecEnv(_fns(2))
    try:
        _assert_same(got, _run(dummy))
    finally:
        dummy.close()


def test_hybrid_vec_env_attributes_follow_the_indices():
    venv = HybridVecEnv(_fns(3))
    try:
        venv.set_attr("tag", "a", indices=[0, 2])
        venv.set_attr("tag", "b", indices=1)
        assert venv.get_attr("tag") == ["a", "b", "a"]
        assert venv.get_attr("tag", indices=[2, 1]) == ["a", "b"]
        assert venv.env_method("get_wrapper_attr", "tag", indices=[1, 0]) == ["b", "a"]
        assert venv.env_is_wrapped(gym.Wrapper) == [False] * 3  # gym.make adds no wrappers (env card)
        with pytest.raises(IndexError, match="out of range"):
            venv.get_attr("tag", indices=[3])
        with pytest.raises(ValueError, match="actions for 3 envs"):
            venv.step(np.zeros((2, 7), np.float32))
        nan = np.zeros((3, 7), np.float32)
        nan[2, 1] = np.nan
        with pytest.raises(ValueError, match=r"finite.*envs \[2\]"):
            venv.step(nan)
        venv.reset()
        venv.step(np.zeros((3, 7), np.float32))  # the workers survived the refused steps
    finally:
        venv.close()
    venv.close()  # twice is harmless


def test_hybrid_vec_env_refuses_bad_env_fns():
    with pytest.raises(ValueError, match="non-empty list of callables"):
        HybridVecEnv([])
    with pytest.raises(ValueError, match="non-empty list of callables"):
        HybridVecEnv([gym.make(ENV)])
    for bad in (-0.001, float("nan"), 2.0, "1ms", True):
        with pytest.raises(ValueError, match=r"spin_s must be a number of seconds in \[0, 1\]"):
            HybridVecEnv(_fns(2), spin_s=bad)


@pytest.mark.parametrize("spin_s", [0.0, 0.002])
def test_hybrid_vec_env_frees_its_workers_when_not_closed(spin_s):
    venv = HybridVecEnv(_fns(2), spin_s=spin_s)
    workers = list(venv.remote.processes)
    assert all(p.is_alive() for p in workers)
    del venv
    gc.collect()
    for p in workers:
        p.join(timeout=10)
    assert not any(p.is_alive() for p in workers)


def test_sac_trains_on_a_hybrid_vec_env():
    from stable_baselines3 import SAC

    venv = HybridVecEnv(_fns(2))
    try:
        model = SAC("MultiInputPolicy", venv, learning_starts=20, batch_size=16, seed=0, device="cpu")
        model.learn(60)
        assert model.num_timesteps >= 60
    finally:
        venv.close()
