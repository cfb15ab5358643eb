"""The training speed-ups are exact: the closed-form epoch of the structured costs and the bound costs against
autograd (float64) and finite differences, their fallback at a joint limit, and bit-identical reruns."""

import pytest
import torch

from tirl_irl import costs, inner, rules
from tirl_irl.dynamics import KinematicModel
from tirl_irl.fit import fit
from tirl_irl.linear_plan import LinearPlan
from tirl_irl.plan import held_start
from tirl_irl.rules import settings_for
from tirl_irl.train import outer_loss

from .test_irl import fd_cost, kinematic_batch

STRUCTURED = ["rbf", "dtw-rbf", "lambda-rbf"]


def gn_solver(batch, **kw):
    return inner.GaussNewton(rules.damped_pinv(rules.reference_pose(batch), 1e-3), **kw)


def closed_form_and_autograd(cost, model, solver, batch):
    """(loss, grads) of the closed-form epoch and of autograd through ``outer_loss``."""
    plan = LinearPlan.build(cost, model, solver, batch, start=held_start(model, batch.q0, batch.n_steps))
    assert plan is not None
    params = list(cost.parameters())
    for p in params:
        p.grad = None
    loss = plan.loss_and_grad()
    fast = [p.grad.clone() for p in params]
    for p in params:
        p.grad = None
    slow_loss = outer_loss(cost, model, solver, batch, start=held_start(model, batch.q0, batch.n_steps))
    return (loss, fast), (slow_loss, list(torch.autograd.grad(slow_loss, params)))


@pytest.mark.parametrize("rule", ["gn", "paper"])
@pytest.mark.parametrize("name", STRUCTURED)
def test_the_closed_form_epoch_equals_autograd_through_the_inner_step(name, rule):
    batch = kinematic_batch()
    cost = fd_cost(name, batch)
    solver = gn_solver(batch, lr=4.0) if rule == "gn" else inner.GradientDescent(steps=1, lr=1e-3)
    (loss, fast), (slow_loss, slow) = closed_form_and_autograd(cost, KinematicModel(dtype=torch.float64), solver, batch)
    torch.testing.assert_close(loss, slow_loss.detach(), rtol=1e-12, atol=0)
    assert max(float(g.abs().max()) for g in slow) > 0
    for a, b in zip(fast, slow):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)


def test_the_closed_form_gradient_matches_finite_differences():
    batch = kinematic_batch()
    cost, model = fd_cost("lambda-rbf", batch), KinematicModel(dtype=torch.float64)
    solver = gn_solver(batch, lr=4.0)
    plan = LinearPlan.build(cost, model, solver, batch)
    cost.weights.grad = None
    plan.loss_and_grad()
    assert_matches_finite_differences(cost.weights.grad.clone(), cost, model, solver, batch, abs_=1e-9)


def clamping_weights(cost, scale: float) -> None:
    """RBF weights spread over 12x (``scale`` times 5 ... 60) that drive the test plans into some joint
    limits at some steps, while the loss still depends on them (much larger ones clamp every joint that
    matters, and the gradient vanishes)."""
    with torch.no_grad():
        cost.weights.copy_(scale * torch.linspace(5.0, 60.0, cost.weights.numel()).view_as(cost.weights))


def assert_matches_finite_differences(grad, cost, model, solver, batch, *, abs_, eps=1e-6):
    """``grad`` of the RBF weights against central differences of ``outer_loss`` at three weights."""
    for idx in [(0, 0), (2, 3), (3, 5)]:
        vals = []
        for v in (eps, -eps):
            with torch.no_grad():
                cost.weights[idx] += v
            vals.append(outer_loss(cost, model, solver, batch).item())
            with torch.no_grad():
                cost.weights[idx] -= v
        assert grad[idx].item() == pytest.approx((vals[0] - vals[1]) / (2 * eps), rel=1e-5, abs=abs_)


def test_the_closed_form_applies_only_where_the_plan_is_linear():
    batch = kinematic_batch()
    model = KinematicModel(dtype=torch.float64)
    assert LinearPlan.build(fd_cost("lambda-mlp", batch), model, gn_solver(batch), batch) is None
    for solver in (
        gn_solver(batch, steps=2),
        gn_solver(batch, line_search=True),
        inner.GradientDescent(steps=2, lr=1e-3),
        inner.make("adam", steps=1, lr=1e-3),
    ):
        assert LinearPlan.build(fd_cost("lambda-rbf", batch), model, solver, batch) is None, solver


@pytest.mark.parametrize("rule", ["gn", "paper"])
def test_the_closed_form_through_a_joint_limit_equals_autograd(rule):
    """Weights that drive the plan past joint limits: the closed form goes through the clamp, with the
    loss and gradient of autograd through the clamped rollout (float64) and of finite differences."""
    batch = kinematic_batch()
    cost, model = fd_cost("rbf", batch), KinematicModel(dtype=torch.float64)
    solver = gn_solver(batch, lr=4.0) if rule == "gn" else inner.GradientDescent(steps=1, lr=1e-3)
    clamping_weights(cost, 0.004 if rule == "gn" else 0.01)
    u = LinearPlan.build(cost, model, solver, batch)
    assert u is not None
    theta = u._theta()
    _, passes = model.clamped_joints_and_passes(batch.q0, (u.actions_map @ theta).view(*u.real.shape, -1))
    assert 0 < int((~passes).sum()) < passes.numel() // 2  # some steps clamp, most do not
    (loss, fast), (slow_loss, slow) = closed_form_and_autograd(cost, model, solver, batch)
    torch.testing.assert_close(loss, slow_loss.detach(), rtol=1e-12, atol=0)
    assert float(slow[0].abs().max()) > 10  # the loss still depends on the weights where it clamps
    torch.testing.assert_close(fast[0], slow[0], rtol=1e-9, atol=1e-12)
    assert_matches_finite_differences(fast[0], cost, model, solver, batch, abs_=1e-8)


