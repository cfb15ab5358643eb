import json

import gymnasium as gym
import numpy as np
import pytest

from tirl_envs import demos, protocol
from tirl_envs.expert import expert_plan, power_warp
from tirl_envs.naive import NAIVE_MOVERS, naive_plan
from tirl_envs.rollout import PlanFollower

ENV_IDS = ["TIRL-Place-v0", "TIRL-PegHole-v1"]


def test_context_sizes_and_durations():
    a = demos.context_specs("a", 0)
    assert len(a) == 4 and {s["duration"] for s in a} == {4.0}
    assert all(np.linalg.norm(s["goal_offset"]) <= 0.01 for s in a)
    b = demos.context_specs("b", 0)
    assert len(b) == 4 and all(np.all(s["goal_offset"] == 0) for s in b)
    assert sorted(2.8 <= s["duration"] <= 3.2 for s in b) == [False, False, True, True]
    assert sum(4.8 <= s["duration"] <= 5.2 for s in b) == 2
    c = demos.context_specs("c", 0)
    assert len(c) == 12 and sum(s["duration"] < 4 for s in c) == 6
    assert all(np.linalg.norm(s["goal_offset"]) <= 0.01 for s in c)
    with pytest.raises(ValueError, match="known"):
        demos.context_specs("d", 0)


def test_collect_is_deterministic_and_succeeds():
    d1 = demos.collect("TIRL-Place-v0", "b", seed=5)
    d2 = demos.collect("TIRL-Place-v0", "b", seed=5)
    assert len(d1) == 4
    for x, y in zip(d1, d2):
        np.testing.assert_array_equal(x.keypoints, y.keypoints)
        np.testing.assert_array_equal(x.actions, y.actions)
    assert all(d.success for d in d1)
    d3 = demos.collect("TIRL-Place-v0", "b", seed=6)
    assert d3[0].duration != d1[0].duration
    d = d1[0]
    T = d.horizon
    assert T == round(d.duration * 5)
    assert d.joint_positions.shape == (T + 1, 7) and d.keypoints.shape == (T + 1, 2, 3)
    assert d.actions.shape == (T, 7) and d.goal.shape == (2, 3)


def test_warp_changes_speed_profile_not_length():
    fast_start, _ = expert_plan("TIRL-Place-v0", 4.0, (0, 0), power_warp(0.7))
    slow_start, _ = expert_plan("TIRL-Place-v0", 4.0, (0, 0), power_warp(1.4))
    assert fast_start.shape == slow_start.shape
    np.testing.assert_allclose(fast_start[-1], slow_start[-1], atol=1e-6)
    # after a quarter of the time the fast-start demo has moved further
    assert np.abs(fast_start[5] - fast_start[0]).sum() > np.abs(slow_start[5] - slow_start[0]).sum()
    with pytest.raises(ValueError, match="monotone"):
        expert_plan("TIRL-Place-v0", 4.0, (0, 0), lambda u: 1 - u)


def test_save_load_roundtrip(tmp_path):
    ds = demos.collect("TIRL-PegHole-v1", "b", seed=0)[:2]
    path = tmp_path / "d.npz"
    demos.save(ds, path)
    back = demos.load(path)
    assert len(back) == 2
    for x, y in zip(ds, back):
        np.testing.assert_array_equal(x.keypoints, y.keypoints)
        assert (x.env_id, x.duration, x.success, x.warp, x.env_kwargs) == (
            y.env_id,
            y.duration,
            y.success,
            y.warp,
            y.env_kwargs,
        )
    assert not list(tmp_path.glob(".tmp-*"))  # atomic write leaves no temp file


def test_load_rejects_corrupt_and_foreign_files(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip at all")
    with pytest.raises(ValueError, match="not a readable tirl demos file"):
        demos.load(bad)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, x=np.zeros(3))
    with pytest.raises(ValueError, match="no __meta__"):
        demos.load(foreign)
    other = tmp_path / "other.npz"
    np.savez(other, __meta__=np.frombuffer(json.dumps({"format": "minari"}).encode(), dtype=np.uint8))
    with pytest.raises(ValueError, match="format"):
        demos.load(other)
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, __meta__=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ValueError, match="not a readable tirl demos file .*allow_pickle=False"):
        demos.load(pickled)
    # a truncated real file
    good = tmp_path / "good.npz"
    demos.save(demos.collect("TIRL-Place-v0", "a", seed=0)[:1], good)
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    with pytest.raises(ValueError, match="not a readable tirl demos file"):
        demos.load(trunc)


