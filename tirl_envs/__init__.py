"""tirl_envs: PyBullet Kuka iiwa tasks for time-invariant IRL, expert demos and the paper's test protocol.

Importing this package registers the envs with Gymnasium.
"""
from __future__ import annotations

from gymnasium.envs.registration import register, registry

__version__ = "0.2.0"

#: id -> entry point. The envs truncate themselves at their horizon; no registry max_episode_steps.
ENVS: dict[str, str] = {
    "TIRL-Place-v0": "tirl_envs.envs.place:PlaceEnv",
    "TIRL-PegHole-v0": "tirl_envs.envs.peg_hole:PegHoleEnv",
}

for _env_id, _entry_point in ENVS.items():
    if _env_id not in registry:
        register(id=_env_id, entry_point=_entry_point)


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra to install."""


def check_env_id(env_id: str) -> str:
    if env_id not in ENVS:
        raise ValueError(f"unknown env id {env_id!r}; known: {sorted(ENVS)}")
    return env_id
