"""Physics backends. The env talks to physics only through ``Backend``: PyBullet (the default) and MuJoCo
(``tirl_envs.backends.mujoco_backend``, imported only when asked for, since robosuite and mujoco are an extra)."""

from tirl_envs.backends.base import COMPLIANT, STIFF, Backend, Compliance
from tirl_envs.backends.pybullet_backend import PyBulletBackend

__all__ = ["Backend", "Compliance", "COMPLIANT", "STIFF", "PyBulletBackend"]
