"""Perturbations: each changes the physics as its card says, is deterministic by seed, and bad specs are refused."""

import gymnasium as gym
import numpy as np
import pytest

import tirl_envs  # noqa: F401
from tirl_envs import perturbations as P
from tirl_envs.expert import expert_plan
from tirl_envs.rollout import PlanFollower, run_episode
from tirl_envs.wrappers import Perturbed

BACKENDS = ("pybullet", "mujoco")


def _run(env, perturbations, seed=0, duration=4.0):
    plan, _ = expert_plan(env.spec.id, duration, (0.0, 0.0), backend=env.unwrapped.backend)
    follower = PlanFollower(plan, env.unwrapped.max_delta, backend=env.unwrapped.backend)
    options = {"duration": duration, "goal_offset": (0.0, 0.0), "perturbations": perturbations}
    return run_episode(env, follower, seed=seed, options=options)


@pytest.fixture(scope="module", params=BACKENDS)
def env(request):
    e = gym.make("TIRL-Place-v0", backend=request.param)
    yield e
    e.close()


def test_no_perturbation_is_the_plain_env_bit_for_bit(env):
    plain, empty = _run(env, None), _run(env, [])
    np.testing.assert_array_equal(plain.keypoints, empty.keypoints)
    np.testing.assert_array_equal(plain.phases, np.arange(21) / 20)


def test_a_goal_shift_moves_the_goal_and_its_fixture_at_its_step_deterministically(env):
    obs, _ = env.reset(seed=3, options={"perturbations": ["goal-shift"]})
    drawn = env.unwrapped.perturbations
    step, change = drawn["goal-shift"]["step"], np.array(drawn["goal-shift"]["offset_change_m"])
    assert 6 <= step <= 12 and 0.01 <= np.linalg.norm(change) <= 0.03  # 30-60% of 20 steps; 1-3 cm
    before = obs["desired_goal"].copy()
    for t in range(step + 1):
        obs, *_ = env.step(np.zeros(7))
        if t < step - 1:
            np.testing.assert_array_equal(obs["desired_goal"], before)
    moved = (obs["desired_goal"] - before).reshape(-1, 3)
    np.testing.assert_allclose(moved[:, :2], np.broadcast_to(change, moved[:, :2].shape), atol=1e-6)
    np.testing.assert_allclose(env.unwrapped.episode_goal_offset, change, atol=1e-12)
    env.reset(seed=3, options={"perturbations": ["goal-shift"]})
    assert env.unwrapped.perturbations == drawn
    env.reset(seed=4, options={"perturbations": ["goal-shift"]})
    assert env.unwrapped.perturbations != drawn


@pytest.mark.parametrize("new, horizon", [(2.0, 14), (6.0, 26)])
def test_a_speed_change_keeps_the_phase_continuous_and_ends_at_the_new_time(env, new, horizon):
    traj = _run(env, [P.SpeedChange(at=0.4, duration=new)])
    assert len(traj.actions) == horizon and env.unwrapped.end_time == pytest.approx(horizon / 5.0)
    steps = np.diff(traj.phases)
    assert traj.phases[0] == 0.0 and traj.phases[-1] == pytest.approx(1.0)
    np.testing.assert_allclose(steps[:8], 0.05)  # 4 s pace before the change at step 8
    np.testing.assert_allclose(steps[8:], 0.6 / (horizon - 8))  # the remaining 60% at the new pace
    assert traj.final_info["horizon"] == horizon


def test_noise_and_latency_change_the_motion_deterministically(env):
    plain = _run(env, None)
    noisy, noisy_again, other = _run(env, ["noise"], seed=1), _run(env, ["noise"], seed=1), _run(env, ["noise"], seed=2)
    np.testing.assert_array_equal(noisy.joint_positions, noisy_again.joint_positions)
    assert np.abs(noisy.joint_positions - plain.joint_positions).max() > 0.005
    assert np.abs(noisy.joint_positions - other.joint_positions).max() > 0.005
    late = _run(env, ["latency"])
    np.testing.assert_allclose(late.joint_positions[1], plain.joint_positions[0], atol=1e-3)  # step 1: no move yet
    np.testing.assert_allclose(late.joint_positions[2], plain.joint_positions[1], atol=2e-3)  # then a step behind


def test_a_push_moves_the_held_object_and_mass_friction_scales_it_then_resets(env):
    plain = _run(env, None)
    pushed = _run(env, [P.Push(force=8.0, at=0.5)])
    step = 10
    assert np.abs(pushed.keypoints[step + 1] - plain.keypoints[step + 1]).max() > 1e-4  # displaced, springing back
    assert pushed.final_info["grasp_intact"]  # 8 N: the compliant grasp springs back
    dropped = _run(env, [P.Push(force=40.0, at=0.5)])
    assert not dropped.final_info["grasp_intact"]
    env.reset(seed=0, options={"perturbations": ["mass-friction"]})
    scale = env.unwrapped.perturbations["mass-friction"]["mass_scale"]
    backend = env.unwrapped._backend
    assert 0.5 <= scale <= 2.0
    assert _held_mass(backend) == pytest.approx(0.1 * scale)
    env.reset(seed=0)
    assert _held_mass(backend) == pytest.approx(0.1)