def test_validate_names_the_problem():
    d = demos.collect("TIRL-Place-v0", "a", seed=0)[0]
    d.keypoints = d.keypoints.copy()
    d.keypoints[3, 0, 0] = np.nan
    with pytest.raises(ValueError, match="keypoints contains NaN"):
        demos.validate(d)


def test_test_tasks_grid_and_determinism():
    tasks = protocol.test_tasks("TIRL-Place-v0", seed=0)
    assert len(tasks) == 150
    assert {t.duration for t in tasks} == {2.0, 3.0, 4.0, 5.0, 6.0}
    for t in tasks:
        assert np.linalg.norm(t.goal_offset) == pytest.approx(t.bin_cm / 100)
    assert tasks == protocol.test_tasks("TIRL-Place-v0", seed=0)
    assert tasks != protocol.test_tasks("TIRL-Place-v0", seed=1)
    with pytest.raises(ValueError, match="duration"):
        protocol.test_tasks("TIRL-Place-v0", durations=[0.2])


def test_execute_expert_plan_and_bad_plans():
    task = protocol.Task(3.0, (0.02, -0.01), 3.0)
    plan, _ = expert_plan("TIRL-Place-v0", task.duration, task.goal_offset)
    res = protocol.execute("TIRL-Place-v0", task, plan)
    assert res.success and res.final_distance < 0.01
    assert res.keypoints.shape == (16, 2, 3) and res.speed_error < 1e-5
    with pytest.raises(ValueError, match="shape"):
        protocol.execute("TIRL-Place-v0", task, plan[:-1])
    with pytest.raises(ValueError, match="START_Q"):
        protocol.execute("TIRL-Place-v0", task, plan + 0.1)
    with pytest.raises(ValueError, match="exactly one"):
        protocol.execute("TIRL-Place-v0", task)
    # a policy can be executed the same way; standing still is slow and fails
    still = protocol.execute("TIRL-Place-v0", task, policy=lambda obs: np.zeros(7))
    assert not still.success and still.speed_error > res.speed_error


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("mover", NAIVE_MOVERS)
def test_each_naive_mover_reaches_the_goal_in_the_model_and_fails_in_physics(env_id, mover):
    tasks = protocol.test_tasks(env_id, seed=0, goals_per_bin=1)  # 15 tasks over every duration and bin
    env = gym.make(env_id)
    results = [
        protocol.execute(env_id, t, naive_plan(env_id, mover, t.duration, t.goal_offset), env=env) for t in tasks
    ]
    env.close()
    assert all(r.planned_distance < 0.005 for r in results)  # no strategy, but the right goal
    assert sum(r.success for r in results) <= 0.2 * len(results)


def test_naive_mover_names_are_checked():
    with pytest.raises(ValueError, match="unknown naive mover 'teleport'; known: cartesian-line, joint-line"):
        naive_plan("TIRL-Place-v0", "teleport", 2.0)


def _off_axis_successes(compliant: bool, miss_m: float, n: int = 6, first_angle: float = 0.0) -> int:
    """Expert plans aimed ``miss_m`` off the hole's axis, executed in the compliant or the stiff PegHole:
    the insertions that end with the grasp still held (a dropped peg can fall in too)."""
    env = gym.make("TIRL-PegHole-v1", compliant=compliant)
    wins = 0
    for i in range(n):
        angle = first_angle + 2 * np.pi * i / n
        miss = miss_m * np.array([np.cos(angle), np.sin(angle)])
        task = protocol.Task((2.0, 4.0)[i % 2], (0.0, 0.0), 0.0)
        res = protocol.execute("TIRL-PegHole-v1", task, expert_plan("TIRL-PegHole-v1", task.duration, miss)[0], env=env)
        wins += res.success and res.final_info["grasp_intact"]
    env.close()
    return wins


