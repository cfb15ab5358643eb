"""Inner update rules: the Gauss-Newton step, its hypergradient, its reference pose, and rule bookkeeping."""

import dataclasses

import numpy as np
import pytest
import torch

from tests.irl.test_irl import ENV, assert_hypergradient_matches_fd, fd_cost, kinematic_batch, make_cost
from tirl_envs import protocol, robot
from tirl_envs.tasks import task_for
from tirl_irl import inner, load_cost, rules, save_cost
from tirl_irl.dynamics import KinematicModel
from tirl_irl.evaluate import evaluate
from tirl_irl.fit import fit
from tirl_irl.plan import optimise, plan
from tirl_irl.rules import settings_for


def _gn(batch, steps=1, lr=8.0, line_search=False):
    return inner.GaussNewton(
        rules.damped_pinv(rules.reference_pose(batch), 1e-3), steps=steps, lr=lr, line_search=line_search
    )


def _uniform_lambda_rbf():
    """A float64 batch, model and lambda-RBF cost with every weight 0.01: a plain quadratic pull to the goal."""
    batch = kinematic_batch()
    cost = make_cost("lambda-rbf", batch)
    with torch.no_grad():
        cost.weights.fill_(0.01)
    return batch, KinematicModel(dtype=torch.float64), cost


@pytest.mark.parametrize("name, steps", [("lambda-rbf", 1), ("lambda-rbf", 2), ("lambda-mlp", 2)])
def test_gauss_newton_hypergradient_matches_finite_differences(name, steps):
    batch = kinematic_batch()
    assert_hypergradient_matches_fd(
        fd_cost(name, batch),
        KinematicModel(dtype=torch.float64),
        _gn(batch, steps=steps, lr=2.0 if "rbf" in name else 0.5),
        batch,
    )


def test_gauss_newton_step_moves_the_keypoints_towards_the_goal_where_the_gradient_step_does_not():
    batch, model, cost = _uniform_lambda_rbf()
    q0 = model.start(1)
    z0 = model.keypoints(q0)[0]
    goal = z0 + torch.tensor([1.0, 0.0, 0.0] * 2, dtype=torch.float64)  # the held object 1 cm forward
    T = 20
    cosines = {}
    for rule, solver in (("gn", _gn(batch)), ("paper", inner.GradientDescent(steps=1, lr=1e-3))):
        z, _, _ = optimise(
            cost,
            model,
            solver,
            q0,
            goal[None],
            torch.tensor([T]),
            torch.ones(1, T, dtype=torch.float64),
            create_graph=False,
        )
        move = z[0, -1] - z0
        cosines[rule] = float(move @ (goal - z0) / (move.norm() * (goal - z0).norm()))
    assert cosines["gn"] > 0.99
    assert cosines["paper"] < 0.9  # the gradient step also lifts/drops the object (J^T is ill-conditioned)


def test_line_search_never_raises_the_inner_objective():
    batch = kinematic_batch()
    model = KinematicModel(dtype=torch.float64)
    cost = make_cost("lambda-mlp", batch)
    big = _gn(batch, steps=3, lr=50.0, line_search=True)
    T = batch.n_steps
    phase = cost.phase(batch.horizons, T).double()
    value = lambda u: cost.total(phase, model.rollout(batch.q0, u)[0][:, 1:], batch.goals, batch.mask)
    u0 = torch.zeros(len(batch), T, 7, dtype=torch.float64)
    prev = value(u0)
    for k in range(1, 4):
        z, _, u = optimise(
            cost,
            model,
            inner.GaussNewton(big.pinv, steps=k, lr=50.0, line_search=True),
            batch.q0,
            batch.goals,
            batch.horizons,
            batch.mask,
            create_graph=False,
        )
        now = value(u).detach()
        assert torch.all(now <= prev + 1e-12)
        prev = now


class _Counting:
    """The kinematic model, counting rollouts that carry a graph; ``attach=False`` hides ``attach``."""

    def __init__(self, *, attach: bool):
        self.model = KinematicModel(dtype=torch.float64)
        self.keypoint_dim, self.joints, self.linearise = (
            self.model.keypoint_dim,
            self.model.joints,
            self.model.linearise,
        )
        self.graph_rollouts = 0
        if attach:
            self.attach = self.model.attach

    def rollout(self, q0, u):
        self.graph_rollouts += int(u.requires_grad and torch.is_grad_enabled())
        return self.model.rollout(q0, u)


