"""Trainer tests: hypergradients, time invariance, learning, batching, determinism, checkpoints, bad input."""

import json

import numpy as np
import pytest
import torch

from tirl_envs import demos as demos_mod
from tirl_envs import protocol, robot
from tirl_envs.expert import expert_plan, power_warp
from tirl_envs.tasks import task_for
from tirl_irl import costs, inner, load_cost, save_cost
from tirl_irl.align import align_to
from tirl_irl.data import base_horizon, from_demos, from_trajectories
from tirl_irl.dynamics import KinematicModel
from tirl_irl.fit import fit
from tirl_irl.plan import plan
from tirl_irl.rules import settings_for
from tirl_irl.train import outer_loss, train

ENV = "TIRL-Place-v0"


def kinematic_batch(durations=(1.0, 1.4), offsets=((0, 0), (0.01, 0)), dtype=torch.float64, gammas=None):
    """Demos made with the kinematic model only (no physics): fast and exact."""
    kps, q0, joints = [], [], []
    for i, (d, o) in enumerate(zip(durations, offsets)):
        q, kp = expert_plan(ENV, d, o, None if gammas is None else power_warp(gammas[i]))
        kps.append(kp)
        q0.append(robot.START_Q)
        joints.append(q)
    return from_trajectories(kps, q0, env_id=ENV, dtype=dtype, joints=joints)


def make_cost(name, batch, dtype=torch.float64, **kw):
    torch.manual_seed(0)
    c = costs.make(name, keypoint_dim=batch.keypoint_dim, base_horizon=base_horizon(batch), **kw).to(dtype)
    c.env_id = ENV
    return c


def fd_cost(name, batch):
    """A small float64 cost with non-trivial weights, for finite-difference checks."""
    cost = make_cost(name, batch, n_kernels=4) if "rbf" in name else make_cost(name, batch)
    if "rbf" in name:
        with torch.no_grad():
            cost.weights.copy_(torch.rand_like(cost.weights) * 0.02)
    return cost


@pytest.mark.parametrize("name, steps, lr", [("lambda-rbf", 2, 1e-3), ("lambda-mlp", 2, 0.1)])
def test_hypergradient_matches_finite_differences(name, steps, lr):
    batch = kinematic_batch()
    assert_hypergradient_matches_fd(
        fd_cost(name, batch), KinematicModel(dtype=torch.float64), inner.GradientDescent(steps=steps, lr=lr), batch
    )


def assert_hypergradient_matches_fd(cost, model, solver, batch, *, eps=1e-6, rel=1e-5, abs_=1e-7, n=3):
    """The outer gradient through the inner solver against central finite differences, float64."""
    params = list(cost.parameters())
    # The output bias shifts the cost by a constant, so it has no effect on the plan: its hypergradient is 0.
    grads = [
        torch.zeros_like(p_) if g is None else g
        for p_, g in zip(params, torch.autograd.grad(outer_loss(cost, model, solver, batch), params, allow_unused=True))
    ]
    assert max(float(g.abs().max()) for g in grads) > 0
    rng = np.random.default_rng(0)
    for p_, g in zip(params, grads):
        for _ in range(n):
            idx = tuple(int(rng.integers(s)) for s in p_.shape)
            orig = p_[idx].item()
            vals = []
            for v in (orig + eps, orig - eps):
                with torch.no_grad():
                    p_[idx] = v
                vals.append(outer_loss(cost, model, solver, batch).item())
            with torch.no_grad():
                p_[idx] = orig
            assert g[idx].item() == pytest.approx((vals[0] - vals[1]) / (2 * eps), rel=rel, abs=abs_)


class _AutogradOnly:
    """The kinematic model without ``linearise``: the solvers then differentiate the rollout by autograd."""

    def __init__(self, model):
        self.model, self.keypoint_dim = model, model.keypoint_dim

    def rollout(self, q0, u):
        return self.model.rollout(q0, u)