def _held_mass(backend) -> float:
    if hasattr(backend, "held_id"):
        import pybullet as p

        return p.getDynamicsInfo(backend.held_id, -1, physicsClientId=backend._client)[0]
    return float(backend.model.body_mass[backend._held_body])


def test_the_wrapper_perturbs_every_reset_unless_the_options_say_otherwise():
    env = Perturbed(gym.make("TIRL-PegHole-v1"), ["latency", P.ActuationNoise(std=0.02)])
    env.reset(seed=0)
    assert env.unwrapped.perturbations == {"noise": {"std_rad": 0.02}, "latency": {"steps": 1}}
    env.reset(seed=0, options={"perturbations": None})
    assert env.unwrapped.perturbations == {}
    env.close()


@pytest.mark.parametrize(
    "spec, match",
    [
        ("wind", "unknown perturbation 'wind'; known: goal-shift, push"),
        (["noise", P.ActuationNoise(std=0.1)], "at most one perturbation of each kind"),
        ([3], "a perturbation must be one of"),
    ],
)
def test_bad_perturbation_specs_are_refused_at_reset_leaving_the_env_as_it_was(spec, match):
    env = gym.make("TIRL-Place-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.reset(options={"perturbations": spec, "duration": 2.0})
    assert env.unwrapped.episode_duration == 4.0
    env.close()


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: P.GoalShift(distance=(0.03, 0.01)), r"GoalShift.distance must lie in \[0, 0.08\] with low <= high"),
        (lambda: P.SpeedChange(duration=20.0), r"SpeedChange.duration must lie in \[1, 10\]"),
        (lambda: P.MassFriction(mass=(0.1, 2.0)), r"MassFriction.mass must lie in \[0.5, 2\]"),
        (lambda: P.Push(on="head"), "Push.on must be 'object' or 'effector'"),
        (lambda: P.Latency(steps=0), r"Latency.steps must be a whole number in \[1, 10\]"),
        (lambda: P.ActuationNoise(std="big"), "ActuationNoise.std must be a number"),
    ],
)
def test_bad_perturbation_parameters_are_refused_naming_the_field(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_one_of_draws_one_perturbation_or_none_per_reset_by_seed():
    env = Perturbed(gym.make("TIRL-Place-v0"), ["noise", "latency"], one_of=True)

    def draws():
        return [tuple(env.reset(seed=s) and env.unwrapped.perturbations) for s in range(12)]

    drawn = draws()
    assert set(drawn) == {("noise",), ("latency",), ()}
    assert drawn == draws()
    env.close()


def test_a_set_or_dict_of_perturbations_is_refused_since_its_order_is_not_fixed():
    from tirl_envs.perturbations import parse

    for bad in ({"goal-shift", "push"}, frozenset({"push"}), {"push": 1}):
        with pytest.raises(ValueError, match="list or tuple of them"):
            parse(bad)
    with gym.make("TIRL-Place-v0") as env:
        with pytest.raises(ValueError, match="got a set"):
            env.reset(seed=0, options={"perturbations": {"goal-shift", "push", "mass-friction"}})
        env.reset(seed=0, options={"perturbations": ["goal-shift", "push", "mass-friction"]})


def test_the_phase_ends_at_exactly_one_after_a_speed_change():
    from tirl_envs.perturbations import SpeedChange

    with gym.make("TIRL-Place-v0", duration=1.9) as env:
        env.reset(seed=0, options={"perturbations": [SpeedChange(at=0.05, duration=2.0)]})
        done, info = False, {}
        while not done:
            _, _, terminated, truncated, info = env.step(np.zeros(7))
            done = terminated or truncated
    assert info["phase"] == 1.0


def test_a_goal_shift_near_the_workspace_edge_stays_inside_it():
    from tirl_envs.envs.base import MAX_GOAL_OFFSET, shifted_goal
    from tirl_envs.perturbations import GoalShift

    np.testing.assert_allclose(shifted_goal(np.array([0.05, 0.0]), np.array([0.05, 0.0])), [0.08, 0.0])
    np.testing.assert_allclose(shifted_goal(np.array([0.06, 0.0]), np.array([0.0, 0.08])), [0.048, 0.064])
    np.testing.assert_array_equal(shifted_goal(np.array([0.01, 0.0]), np.array([0.02, 0.0])), [0.03, 0.0])
    with gym.make("TIRL-Place-v0") as env:
        for seed in range(8):  # a legal task near the edge, with the default goal shift, for several draws
            env.reset(seed=seed, options={"goal_offset": (0.0, -0.079), "perturbations": [GoalShift()]})
            for _ in range(env.unwrapped.horizon):
                env.step(np.zeros(7))
            assert np.linalg.norm(env.unwrapped.episode_goal_offset) <= MAX_GOAL_OFFSET + 1e-12
