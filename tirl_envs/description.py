"""The serial chain of an arm, read from the robot description the simulator loads (URDF or MJCF).

A chain is the list of fixed transforms and revolute axes from the base to the end-effector link:

    T(q) = F_0 R_0(q_0) F_1 R_1(q_1) ... F_6 R_6(q_6) F_tail

with ``F_j`` the fixed 4x4 transform from the previous joint's frame to joint j's frame and ``R_j`` a rotation
by q_j about joint j's unit axis (in its own frame). Only what the two arms use is read: revolute and fixed
URDF joints with ``origin xyz/rpy`` and ``axis``; MJCF bodies with ``pos``/``quat`` and hinge joints at their
body's origin. Anything else is refused rather than misread. Parsing is plain ``xml.etree`` (no code is
executed, no simulator is started); ``tests/test_envs.py`` checks the result against each simulator's own forward kinematics.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Chain:
    joint_names: tuple[str, ...]
    fixed: np.ndarray  # (n_joints, 4, 4): F_j
    axes: np.ndarray  # (n_joints, 3): unit axis of joint j in its frame
    tail: np.ndarray  # (4, 4): last joint's frame -> the end-effector link


def _floats(text: str | None, n: int, default: tuple[float, ...], what: str) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=np.float64)
    v = np.array([float(x) for x in text.split()], dtype=np.float64)
    if v.shape != (n,):
        raise ValueError(f"{what}: expected {n} numbers, got {text!r}")
    return v


def _transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rotation, translation
    return m


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    """URDF's fixed-axis roll-pitch-yaw: R = Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _quat(w: float, x: float, y: float, z: float) -> np.ndarray:
    n = np.sqrt(w * w + x * x + y * y + z * z)  # MuJoCo normalises quaternions
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _unit(axis: np.ndarray, what: str) -> np.ndarray:
    n = np.linalg.norm(axis)
    if not n > 0:
        raise ValueError(f"{what}: zero joint axis")
    return axis / n


def _collect(steps, ee_link: str, where: str) -> Chain:
    """steps: (fixed transform, joint name or None, axis or None) from the base to ``ee_link``."""
    fixed, axes, names, acc = [], [], [], np.eye(4)
    for transform, name, axis in steps:
        acc = acc @ transform
        if name is not None:
            fixed.append(acc)
            axes.append(axis)
            names.append(name)
            acc = np.eye(4)
    if not names:
        raise ValueError(f"{where}: no revolute joint between the base and {ee_link!r}")
    return Chain(tuple(names), np.stack(fixed), np.stack(axes), acc)


def from_urdf(text: bytes | str, ee_link: str) -> Chain:
    """The chain from the URDF's root link to ``ee_link``."""
    root = ET.fromstring(text)
    by_child = {}
    for j in root.iter("joint"):
        child = j.find("child")
        if child is not None:
            by_child[child.get("link")] = j
    path, link = [], ee_link
    while link in by_child:
        j = by_child[link]
        path.append(j)
        link = j.find("parent").get("link")
    if not path and ee_link not in {node.get("name") for node in root.iter("link")}:
        raise ValueError(f"URDF has no link {ee_link!r}")
    steps = []
    for j in reversed(path):
        name, kind = j.get("name"), j.get("type")
        origin = j.find("origin")
        xyz = _floats(None if origin is None else origin.get("xyz"), 3, (0, 0, 0), f"joint {name} origin xyz")
        rpy = _floats(None if origin is None else origin.get("rpy"), 3, (0, 0, 0), f"joint {name} origin rpy")
        transform = _transform(_rpy(*rpy), xyz)
        if kind == "fixed":
            steps.append((transform, None, None))
        elif kind in ("revolute", "continuous"):
            ax = j.find("axis")
            axis = _floats(None if ax is None else ax.get("xyz"), 3, (1, 0, 0), f"joint {name} axis")
            steps.append((transform, name, _unit(axis, f"joint {name}")))
        else:
            raise ValueError(f"URDF joint {name!r} is {kind!r}; only revolute and fixed joints are supported")
    return _collect(steps, ee_link, "URDF")


def from_mjcf(text: bytes | str, ee_link: str) -> Chain:
    """The chain from the MJCF's worldbody to the body ``ee_link``."""
    root = ET.fromstring(text)
    parents = {c: p for p in root.iter() for c in p}
    body = next((b for b in root.iter("body") if b.get("name") == ee_link), None)
    if body is None:
        raise ValueError(f"MJCF has no body {ee_link!r}")
    path = []
    while body is not None and body.tag == "body":
        path.append(body)
        body = parents.get(body)
    steps = []
    for b in reversed(path):
        bname = b.get("name")
        for attr in ("euler", "axisangle", "xyaxes", "zaxis"):
            if b.get(attr) is not None:
                raise ValueError(f"MJCF body {bname!r} uses {attr!r}; only pos and quat are supported")
        pos = _floats(b.get("pos"), 3, (0, 0, 0), f"body {bname} pos")
        quat = _floats(b.get("quat"), 4, (1, 0, 0, 0), f"body {bname} quat")
        joints = b.findall("joint")
        if len(joints) > 1:
            raise ValueError(f"MJCF body {bname!r} has {len(joints)} joints; one at most is supported")
        if not joints:
            steps.append((_transform(_quat(*quat), pos), None, None))
            continue
        j = joints[0]
        jname = j.get("name")
        if j.get("type", "hinge") != "hinge":
            raise ValueError(f"MJCF joint {jname!r} is {j.get('type')!r}; only hinge joints are supported")
        if np.any(_floats(j.get("pos"), 3, (0, 0, 0), f"joint {jname} pos") != 0):
            raise ValueError(f"MJCF joint {jname!r} is not at its body's origin; that is not supported")
        axis = _floats(j.get("axis"), 3, (0, 0, 1), f"joint {jname} axis")
        steps.append((_transform(_quat(*quat), pos), jname, _unit(axis, f"joint {jname}")))
    return _collect(steps, ee_link, "MJCF")


def with_link_change(chain: Chain, change) -> Chain:
    """The chain with each joint's fixed transform lengthened along its own translation: ``change`` (n_joints,)
    metres, joint j's link (from joint j-1's frame to joint j's) made ``change[j]`` longer (a zero keeps it;
    a link of zero length cannot change). What ``perturbations.LinkLength`` does to the physics arm."""
    d = np.asarray(change, dtype=np.float64)
    if d.shape != (len(chain.joint_names),):
        raise ValueError(f"a link change needs {len(chain.joint_names)} lengths (m), got shape {d.shape}")
    fixed = chain.fixed.copy()
    for j, dj in enumerate(d):
        if dj:
            t = fixed[j, :3, 3]
            n = np.linalg.norm(t)
            if not n > 0:
                raise ValueError(f"joint {chain.joint_names[j]}'s link has zero length; it cannot change")
            fixed[j, :3, 3] = t * (1.0 + dj / n)
    return Chain(chain.joint_names, fixed, chain.axes, chain.tail)