@pytest.mark.parametrize("name, steps, lr", [("lambda-rbf", 1, 1e-3), ("rbf", 1, 1e-3), ("lambda-mlp", 3, 0.1)])
def test_closed_form_action_gradient_equals_autograd(name, steps, lr):
    """The analytic-Jacobian step (the rollout needs no graph while the actions are constants) gives the same
    loss, hypergradient and plan as differentiating the rollout by autograd."""
    batch = kinematic_batch()
    model, solver = KinematicModel(dtype=torch.float64), inner.GradientDescent(steps=steps, lr=lr)
    cost = fd_cost(name, batch)
    params = [p_ for p_ in cost.parameters()][: (-1 if "mlp" in name else None)]
    fast, slow = (outer_loss(cost, m, solver, batch) for m in (model, _AutogradOnly(model)))
    torch.testing.assert_close(fast, slow, rtol=1e-12, atol=0)
    for a, b in zip(torch.autograd.grad(fast, params), torch.autograd.grad(slow, params)):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    cost.training_info = {"inner_rule": "paper", "inner_steps": steps, "inner_lr": lr}
    goal = task_for(ENV).desired_keypoints((0.01, 0.0))[None]
    p_fast, p_slow = (plan(cost, m, goal=goal, duration=2.0) for m in (model, _AutogradOnly(model)))
    np.testing.assert_allclose(p_fast.joint_positions, p_slow.joint_positions, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", ["rbf", "dtw-rbf", "lambda-rbf", "mlp", "lambda-mlp"])
def test_closed_form_cost_gradients_equal_autograd(name):
    batch = kinematic_batch()
    cost = fd_cost(name, batch)
    phase = cost.phase(batch.horizons, batch.n_steps).double()
    z = batch.keypoints[:, 1:] + torch.randn_like(batch.keypoints[:, 1:]) * 0.5
    args = (phase, z, batch.goals, batch.mask)
    closed = cost.total_grad(*args, create_graph=True)
    auto = costs.Cost.total_grad(cost, *args, create_graph=True)  # the base class's autograd version
    torch.testing.assert_close(closed, auto, rtol=1e-10, atol=1e-14)
    assert not cost.total_grad(*args).requires_grad  # no graph unless asked
    params = [p_ for p_ in cost.parameters()][: (-1 if "mlp" in name else None)]  # the output bias has no effect
    w = torch.randn_like(closed)
    for a, b in zip(torch.autograd.grad((closed * w).sum(), params), torch.autograd.grad((auto * w).sum(), params)):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-14)


def test_closed_form_step_steps_aside_at_a_joint_limit():
    model = KinematicModel(dtype=torch.float64)
    q0 = torch.as_tensor(robot.START_Q)[None].clone()
    q0[0, 0] = float(model.upper[0]) - 1e-3
    u = torch.zeros(1, 3, 7, dtype=torch.float64)
    assert model.linearise(q0, u) is not None
    u[0, :, 0] = 0.01  # joint 1 reaches its upper limit: the clamp zeroes its gradient, so autograd decides
    assert model.linearise(q0, u) is None
    problem = inner.Problem(
        rollout=lambda a: model.rollout(q0, a),
        cost=lambda z: (z**2).sum((1, 2)),
        linearise=lambda a: model.linearise(q0, a),
    )
    assert problem.action_gradient(u, create_graph=False) is None


def test_attach_at_a_joint_limit_equals_the_clamped_rollout():
    """``linearise(at_limits=True)`` linearises at the clamped joints, and ``attach`` then gives the rollout's
    keypoints and its first derivatives, the clamp's zeroed gradient included."""
    model = KinematicModel(dtype=torch.float64)
    q0 = torch.as_tensor(robot.START_Q)[None].clone()
    q0[0, 0] = float(model.upper[0]) - 1e-3
    u = torch.randn(1, 4, 7, dtype=torch.float64) * 0.01
    u[0, :, 0] = 0.01  # joint 1 reaches its upper limit at the first step and stays there
    assert model.linearise(q0, u) is None
    lin = model.linearise(q0, u, at_limits=True)
    z_roll = model.rollout(q0, u)[0]
    assert torch.equal(lin[0], z_roll)
    u = u.requires_grad_(True)
    w = torch.randn_like(z_roll)
    (g_attach,) = torch.autograd.grad((model.attach(q0, u, lin) * w).sum(), u)
    (g_roll,) = torch.autograd.grad((model.rollout(q0, u)[0] * w).sum(), u)
    torch.testing.assert_close(g_attach, g_roll, rtol=1e-10, atol=1e-12)
    assert torch.all(g_attach[0, :, 0] == 0)  # joint 1 is clamped at every state after the first action