# λ-MLP at lr 0.5: every full step accepted; the uniform λ-RBF at lr 20: both trajectories halve their later
# steps, and the first step's full trial reaches a joint limit (linearised at the clamped joints, attached too)
@pytest.mark.parametrize("name, lr", [("lambda-mlp", 0.5), ("uniform-lambda-rbf", 20.0)])
def test_line_search_training_attaches_to_accepted_trials_and_equals_rolling_out_again(name, lr):
    from tirl_irl.train import outer_loss

    batch = kinematic_batch()
    cost = fd_cost(name, batch) if name == "lambda-mlp" else _uniform_lambda_rbf()[2]
    solver = _gn(batch, steps=3, lr=lr, line_search=True)
    params = list(cost.parameters())
    out = {}
    for attach in (True, False):
        model = _Counting(attach=attach)
        loss = outer_loss(cost, model, solver, batch)
        out[attach] = (loss.detach(), torch.autograd.grad(loss, params, allow_unused=True), model.graph_rollouts)
    assert torch.equal(out[True][0], out[False][0])  # the attached keypoints are the trials' own
    for a, b in zip(out[True][1], out[False][1]):
        if a is not None or b is not None:
            torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    assert out[False][2] == 3  # steps 2 and 3 and the final rollout
    assert out[True][2] == 0  # every step and the final rollout attached to an accepted trial
    assert_hypergradient_matches_fd(cost, KinematicModel(dtype=torch.float64), solver, batch)


