"""tirl_envs: Kuka iiwa tasks (PyBullet and MuJoCo) for time-invariant IRL, expert demos and the paper's test protocol.

Importing this package registers the envs with Gymnasium. Gymnasium 1.x loads no env plugins, so a script
that does not import tirl_envs names the module in the id: ``gym.make("tirl_envs:TIRL-PegHole-v1")``.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from tirl_envs.version import __version__  # noqa: F401  (the one definition)

#: id -> entry point. The envs truncate themselves at their horizon and enforce reset-before-step themselves, so
#: ``gym.make`` adds no wrappers: it returns the env itself (see "Wrappers" in the env cards for why).
ENVS: dict[str, str] = {
    "TIRL-Place-v0": "tirl_envs.envs.place:PlaceEnv",
    "TIRL-PegHole-v1": "tirl_envs.envs.peg_hole:PegHoleEnv",
    "TIRL-PegHole-v0": "tirl_envs.envs.peg_hole_v0:PegHoleV0Env",  # tirl 1.0's success rule, for its results
}
#: The newest version of each task: what the presets, boards and CLI defaults run. Older ids stay registered
#: (and accepted by every command) so that results and checkpoints made on them can be rerun.
LATEST_ENVS: tuple[str, ...] = ("TIRL-Place-v0", "TIRL-PegHole-v1")


def register_envs() -> None:
    """Register every id of ``ENVS`` with Gymnasium (idempotent); runs on import."""
    for env_id, entry_point in ENVS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point, order_enforce=False, disable_env_checker=True)


register_envs()


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra to install."""


def require_extra(extra: str, *modules: str, what: str) -> None:
    """Raise ``MissingExtraError`` with the install line where one of ``modules`` is not installed, without
    importing them (so a command can check what it needs before any work)."""
    import importlib.util

    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise MissingExtraError(
            f'{what} needs {", ".join(missing)}: pip install -e ".[{extra}]" (from a checkout of tirl)'
        )


def same_task(a: str, b: str) -> bool:
    """Whether two env ids are versions of one task (``TIRL-PegHole-v0`` and ``-v1``): they share physics,
    demos, costs and checkpoints, and differ only in what their cards' version histories say."""
    from gymnasium.envs.registration import parse_env_id

    return parse_env_id(a)[:2] == parse_env_id(b)[:2]


def check_env_id(env_id: str) -> str:
    if env_id not in ENVS:
        raise ValueError(f"unknown env id {env_id!r}; known: {sorted(ENVS)}")
    return env_id