def test_higher_sgd_path_equals_fast_path():
    batch = kinematic_batch()
    model = KinematicModel(dtype=torch.float64)
    cost = make_cost("lambda-mlp", batch)
    params = list(cost.parameters())[:-1]  # all but the output bias, which does not move the plan
    fast = torch.autograd.grad(outer_loss(cost, model, inner.GradientDescent(steps=3, lr=0.1), batch), params)
    slow = torch.autograd.grad(
        outer_loss(cost, model, inner.TorchOptimInner(torch.optim.SGD, steps=3, lr=0.1), batch), params
    )
    for a, b in zip(fast, slow):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    # and Adam through higher gives a different hypergradient, which matches finite differences too
    adam = inner.make("adam", steps=3, lr=0.01)
    g_adam = torch.autograd.grad(outer_loss(cost, model, adam, batch), params)
    assert any(not torch.allclose(a, b) for a, b in zip(g_adam, fast))
    assert_hypergradient_matches_fd(cost, model, adam, batch, rel=1e-4)


def test_batched_loss_and_gradients_equal_per_demo_loop():
    batch = kinematic_batch(durations=(1.0, 1.6, 2.2), offsets=((0, 0), (0.01, 0), (0, -0.01)))
    model = KinematicModel(dtype=torch.float64)
    cost = make_cost("lambda-rbf", batch)
    with torch.no_grad():
        cost.weights.copy_(torch.rand_like(cost.weights) * 0.02)
    solver = inner.GradientDescent(steps=2, lr=1e-3)
    loss = outer_loss(cost, model, solver, batch)
    g_batch = torch.autograd.grad(loss, [cost.weights])[0]
    losses = [outer_loss(cost, model, solver, batch.select([i])) for i in range(len(batch))]
    g_loop = sum(torch.autograd.grad(l_, [cost.weights])[0] for l_ in losses) / len(batch)
    assert loss.item() == pytest.approx(float(sum(losses).detach()) / len(batch), rel=1e-12)
    torch.testing.assert_close(g_batch, g_loop, rtol=1e-10, atol=1e-14)


def _resample(z, n):
    """Linear resampling of a (T+1, D) trajectory over phase to n+1 points."""
    src = np.linspace(0, 1, len(z))
    dst = np.linspace(0, 1, n + 1)
    return np.stack([np.interp(dst, src, z[:, d]) for d in range(z.shape[1])], axis=1)


def test_lambda_rbf_is_time_invariant_and_rbf_is_not():
    _, kp = expert_plan(ENV, 3.0, (0, 0))
    z15 = kp.reshape(16, -1) * 100
    g = torch.as_tensor(z15[-1])[None]
    # weights that change over time (light early, heavy late), as a learned cost's do
    rng = np.random.default_rng(0)
    w = torch.as_tensor(np.linspace(0, 1, 10)[:, None] ** 3 * rng.uniform(0.5, 1.5, (1, 6)))
    values = {}
    for name in ("lambda-rbf", "rbf"):
        c = costs.make(name, keypoint_dim=6, base_horizon=20.0).double()
        with torch.no_grad():
            c.weights.copy_(w)
        for n in (15, 30):
            z = torch.as_tensor(_resample(z15, n))[None]
            ph = c.phase(torch.tensor([n]), n).double()
            values[name, n] = c.total(ph, z[:, 1:], g, torch.ones(1, n, dtype=torch.float64)).item()
    assert values["lambda-rbf", 30] == pytest.approx(values["lambda-rbf", 15], rel=0.03)
    assert abs(values["rbf", 30] / values["rbf", 15] - 1) > 0.15


def test_training_lowers_train_and_heldout_loss():
    train_demos = demos_mod.collect(ENV, "b", seed=0)
    held = demos_mod.collect(ENV, "b", seed=1)
    cost, hist = fit("lambda-rbf", train_demos, settings_for("lambda-rbf", epochs=60), heldout=held)
    assert hist.train_loss[-1] < 0.5 * hist.train_loss[0]
    assert hist.heldout_loss[-1] < 0.5 * hist.heldout_loss[0]
    assert cost.training_info["epochs"] == 60 and cost.env_id == ENV


