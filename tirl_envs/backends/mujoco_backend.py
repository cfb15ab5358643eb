"""MuJoCo backend: the scene is composed from robosuite 1.5.1's model classes (an empty arena, the IIWA robot
model, primitive boxes), compiled once, then driven directly through ``mujoco`` (no robosuite env loop).

* **Arm.** robosuite's IIWA MJCF (an iiwa 7, ``robot.arm("mujoco")``) with its own damping, armature and
  friction loss. Its torque motors are replaced by joint position servos (``kp = SERVO_KP``, critically damped,
  torque bounded by the iiwa's own limits from the same file), with gravity compensation on the links: a
  position-controlled arm, as PyBullet's position control is.
* **Grasp.** The same model as PyBullet's: a hold whose force is bounded. The held box hangs from the flange on
  3 slide and 3 hinge joints through its centre, each pulled back to its rest by a stiff servo whose force is
  bounded by ``compliance.grasp_max_force`` (N), the slide along the object's axis by ``compliance.axial_force``
  and the hinges by ``compliance.torque`` (N m). A blocked object is pushed sideways or turned in the grasp; once
  an end of it (a keypoint) is ``compliance.grasp_slip_limit`` from where the grasp holds it, the servos are
  switched off: six unforced joints make it a free body, and it falls.
* **Time step.** ``SUBSTEPS_PER_TICK`` MuJoCo steps per 1/240 s physics tick (the control rates stay those of
  ``robot.PHYSICS_HZ``): the stiff grasp servos need the shorter step to stay stable.
* **Contacts.** The arm collides with the floor and the fixtures, never with the held object (collision bits).
  Between the held object and a fixture the friction is PyBullet's combined coefficient, the product of the
  two (0.6 x 0.1 on PegHole's chamfer): each fixture geom carries that product and a higher priority, since
  MuJoCo would otherwise take the larger of the two (0.6), and a peg could not slide down the chamfer.
"""

from __future__ import annotations

import atexit
import os
import weakref
from typing import Sequence

import numpy as np

from tirl_envs import MissingExtraError, robot
from tirl_envs.backends.base import COMPLIANT, Compliance
from tirl_envs.tasks import Box, keypoints_in_object_frame

HELD_MASS = 0.1  # kg, as in PyBullet
HELD_FRICTION = 0.6  # as in PyBullet
#: Joint servo stiffness (N m / rad), critically damped; enough to track a 5 Hz joint plan within a few mrad.
SERVO_KP = 20000.0
#: Stiffness of the grasp's restoring servos (N/m on slides, N m/rad on hinges), below their force bound: a 5 N
#: push moves the object 0.5 mm before it slides, so in free motion it stays within 1 mm of the kinematic model.
GRASP_KP_SLIDE = 10000.0
GRASP_KP_HINGE = 20.0
SUBSTEPS_PER_TICK = 2
_GRASP_ARMATURE = 1e-4
_HELD_BITS, _ARM_BITS = 2, 1  # collision bits: the held object and the arm never touch each other


def _import_mujoco():
    try:
        import mujoco
        from robosuite.models import MujocoWorldBase
        from robosuite.models.arenas import EmptyArena
        from robosuite.models.objects import BoxObject, CylinderObject
        from robosuite.models.robots import IIWA
    except ImportError as e:
        raise MissingExtraError(
            f"backend='mujoco' needs robosuite and mujoco ({e}): pip install -e '.[mujoco]'"
        ) from None
    return mujoco, MujocoWorldBase, EmptyArena, BoxObject, CylinderObject, IIWA


