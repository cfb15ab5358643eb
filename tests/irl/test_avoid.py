"""Methods on the obstacle split: the planner's hinge composition, the DMPs' coupling term, BC's input."""

import numpy as np
import pytest

from tirl_envs import demos, kinematics, obstacles, splits
from tirl_envs.tasks import task_for
from tirl_irl import avoid
from tirl_irl import primitives as P
from tirl_irl.fit import fit
from tirl_irl.plan import plan
from tirl_irl.rules import settings_for

ENV = "TIRL-Place-v0"


@pytest.fixture(scope="module")
def train():
    return demos.collect(ENV, "c", 0)


@pytest.fixture(scope="module")
def cost(train):
    trained, _ = fit("lambda-rbf", train, settings_for("lambda-rbf", epochs=100))
    return trained


def test_the_hinges_jacobian_is_its_finite_difference_in_float64():
    from scipy.optimize import approx_fprime

    tip = np.stack([np.linspace(0.45, 0.65, 9), np.linspace(0.0, 0.01, 9), np.full(9, 0.29)], axis=1)
    residuals, jacobian, x0 = avoid.hinge_problem(tip, (0.51, 0.004))
    x = x0 + 0.003 * np.sin(np.arange(x0.size))  # off the plan, some hinge points active
    assert np.any(residuals(x)[x0.size :] > 0)
    numeric = np.stack([approx_fprime(x, lambda v, i=i: residuals(v)[i], 1e-8) for i in range(len(residuals(x)))])
    np.testing.assert_allclose(jacobian(x), numeric, atol=1e-5 * np.sqrt(avoid.HINGE_WEIGHT))
    high = tip + [0.0, 0.0, 0.1]  # above the post: nothing to solve
    assert avoid.hinge_problem(high, (0.51, 0.004)) is None


def test_a_planned_path_through_the_post_is_moved_just_clear_of_it(cost):
    task = splits.split_tasks(ENV, "obstacle", 0, goals_per_bin=1)[3]
    goal = task_for(ENV).desired_keypoints(task.goal_offset)[None]
    plain = plan(cost, goal=goal, duration=task.duration)
    cleared = plan(cost, goal=goal, duration=task.duration, obstacles=[task.obstacle])
    assert obstacles.path_clearance(plain.keypoints[0, :, -1], task.obstacle) < obstacles.CLEAR_RADIUS
    assert obstacles.path_clearance(cleared.keypoints[0, :, -1], task.obstacle) >= obstacles.CLEAR_RADIUS - 1e-3
    np.testing.assert_array_equal(cleared.joint_positions[0, 0], plain.joint_positions[0, 0])  # the start stays
    # the end, far from the post, stays where the learned cost put it
    np.testing.assert_allclose(cleared.keypoints[0, -1], plain.keypoints[0, -1], atol=1e-6)
    again = plan(cost, goal=goal, duration=task.duration, obstacles=[None])
    np.testing.assert_array_equal(again.joint_positions, plain.joint_positions)  # no post, no change
    with pytest.raises(ValueError, match="one post"):
        avoid.clear_post(plain.joint_positions, [task.obstacle, None])


@pytest.mark.parametrize("kind", ["dmp", "dmp-cartesian"])
def test_the_dmps_coupling_term_steers_around_the_post_and_its_gain_comes_from_the_demos(train, kind, monkeypatch):
    prim = P.fit_primitive(kind, train, P.PrimitiveSettings())
    task = splits.split_tasks(ENV, "obstacle", 0, goals_per_bin=1)[3]
    goal = task_for(ENV).desired_keypoints(task.goal_offset)

    def clearance(**kw):
        y = prim.targets(goal, task.duration, **kw)
        tip = y if kind == "dmp-cartesian" else kinematics.keypoints_np(y)[:, -1]
        return obstacles.path_clearance(tip, task.obstacle)

    blind = clearance()
    steered = clearance(obstacle=task.obstacle, obstacle_gain=1e6)
    assert steered > blind + 0.02
    monkeypatch.setattr(P, "OBSTACLE_GAINS", (1e6, 1e3))  # two candidates: the rule, at a test's size
    gain = P.obstacle_gain_from_demos(prim, train[:2])
    assert gain in (1e3, 1e6) and gain == P.obstacle_gain_from_demos(prim, train[:2])
    monkeypatch.setattr(P, "OBSTACLE_GAINS", (3e3, 1e3))  # neither clears a post: a tie, the smaller wins
    assert P.obstacle_gain_from_demos(prim, train[:2]) == 1e3
    promp = P.fit_primitive("promp", train, P.PrimitiveSettings())
    assert P.obstacle_gain_from_demos(promp, train[:2]) == 0.0


def test_bc_sees_the_post_though_its_demos_had_none(train):
    from tirl_irl.bc import dataset, features, fit_bc

    policy = fit_bc(train, settings={"epochs": 5, "hidden": 16}, seed=0, sees_obstacle=True)
    x, _ = dataset(train, sees_obstacle=True)
    np.testing.assert_array_equal(x[:, -3:], np.broadcast_to(obstacles.observed(obstacles.PARKED_XY), (len(x), 3)))
    assert np.all(policy.x_std[-3:] == 1.0)
    obs = {k: v[0] for k, v in demos.observations(train[0]).items()}
    assert features(obs, True).shape == (features(obs).shape[0] + 3,)
    with_post = {**obs, "obstacle": obstacles.observed((0.52, 0.0))}
    assert not np.allclose(policy.velocity(with_post), policy.velocity(obs))  # the post is an input it reads


def test_the_headroom_grid_runs_the_obstacle_split_on_place_only():
    from tirl_bench.grid import split_runs
    from tirl_bench.methods import Expert
    from tirl_bench.presets import PRESETS

    hard = PRESETS["hard"]
    assert ["obstacle", "open-loop"] in split_runs(hard, Expert(), "TIRL-Place-v0")
    assert all(s != "obstacle" for s, _ in split_runs(hard, Expert(), "TIRL-PegHole-v1"))
    tasks = splits.split_tasks(ENV, "obstacle", 0, goals_per_bin=1)[:2]
    assert all(r.success for r in Expert().act(ENV, tasks, {}))  # the ceiling plans around the post