def test_training_is_deterministic():
    batch = kinematic_batch(dtype=torch.float32)
    a, _ = fit("lambda-mlp", batch, settings_for("lambda-mlp", epochs=15), seed=3)
    b, _ = fit("lambda-mlp", batch, settings_for("lambda-mlp", epochs=15), seed=3)
    c, _ = fit("lambda-mlp", batch, settings_for("lambda-mlp", epochs=15), seed=4)
    for (k, x), (_, y), (_, z) in zip(a.state_dict().items(), b.state_dict().items(), c.state_dict().items()):
        assert torch.equal(x, y), k
    assert any(not torch.equal(x, z) for x, z in zip(a.state_dict().values(), c.state_dict().values()))


def test_rotated_selection_returns_the_parameters_of_the_lowest_validation_loss():
    from tirl_envs.envs.base import MAX_GOAL_OFFSET
    from tirl_irl import rules
    from tirl_irl.rotations import rotation_angles, with_base_rotations
    from tirl_irl.train import evaluate_loss

    batch = kinematic_batch(dtype=torch.float32)
    cost, hist = fit("lambda-mlp", batch, settings_for("lambda-mlp", epochs=40, select_epoch="rotated"), seed=1)
    sel = cost.training_info["selection"]
    assert cost.training_info["select_epoch"] == "rotated" and hist.validation_epochs == [10, 20, 30, 40]
    best = int(np.argmin(hist.validation_loss))
    assert sel["epochs_trained"] == hist.selected_epochs == hist.validation_epochs[best]
    assert sel["rotated_loss"] == min(hist.validation_loss) and len(sel["angles_rad"]) == 4
    # the returned cost scores exactly the recorded loss on the rotated copies...
    val = with_base_rotations(batch, [a for a in rotation_angles(batch, MAX_GOAL_OFFSET) if a != 0.0])
    solver = rules.solver_for(cost.training_info)
    assert evaluate_loss(cost, KinematicModel(dtype=torch.float32), solver, val) == pytest.approx(sel["rotated_loss"])
    # ...and equals training for just that many epochs
    short, _ = fit(
        "lambda-mlp", batch, settings_for("lambda-mlp", epochs=sel["epochs_trained"], select_epoch="last"), seed=1
    )
    for x, y in zip(cost.state_dict().values(), short.state_dict().values()):
        assert torch.equal(x, y)


def test_select_best_keeps_an_early_epoch_when_the_validation_loss_rises():
    from tirl_irl.train import evaluate_loss

    train_batch, val = kinematic_batch(), kinematic_batch(durations=(3.0, 1.0), offsets=((0, 0), (0, 0)))
    solver, model = inner.GradientDescent(steps=1, lr=1e-2), KinematicModel()
    runs = {}
    for epochs, select in ((30, True), (3, False)):
        cost = make_cost("lambda-rbf", train_batch)
        hist = train(
            cost,
            model,
            solver,
            train_batch,
            epochs=epochs,
            outer_lr=0.1,
            validation=val,
            select_best=select,
            eval_every=3,
        )
        runs[epochs] = cost, hist
    cost, hist = runs[30]
    assert hist.selected_epochs == 3 and max(hist.validation_loss) > hist.validation_loss[0]  # it did rise
    assert evaluate_loss(cost, model, solver, val) == pytest.approx(hist.validation_loss[0], rel=1e-12)
    for x, y in zip(cost.state_dict().values(), runs[3][0].state_dict().values()):
        assert torch.equal(x, y)


def test_stop_after_ends_the_run_with_the_parameters_the_full_run_returns():
    """The stopping rule: no new lowest validation loss for ``stop_after`` epochs ends the run; the returned
    parameters are the full run's (its low came first), the stop is recorded, and a rerun is bit-identical."""
    train_batch, val = kinematic_batch(), kinematic_batch(durations=(3.0, 1.0), offsets=((0, 0), (0, 0)))
    solver, model = inner.GradientDescent(steps=1, lr=1e-2), KinematicModel()
    runs = []
    for stop in (None, 6, 6):
        cost = make_cost("lambda-rbf", train_batch)
        kw = dict(epochs=30, outer_lr=0.1, validation=val, select_best=True, eval_every=3, stop_after=stop)
        runs.append((cost, train(cost, model, solver, train_batch, **kw)))
    (full, h_full), (stopped, h_stop), (again, h_again) = runs
    assert h_full.stopped_epochs is None and len(h_full.train_loss) == 30
    assert h_stop.selected_epochs == h_full.selected_epochs == 3 and h_stop.stopped_epochs == 9
    assert len(h_stop.train_loss) == 9 and h_stop.to_dict() == h_again.to_dict()
    for x, y, z in zip(full.state_dict().values(), stopped.state_dict().values(), again.state_dict().values()):
        assert torch.equal(x, y) and torch.equal(y, z)
    with pytest.raises(ValueError, match="stop_after needs select_best"):
        train(make_cost("lambda-rbf", train_batch), model, solver, train_batch, epochs=3, stop_after=2)