def _quat(rpy) -> str:
    """MuJoCo quaternion (w x y z) of roll-pitch-yaw (extrinsic x, y, z, as PyBullet's getQuaternionFromEuler)."""
    r, p, y = (0.5 * float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    q = (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
    return " ".join(f"{v:.12g}" for v in q)


def _set_collision_bits(element, contype: int, conaffinity: int) -> None:
    """Set the collision bits of every collision geom under ``element`` (robosuite marks its visual-only geoms
    with contype = conaffinity = 0; those stay out of contact)."""
    for geom in element.iter("geom"):
        if not (geom.get("contype") == "0" and geom.get("conaffinity") == "0"):
            geom.set("contype", str(contype))
            geom.set("conaffinity", str(conaffinity))


class MuJoCoBackend:
    """One compiled MuJoCo world per instance; see the module docstring for the arm, grasp and contacts."""

    def __init__(self, compliance: Compliance = COMPLIANT) -> None:
        self.compliance = compliance
        self._mj, *self._models = _import_mujoco()
        self.model = self.data = None
        self._kp_local = keypoints_in_object_frame()
        self._resources: dict = {}
        self._finalizer = weakref.finalize(self, _free, self._resources)
        self._watched = None  # a fixture's index whose touches are watched (watch_touches)
        self.touched = False

    # -- scene -------------------------------------------------------------------------------------
    def build(self, fixtures: Sequence[Box], held_half_extents, held_rgba, held_shape: str = "box") -> None:
        mj = self._mj
        World, EmptyArena, BoxObject, CylinderObject, IIWA = self._models
        world = World()
        option = world.root.find("option")
        option.set("timestep", f"{1.0 / (robot.PHYSICS_HZ * SUBSTEPS_PER_TICK):.12g}")
        option.set("integrator", "implicitfast")
        arena = EmptyArena()
        for geom in arena.worldbody.iter("geom"):
            if geom.get("name") == "floor":
                geom.set("contype", "1")
                geom.set("conaffinity", str(_ARM_BITS | _HELD_BITS))
        world.merge(arena)
        arm = IIWA()
        motors = list(arm.actuator)
        for motor in motors:  # torque motors -> position servos bounded by the same torque limits
            arm.actuator.remove(motor)
            servo = motor.makeelement(
                "position",
                {
                    "name": motor.get("name").replace("torq", "servo"),
                    "joint": motor.get("joint"),
                    "kp": f"{SERVO_KP:g}",
                    "dampratio": "1",
                    "forcelimited": "true",
                    "forcerange": motor.get("ctrlrange"),
                    "ctrllimited": "false",
                },
            )
            arm.actuator.append(servo)
        for body in arm.worldbody.iter("body"):
            body.set("gravcomp", "1")
        flange = next(b for b in arm.worldbody.iter("body") if b.get("name", "").endswith(robot.arm("mujoco").ee_link))
        grasp = flange.makeelement("body", {"name": "grasp", "pos": f"0 0 {robot.HELD_CENTRE_OFFSET:g}"})
        grasp.append(grasp.makeelement("inertial", {"pos": "0 0 0", "mass": "1e-4", "diaginertia": "1e-8 1e-8 1e-8"}))
        for kind, axis in [("slide", a) for a in ("1 0 0", "0 1 0", "0 0 1")] + [
            ("hinge", a) for a in ("1 0 0", "0 1 0", "0 0 1")
        ]:
            name = f"grasp_{kind}_{axis.index('1') // 2}"
            grasp.append(
                grasp.makeelement(
                    "joint", {"name": name, "type": kind, "axis": axis, "armature": f"{_GRASP_ARMATURE:g}"}
                )
            )
            kp = GRASP_KP_SLIDE if kind == "slide" else GRASP_KP_HINGE
            if kind == "hinge":
                bound = self.compliance.torque
            else:
                bound = self.compliance.axial_force if name == "grasp_slide_2" else self.compliance.grasp_max_force
            arm.actuator.append(
                arm.actuator.makeelement(
                    "position",
                    {
                        "name": f"servo_{name}",
                        "joint": name,
                        "kp": f"{kp:g}",
                        "dampratio": "1",
                        "forcelimited": "true",
                        "forcerange": f"{-bound:g} {bound:g}",
                    },
                )
            )
        _set_collision_bits(arm.worldbody, 0, _ARM_BITS)
        world.merge(arm)
        for i, box in enumerate(fixtures):
            obj = BoxObject(
                name=f"fixture{i}",
                size=box.half_extents,
                rgba=box.rgba,
                friction=(box.friction * HELD_FRICTION, 0.005, 0.0001),
                joints=None,
            )
            _set_collision_bits(obj.get_obj(), 1, 1 | _HELD_BITS)
            for geom in obj.get_obj().iter("geom"):
                geom.set("priority", "1")  # this geom's (PyBullet-combined) friction rules its contacts
            world.worldbody.append(obj.get_obj())
        friction = (HELD_FRICTION, 0.005, 0.0001)
        if held_shape == "cylinder":  # along its z axis, the held object's axis
            r, half = float(held_half_extents[0]), float(held_half_extents[2])
            held = CylinderObject(
                name="held",
                size=(r, half),
                rgba=held_rgba,
                density=HELD_MASS / (np.pi * r * r * 2 * half),
                friction=friction,
                joints=None,
            )
        else:
            volume = 8 * float(np.prod(held_half_extents))
            held = BoxObject(
                name="held",
                size=held_half_extents,
                rgba=held_rgba,
                density=HELD_MASS / volume,
                friction=friction,
                joints=None,
            )  # rigidly part of the grasp body
        held_body = held.get_obj()
        held_body.set("pos", "0 0 0")
        _set_collision_bits(held_body, _HELD_BITS, _HELD_BITS)
        grasp.append(held_body)
        flange.append(grasp)  # the flange element is already in the world (merge shares elements)
        self.model = mj.MjModel.from_xml_string(world.get_xml())
        self.data = mj.MjData(self.model)
        m = self.model
        self._arm_qpos = np.array([m.jnt_qposadr[m.joint(f"robot0_{n}").id] for n in robot.arm("mujoco").joint_names])
        self._arm_dof = np.array([m.jnt_dofadr[m.joint(f"robot0_{n}").id] for n in robot.arm("mujoco").joint_names])
        self._arm_act = np.array([m.actuator(f"robot0_servo_j{i}").id for i in range(1, 8)])
        grasp_joints = [j for j in range(m.njnt) if m.joint(j).name.startswith("grasp_")]
        self._grasp_qpos = m.jnt_qposadr[grasp_joints]
        self._grasp_dof = m.jnt_dofadr[grasp_joints]
        self._grasp_act = np.array([m.actuator(f"servo_{m.joint(j).name}").id for j in grasp_joints])
        # what a release switches off and a reset restores: the force bound, stiffness and damping (the damping
        # too, since implicit integration would otherwise keep damping the clamped servo)
        self._grasp_servo = {
            k: getattr(m, k)[self._grasp_act].copy()
            for k in ("actuator_forcerange", "actuator_gainprm", "actuator_biasprm")
        }
        self._fixture_bodies = [m.body(f"fixture{i}_main").id for i in range(len(fixtures))]
        self._held_body = m.body(held_body.get("name")).id
        # the geoms whose friction rules the held object's contacts: its own and the fixtures' (see the module
        # docstring), with their built values, which scale_held_dynamics multiplies
        bodies = set(self._fixture_bodies) | {self._held_body}
        self._friction_geoms = np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] in bodies])
        self._built_friction = m.geom_friction[self._friction_geoms, 0].copy()
        self._built_mass = float(m.body_mass[self._held_body])
        self._push = None
        self._fixture_set = frozenset(self._fixture_bodies)
        self._force6 = np.zeros(6)
        self.peak_contact_force = 0.0  # N, since the last reset
        self._flange_body = m.body(f"robot0_{robot.arm('mujoco').ee_link}").id
        # each joint's body: its position in its parent is the link a LinkLength changes
        self._joint_bodies = np.array(
            [m.jnt_bodyid[m.joint(f"robot0_{n}").id] for n in robot.arm("mujoco").joint_names]
        )
        self._built_link_pos = m.body_pos[self._joint_bodies].copy()
        self._intact = True

    def set_link_change(self, change) -> None:
        """The arm's links lengthened by ``change`` (7,) m (None: the MJCF's arm) from the next ``reset`` on:
        each joint's body moves along its position in its parent."""
        pos = self._built_link_pos
        if change is not None:
            d = np.asarray(change, dtype=np.float64)
            norms = np.linalg.norm(pos, axis=1)
            pos = pos * (1.0 + np.divide(d, norms, out=np.zeros(7), where=norms > 0))[:, None]
        self.model.body_pos[self._joint_bodies] = pos

    def reset(self, q: np.ndarray, fixtures: Sequence[Box]) -> None:
        mj, m, d = self._mj, self.model, self.data
        for body, box in zip(self._fixture_bodies, fixtures, strict=True):
            m.body_pos[body] = box.centre
            m.body_quat[body] = np.array(_quat(box.rpy).split(), dtype=np.float64)
        mj.mj_resetData(m, d)
        self._push = None
        self.peak_contact_force = 0.0
        self.touched = False
        d.qpos[self._arm_qpos] = q
        d.qpos[self._grasp_qpos] = 0.0
        self.set_joint_targets(q)
        for k, v in self._grasp_servo.items():  # re-grasp
            getattr(m, k)[self._grasp_act] = v
        self._intact = True
        mj.mj_forward(m, d)

    def move_fixtures(self, fixtures: Sequence[Box]) -> None:
        """Move the fixtures mid-episode (a goal shift): they are static bodies, placed by the model."""
        m = self.model
        for body, box in zip(self._fixture_bodies, fixtures, strict=True):
            m.body_pos[body] = box.centre
            m.body_quat[body] = np.array(_quat(box.rpy).split(), dtype=np.float64)
        self._mj.mj_forward(m, self.data)

    def push(self, force: np.ndarray, substeps: int, on: str) -> None:
        """A world-frame force (N) on the held object or the flange for the next ``substeps`` ticks."""
        self._push = (
            np.asarray(force, dtype=np.float64),
            int(substeps),
            self._held_body if on == "object" else self._flange_body,
        )

    def scale_held_dynamics(self, mass: float, friction: float) -> None:
        """The held object's mass and friction times these factors (1, 1: as built)."""
        m = self.model
        m.body_mass[self._held_body] = self._built_mass * mass
        m.geom_friction[self._friction_geoms, 0] = self._built_friction * friction

    # -- control -----------------------------------------------------------------------------------
    def set_joint_targets(self, q_target: np.ndarray) -> None:
        self.data.ctrl[self._arm_act] = q_target  # the grasp servos' targets stay 0 (their rest)

    def step(self, n_substeps: int) -> None:
        if self._push is not None:  # the push's ticks with the force on, then the rest without
            force, ticks, body = self._push
            pushed = min(ticks, n_substeps)
            self.data.xfrc_applied[body, :3] = force
            self._ticks(pushed)
            self.data.xfrc_applied[body, :3] = 0.0
            self._push = None if ticks <= n_substeps else (force, ticks - n_substeps, body)
            n_substeps -= pushed
        if n_substeps:
            self._ticks(n_substeps)
        if self._intact and self._slip() > self.compliance.grasp_slip_limit:
            for k in self._grasp_servo:  # let go: six unforced joints, a free body
                getattr(self.model, k)[self._grasp_act] = 0.0
            self._intact = False

    def _ticks(self, n: int) -> None:
        """n physics ticks (each SUBSTEPS_PER_TICK MuJoCo steps, as one mj_step call of nstep would take), the
        peak contact force read after each."""
        for _ in range(n):
            self._mj.mj_step(self.model, self.data, nstep=SUBSTEPS_PER_TICK)
            self.peak_contact_force = max(self.peak_contact_force, self.contact_force())
            if self._watched is not None and not self.touched:
                self.touched = self._touching(self._fixture_bodies[self._watched])

    def watch_touches(self, fixture: int) -> None:
        self._watched = int(fixture)

    def _touching(self, body: int) -> bool:
        """Whether a moving body (the arm, the held object) touches ``body`` now."""
        m, d = self.model, self.data
        for i in range(d.ncon):
            b1, b2 = m.geom_bodyid[d.contact[i].geom1], m.geom_bodyid[d.contact[i].geom2]
            other = b2 if b1 == body else b1 if b2 == body else None
            if other is not None and m.body_weldid[other] != 0:
                return True
        return False

    def contact_force(self) -> float:
        """The summed normal force (N) between the held object and the fixtures, now."""
        m, d, held, total = self.model, self.data, self._held_body, 0.0
        for i in range(d.ncon):
            b1, b2 = m.geom_bodyid[d.contact[i].geom1], m.geom_bodyid[d.contact[i].geom2]
            if (b1 == held and b2 in self._fixture_set) or (b2 == held and b1 in self._fixture_set):
                self._mj.mj_contactForce(m, d, i, self._force6)
                total += abs(float(self._force6[0]))
        return total

    def _slip(self) -> float:
        """How far (m) the held object's farthest keypoint is from where the grasp holds it (the flange's frame,
        moved to the grasp point): sliding and turning both count."""
        d, f = self.data, self._flange_body
        rot = d.xmat[f].reshape(3, 3)
        rest = d.xpos[f] + rot @ np.array([0.0, 0.0, robot.HELD_CENTRE_OFFSET]) + self._kp_local @ rot.T
        return float(np.max(np.linalg.norm(self.held_keypoints() - rest, axis=1)))

    # -- state -------------------------------------------------------------------------------------
    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.qpos[self._arm_qpos].copy(), self.data.qvel[self._arm_dof].copy()

    def held_keypoints(self) -> np.ndarray:
        d = self.data
        return d.xpos[self._held_body][None, :] + self._kp_local @ d.xmat[self._held_body].reshape(3, 3).T

    @property
    def grasp_intact(self) -> bool:
        return self._intact

    def render(self, width: int, height: int, target) -> np.ndarray:
        mj = self._mj
        _gl_context().make_current()
        res = self._resources
        if res.get("context") is None:
            self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, width)
            self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, height)
            res["scene"] = mj.MjvScene(self.model, maxgeom=2000)
            res["context"] = mj.MjrContext(self.model, mj.mjtFontScale.mjFONTSCALE_100)
        mj.mjr_setBuffer(mj.mjtFramebuffer.mjFB_OFFSCREEN, res["context"])
        cam = mj.MjvCamera()
        cam.lookat[:] = target
        cam.distance, cam.azimuth, cam.elevation = 0.75, 125.0, -25.0  # the view of PyBullet's yaw 35
        option = mj.MjvOption()
        option.geomgroup[:] = 0
        option.geomgroup[1] = 1  # robosuite's visual geoms only, not the collision geoms drawn over them
        mj.mjv_updateScene(self.model, self.data, option, None, cam, mj.mjtCatBit.mjCAT_ALL, res["scene"])
        viewport = mj.MjrRect(0, 0, width, height)
        mj.mjr_render(viewport, res["scene"], res["context"])
        rgb = np.empty((height, width, 3), dtype=np.uint8)
        mj.mjr_readPixels(rgb, None, viewport, res["context"])
        return np.flipud(rgb).copy()

    @property
    def closed(self) -> bool:
        return not self._finalizer.alive

    def close(self) -> None:
        self._finalizer()


