"""A Stable-Baselines3 VecEnv that steps its first env in this process while worker processes step the rest.

On a machine with as many cores as envs, SB3's ``SubprocVecEnv`` runs every env in a worker and leaves the
parent waiting on pipes: with 2 envs on 2 cores, three processes compete for two cores and each step pays a
round trip per env. ``HybridVecEnv`` sends the workers their actions first, steps env 0 itself meanwhile, and
then collects the workers' results, so N envs take N processes and N - 1 round trips. Its transitions are
those of ``DummyVecEnv`` on the same env functions and seeds (tested); only where they are computed differs.

    from tirl_envs.vector import HybridVecEnv
    venv = HybridVecEnv([lambda: gym.make("TIRL-Place-v0")] * 2)   # SAC("MultiInputPolicy", venv)

Requires stable-baselines3 (the ``rl`` extra). ``python -m benchmarks.perf_vec`` measures it against
``SubprocVecEnv`` and ``AsyncVectorEnv``.
"""
from __future__ import annotations

import weakref
from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv


class HybridVecEnv(VecEnv):
    """``env_fns[0]`` runs in this process, ``env_fns[1:]`` in a ``SubprocVecEnv`` (``start_method`` as
    there: None means forkserver where available, else spawn). The workers are closed by ``close()``, or
    when this object is garbage-collected or the interpreter exits."""

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], *, start_method: str | None = None):
        env_fns = list(env_fns)
        if not env_fns or not all(callable(f) for f in env_fns):
            raise ValueError(f"env_fns must be a non-empty list of callables that make envs, got {env_fns!r}")
        self.local = DummyVecEnv(env_fns[:1])
        self.remote = SubprocVecEnv(env_fns[1:], start_method=start_method) if len(env_fns) > 1 else None
        if self.remote is not None and (self.remote.observation_space != self.local.observation_space
                                        or self.remote.action_space != self.local.action_space):
            self.close()
            raise ValueError("every env must have the same observation and action spaces; env 0 has "
                             f"{self.local.observation_space} / {self.local.action_space}, the others "
                             f"{self.remote.observation_space} / {self.remote.action_space}")
        super().__init__(len(env_fns), self.local.observation_space, self.local.action_space)
        self._finalizer = weakref.finalize(self, _close_all, self.local, self.remote)
        self._actions = None

    @property
    def _parts(self):
        return [self.local] if self.remote is None else [self.local, self.remote]

    # -- stepping ----------------------------------------------------------------------------------------
    def reset(self):
        for part, lo in zip(self._parts, (0, 1)):  # the seeds and options given by seed() / set_options()
            hi = lo + part.num_envs
            part._seeds, part._options = list(self._seeds[lo:hi]), list(self._options[lo:hi])
        outs = [part.reset() for part in self._parts]
        self.reset_infos = [info for part in self._parts for info in part.reset_infos]
        self._reset_seeds()
        self._reset_options()
        return _concat_obs(outs)

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        shape = (self.num_envs, *(self.action_space.shape or ()))
        if actions.shape != shape:
            raise ValueError(f"expected actions for {self.num_envs} envs of shape {shape}, got shape {actions.shape}")
        if np.issubdtype(actions.dtype, np.number) and not np.all(np.isfinite(actions)):
            # refused here, before a worker dies of it with only a broken pipe to show
            bad = sorted({int(i) for i in np.nonzero(~np.isfinite(actions))[0]})
            raise ValueError(f"actions must be finite (no NaN or inf); envs {bad} got {actions[bad].tolist()}")
        if self.remote is not None:
            self.remote.step_async(actions[1:])  # the workers start now ...
        self._actions = actions[:1]

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        actions, self._actions = self._actions, None
        self.local.step_async(actions)
        outs = [self.local.step_wait()]  # ... while env 0 steps here
        if self.remote is not None:
            outs.append(self.remote.step_wait())
        obs, rews, dones, infos = zip(*outs)
        self.reset_infos = [info for part in self._parts for info in part.reset_infos]
        # rewards as float32, as DummyVecEnv and SB3's buffers hold them
        return (_concat_obs(obs), np.concatenate(rews).astype(np.float32), np.concatenate(dones),
                [info for part_infos in infos for info in part_infos])

    def close(self) -> None:
        self._finalizer()

    # -- attributes and methods, by index --------------------------------------------------------------
    def _split(self, indices) -> list[tuple[VecEnv, list[int]]]:
        idx = list(self._get_indices(indices))
        bad = [i for i in idx if not 0 <= i < self.num_envs]
        if bad:
            raise IndexError(f"env indices {bad} out of range for {self.num_envs} envs")
        calls = []
        if 0 in idx:
            calls.append((self.local, [0]))
        if self.remote is not None and any(i > 0 for i in idx):
            calls.append((self.remote, [i - 1 for i in idx if i > 0]))
        return calls, idx

    def _gather(self, indices, call) -> list:
        calls, idx = self._split(indices)
        by_index = {}
        for part, part_idx in calls:
            offset = 0 if part is self.local else 1
            for i, value in zip(part_idx, call(part, part_idx)):
                by_index[i + offset] = value
        return [by_index[i] for i in idx]

    def get_attr(self, attr_name: str, indices=None) -> list:
        return self._gather(indices, lambda part, idx: part.get_attr(attr_name, idx))

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        for part, idx in self._split(indices)[0]:
            part.set_attr(attr_name, value, idx)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        return self._gather(indices, lambda part, idx: part.env_method(method_name, *method_args, indices=idx,
                                                                        **method_kwargs))

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return self._gather(indices, lambda part, idx: part.env_is_wrapped(wrapper_class, idx))

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [img for part in self._parts for img in part.get_images()]


def _concat_obs(parts):
    if isinstance(parts[0], dict):
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    if isinstance(parts[0], tuple):
        return tuple(np.concatenate([p[i] for p in parts]) for i in range(len(parts[0])))
    return np.concatenate(parts)


def _close_all(local: VecEnv, remote: VecEnv | None) -> None:
    if remote is not None and not remote.closed:
        remote.close()
    local.close()
