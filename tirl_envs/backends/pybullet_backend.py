"""PyBullet backend: DIRECT mode (headless), 240 Hz physics, one physics client per instance."""

from __future__ import annotations

import os
import tempfile
import weakref
from typing import Sequence

import numpy as np
import pybullet_data


def _import_quietly(name: str):
    """Import a module with the C-level stderr sent to /dev/null: pybullet prints its build time there at
    import, which made every one-line error of the CLI two lines. An ImportError still raises, with its text."""
    import importlib
    import os
    import sys

    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            return importlib.import_module(name)
    finally:
        os.dup2(saved, 2)
        os.close(saved)


p = _import_quietly("pybullet")

from tirl_envs import robot
from tirl_envs.backends.base import COMPLIANT, Compliance
from tirl_envs.tasks import Box, keypoints_in_object_frame

HELD_MASS = 0.1  # kg


#: The axial hold's spring engages past this slip (m) along the axis: within it the 5 N constraint holds alone,
#: so motion in free space is what it was without the hold.
AXIAL_HOLD_SLACK = 0.0005
#: ... and reaches its bound this much (m) further.
AXIAL_HOLD_TRAVEL = 0.005


class PyBulletBackend:
    """The grasp is a fixed constraint whose force is bounded, so a blocked object slips instead of passing
    through; once an end of it (a keypoint) is ``compliance.grasp_slip_limit`` from where the grasp holds it, it
    is let go.

    PyBullet bounds every row of a constraint alike. A softer hold on rotation (``compliance.torque`` below
    ``grasp_max_force``) is therefore two constraints at the object's centre: a fixed one bounded by the torque
    (its linear rows add that many newtons to the hold) and a point-to-point one by the rest of the force. A
    firmer hold along the object's axis
    (``compliance.axial_force`` above ``grasp_max_force``) is a spring-damper along the flange's axis between
    flange and object, applied every physics tick past ``AXIAL_HOLD_SLACK`` of axial slip, bounded by the
    difference and stiff enough to reach it within ``AXIAL_HOLD_TRAVEL``."""

    def __init__(self, compliance: Compliance = COMPLIANT) -> None:
        if compliance.torque > compliance.grasp_max_force:
            raise ValueError(
                f"PyBullet bounds a grasp's rotation by at most its force bound's number: "
                f"grasp_max_torque {compliance.torque!r} > grasp_max_force {compliance.grasp_max_force!r}"
            )
        self.compliance = compliance
        self._client = p.connect(p.DIRECT)
        self._c = {"physicsClientId": self._client}
        # frees the physics client when the backend is garbage-collected or the interpreter exits, even if
        # nobody calls close()
        self._finalizer = weakref.finalize(self, _disconnect, self._client)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), **self._c)
        self._load_arm(robot.URDF_PATH)
        self._link_change = None  # as a tuple, or None for the description's own arm
        self._scene = None  # build()'s arguments, to build the scene again with a changed arm
        self._joints = list(range(robot.N_JOINTS))
        self._fixture_ids: list[int] = []
        self.held_id = -1
        self._grasp = -1
        self._grasp_extra = -1  # the point-to-point half of a grasp that is softer on rotation
        self._kp_local = keypoints_in_object_frame()
        self._grasp_pos = (0.0, 0.0, robot.HELD_CENTRE_OFFSET)
        self._axial_extra = max(0.0, compliance.axial_force - compliance.grasp_max_force)
        self._axial_k = self._axial_extra / AXIAL_HOLD_TRAVEL
        self._axial_c = 2.0 * np.sqrt(self._axial_k * HELD_MASS)  # critically damped on the held mass
        self._axial_prev = 0.0
        self._push = None  # [force (3,), substeps left, body, link] while a push acts
        self.peak_contact_force = 0.0  # N, since the last reset
        self._watched = None  # a fixture's index whose touches are watched (watch_touches)
        self.touched = False

    # -- scene -------------------------------------------------------------------------------------
    def _load_arm(self, urdf_path: str) -> None:
        p.setGravity(0, 0, -9.81, **self._c)
        p.setTimeStep(1.0 / robot.PHYSICS_HZ, **self._c)
        p.loadURDF("plane.urdf", **self._c)
        self.robot_id = p.loadURDF(urdf_path, useFixedBase=True, **self._c)

    def set_link_change(self, change) -> None:
        """The arm's links lengthened by ``change`` (7,) m (None: the URDF's arm) from the next ``reset`` on.
        PyBullet cannot move a loaded joint, so a new arm means a new world, built in the same order as the
        first (a world back to the URDF's arm steps as a fresh one does)."""
        key = None if change is None or not np.any(change) else tuple(float(v) for v in change)
        if key == self._link_change:
            return
        p.resetSimulation(**self._c)
        self._grasp = self._grasp_extra = -1  # gone with the world
        if key is None:
            self._load_arm(robot.URDF_PATH)
        else:
            with tempfile.TemporaryDirectory() as tmp:  # PyBullet reads the file (and meshes) at load
                path = os.path.join(tmp, "arm.urdf")
                with open(path, "wb") as f:
                    f.write(_urdf_with_link_change(key))
                self._load_arm(path)
        self._link_change = key
        scene, self._fixture_ids = self._scene, []
        self.build(*scene)

    def build(self, fixtures: Sequence[Box], held_half_extents, held_rgba, held_shape: str = "box") -> None:
        self._scene = (fixtures, held_half_extents, held_rgba, held_shape)
        for box in fixtures:
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=box.half_extents, **self._c)
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=box.half_extents, rgbaColor=box.rgba, **self._c)
            body = p.createMultiBody(
                0.0, col, vis, basePosition=box.centre, baseOrientation=p.getQuaternionFromEuler(box.rpy), **self._c
            )
            p.changeDynamics(body, -1, lateralFriction=box.friction, **self._c)
            self._fixture_ids.append(body)
        if held_shape == "cylinder":  # PyBullet's cylinders lie along their z axis, as the held object's axis
            r, length = float(held_half_extents[0]), 2.0 * float(held_half_extents[2])
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=r, height=length, **self._c)
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=r, length=length, rgbaColor=held_rgba, **self._c)
        else:
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=held_half_extents, **self._c)
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=held_half_extents, rgbaColor=held_rgba, **self._c)
        self.held_id = p.createMultiBody(HELD_MASS, col, vis, basePosition=(0, 0, 1), **self._c)
        p.changeDynamics(self.held_id, -1, lateralFriction=0.6, **self._c)
        for link in range(-1, robot.N_JOINTS):  # the grasped object never collides with the arm itself
            p.setCollisionFilterPair(self.robot_id, self.held_id, link, -1, 0, **self._c)

    def reset(self, q: np.ndarray, fixtures: Sequence[Box]) -> None:
        for body, box in zip(self._fixture_ids, fixtures, strict=True):
            p.resetBasePositionAndOrientation(body, box.centre, p.getQuaternionFromEuler(box.rpy), **self._c)
        for j in self._joints:
            p.resetJointState(self.robot_id, j, float(q[j]), 0.0, **self._c)
        self.set_joint_targets(q)
        self._push = None
        self.peak_contact_force = 0.0
        self.touched = False
        self._release()
        ls = p.getLinkState(self.robot_id, robot.EE_LINK_INDEX, computeForwardKinematics=True, **self._c)
        pos, orn = p.multiplyTransforms(ls[4], ls[5], self._grasp_pos, (0, 0, 0, 1))
        p.resetBasePositionAndOrientation(self.held_id, pos, orn, **self._c)
        p.resetBaseVelocity(self.held_id, (0, 0, 0), (0, 0, 0), **self._c)
        # Constraint frames are relative to the link's centre of mass, not its URDF frame.
        inv_pos, inv_orn = p.invertTransform(ls[2], ls[3])
        frame_pos, frame_orn = p.multiplyTransforms(inv_pos, inv_orn, self._grasp_pos, (0, 0, 0, 1))
        force, torque = self.compliance.grasp_max_force, self.compliance.torque
        self._grasp = self._constrain(p.JOINT_FIXED, min(force, torque), frame_pos, frame_orn)
        if torque < force:
            self._grasp_extra = self._constrain(p.JOINT_POINT2POINT, force - torque, frame_pos, frame_orn)
        self._axial_prev = 0.0

    def _constrain(self, kind: int, max_force: float, frame_pos, frame_orn) -> int:
        uid = p.createConstraint(
            self.robot_id,
            robot.EE_LINK_INDEX,
            self.held_id,
            -1,
            kind,
            (0, 0, 0),
            frame_pos,
            (0, 0, 0),
            parentFrameOrientation=frame_orn,
            **self._c,
        )
        p.changeConstraint(uid, maxForce=max_force, **self._c)
        return uid

    def _release(self) -> None:
        for uid in (self._grasp, self._grasp_extra):
            if uid >= 0:
                p.removeConstraint(uid, **self._c)
        self._grasp = self._grasp_extra = -1

    def watch_touches(self, fixture: int) -> None:
        self._watched = int(fixture)

    def move_fixtures(self, fixtures: Sequence[Box]) -> None:
        """Move the fixtures mid-episode (a goal shift); they are static, so they are placed, not driven."""
        for body, box in zip(self._fixture_ids, fixtures, strict=True):
            p.resetBasePositionAndOrientation(body, box.centre, p.getQuaternionFromEuler(box.rpy), **self._c)

    def push(self, force: np.ndarray, substeps: int, on: str) -> None:
        """A world-frame force (N) on the held object's centre or the flange for the next ``substeps`` ticks."""
        body, link = (self.held_id, -1) if on == "object" else (self.robot_id, robot.EE_LINK_INDEX)
        self._push = [tuple(float(v) for v in force), int(substeps), body, link]

    def scale_held_dynamics(self, mass: float, friction: float) -> None:
        """The held object's mass and friction times these factors (1, 1: as built)."""
        p.changeDynamics(self.held_id, -1, mass=HELD_MASS * mass, lateralFriction=0.6 * friction, **self._c)

    # -- control -----------------------------------------------------------------------------------
    def set_joint_targets(self, q_target: np.ndarray) -> None:
        p.setJointMotorControlArray(
            self.robot_id,
            self._joints,
            p.POSITION_CONTROL,
            targetPositions=[float(v) for v in q_target],
            forces=[self.compliance.joint_max_force] * robot.N_JOINTS,
            positionGains=[self.compliance.joint_position_gain] * robot.N_JOINTS,
            **self._c,
        )

    def step(self, n_substeps: int) -> None:
        for _ in range(n_substeps):
            if self._axial_extra and self._grasp >= 0:
                self._hold_axially()
            if self._push is not None:
                self._apply_push()
            p.stepSimulation(**self._c)
            self.peak_contact_force = max(self.peak_contact_force, self.contact_force())
            if self._watched is not None and not self.touched:
                body = self._fixture_ids[self._watched]
                hits = p.getContactPoints(bodyA=body, **self._c)
                self.touched = any(c[2] in (self.robot_id, self.held_id) for c in hits)
        if self._grasp >= 0 and self._slip() > self.compliance.grasp_slip_limit:
            self._release()

    def _apply_push(self) -> None:
        force, left, body, link = self._push
        at = (
            p.getBasePositionAndOrientation(body, **self._c)[0]
            if link < 0
            else p.getLinkState(body, link, **self._c)[4]
        )
        p.applyExternalForce(body, link, force, at, p.WORLD_FRAME, **self._c)  # lasts one stepSimulation
        self._push = None if left <= 1 else [force, left - 1, body, link]

    def _hold_axially(self) -> None:
        """The axial spring-damper for the next tick (external forces last one ``stepSimulation``). Plain floats:
        this runs every tick, and NumPy's per-call overhead on 3-vectors was most of its cost."""
        c = self._c
        link, (x, y, z, w) = p.getLinkState(self.robot_id, robot.EE_LINK_INDEX, **c)[4:6]  # as of the last tick
        ax, ay, az = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)  # the flange's z axis
        h = self._grasp_pos[2]
        at = (link[0] + h * ax, link[1] + h * ay, link[2] + h * az)
        pos = p.getBasePositionAndOrientation(self.held_id, **c)[0]
        along = (pos[0] - at[0]) * ax + (pos[1] - at[1]) * ay + (pos[2] - at[2]) * az
        rate = (along - self._axial_prev) * robot.PHYSICS_HZ
        self._axial_prev = along
        beyond = max(0.0, abs(along) - AXIAL_HOLD_SLACK)  # slack: free motion stays the constraint's alone
        if beyond == 0.0:
            return
        force = -self._axial_k * beyond * (1.0 if along > 0 else -1.0) - self._axial_c * rate
        force = min(self._axial_extra, max(-self._axial_extra, force))
        f = (force * ax, force * ay, force * az)
        p.applyExternalForce(self.held_id, -1, f, pos, p.WORLD_FRAME, **c)
        p.applyExternalForce(self.robot_id, robot.EE_LINK_INDEX, (-f[0], -f[1], -f[2]), at, p.WORLD_FRAME, **c)

    def _slip(self) -> float:
        """How far (m) the held object's farthest keypoint is from where the grasp holds it: sliding and turning
        both count."""
        ls = p.getLinkState(self.robot_id, robot.EE_LINK_INDEX, computeForwardKinematics=True, **self._c)
        held_at, held_orn = p.multiplyTransforms(ls[4], ls[5], self._grasp_pos, (0, 0, 0, 1))
        rot = np.array(p.getMatrixFromQuaternion(held_orn)).reshape(3, 3)
        rest = np.asarray(held_at)[None, :] + self._kp_local @ rot.T
        return float(np.max(np.linalg.norm(self.held_keypoints() - rest, axis=1)))

    # -- state -------------------------------------------------------------------------------------
    def contact_force(self) -> float:
        """The summed normal force (N) between the held object and the fixtures, now."""
        fixtures = self._fixture_ids
        return float(sum(c[9] for c in p.getContactPoints(bodyA=self.held_id, **self._c) if c[2] in fixtures))

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        states = p.getJointStates(self.robot_id, self._joints, **self._c)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def held_keypoints(self) -> np.ndarray:
        pos, orn = p.getBasePositionAndOrientation(self.held_id, **self._c)
        rot = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return np.asarray(pos)[None, :] + self._kp_local @ rot.T

    @property
    def grasp_intact(self) -> bool:
        return self._grasp >= 0

    def render(self, width: int, height: int, target) -> np.ndarray:
        view = p.computeViewMatrixFromYawPitchRoll(target, 0.75, 35, -25, 0, 2, **self._c)
        proj = p.computeProjectionMatrixFOV(50, width / height, 0.05, 5.0, **self._c)
        img = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER, **self._c)
        return np.asarray(img[2], dtype=np.uint8).reshape(height, width, 4)[..., :3].copy()

    @property
    def closed(self) -> bool:
        return not self._finalizer.alive

    def close(self) -> None:
        self._finalizer()


def _urdf_with_link_change(change: tuple[float, ...]) -> bytes:
    """The arm's URDF with joint j's origin moved ``change[j]`` m further along itself, and its meshes' paths
    made absolute (the file is written elsewhere)."""
    import xml.etree.ElementTree as ET

    root = ET.parse(robot.URDF_PATH).getroot()
    here = os.path.dirname(robot.URDF_PATH)
    for mesh in root.iter("mesh"):
        mesh.set("filename", os.path.join(here, mesh.get("filename")))
    joints = {j.get("name"): j for j in root.iter("joint")}
    for name, d in zip(robot.JOINT_NAMES, change, strict=True):
        if d:
            origin = joints[name].find("origin")
            xyz = np.array([float(v) for v in origin.get("xyz").split()])
            xyz = xyz * (1.0 + d / np.linalg.norm(xyz))
            origin.set("xyz", " ".join(repr(float(v)) for v in xyz))
    return ET.tostring(root)


def _disconnect(client: int) -> None:
    if p.isConnected(physicsClientId=client):
        p.disconnect(physicsClientId=client)
