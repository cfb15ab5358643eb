"""Physics backends. The env talks to physics only through ``Backend``; PyBullet is the one shipped."""
from tirl_envs.backends.base import COMPLIANT, STIFF, Backend, Compliance
from tirl_envs.backends.pybullet_backend import PyBulletBackend

__all__ = ["Backend", "Compliance", "COMPLIANT", "STIFF", "PyBulletBackend"]