def test_compliant_peg_hole_forgives_a_plan_that_misses_the_axis_and_the_stiff_one_does_not():
    assert _off_axis_successes(True, 0.016) == 6
    assert _off_axis_successes(False, 0.016) <= 3


def test_a_diagonal_miss_is_caught_thanks_to_the_grasps_firm_axial_hold(monkeypatch):
    # A peg 6 mm off along a diagonal meets two chamfer faces at once. With 5 N along the axis too, the grasp
    # slipped axially before either sideways bound gave way, and let the peg go.
    assert _off_axis_successes(True, 0.006, n=4, first_angle=np.pi / 4) == 4
    import dataclasses

    import tirl_envs.envs.base as env_base

    monkeypatch.setattr(env_base, "COMPLIANT", dataclasses.replace(env_base.COMPLIANT, grasp_axial_max_force=None))
    assert _off_axis_successes(True, 0.006, n=4, first_angle=np.pi / 4) <= 1


def _expert_path_with_flange(rotation, backend: str = "pybullet") -> np.ndarray:
    """The expert's tip path to the hole's centre (4 s at 5 Hz), solved by IK with the flange turned by
    ``rotation`` (3, 3) from pointing down: a joint plan (21, 7)."""
    from tirl_envs import kinematics, robot
    from tirl_envs.expert import along_path, min_jerk
    from tirl_envs.tasks import task_for

    tips = along_path(task_for("TIRL-PegHole-v1").expert_waypoints(np.zeros(2)), min_jerk(np.linspace(0.0, 1.0, 21)))
    orientation = rotation @ robot.EE_DOWN
    start_q = robot.arm(backend).start_q
    q = kinematics.solve_ik(tips - orientation @ robot.KEYPOINT_OFFSETS[-1], orientation, start_q, backend=backend)
    q[0] = start_q
    return q


def test_the_round_peg_goes_in_whatever_its_turn_about_its_axis():
    # The keypoints lie on the peg's axis, so a plan cannot see the flange's turn about it: the peg is round.
    from scipy.spatial.transform import Rotation

    task = protocol.Task(4.0, (0.0, 0.0), 0.0)
    env = gym.make("TIRL-PegHole-v1")
    for turn in (np.radians(30.0), np.radians(-45.0)):
        q = _expert_path_with_flange(Rotation.from_rotvec([0.0, 0.0, turn]).as_matrix())
        res = protocol.execute("TIRL-PegHole-v1", task, q, env=env)
        assert res.success and res.final_info["grasp_intact"], turn
    env.close()


def _tilted_insertions(tilt: float, backend: str = "pybullet") -> list[tuple[bool, bool, float]]:
    """Expert tip paths executed with the flange (and the peg) tilted ``tilt`` rad about x and about y:
    (success, grasp held, final tilt) per path."""
    from scipy.spatial.transform import Rotation

    task = protocol.Task(4.0, (0.0, 0.0), 0.0)
    env, out = gym.make("TIRL-PegHole-v1", backend=backend), []
    for axis in ([tilt, 0.0, 0.0], [0.0, -tilt, 0.0]):
        q = _expert_path_with_flange(Rotation.from_rotvec(axis).as_matrix(), backend)
        res = protocol.execute("TIRL-PegHole-v1", task, q, env=env)
        out.append((res.success, res.final_info["grasp_intact"], res.final_info["tilt"]))
    env.close()
    return out


def test_a_tilted_peg_is_turned_upright_by_the_hole_thanks_to_the_grasps_soft_rotation(monkeypatch):
    # Learned plans reached the depth with the peg tilted ~0.19 rad, more than the 0.15 rad success allows;
    # a grasp that held rotation at 5 N m kept that tilt.
    for success, held, tilt in _tilted_insertions(0.19):
        assert success and held and tilt < 0.15, (success, held, tilt)
    import dataclasses

    import tirl_envs.envs.base as env_base

    monkeypatch.setattr(env_base, "COMPLIANT", dataclasses.replace(env_base.COMPLIANT, grasp_max_torque=None))
    assert not any(success and held for success, held, _ in _tilted_insertions(0.19))


