"""The behaviour-cloning baseline (tirl_irl.bc): tiny configs, determinism, the protocol, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

pytest.importorskip("torchrl")

from tirl_envs import demos, protocol  # noqa: E402
from tirl_irl.bc import dataset, features, fit_bc, heldout_error  # noqa: E402
from tirl_irl.evaluate import execute_policies  # noqa: E402

ENV = "TIRL-Place-v0"
TINY = {"hidden": 16, "layers": 1, "epochs": 30, "lr": 1e-2, "weight_decay": 0.0}


@pytest.fixture(scope="module")
def train():
    return demos.collect(ENV, "b", 0)


def _weights(policy):
    return [p.detach().clone() for p in policy.net.parameters()]


def test_same_seed_same_weights_and_training_lowers_the_loss(train):
    a, b = fit_bc(train, settings=TINY, seed=3), fit_bc(train, settings=TINY, seed=3)
    assert all(torch.equal(x, y) for x, y in zip(_weights(a), _weights(b)))
    c = fit_bc(train, settings=TINY, seed=4)
    assert not all(torch.equal(x, y) for x, y in zip(_weights(a), _weights(c)))
    assert len(a.train_loss) == TINY["epochs"] and a.train_loss[-1] < 0.5 * a.train_loss[0]


def test_targets_are_phase_velocities_and_the_duration_sets_the_speed(train):
    x, y = dataset(train)
    assert len(x) == len(y) == sum(d.horizon for d in train)
    d = train[0]
    assert np.allclose(y[: d.horizon], d.horizon * d.actions, atol=1e-6)
    policy = fit_bc(train, settings=TINY, seed=0)
    obs = {"observation": np.zeros(21, dtype=np.float32), "desired_goal": np.zeros(6, dtype=np.float32)}
    obs["observation"][:7] = train[0].joint_positions[0]
    fast, slow = policy.for_duration(2.0)(obs), policy.for_duration(4.0)(obs)  # 10 and 20 steps at 5 Hz
    assert np.allclose(fast, 2 * slow) and np.abs(fast).max() > 0
    assert features(obs).shape == (7 + 6 + 6 + 1,)


def test_heldout_error_is_tracked_and_matches_a_direct_evaluation(train):
    policy = fit_bc(train[:3], settings=TINY, seed=0, heldout=train[3:], eval_every=10)
    assert [e for e, _ in policy.heldout_error] == [10, 20, 30]
    assert policy.heldout_error[-1][1] == pytest.approx(heldout_error(policy, train[3:]))


def test_bc_is_evaluated_by_the_protocol(train):
    policy = fit_bc(train, settings=TINY, seed=0)
    tasks = protocol.test_tasks(ENV, 0, durations=(2.0, 4.0), bins_cm=(1.0,), goals_per_bin=1)
    results = execute_policies(ENV, tasks, policy.for_duration)
    assert [len(r.keypoints) for r in results] == [11, 21]
    assert all(np.isfinite(r.final_distance) and np.isfinite(r.speed_error) for r in results)
    assert all(np.isnan(r.planned_distance) for r in results)  # a policy has no plan


def test_bad_input_is_refused_before_training(train):
    with pytest.raises(ValueError, match="non-empty list"):
        fit_bc([])
    other = dataclasses.replace(train[0], env_id="TIRL-PegHole-v1")
    with pytest.raises(ValueError, match="one env at one control rate"):
        fit_bc([train[0], other])
    with pytest.raises(ValueError, match="unknown BC settings"):
        fit_bc(train, settings={"width": 3})
    with pytest.raises(ValueError, match="whole number"):
        fit_bc(train, settings={"epochs": 0})
    with pytest.raises(ValueError, match="lr must be > 0"):
        fit_bc(train, settings={"lr": -1.0})