def test_batched_line_search_equals_each_trajectory_alone():
    # at lr 200 every step overshoots this quadratic cost, and the two trajectories halve theirs a different
    # number of times (1/16 and 1/32 in the second step): the per-row bookkeeping is exercised
    batch, model, cost = _uniform_lambda_rbf()
    solver = _gn(batch, steps=3, lr=200.0, line_search=True)
    solve = lambda b: optimise(cost, model, solver, b.q0, b.goals, b.horizons, b.mask, create_graph=False)
    z, q, u = solve(batch)
    for i in range(len(batch)):
        zi, qi, ui = solve(batch.select([i]))
        T = int(batch.horizons[i])
        torch.testing.assert_close(u[i, :T], ui[0, :T], rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(z[i, : T + 1], zi[0, : T + 1], rtol=1e-12, atol=1e-12)


def test_planning_from_the_cached_start_pose_equals_planning_from_the_same_pose_given():
    batch = kinematic_batch(dtype=torch.float32)
    cost, _ = fit("lambda-mlp", batch, settings_for("lambda-mlp", epochs=3))
    goals = task_for(ENV).desired_keypoints((0.02, -0.01))[None].repeat(2, 0)
    a = plan(cost, goal=goals, duration=2.0)  # the shared linearisation of the start pose
    b = plan(cost, goal=goals, duration=2.0, q0=robot.arm("pybullet").start_q)  # computed for this call
    np.testing.assert_array_equal(a.joint_positions, b.joint_positions)
    np.testing.assert_array_equal(a.keypoints, b.keypoints)


def test_gn_plans_without_autograd_and_the_same_as_with_it(monkeypatch):
    import tirl_irl.plan as plan_mod

    batch = kinematic_batch(dtype=torch.float32)
    cost, _ = fit("lambda-mlp", batch, settings_for("lambda-mlp", epochs=3))
    goals = task_for(ENV).desired_keypoints((0.02, -0.01))[None].repeat(2, 0)
    solver = rules.solver_for(cost.training_info)
    assert isinstance(plan_mod._grad_mode(cost, solver), torch.inference_mode)
    a = plan(cost, goal=goals, duration=2.0)
    monkeypatch.setattr(plan_mod, "_grad_mode", lambda cost, solver: torch.enable_grad())
    b = plan(cost, goal=goals, duration=2.0)
    for k in ("joint_positions", "keypoints", "actions"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    # the paper's step may need autograd (a joint limit), and so does a cost without a closed-form gradient
    paper = rules.solver_for({**cost.training_info, "inner_rule": "paper"})
    assert not isinstance(plan_mod._grad_mode(cost, paper), torch.inference_mode)

    class AutogradOnly(type(cost)):
        total_grad = plan_mod.Cost.total_grad

    assert not isinstance(plan_mod._grad_mode(AutogradOnly.__new__(AutogradOnly), solver), torch.inference_mode)


def test_caches_filled_while_planning_without_autograd_still_train():
    import tirl_irl.plan as plan_mod
    from tirl_envs import kinematics

    batch = kinematic_batch(dtype=torch.float32)
    cost, _ = fit("lambda-rbf", batch, settings_for("lambda-rbf", epochs=2))
    goals = task_for(ENV).desired_keypoints((0.0, 0.0))[None]
    for cache in (
        kinematics._chain_parameters,
        plan_mod._start_pose_linearisation,
        rules._damped_pinv,
    ):
        cache.cache_clear()
    with torch.inference_mode():  # even inside a caller's own inference mode
        plan(cost, goal=goals, duration=2.0)
    fit(
        "lambda-rbf", batch, settings_for("lambda-rbf", epochs=2)
    )  # autograd through the FK with the caches the plan filled
    plan(cost, goal=goals, duration=2.0, inner="paper", force_inner=True)


def test_a_start_made_for_other_demos_is_refused():
    from tirl_irl.plan import held_start
    from tirl_irl.train import outer_loss

    batch = kinematic_batch()
    model = KinematicModel(dtype=torch.float64)
    cost = make_cost("lambda-rbf", batch)
    wrong = held_start(model, batch.q0, batch.n_steps + 1)
    with pytest.raises(ValueError, match="held_start"):
        outer_loss(cost, model, _gn(batch), batch, start=wrong)


def test_reference_pose_comes_from_the_training_demos_only(tmp_path):
    batch = kinematic_batch(durations=(1.0, 1.6), offsets=((0, 0), (0.01, 0)), dtype=torch.float32)
    mids = [batch.joints[i, int(h) // 2].numpy() for i, h in enumerate(batch.horizons)]
    np.testing.assert_allclose(rules.reference_pose(batch).numpy(), np.mean(mids, axis=0), atol=1e-6)
    cost, _ = fit("lambda-rbf", batch, settings_for("lambda-rbf", epochs=5))
    assert cost.training_info["inner_rule"] == "gn"
    np.testing.assert_allclose(cost.training_info["reference_q"], np.mean(mids, axis=0), atol=1e-6)
    save_cost(cost, tmp_path / "a")
    before = {p.name: p.read_bytes() for p in (tmp_path / "a").iterdir()}
    # planning and evaluating on two different task sets changes nothing in the trained cost
    for tasks in (
        protocol.test_tasks(ENV, 0, durations=(2.0,), bins_cm=(1.0,), goals_per_bin=1),
        protocol.test_tasks(ENV, 5, durations=(6.0,), bins_cm=(5.0,), goals_per_bin=1),
    ):
        evaluate(cost, ENV, tasks)
        save_cost(cost, tmp_path / "a")
        assert {p.name: p.read_bytes() for p in (tmp_path / "a").iterdir()} == before
    # and the checkpoint plans exactly as the trained cost does
    goal = task_for(ENV).desired_keypoints((0.01, 0.0))[None]
    np.testing.assert_array_equal(
        plan(cost, goal=goal, duration=3.0).joint_positions,
        plan(load_cost(tmp_path / "a"), goal=goal, duration=3.0).joint_positions,
    )


def test_rule_names_and_mismatched_rules_are_refused():
    batch = kinematic_batch(dtype=torch.float32)
    with pytest.raises(ValueError, match="unknown inner rule 'newton'; known: gn, paper"):
        fit("lambda-rbf", batch, settings_for("lambda-rbf", "newton", epochs=1))
    with pytest.raises(ValueError, match="inner_optimizer applies to the paper rule only"):
        fit("lambda-rbf", batch, settings_for("lambda-rbf", "gn", inner_optimizer="adam", epochs=1))
    gn, _ = fit("lambda-rbf", batch, settings_for("lambda-rbf", epochs=2))
    paper, _ = fit("lambda-rbf", batch, settings_for("lambda-rbf", "paper", epochs=2))
    assert paper.training_info["inner_rule"] == "paper" and paper.training_info["profile"] == "paper"
    assert paper.training_info["inner_lr"] == 1e-3 and "reference_q" not in paper.training_info
    goal = task_for(ENV).desired_keypoints((0, 0))[None]
    with pytest.raises(ValueError, match="trained with the 'gn' inner rule; planning it with 'paper' is refused"):
        plan(gn, goal=goal, inner="paper")
    forced = plan(gn, goal=goal, inner="paper", force_inner=True)
    assert not np.allclose(forced.joint_positions, plan(gn, goal=goal).joint_positions)
    with pytest.raises(ValueError, match="reference_q"):  # a paper-trained cost has no reference pose
        plan(paper, goal=goal, inner="gn", force_inner=True)
    with pytest.raises(ValueError, match="unknown settings profile"):
        rules.settings_for("rbf", "gn", "fast")


def test_settings_differ_by_rule_and_profile_and_are_recorded():
    batch = kinematic_batch(dtype=torch.float32)
    assert rules.settings_for("lambda-rbf", "gn") != rules.settings_for("lambda-rbf", "paper")
    cost, _ = fit("lambda-mlp", batch, settings_for("lambda-mlp", "gn", "paper", epochs=2))
    info = cost.training_info
    assert info["profile"] == "paper" and info["outer_lr"] == 1e-3 and info["inner_rule"] == "gn"
    assert len(info["reference_q"]) == robot.N_JOINTS


def test_lr_decay_schedule_reaches_its_fraction_and_changes_training():
    from tirl_irl.train import train

    batch = kinematic_batch(dtype=torch.float32)
    seen = []
    from tirl_irl.adam import Adam  # the trainer's outer optimiser

    real = Adam.step

    def spy(self, *a, **k):
        seen.append(self.param_groups[0]["lr"])
        return real(self, *a, **k)

    Adam.step = spy
    try:
        decayed = make_cost("lambda-rbf", batch, dtype=torch.float32)
        train(decayed, KinematicModel(), _gn(batch), batch, epochs=10, outer_lr=1e-3, lr_decay=0.1)
    finally:
        Adam.step = real
    assert seen[0] == pytest.approx(1e-3) and seen[-1] == pytest.approx(1e-3 * 0.1**0.9, rel=1e-6)
    flat = make_cost("lambda-rbf", batch, dtype=torch.float32)
    train(flat, KinematicModel(), _gn(batch), batch, epochs=10, outer_lr=1e-3)
    assert not torch.equal(flat.weights, decayed.weights)
    with pytest.raises(ValueError, match=r"lr_decay must be in \(0, 1\]"):
        train(flat, KinematicModel(), _gn(batch), batch, epochs=1, lr_decay=2.0)


def test_train_settings_refuse_fields_that_do_not_apply_and_bad_values_by_name():
    from tirl_irl.settings import TrainSettings

    s = rules.settings_for("lambda-mlp")
    assert isinstance(s, TrainSettings) and s.feature_scale == 3e-4 and s.line_search is True
    assert TrainSettings.from_dict({**s.to_dict(), "reference_q": [0.0] * 7}) == s  # facts of a run are ignored
    with pytest.raises(ValueError, match="feature_scale applies to the MLP costs only"):
        rules.settings_for("lambda-rbf", feature_scale=1e-3)
    with pytest.raises(ValueError, match="damping applies to the gn rule only"):
        rules.settings_for("lambda-rbf", "paper", damping=1e-3)
    with pytest.raises(ValueError, match="dtw_reference applies to dtw-rbf only"):
        rules.settings_for("rbf", dtw_reference="cv")
    with pytest.raises(ValueError, match="unknown training settings \\['mlp_init'\\]"):
        s.replace(mlp_init="attractor")
    for bad in (0, -3, 2.5, True, "10"):
        with pytest.raises(ValueError, match="epochs must be a whole number >= 1"):
            rules.settings_for("rbf", epochs=bad)
    with pytest.raises(ValueError, match="lr_decay must be in \\(0, 1\\]"):
        rules.settings_for("rbf", lr_decay=1.5)
    with pytest.raises(ValueError, match="unknown inner_optimizer 'lbfgs'"):
        rules.settings_for("rbf", "paper", inner_optimizer="lbfgs")
    with pytest.raises(ValueError, match="settings must be a tirl_irl.settings.TrainSettings"):
        fit("rbf", kinematic_batch(), {"epochs": 3})
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.epochs = 3


def test_the_checkpoint_stores_the_settings_and_they_rebuild_the_same_settings(tmp_path):
    from tirl_irl.settings import TrainSettings

    batch = kinematic_batch(dtype=torch.float32)
    settings = rules.settings_for("lambda-mlp", epochs=2, select_epoch="last")
    cost, _ = fit("lambda-mlp", batch, settings)
    save_cost(cost, tmp_path / "c")
    loaded = load_cost(tmp_path / "c")
    assert TrainSettings.from_dict(loaded.training_info) == settings