@pytest.mark.parametrize("compliant", [True, False])
def test_a_grasp_lets_go_of_an_object_turned_past_its_slip_limit(compliant):
    # A 1 N m twist exceeds the compliant grasp's 0.2 N m rotation bound but not the stiff one's 30 N m; turning
    # moves the object's ends, and the grasp lets go once one has moved the slip limit (3 cm, ~0.75 rad).
    import pybullet as p

    env = gym.make("TIRL-PegHole-v1", compliant=compliant)
    env.reset(seed=0)
    backend, turned = env.unwrapped._backend, 0
    start = backend.held_keypoints()
    for _ in range(240):
        p.applyExternalTorque(backend.held_id, -1, (1.0, 0.0, 0.0), p.WORLD_FRAME, **backend._c)
        backend.step(1)
        turned = max(turned, float(np.max(np.linalg.norm(backend.held_keypoints() - start, axis=1))))
        if not backend.grasp_intact:
            break
    assert backend.grasp_intact is not compliant, turned
    assert (0.02 < turned < 0.2) if compliant else turned < 0.005
    env.close()


@pytest.mark.parametrize("compliant", [True, False])
def test_expert_succeeds_on_sampled_tasks_in_both_compliance_settings(compliant):
    env = gym.make("TIRL-PegHole-v1", compliant=compliant)
    for t in protocol.test_tasks("TIRL-PegHole-v1", seed=3, goals_per_bin=1):
        assert demos.expert_demo("TIRL-PegHole-v1", t.duration, t.goal_offset, env=env).success, t
    env.close()
    with pytest.raises(ValueError, match="compliant must be True"):
        gym.make("TIRL-PegHole-v1", compliant="yes")


def test_place_expert_ends_on_its_target_with_the_arm_clear_of_the_near_wall():
    # With the near wall 5 cm behind the target, the arm's wrist rested on its top edge (~700 N) and every demo
    # ended 0.53 cm off the target; the costs learned that offset and physics added it again.
    import pybullet as p

    env = gym.make("TIRL-Place-v0")
    backend = env.unwrapped._backend
    wall = backend._fixture_ids[1]  # the near wall (tasks._bin's order)
    for t in protocol.test_tasks("TIRL-Place-v0", seed=0, goals_per_bin=1)[::3]:
        plan = expert_plan("TIRL-Place-v0", t.duration, t.goal_offset)[0]
        follower, touched = PlanFollower(plan, env.unwrapped.max_delta), []

        def policy(obs):
            touched.extend(p.getContactPoints(bodyA=backend.robot_id, bodyB=wall, **backend._c))
            return follower(obs)

        res = protocol.execute("TIRL-Place-v0", t, policy=policy, env=env)
        assert res.final_distance < 1e-3 and not touched, (t, res.final_distance, len(touched))
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_expert_succeeds_on_every_protocol_task(env_id):
    env = gym.make(env_id)
    failures = []
    for t in protocol.test_tasks(env_id, seed=0):
        d = demos.expert_demo(env_id, t.duration, t.goal_offset, env=env)
        if not d.success:
            failures.append((t, d.final_distance))
    env.close()
    assert not failures, failures