_GL_CONTEXT = None


def _gl_context():
    """One headless GL context per process, never freed: mujoco's EGL context release also releases the thread's
    EGL state, after which no new context loads GL, so renderers share this one (MuJoCo frees it at exit)."""
    global _GL_CONTEXT
    if _GL_CONTEXT is None:
        # chosen here, not by mujoco.gl_context, which reads MUJOCO_GL once at import (another library may
        # import mujoco early): headless EGL unless the user set MUJOCO_GL
        gl = os.environ.get("MUJOCO_GL", "egl").lower()
        if gl == "osmesa":
            from mujoco.osmesa import GLContext
        elif gl in ("egl", ""):
            from mujoco.egl import GLContext
        else:
            from mujoco.gl_context import GLContext
        _GL_CONTEXT = GLContext(640, 480)
        atexit.register(_free_gl_context)  # runs before mujoco's own atexit eglTerminate (registered earlier)
    return _GL_CONTEXT


def _free_gl_context() -> None:
    global _GL_CONTEXT
    if _GL_CONTEXT is not None:
        try:
            _GL_CONTEXT.free()
        except Exception:
            pass
        _GL_CONTEXT = None


def _free(resources: dict) -> None:
    context = resources.pop("context", None)
    if context is not None and _GL_CONTEXT is not None:
        try:
            _GL_CONTEXT.make_current()
            context.free()
        except Exception:  # at interpreter exit the GL display may already be gone, and the context with it
            pass