def test_without_the_clamp_pass_through_the_closed_form_steps_aside_at_a_joint_limit():
    """A model that gives no ``clamped_joints_and_passes`` hands the clamped epochs back to autograd."""

    class NoPassThrough(KinematicModel):
        clamped_joints_and_passes = None

    batch = kinematic_batch()
    cost, model = fd_cost("lambda-rbf", batch), NoPassThrough(dtype=torch.float64)
    plan = LinearPlan.build(cost, model, gn_solver(batch, lr=4.0), batch)
    assert plan.actions_map is None
    with torch.no_grad():
        cost.weights.fill_(50.0)
    cost.weights.grad = None
    assert plan.loss_and_grad() is None and cost.weights.grad is None


@pytest.mark.parametrize("name", costs.COST_NAMES)
def test_a_bound_cost_equals_the_cost(name):
    batch = kinematic_batch()
    cost = fd_cost(name, batch)
    phase = cost.phase(batch.horizons, batch.n_steps).double()
    z = (batch.keypoints[:, 1:] + torch.randn_like(batch.keypoints[:, 1:])).requires_grad_(True)
    bound = cost.bind(phase, batch.goals, batch.mask)
    torch.testing.assert_close(bound.total(z), cost.total(phase, z, batch.goals, batch.mask), rtol=1e-12, atol=0)
    a = bound.total_grad(z, create_graph=True)
    b = cost.total_grad(phase, z, batch.goals, batch.mask, create_graph=True)
    torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-15)
    w = torch.randn_like(a)
    params = [p for p in cost.parameters()][: (-1 if "mlp" in name else None)]  # the output bias has no effect
    for x, y in zip(torch.autograd.grad((a * w).sum(), [z, *params]), torch.autograd.grad((b * w).sum(), [z, *params])):
        torch.testing.assert_close(x, y, rtol=1e-10, atol=1e-14)
    assert not bound.total_grad(z.detach()).requires_grad  # no graph unless asked
    with pytest.raises(ValueError, match="z must have shape"):
        bound.total(z[:, :-1])


@pytest.mark.parametrize("name", ["lambda-rbf", "rbf"])
def test_structured_training_is_bit_identical_per_seed(name):
    batch = kinematic_batch(dtype=torch.float32)
    runs = [fit(name, batch, settings_for(name, epochs=25), seed=1)[1].train_loss for _ in range(2)]
    assert runs[0] == runs[1] and runs[0][-1] < runs[0][0]


def test_the_history_counts_the_epochs_that_took_the_closed_form():
    batch = kinematic_batch(dtype=torch.float32)
    _, structured = fit("lambda-rbf", batch, settings_for("lambda-rbf", epochs=12), seed=0)
    _, mlp = fit("lambda-mlp", batch, settings_for("lambda-mlp", epochs=3, select_epoch="last"), seed=0)
    assert structured.closed_form_epochs == 12 and mlp.closed_form_epochs == 0  # the MLP plan is not linear
    assert structured.to_dict()["closed_form_epochs"] == 12


def test_the_pass_through_sums_equal_the_clamps_recursion():
    """``_through_passes`` against the recursion du_t = m_t (g_t + du_{t+1}), blocks at the ends included."""
    from tirl_irl.linear_plan import _through_passes

    gen = torch.Generator().manual_seed(0)
    g = torch.randn(3, 9, 7, generator=gen, dtype=torch.float64)
    passes = torch.rand(3, 9, 7, generator=gen) > 0.3
    passes[0, 0], passes[1, -1], passes[2] = False, False, True
    want, later = torch.empty_like(g), torch.zeros(3, 7, dtype=torch.float64)
    for t in range(8, -1, -1):
        later = passes[:, t] * (g[:, t] + later)
        want[:, t] = later
    torch.testing.assert_close(_through_passes(g, passes), want, rtol=1e-12, atol=1e-12)


def test_training_through_the_clamp_is_bit_identical_per_seed():
    """Two runs from weights whose plans clamp: every epoch in closed form, and the same bits both times."""
    from tirl_irl.train import train

    batch = kinematic_batch(dtype=torch.float32)
    runs = []
    for _ in range(2):
        cost = fd_cost("rbf", batch).float()
        clamping_weights(cost, 0.004)
        model, solver = KinematicModel(), gn_solver(batch, lr=4.0)
        plan = LinearPlan.build(cost, model, solver, batch, start=held_start(model, batch.q0, batch.n_steps))
        u = (plan.actions_map @ plan._theta()).view(*plan.real.shape, -1)
        assert not bool(model.clamped_joints_and_passes(batch.q0, u)[1].all())  # the plans do clamp
        hist = train(cost, model, solver, batch, epochs=6, outer_lr=1e-2, seed=3)
        assert hist.closed_form_epochs == 6
        runs.append((hist.train_loss, cost.weights.detach().clone()))
    assert runs[0][0] == runs[1][0] and torch.equal(runs[0][1], runs[1][1])
    assert runs[0][0][-1] < runs[0][0][0]