def _rewrite_demos(src, dst, header=None, files=None):
    """Copy a demos file with its JSON header and/or arrays changed by the given functions."""
    import io

    with np.load(src) as z:
        arrays = dict(z.items())
    text = arrays.pop("__meta__").tobytes().decode()
    if header is not None:
        text = header(text)
    if files is not None:
        files(arrays)
    arrays["__meta__"] = np.frombuffer(text.encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    dst.write_bytes(buf.getvalue())


def _edit(fn):
    def header(text):
        h = json.loads(text)
        return json.dumps(fn(h) or h)

    return header


@pytest.mark.parametrize(
    "case, change, match",
    [
        ("extra key", {"header": _edit(lambda h: h["demos"][0].update(extra=1))}, "metadata keys must be exactly"),
        (
            "missing key",
            {"header": _edit(lambda h: h["demos"][0].pop("seed") and None)},
            "metadata keys must be exactly",
        ),
        ("duplicate key", {"header": lambda t: t.replace('"seed":', '"seed": 1, "seed":', 1)}, "duplicate keys"),
        ("header is a list", {"header": lambda t: "[" + t + "]"}, "header is a list"),
        ("no demos key", {"header": _edit(lambda h: h.pop("demos") and None)}, "'demos' must be a non-empty list"),
        ("zero demos", {"header": _edit(lambda h: h.update(demos=[]))}, "'demos' must be a non-empty list"),
        ("string actions", {"files": lambda f: f.update({"0/actions": f["0/actions"].astype(str)})}, "real numbers"),
        (
            "control rate disagrees",
            {"header": _edit(lambda h: h["demos"][0].update(control_hz=10.0))},
            "does not match",
        ),
        (
            "keypoint offsets disagree",
            {"header": _edit(lambda h: h.update(keypoint_offsets=[[0, 0, 0], [0, 0, 0.2]]))},
            "keypoint offsets",
        ),
        ("stray array", {"files": lambda f: f.update({"9/actions": f["0/actions"]})}, "belong to no demo"),
    ],
)
def test_malformed_demo_files_raise_value_error(tmp_path, place_b, case, change, match):
    good = tmp_path / "good.npz"
    demos.save(place_b, good)
    bad = tmp_path / "bad.npz"
    _rewrite_demos(good, bad, **change)
    with pytest.raises(ValueError, match=match):
        demos.load(bad)
    assert len(demos.load(good)) == 2  # the good file is untouched and still loads


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_get_the_mode_of_an_ordinary_write(tmp_path, umask, mode):
    import os
    import stat

    old = os.umask(umask)
    try:
        demos.atomic_write_bytes(tmp_path / "f.json", b"{}")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "f.json").stat().st_mode) == mode
    assert (tmp_path / "f.json").read_bytes() == b"{}" and not list(tmp_path.glob(".tmp-*"))


def test_success_with_the_grasp_held_is_reported_beside_success():
    """PegHole's success does not ask for the grasp; the rows and summaries say whether it was still held."""
    from tirl_irl.evaluate import episode_row, execute_plans, summarise

    env_id = "TIRL-PegHole-v1"
    tasks = [protocol.Task(3.0, (0.0, 0.0), 0.0), protocol.Task(3.0, (0.01, 0.0), 1.0)]
    expert = [expert_plan(env_id, t.duration, t.goal_offset)[0] for t in tasks]
    rows = [episode_row(r) for r in execute_plans(env_id, tasks, expert)]
    assert all(r["success"] and r["grasp_intact"] for r in rows)
    dropped = [dict(rows[0], grasp_intact=False), rows[1]]  # a success whose peg was let go and fell in
    s = summarise(dropped)
    assert s["success_rate"] == 1.0 and s["success_with_grasp_rate"] == 0.5
    assert np.isnan(summarise([{k: v for k, v in rows[0].items() if k != "grasp_intact"}])["success_with_grasp_rate"])


def test_task_held_shape_is_checked_and_the_grasp_is_firmer_along_the_axis_only_when_compliant():
    import dataclasses

    from tirl_envs.backends import COMPLIANT, STIFF
    from tirl_envs.tasks import task_for

    with pytest.raises(ValueError, match="held_shape must be 'box' or 'cylinder'"):
        dataclasses.replace(task_for("TIRL-PegHole-v1"), held_shape="sphere")
    assert task_for("TIRL-PegHole-v1").held_shape == "cylinder" and task_for("TIRL-Place-v0").held_shape == "box"
    assert COMPLIANT.axial_force == 15.0 > COMPLIANT.grasp_max_force and STIFF.axial_force == STIFF.grasp_max_force
    assert COMPLIANT.torque == pytest.approx(0.2) and STIFF.torque == STIFF.grasp_max_force
    with pytest.raises(ValueError, match="grasp_max_torque must be a positive finite number"):
        dataclasses.replace(COMPLIANT, grasp_max_torque=float("nan"))


def test_a_demos_file_with_a_member_that_is_not_npy_is_refused_by_name(tmp_path, capsys):
    import zipfile

    from tirl_bench.cli import main

    path, bad = tmp_path / "d.npz", tmp_path / "bad.npz"
    demos.save(demos.collect("TIRL-Place-v0", "b", seed=0)[:1], path)
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(bad, "w") as dst:
        for name in src.namelist():  # the header stored as plain JSON text, not as an .npy array
            header = np.load(path)["__meta__"].tobytes() if name == "__meta__.npy" else None
            dst.writestr("__meta__" if header else name, header or src.read(name))
    with pytest.raises(ValueError, match=r"members \['__meta__'\] are not .npy arrays"):
        demos.load(bad)
    assert main(["train", "--demos", str(bad), "--epochs", "1", "--out", str(tmp_path / "ck")]) == 2
    assert "are not .npy arrays" in capsys.readouterr().err