def test_the_stopping_rule_is_recorded_in_the_checkpoint(tmp_path):
    from tirl_irl.fit import stop_after

    batch = kinematic_batch(dtype=torch.float32)
    cost, hist = fit("lambda-mlp", batch, settings_for("lambda-mlp", epochs=60), seed=1)
    save_cost(cost, tmp_path / "c.safetensors")
    sel = load_cost(tmp_path / "c.safetensors").training_info["selection"]
    assert sel["stop_after"] == stop_after(60) == 20 and stop_after(9000) == 3000
    assert sel["epochs_run"] == (hist.stopped_epochs or 60) == len(hist.train_loss)
    assert sel["epochs_trained"] == hist.selected_epochs <= sel["epochs_run"]


def test_epoch_selection_defaults_and_bad_input():
    batch = kinematic_batch(dtype=torch.float32)
    assert (
        fit("lambda-mlp", batch, settings_for("lambda-mlp", epochs=2))[0].training_info["select_epoch"] == "rotated"
    )  # gn/tuned MLP
    assert (
        fit("lambda-mlp", batch, settings_for("lambda-mlp", "paper", epochs=2))[0].training_info["select_epoch"]
        == "last"
    )
    assert fit("lambda-rbf", batch, settings_for("lambda-rbf", epochs=2))[0].training_info["select_epoch"] == "last"
    with pytest.raises(ValueError, match="known: last, rotated"):
        fit("lambda-mlp", batch, settings_for("lambda-mlp", epochs=2, select_epoch="best"))
    cost = make_cost("lambda-rbf", kinematic_batch())
    with pytest.raises(ValueError, match="validation batch"):
        train(
            cost,
            KinematicModel(),
            inner.GradientDescent(steps=1, lr=1e-3),
            kinematic_batch(),
            epochs=3,
            select_best=True,
        )


def test_end_to_end_lambda_rbf_at_heldout_duration_reaches_goal():
    train_demos = demos_mod.collect(ENV, "c", seed=0)  # durations ~3 s and ~5 s only
    cost, _ = fit("lambda-rbf", train_demos, settings_for("lambda-rbf", epochs=1000))  # 1000 of the tuned 9000
    task = protocol.Task(4.0, (0.004, -0.003), 0.5)  # 4 s was never demonstrated
    p = plan(cost, goal=task_for(ENV).desired_keypoints(task.goal_offset)[None], duration=task.duration)
    res = protocol.execute(ENV, task, p.joint_positions[0])
    assert res.success, f"final distance {100 * res.final_distance:.2f} cm"


def test_dtw_alignment_maps_every_demo_to_the_reference_length():
    batch = kinematic_batch(durations=(1.0, 2.0, 1.4), offsets=((0, 0),) * 3, gammas=(1.0, 0.8, 1.2))
    ref = 1
    al = align_to(batch, ref)
    assert al.horizons.tolist() == [10, 10, 10]
    torch.testing.assert_close(al.goals, batch.goals)  # endpoints kept
    # aligned demos are closer to the reference than unaligned resampling by index would be
    assert torch.allclose(al.keypoints[ref], batch.keypoints[ref, :11])
    cost, _ = fit("dtw-rbf", batch, settings_for("dtw-rbf", epochs=5))
    assert cost.base_horizon == 10.0 and cost.training_info["dtw_reference_index"] == 1
    cv, _ = fit("dtw-rbf", batch, settings_for("dtw-rbf", epochs=8, dtw_reference="cv"))
    assert 0 <= cv.training_info["dtw_reference_index"] < 3 and cv.reference == "cv"


