"""A Stable-Baselines3 VecEnv that steps its first env in this process while worker processes step the rest.

On a machine with as many cores as envs, SB3's ``SubprocVecEnv`` runs every env in a worker and leaves the
parent waiting on pipes: with 2 envs on 2 cores, three processes compete for two cores and each step pays a
round trip per env. ``HybridVecEnv`` sends the workers their actions first, steps env 0 itself meanwhile, and
then collects the workers' results, so N envs take N processes and N - 1 round trips. Its transitions are
those of ``DummyVecEnv`` on the same env functions and seeds (tested); only where they are computed differs.

    from tirl_envs.vector import HybridVecEnv
    venv = HybridVecEnv([lambda: gym.make("TIRL-Place-v0")] * 2)   # SAC("MultiInputPolicy", venv)

``spin_s`` (ours, off by default) makes the parent and the workers busy-wait up to that long for each other's
messages before they block. A blocked process is woken by the kernel, and on this project's virtual machine a
pipe round trip takes ~180 µs blocked against ~70 µs spinning; a step is ~2.5 ms. Spinning burns a core while
it waits, so use it only with a core for every env and nothing else on them.

Requires stable-baselines3 (the ``rl`` extra). ``python -m benchmarks.perf_vec`` measures it against
``SubprocVecEnv`` and ``AsyncVectorEnv``.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import time
import weakref
from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper


class HybridVecEnv(VecEnv):
    """``env_fns[0]`` runs in this process, ``env_fns[1:]`` in a ``SubprocVecEnv`` (``start_method`` as
    there: None means forkserver where available, else spawn). ``spin_s`` >= 0: seconds to busy-wait for a
    message before blocking (0: never; see the module's docstring). The workers are closed by ``close()``, or
    when this object is garbage-collected or the interpreter exits."""

    def __init__(
        self, env_fns: Sequence[Callable[[], gym.Env]], *, start_method: str | None = None, spin_s: float = 0.0
    ):
        env_fns = list(env_fns)
        if not env_fns or not all(callable(f) for f in env_fns):
            raise ValueError(f"env_fns must be a non-empty list of callables that make envs, got {env_fns!r}")
        if (
            isinstance(spin_s, bool)
            or not isinstance(spin_s, (int, float))
            or not math.isfinite(spin_s)
            or not 0 <= spin_s <= 1
        ):
            raise ValueError(f"spin_s must be a number of seconds in [0, 1] (0: never spin), got {spin_s!r}")
        self.spin_s = float(spin_s)
        self.local = DummyVecEnv(env_fns[:1])
        if len(env_fns) == 1:
            self.remote = None
        elif self.spin_s > 0:
            self.remote = _SpinningSubprocVecEnv(env_fns[1:], start_method=start_method, spin_s=self.spin_s)
        else:
            self.remote = SubprocVecEnv(env_fns[1:], start_method=start_method)
        if self.remote is not None and (
            self.remote.observation_space != self.local.observation_space
            or self.remote.action_space != self.local.action_space
        ):
            self.close()
            raise ValueError(
                "every env must have the same observation and action spaces; env 0 has "
                f"{self.local.observation_space} / {self.local.action_space}, the others "
                f"{self.remote.observation_space} / {self.remote.action_space}"
            )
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
            _spin_until_readable(self.remote.remotes, self.spin_s)
            outs.append(self.remote.step_wait())
        obs, rews, dones, infos = zip(*outs)
        self.reset_infos = [info for part in self._parts for info in part.reset_infos]
        # rewards as float32, as DummyVecEnv and SB3's buffers hold them
        return (
            _concat_obs(obs),
            np.concatenate(rews).astype(np.float32),
            np.concatenate(dones),
            [info for part_infos in infos for info in part_infos],
        )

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
        return self._gather(
            indices, lambda part, idx: part.env_method(method_name, *method_args, indices=idx, **method_kwargs)
        )

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return self._gather(indices, lambda part, idx: part.env_is_wrapped(wrapper_class, idx))

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [img for part in self._parts for img in part.get_images()]


def _spin_until_readable(conns, spin_s: float) -> None:
    """Busy-wait until every connection has a message, for at most ``spin_s`` seconds."""
    if spin_s <= 0:
        return
    deadline = time.perf_counter() + spin_s
    while not all(c.poll(0) for c in conns) and time.perf_counter() < deadline:
        pass


class _SpinningConnection:
    """A worker's end of its pipe whose ``recv`` spins before it blocks (see ``HybridVecEnv``)."""

    def __init__(self, conn, spin_s: float):
        self._conn, self._spin_s = conn, spin_s

    def recv(self):
        _spin_until_readable((self._conn,), self._spin_s)
        return self._conn.recv()

    def send(self, obj) -> None:
        self._conn.send(obj)

    def close(self) -> None:
        self._conn.close()


def _spinning_worker(remote, parent_remote, env_fn_wrapper, spin_s: float) -> None:
    from stable_baselines3.common.vec_env.subproc_vec_env import _worker  # SB3's command loop, unchanged

    _worker(_SpinningConnection(remote, spin_s), parent_remote, env_fn_wrapper)


class _SpinningSubprocVecEnv(SubprocVecEnv):
    """``SubprocVecEnv`` whose workers spin before blocking on the next command."""

    def __init__(self, env_fns, *, start_method: str | None, spin_s: float):
        # SubprocVecEnv.__init__ with another process target; the rest of the class is SB3's
        self.waiting, self.closed = False, False
        if start_method is None:
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        ctx = mp.get_context(start_method)
        self.remotes, self.work_remotes = zip(*[ctx.Pipe() for _ in env_fns])
        self.processes = []
        for work_remote, remote, env_fn in zip(self.work_remotes, self.remotes, env_fns):
            process = ctx.Process(
                target=_spinning_worker, daemon=True, args=(work_remote, remote, CloudpickleWrapper(env_fn), spin_s)
            )
            process.start()
            self.processes.append(process)
            work_remote.close()
        self.remotes[0].send(("get_spaces", None))
        observation_space, action_space = self.remotes[0].recv()
        VecEnv.__init__(self, len(env_fns), observation_space, action_space)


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