@pytest.fixture(scope="module")
def place_b():
    return demos.collect("TIRL-Place-v0", "b", seed=0)[:2]


def _relabel(demo_list, **changes):
    """A header edit that changes fields of every demo and, with them, the digests: a deliberate relabel that
    leaves the file self-consistent, so only the content's own evidence can refuse it."""
    import dataclasses

    def edit(h):
        for i, d in enumerate(demo_list):
            new = dataclasses.replace(d, **changes)
            h["demos"][i].update({k: getattr(new, k) for k in h["demos"][i]})
            h["digests"][i] = demos.digests(new)

    return _edit(edit)


def test_a_demos_file_relabelled_to_the_other_env_is_refused_by_digest_and_by_its_goal_keypoints(
    place_b, tmp_path, capsys
):
    from tirl_bench.cli import main

    good, bad, forged = tmp_path / "place.npz", tmp_path / "relabelled.npz", tmp_path / "forged.npz"
    demos.save(place_b, good)
    _rewrite_demos(good, bad, header=lambda text: text.replace('"TIRL-Place-v0"', '"TIRL-PegHole-v1"'))
    assert '"TIRL-PegHole-v1"' in np.load(bad)["__meta__"].tobytes().decode()  # every label says PegHole
    with pytest.raises(ValueError, match="demo 0: field 'env_id' differs from the content digest written at export"):
        demos.load(bad)
    _rewrite_demos(good, forged, header=_relabel(place_b, env_id="TIRL-PegHole-v1"))
    with pytest.raises(ValueError, match="are not TIRL-PegHole-v1's target .* does not come from TIRL-PegHole-v1"):
        demos.load(forged)
    for path, message in ((bad, "differs from the content digest"), (forged, "does not come from TIRL-PegHole-v1")):
        assert main(["train", "--demos", str(path), "--epochs", "1", "--out", str(tmp_path / "ck")]) == 2
        assert message in capsys.readouterr().err
    assert len(demos.load(good)) == 2  # the true label passes the same checks


def test_changed_arrays_are_refused_by_digest_and_by_the_kinematic_model(place_b, tmp_path):
    good, bad, forged = tmp_path / "d.npz", tmp_path / "bad.npz", tmp_path / "forged.npz"
    demos.save(place_b, good)
    keypoints = place_b[1].keypoints.copy()
    keypoints[7, :, 0] += 0.01  # 1 cm along x at one step

    def shift(arrays):
        arrays["1/keypoints"] = keypoints

    _rewrite_demos(good, bad, files=shift)
    with pytest.raises(ValueError, match="demo 1: field 'keypoints' differs from the content digest"):
        demos.load(bad)
    # the same change with its digest recomputed: the kinematic model of the arm refuses it, naming the step
    import dataclasses

    moved = [place_b[0], dataclasses.replace(place_b[1], keypoints=keypoints)]
    _rewrite_demos(
        good, forged, files=shift, header=_edit(lambda h: h.update(digests=[demos.digests(d) for d in moved]))
    )
    with pytest.raises(ValueError, match=r"demo 1: keypoints at step 7 lie 1\.00 cm from the pybullet arm's"):
        demos.load(forged)


def test_a_backend_relabel_is_refused_by_the_start_configuration(place_b, tmp_path):
    good, forged = tmp_path / "d.npz", tmp_path / "forged.npz"
    demos.save(place_b, good)
    kwargs = {**place_b[0].env_kwargs, "backend": "mujoco"}
    _rewrite_demos(good, forged, header=_relabel(place_b, env_kwargs=kwargs))
    with pytest.raises(
        ValueError, match=r"demo 0: joint_positions\[0\] is .* from the mujoco arm's start configuration"
    ):
        demos.load(forged)