def test_checkpoint_roundtrip_and_corruption(tmp_path):
    batch = kinematic_batch(dtype=torch.float32)
    for name in costs.COST_NAMES:
        cost, _ = fit(name, batch, settings_for(name, epochs=3))
        d = tmp_path / name
        save_cost(cost, d)
        back = load_cost(d)
        assert type(back) is type(cost) and back.base_horizon == cost.base_horizon and back.env_id == ENV
        for x, y in zip(cost.state_dict().values(), back.state_dict().values()):
            assert torch.equal(x, y)
        assert back.training_info["epochs"] == 3
    d = tmp_path / "lambda-rbf"
    with pytest.raises(ValueError, match="trained on"):
        load_cost(d, env_id="TIRL-PegHole-v1")
    blob = (d / "weights.safetensors").read_bytes()
    (d / "weights.safetensors").write_bytes(blob[:-8] + b"\x00" * 8)
    with pytest.raises(ValueError, match="hash"):
        load_cost(d)
    (d / "cost.json").write_text("{not json")
    with pytest.raises(ValueError, match="corrupt metadata"):
        load_cost(d)
    with pytest.raises(ValueError, match="not a tirl cost checkpoint"):
        load_cost(tmp_path / "nowhere")
    meta = json.loads((tmp_path / "rbf" / "cost.json").read_text())
    meta["cost"] = "lambda-mlp"  # weights of one cost under another's name
    (tmp_path / "rbf" / "cost.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="does not match"):
        load_cost(tmp_path / "rbf")


def test_planner_is_batched_and_matches_single_task_plans():
    batch = kinematic_batch(dtype=torch.float32)
    cost, _ = fit("lambda-rbf", batch, settings_for("lambda-rbf", epochs=5))
    task = task_for(ENV)
    goals = np.stack([task.desired_keypoints((0, 0)), task.desired_keypoints((0.02, 0.01))])
    both = plan(cost, goal=goals, duration=3.0)
    assert both.joint_positions.shape == (2, 16, 7) and both.keypoints.shape == (2, 16, 2, 3)
    one = plan(cost, goal=goals[1], duration=3.0)
    np.testing.assert_allclose(one.joint_positions[0], both.joint_positions[1], atol=1e-6)
    np.testing.assert_allclose(both.joint_positions[:, 0], np.broadcast_to(robot.START_Q, (2, 7)), atol=1e-6)


# --- bad input ---------------------------------------------------------------------------------------
def test_bad_demos_are_refused():
    _, kp = expert_plan(ENV, 1.0, (0, 0))
    nan = kp.copy()
    nan[2, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        from_trajectories([kp, nan], [robot.START_Q] * 2)
    with pytest.raises(ValueError, match="length 0"):
        from_trajectories([kp[:1]], [robot.START_Q])
    with pytest.raises(ValueError, match="mismatched keypoint sizes"):
        from_trajectories([kp.reshape(len(kp), -1), kp.reshape(len(kp), -1)[:, :3]], [robot.START_Q] * 2)
    with pytest.raises(ValueError, match="no demos"):
        from_demos([])


def test_unknown_cost_name_lists_known():
    with pytest.raises(ValueError, match="known costs: rbf, dtw-rbf, lambda-rbf, mlp, lambda-mlp"):
        costs.make("gp", keypoint_dim=6, base_horizon=10.0)


def test_feature_scale_is_a_recorded_hyperparameter_and_only_for_the_mlp_costs(tmp_path):
    batch = kinematic_batch(dtype=torch.float32)
    tuned, _ = fit("lambda-mlp", batch, settings_for("lambda-mlp", epochs=2, select_epoch="last"))
    assert tuned.training_info["feature_scale"] == tuned.feature_scale == 3e-4  # gn/tuned's choice
    paper, _ = fit("lambda-mlp", batch, settings_for("lambda-mlp", "paper", epochs=2))
    assert paper.training_info["feature_scale"] == paper.feature_scale == 1e-3  # the paper profile keeps 1e-3
    chosen, _ = fit("mlp", batch, settings_for("mlp", epochs=2, feature_scale=5e-4, select_epoch="last"))
    assert chosen.training_info["feature_scale"] == chosen.feature_scale == 5e-4
    save_cost(chosen, tmp_path / "c")
    assert load_cost(tmp_path / "c").feature_scale == 5e-4
    with pytest.raises(ValueError, match="MLP costs only"):
        fit("lambda-rbf", batch, settings_for("lambda-rbf", epochs=2, feature_scale=1e-3))
    for bad in (0, -1e-4, float("inf"), "1e-3", False):
        with pytest.raises(ValueError, match="feature_scale must be a positive finite number"):
            fit("mlp", batch, settings_for("mlp", epochs=2, feature_scale=bad))


def test_a_checkpoint_of_tirl_0x_is_refused_with_a_hint(tmp_path):
    cost, _ = fit("lambda-mlp", kinematic_batch(dtype=torch.float32), settings_for("lambda-mlp", epochs=1))
    save_cost(cost, tmp_path / "c")
    meta_path = tmp_path / "c" / "cost.json"
    meta = json.loads(meta_path.read_text())
    assert meta["format_version"] == 2
    meta["format_version"] = 1
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="written by tirl 0.x.*retrain it"):
        load_cost(tmp_path / "c")


@pytest.mark.parametrize("name", ["mlp", "lambda-mlp"])
def test_feature_scale_scales_the_squared_errors_and_keeps_the_closed_form_gradient(name):
    batch = kinematic_batch()
    small, big = (make_cost(name, batch, feature_scale=s) for s in (2e-4, 1e-3))
    small.load_state_dict(big.state_dict())
    phase = small.phase(batch.horizons, batch.n_steps).double()
    z = batch.keypoints[:, 1:] + torch.randn_like(batch.keypoints[:, 1:]) * 0.5
    goal = batch.goals
    d = batch.keypoint_dim
    torch.testing.assert_close(small.features(phase, z, goal)[..., :d], 0.2 * big.features(phase, z, goal)[..., :d])
    args = (phase, z, goal, batch.mask)
    torch.testing.assert_close(small.total_grad(*args), costs.Cost.total_grad(small, *args), rtol=1e-10, atol=1e-14)
    assert not torch.allclose(small.total(*args), big.total(*args))


def test_cost_from_another_env_is_refused():
    batch = kinematic_batch(dtype=torch.float32)
    cost, _ = fit("rbf", batch, settings_for("rbf", epochs=2))
    from tirl_irl.evaluate import evaluate

    with pytest.raises(ValueError, match="trained on 'TIRL-Place-v0'"):
        evaluate(cost, "TIRL-PegHole-v1", protocol.test_tasks("TIRL-PegHole-v1", goals_per_bin=1))
    other = from_trajectories([expert_plan("TIRL-PegHole-v1", 1.0)[1]], [robot.START_Q], env_id="TIRL-PegHole-v1")
    with pytest.raises(ValueError, match="belongs to"):
        train(cost, KinematicModel(), inner.GradientDescent(), other, epochs=1)
    wrong_dim = costs.make("rbf", keypoint_dim=3, base_horizon=10.0)
    with pytest.raises(ValueError, match="keypoint size"):
        train(wrong_dim, KinematicModel(), inner.GradientDescent(), batch, epochs=1)


def test_bad_inner_settings():
    with pytest.raises(ValueError, match="inner steps"):
        inner.GradientDescent(steps=0)
    with pytest.raises(ValueError, match="unknown inner optimiser"):
        inner.make("lbfgs-magic", steps=1, lr=0.1)


def test_only_time_invariant_costs_scale_their_inner_step_by_lambda():
    horizons = torch.tensor([10, 20, 40])
    for name in costs.COST_NAMES:
        c = costs.make(name, keypoint_dim=6, base_horizon=20.0)
        expected = [2.0, 1.0, 0.5] if c.uses_lambda else [1.0, 1.0, 1.0]
        assert c.step_scale(horizons).tolist() == expected, name


def test_checkpoint_loader_refuses_foreign_weights_bad_training_and_nan(tmp_path):
    import hashlib

    from safetensors.torch import save as st_save

    batch = kinematic_batch(dtype=torch.float32)
    cost, _ = fit("lambda-rbf", batch, settings_for("lambda-rbf", epochs=2))
    d = tmp_path / "c"

    def tamper(blob=None, **meta_changes):
        save_cost(cost, d)
        meta = json.loads((d / "cost.json").read_text())
        if blob is not None:
            (d / "weights.safetensors").write_bytes(blob)
            meta["weights_sha256"] = hashlib.sha256(blob).hexdigest()  # a consistent-looking forgery
        meta.update(meta_changes)
        (d / "cost.json").write_text(json.dumps(meta))

    tamper(blob=b"\x08\x00\x00\x00\x00\x00\x00\x00not-a-safetensors-file")
    with pytest.raises(ValueError, match="not a readable safetensors file"):
        load_cost(d)
    tamper(training=[1])
    with pytest.raises(ValueError, match="'training' must be an object"):
        load_cost(d)
    tamper(training={**cost.training_info, "inner_rule": "magic"})
    with pytest.raises(ValueError, match="unknown inner rule 'magic'"):
        load_cost(d)
    nan = {k: torch.full_like(v, float("nan")) for k, v in cost.state_dict().items()}
    tamper(blob=st_save(nan))
    with pytest.raises(ValueError, match="contain NaN or inf"):
        load_cost(d)
    save_cost(cost, d)
    assert load_cost(d).training_info == cost.training_info  # an untampered checkpoint still loads


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_outer_adam_is_bitwise_torch_adam(dtype):
    """tirl_irl.adam.Adam runs torch.optim.Adam's CPU update exactly: same parameters after 60 steps with
    learning-rate decay and a parameter that sometimes has no gradient (skipped, its step not counted)."""
    from tirl_irl.adam import Adam

    g = torch.Generator().manual_seed(0)
    init = [torch.randn(5, 3, generator=g, dtype=dtype), torch.randn(7, generator=g, dtype=dtype)]
    ours = [torch.nn.Parameter(x.clone()) for x in init]
    ref = [torch.nn.Parameter(x.clone()) for x in init]
    opt, opt_ref = Adam(ours, lr=1e-2), torch.optim.Adam(ref, lr=1e-2)
    for step in range(60):
        grads = [torch.randn(x.shape, generator=g, dtype=dtype) for x in init]
        for ps, o in ((ours, opt), (ref, opt_ref)):
            o.zero_grad(set_to_none=True)
            for i, (p, gr) in enumerate(zip(ps, grads)):
                if not (i == 1 and step % 3 == 0):
                    p.grad = gr.clone()
            o.step()
            o.param_groups[0]["lr"] *= 0.99
    for a, b in zip(ours, ref):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="lr must be > 0"):
        Adam(ours, lr=0.0)


