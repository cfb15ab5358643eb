"""Grey-box calibration: the chain's mismatch parameters fitted from a few rollouts, and the models that use it."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from tirl_envs import demos, kinematics, robot, splits
from tirl_irl import calibration as C
from tirl_irl.dynamics import KinematicModel

ENV = "TIRL-Place-v0"
TRUTH = C.Calibration(
    np.radians([1.0, -0.8, 1.2, 0.6, -1.1, 0.9, -0.7]), np.array([0, 0.004, 0, -0.003, 0, 0.002, 0.0]), 0.1
)


def _synthetic(n: int, seed: int):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        cmd = robot.START_Q + np.cumsum(rng.normal(0, 0.04, size=(16, 7)), axis=0)
        cmd[0] = robot.START_Q
        read = C.lagged(cmd, TRUTH.lag_s, 5.0)
        out.append(C.Rollout(cmd, read, TRUTH.keypoints(read)))
    return out


def test_lead_and_lag_invert_each_other():
    plan = robot.START_Q + np.cumsum(np.random.default_rng(0).normal(0, 0.05, (9, 7)), axis=0)
    np.testing.assert_allclose(C.lagged(C.commands_for(plan, TRUTH, 5.0), TRUTH.lag_s, 5.0), plan, atol=1e-12)
    np.testing.assert_array_equal(C.lagged(plan, 0.0, 5.0), plan)


def test_a_few_rollouts_predict_the_arms_keypoints_where_the_known_chain_cannot():
    fitted = C.fit_calibration(_synthetic(2, 0), 5.0)
    assert fitted.lag_s == pytest.approx(TRUTH.lag_s, abs=1e-3)
    new = np.concatenate([r.readings for r in _synthetic(3, 1)])  # configurations it never saw
    seen = TRUTH.keypoints(new)
    known_err = np.abs(kinematics.keypoints_np(new) - seen).max()
    fitted_err = np.abs(fitted.keypoints(new) - seen).max()
    assert known_err > 0.005 and fitted_err < 0.1 * known_err
    with pytest.raises(ValueError, match="at least one rollout"):
        C.fit_calibration([], 5.0)


def test_the_calibrated_model_is_the_calibrations_chain_and_zero_is_the_known_model():
    q = torch.as_tensor(robot.START_Q[None] + 0.1, dtype=torch.float64)
    model = KinematicModel(dtype=torch.float64, calibration=TRUTH)
    np.testing.assert_allclose(model.keypoints(q).numpy()[0] / 100, TRUTH.keypoints(q.numpy())[0].ravel(), atol=1e-12)
    z, jac = model.linearise_joints(q)
    auto = torch.autograd.functional.jacobian(lambda x: model.keypoints(x), q)[0, :, 0]
    np.testing.assert_allclose(jac[0].numpy(), auto.numpy(), atol=1e-9)
    plain, zero = KinematicModel(dtype=torch.float64), KinematicModel(dtype=torch.float64, calibration=C.Calibration())
    assert torch.equal(plain.keypoints(q), zero.keypoints(q))


def test_calibrating_on_one_replayed_demo_puts_a_plan_on_a_mismatched_arms_goal():
    from tirl_envs import protocol
    from tirl_envs.expert import expert_plan

    train = demos.collect(ENV, "c", 0)[:1]
    task = splits.split_tasks(ENV, "model-mismatch", 0, goals_per_bin=1)[7]
    env = gym.make(ENV)
    try:
        env.reset(seed=7, options={"perturbations": task.perturbations})
        truth = C.Calibration.from_perturbations(env.unwrapped.perturbations)
        fitted = C.fit_calibration([C.replay(env, train[0], 7, task.perturbations)], env.unwrapped.control_hz)
        results = {}
        for name, cal in (("known", None), ("fitted", fitted), ("true", truth)):  # the expert's IK through each
            off = np.zeros(7) if cal is None else cal.joint_offset
            plan, _ = expert_plan(
                ENV,
                task.duration,
                task.goal_offset,
                joint_offset=off,
                link_change=None if cal is None else cal.link_change,
            )
            commands = plan if cal is None else C.commands_for(plan, cal, 5.0)
            results[name] = protocol.execute(ENV, task, commands, env=env, seed=7).final_distance
    finally:
        env.close()
    assert results["fitted"] < 0.25 * results["known"] and results["fitted"] < 2 * results["true"] + 0.001


def test_the_residual_model_corrects_the_chain_near_its_rollouts_and_plans_like_any_model():
    from tirl_irl.residual_model import fit_residual_model

    rollouts = _synthetic(3, 0)
    model = fit_residual_model(rollouts, 5.0, dtype=torch.float64)
    assert model.lag_s == pytest.approx(TRUTH.lag_s, abs=1e-3)
    near = np.concatenate([r.readings for r in _synthetic(2, 1)])
    seen = TRUTH.keypoints(near).reshape(len(near), -1)
    pred = model.keypoints(torch.as_tensor(near)).numpy() / 100
    known = kinematics.keypoints_np(near).reshape(len(near), -1)
    assert np.abs(pred - seen).max() < 0.5 * np.abs(known - seen).max()
    q = torch.as_tensor(near[:2])
    z, jac = model.linearise_joints(q)
    auto = torch.autograd.functional.jacobian(lambda x: model.keypoints(x).sum(0), q).permute(1, 0, 2)
    np.testing.assert_allclose(jac.numpy(), auto.numpy(), atol=1e-9)
    kp, jac_m = model.keypoints_and_jacobian_m(q)
    np.testing.assert_allclose(kp.reshape(2, -1).numpy(), z.numpy() / 100, atol=1e-12)


def test_the_trainer_takes_a_calibrated_model_as_it_is():
    from dataclasses import replace

    from tirl_irl.fit import prepare
    from tirl_irl.rules import settings_for

    train = demos.collect(ENV, "c", 0)[:4]
    runs = {}
    for name, cal in (("known", None), ("calibrated", TRUTH)):
        run = prepare("lambda-rbf", train, settings_for("lambda-rbf", epochs=3), seed=0)
        run = replace(run, model=KinematicModel(dtype=run.model.dtype, calibration=cal))
        runs[name] = run.run()[1].train_loss
    assert all(np.isfinite(runs["calibrated"])) and runs["calibrated"] != runs["known"]


def test_the_replanner_plans_through_the_model_it_is_given():
    from tirl_irl.closed_loop import Replanner
    from tirl_irl.fit import fit
    from tirl_irl.plan import plan
    from tirl_irl.rules import settings_for

    cost, _ = fit("lambda-rbf", demos.collect(ENV, "c", 0)[:4], settings_for("lambda-rbf", epochs=3))
    model = KinematicModel(dtype=next(cost.parameters()).dtype, calibration=TRUTH)
    env = gym.make(ENV, duration=3.0)
    obs, info = env.reset(seed=0)
    policy = Replanner(cost, model=model)
    policy.begin(env, obs, info)
    expected = plan(cost, model, goal=obs["desired_goal"][None], duration=3.0).joint_positions[0]
    np.testing.assert_array_equal(policy._joints, expected)
    known = plan(cost, goal=obs["desired_goal"][None], duration=3.0).joint_positions[0]
    assert np.abs(expected - known).max() > 1e-3
    env.close()