def test_a_version_1_file_without_digests_still_loads_and_is_checked(place_b, tmp_path):
    good, old, old_bad = tmp_path / "d.npz", tmp_path / "v1.npz", tmp_path / "v1bad.npz"
    demos.save(place_b, good, context="b", seed=0)

    def v1(h):
        h.update(format_version=1)
        for key in ("digests", "context", "seed"):
            h.pop(key)

    _rewrite_demos(good, old, header=_edit(v1))
    assert [d.env_id for d in demos.load(old)] == ["TIRL-Place-v0"] * 2
    assert demos.file_info(old)["context"] is None and demos.file_info(good)["context"] == "b"
    _rewrite_demos(old, old_bad, header=lambda text: text.replace('"TIRL-Place-v0"', '"TIRL-PegHole-v1"'))
    with pytest.raises(ValueError, match="does not come from TIRL-PegHole-v1"):  # no digest: the evidence still holds
        demos.load(old_bad)
    with pytest.raises(ValueError, match="context must be one of"):
        demos.save(place_b, good, context="z")


@pytest.mark.parametrize(
    "field, value",
    [
        ("env_kwargs", [1]),
        ("seed", "x"),
        ("seed", -1),
        ("seed", True),
        ("duration", "2"),
        ("control_hz", None),
        ("success", "yes"),
        ("warp", 3),
        ("final_distance", "far"),
    ],
)
def test_wrongly_typed_demo_metadata_is_refused_naming_the_field(field, value, tmp_path, place_b):
    import json

    good, bad = tmp_path / "d.npz", tmp_path / "bad.npz"
    demos.save(place_b[:1], good)

    def edit(text):
        header = json.loads(text)
        header["demos"][0][field] = value
        return json.dumps(header)

    _rewrite_demos(good, bad, header=edit)
    with pytest.raises(ValueError, match=f"demo 0: .*{field}"):
        demos.load(bad)


def test_mujoco_demos_carry_the_same_evidence(tmp_path):
    ds = demos.collect("TIRL-Place-v0", "b", seed=0, backend="mujoco")[:1]
    good, forged = tmp_path / "m.npz", tmp_path / "forged.npz"
    demos.save(ds, good, context="b", seed=0)
    assert demos.load(good)[0].backend == "mujoco"  # the mujoco arm's keypoints of its joints hold
    _rewrite_demos(good, forged, header=_relabel(ds, env_id="TIRL-PegHole-v1"))
    with pytest.raises(ValueError, match="does not come from TIRL-PegHole-v1"):
        demos.load(forged)
    _rewrite_demos(good, forged, header=_relabel(ds, env_kwargs={**ds[0].env_kwargs, "backend": "pybullet"}))
    with pytest.raises(ValueError, match="from the pybullet arm's start configuration"):
        demos.load(forged)


def test_a_control_rate_that_disagrees_with_the_env_kwargs_is_refused(place_b):
    import dataclasses

    forged = dataclasses.replace(place_b[0], control_hz=10.0, duration=place_b[0].horizon / 10.0)
    with pytest.raises(ValueError, match="'control_hz' is 10.0, but its env_kwargs ran the env at 5.0 Hz"):
        demos.validate(forged)


@pytest.mark.parametrize("field, value", [("context", "a"), ("seed", 5)])
def test_an_edited_context_or_seed_label_is_refused(place_b, tmp_path, field, value):
    good, forged = tmp_path / "d.npz", tmp_path / "f.npz"
    demos.save(place_b, good, context="b", seed=0)
    assert len(demos.load(good)) == len(place_b)
    _rewrite_demos(good, forged, header=_edit(lambda h: h.update({field: value})))
    with pytest.raises(ValueError, match="is not one of that context's tasks"):
        demos.load(forged)
    labels = {"context": "b", "seed": 0, field: value}
    with pytest.raises(ValueError, match="is not one of that context's tasks"):
        demos.save(place_b, tmp_path / "x.npz", **labels)  # nor written so
    assert not (tmp_path / "x.npz").exists()
    demos.save(place_b[1:], tmp_path / "subset.npz", context="b", seed=0)  # a subset keeps its label
    assert [d.seed for d in demos.load(tmp_path / "subset.npz")] == [d.seed for d in place_b[1:]]