def test_base_rotations_are_exact_for_the_kinematic_model_and_span_the_goal_range():
    from tirl_envs.envs.base import MAX_GOAL_OFFSET
    from tirl_irl.rotations import rotate_about_base, rotation_angles, with_base_rotations

    batch = kinematic_batch()
    model = KinematicModel(dtype=torch.float64)
    angles = rotation_angles(batch, MAX_GOAL_OFFSET)
    assert len(angles) == 5 and angles[2] == 0 and angles[0] == -angles[-1]
    turned = rotate_about_base(batch, angles[-1])
    # the rotated joints' keypoints are the rotated keypoints (a wrong sense of rotation would miss by cm)
    torch.testing.assert_close(model.keypoints(turned.joints), turned.keypoints, atol=1e-9, rtol=0)
    torch.testing.assert_close(model.keypoints(batch.joints), batch.keypoints, atol=1e-9, rtol=0)
    moved = (turned.goals - batch.goals).reshape(len(batch), -1, 3)[..., :2].norm(dim=-1).mean() / 100
    assert float(moved) == pytest.approx(MAX_GOAL_OFFSET, rel=0.05)  # the chord of the arc, a little shorter
    both = with_base_rotations(batch, angles)
    n = len(batch)
    assert len(both) == 5 * n and torch.equal(both.keypoints[2 * n : 3 * n], batch.keypoints)  # angle 0: the demos


def test_fit_with_progress_prints_epochs_loss_and_time_left(capsys):
    from tirl_envs import demos
    from tirl_irl.fit import fit
    from tirl_irl.rules import settings_for

    fit("lambda-rbf", demos.collect("TIRL-Place-v0", "b", 0)[:2], settings_for("lambda-rbf", epochs=30), progress=True)
    err = capsys.readouterr().err
    last = err.strip().split("\r")[-1]  # the line left standing
    assert "train lambda-rbf" in last and "30/30" in last and "loss=" in last and "<" in last
