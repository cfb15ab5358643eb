"""EPIC: the potential form of a learned reward is the task reward it shapes (distance 0), the raw form is not."""

import gymnasium as gym
import numpy as np
import pytest

from tirl_envs import demos
from tirl_irl.epic import canonical, epic_distance
from tirl_irl.fit import fit
from tirl_irl.rewards import CostRewardFn, potential_scale_from_demos
from tirl_irl.rules import settings_for

ENV = "TIRL-Place-v0"
D = 6  # keypoint numbers: a state is (achieved (6), desired (6), phase)


@pytest.fixture(scope="module")
def setting():
    train = demos.collect(ENV, "c", 0)
    cost, _ = fit("lambda-rbf", train[:6], settings_for("lambda-rbf", epochs=50))
    rng = np.random.default_rng(0)
    states = []
    for d in train:  # the demos' states, each also with a goal moved a few cm
        obs = demos.observations(d)
        for k in range(len(d.actions) + 1):
            g = obs["desired_goal"][k] + np.tile(np.r_[rng.normal(0, 0.02, 2), 0.0], 2)
            states.append(np.r_[obs["achieved_goal"][k], g, obs["observation"][k, -1]])
    return cost, train, np.asarray(states, dtype=np.float64)


def test_the_potential_form_is_the_task_reward_up_to_shaping_and_the_raw_form_is_another(setting):
    cost, train, states = setting
    env = gym.make(ENV)
    fn = CostRewardFn(cost, mode="potential", gamma=0.99, potential_scale=potential_scale_from_demos(cost, train))

    def task(s, a, s_next):
        return env.unwrapped.compute_reward(s_next[:, :D], s_next[:, D : 2 * D], None)

    def c(x):
        return fn.costs(x[:, :D], x[:, D : 2 * D], x[:, -1])

    def potential(s, a, s_next):
        return fn.shaped(task(s, a, s_next), c(s), c(s_next), np.zeros(len(s), dtype=bool))

    def raw(s, a, s_next):
        return -c(s_next)

    rng = np.random.default_rng(1)
    i = rng.integers(len(states), size=200)
    s, s_next = states[i], states[np.minimum(i + 1, len(states) - 1)]
    a, samples = np.zeros((200, 7)), states[rng.integers(len(states), size=64)]
    args = (s, a, s_next, samples, np.zeros((64, 7)), 0.99)
    assert epic_distance(potential, task, *args) < 1e-6
    assert epic_distance(raw, task, *args) > 0.05
    noise = lambda s, a, s_next: rng.normal(size=len(s))  # noqa: E731
    assert epic_distance(noise, task, *args) > 0.5
    env.close()


def test_canonicalisation_removes_a_shaping_term_exactly():
    rng = np.random.default_rng(0)
    states, a = rng.normal(size=(50, 3)), np.zeros((50, 1))
    phi = lambda x: np.sin(x).sum(-1)  # noqa: E731
    base = lambda s, a, t: t[:, 0] ** 2  # noqa: E731
    shaped = lambda s, a, t: base(s, a, t) + 0.9 * phi(t) - phi(s)  # noqa: E731
    s, t = states[:30], states[20:]
    got = canonical(shaped, s, a[:30], t, states, a, 0.9) - canonical(base, s, a[:30], t, states, a, 0.9)
    np.testing.assert_allclose(got, 0.0, atol=1e-12)
