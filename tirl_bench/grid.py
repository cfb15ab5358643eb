"""The experiment grid: env x cost x context x seed, each cell trained and evaluated, resumable.

Results directory layout (every file written atomically):

    manifest.json          format, provenance (tirl version, results version, git commit), preset
    demos/<env>__<ctx>__s<seed>.npz   cached training demos
    cells/<cell>.json      one finished cell: config hash, metrics, history, wall times, episode rows
    cells/<cell>/cost/     the trained cost's checkpoint
    episodes.jsonl         every evaluated episode, with its cell keys and task fields
    cells.json             per-cell training metrics and wall times
    leaderboard.md/.json, *.png

A rerun on the same directory skips cells whose file exists with the same config hash, so a killed run
loses at most the cells in flight. The hash includes ``RESULTS_VERSION`` (``tirl_envs.version``), so cells
made by code that computes differently are recomputed. Each cell is deterministic and single-threaded, so
results do not depend on the worker count. A cell runs a *method* (``tirl_bench.methods``): train on the
demos, then act on the tasks.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import time
from concurrent.futures import as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from tirl_bench.pool import process_pool
from tirl_bench.presets import Preset, Variant
from tirl_bench.progress import Progress, kind_of
from tirl_envs import demos as demos_mod
from tirl_envs import protocol
from tirl_envs.demos import atomic_write_bytes
from tirl_envs.naive import NAIVE_MOVERS
from tirl_envs.splits import fingerprint as split_fingerprint
from tirl_envs.splits import split_tasks
from tirl_envs.tasks import scene_fingerprint
from tirl_envs.version import RESULTS_VERSION, provenance
from tirl_irl.evaluate import summarise
from tirl_irl.names import BASELINE_NAMES, PRIMITIVE_NAMES

RESULTS_FORMAT = "tirl-bench"
RESULTS_FORMAT_VERSION = 2  # 2: tirl 1.0's cells (methods, provenance); 1: tirl 0.x


@dataclass(frozen=True)
class Cell:
    env: str
    cost: str  # a cost name, a naive mover (``tirl_envs.naive.NAIVE_MOVERS``) or a baseline (``bc``)
    context: str
    seed: int
    variant: Variant = Variant()
    backend: str = "pybullet"  # the simulator of the training demos and of the home evaluation

    @property
    def key(self) -> str:
        home = "" if self.backend == "pybullet" else f"__{self.backend}"
        return f"{self.env}__{self.cost}__{self.context}__s{self.seed}__{self.variant.slug}{home}"

    @property
    def method(self) -> str:
        """The row name in the leaderboard: the cost, how it was trained, and on which simulator if not PyBullet."""
        return f"{self.cost} [{self.variant.label}]" + ("" if self.backend == "pybullet" else f" ({self.backend})")

    @property
    def label(self) -> str:
        """A short name for progress lines."""
        return f"{self.env.removeprefix('TIRL-')} {self.method} {self.context}/s{self.seed}"

    def to_dict(self) -> dict:
        return {
            "env": self.env,
            "cost": self.cost,
            "context": self.context,
            "seed": self.seed,
            "variant": self.variant.to_dict(),
            "backend": self.backend,
        }

    def targets(self, preset: Preset) -> list[tuple[str, float]]:
        """The (backend, control_hz) of each transfer evaluation of this cell."""
        from tirl_envs.robot import BACKENDS

        other = next(b for b in BACKENDS if b != self.backend)
        return [(self.backend if where == "home" else other, float(hz)) for where, hz in preset.transfer]


def cells_of(preset: Preset) -> list[Cell]:
    """Every cost under every variant; then the baselines (bc) and the movement primitives per env, context,
    seed and compliance; then,
    when ``preset.naive``, the naive movers once per context and compliance (they use no demos and no seed,
    so the first seed stands for all)."""
    cells = []
    for be in preset.backends:
        cells += [
            Cell(e, c, x, s, v, be)
            for v in preset.variants
            for e in preset.envs
            for x in preset.contexts
            for s in preset.seeds
            for c in preset.costs
        ]
        compliances = list(dict.fromkeys(v.compliant for v in preset.variants))
        for kind, names in (("baseline", preset.baselines), ("primitive", preset.primitives)):
            cells += [
                Cell(e, b, x, s, Variant("none", kind, compliant), be)
                for compliant in compliances
                for e in preset.envs
                for x in preset.contexts
                for s in preset.seeds
                for b in names
            ]
        if preset.naive:
            for compliant in compliances:
                cells += [
                    Cell(e, m, x, preset.seeds[0], Variant("none", "none", compliant), be)
                    for e in preset.envs
                    for x in preset.contexts
                    for m in NAIVE_MOVERS
                ]
        if preset.expert:
            cells += [
                Cell(e, "expert", x, preset.seeds[0], Variant("none", "expert", True), be)
                for e in preset.envs
                for x in preset.contexts
            ]
    return cells


def _runs_obstacle(cell: Cell, preset: Preset) -> bool:
    """Whether the cell runs the obstacle split (its BC then sees the post, its DMPs set their coupling gain)."""
    from tirl_envs.splits import applies

    return "obstacle" in preset.splits and applies(cell.env, "obstacle")


def method_for(cell: Cell, preset: Preset):
    """The method a cell runs (``tirl_bench.methods``), with the preset's settings applied."""
    from tirl_bench import methods

    if cell.cost in NAIVE_MOVERS:
        return methods.NaiveMover(cell.cost)
    if cell.cost == "expert":
        return methods.Expert()
    if cell.cost in PRIMITIVE_NAMES:
        return methods.MovementPrimitive(cell.cost, _runs_obstacle(cell, preset))
    if cell.cost in BASELINE_NAMES:
        from tirl_irl.bc import DEFAULT_SETTINGS

        return methods.BehaviourCloning(
            {**DEFAULT_SETTINGS, **({} if preset.bc_epochs is None else {"epochs": preset.bc_epochs})},
            sees_obstacle=_runs_obstacle(cell, preset),
        )
    return methods.LearnedCost(
        cell.cost,
        preset.train_settings(cell.cost, cell.variant.inner, cell.variant.settings),
        finish=cell.variant.finish,
    )


def cell_config(cell: Cell, preset: Preset, method=None) -> dict:
    """Everything that determines a cell's result: the method's settings, the tasks, the scene and the
    results version (bumped with any change to the code that can move a result)."""
    method = method or method_for(cell, preset)
    return {
        "cell": cell.to_dict(),
        "method": method.config(),
        "durations": list(preset.durations),
        "bins_cm": list(preset.bins_cm),
        "goals_per_bin": preset.goals_per_bin,
        "task_seed": preset.task_seed,
        "eval_train": preset.eval_train,
        "results_version": RESULTS_VERSION,
        "scene": scene_fingerprint(cell.env),
        **({"transfer": cell.targets(preset)} if preset.transfer and method.transfers else {}),
        **({"robust": robust_runs(preset, method)} if preset.perturbations else {}),
        **(
            {
                "splits": split_runs(preset, method, cell.env),
                "split_tasks": split_fingerprint(cell.env, preset.splits, preset.task_seed, preset.goals_per_bin),
            }
            if preset.splits
            else {}
        ),
    }


def trained_cache(results: Path, cell: Cell, method) -> Path:
    """Where a learned cost's training is kept for the cells that plan the same training another way (the
    goal-exact variant): keyed by everything that determines the training, and the results version."""
    key = {
        "env": cell.env,
        "cost": cell.cost,
        "context": cell.context,
        "seed": cell.seed,
        "compliant": cell.variant.compliant,
        "backend": cell.backend,
        "training": method.training_config(),
        "results_version": RESULTS_VERSION,
        "scene": scene_fingerprint(cell.env),
    }
    return results / "trained" / f"{cell.env}__{cell.cost}__{cell.context}__s{cell.seed}__{config_hash(key)}"


def robust_runs(preset: Preset, method) -> list[list[str]]:
    """The (controller, perturbation) pairs a robust preset runs a method under, beyond its home test:
    every perturbation under each of its controllers the preset names, and unperturbed replanning."""
    controllers = [c for c in method.controllers if c in preset.controllers] or [method.controllers[0]]
    runs = [[c, p] for c in controllers for p in preset.perturbations]
    return [[c, "none"] for c in controllers if c not in ("open-loop", "policy")] + runs


def split_runs(preset: Preset, method, env_id: str) -> list[list[str]]:
    """The (split, controller) pairs a headroom preset runs a method under on ``env_id``: each split with tasks
    there (``tirl_envs.splits.applies``), under each of the method's controllers the preset names (its first
    one where it names none)."""
    from tirl_envs.splits import applies

    controllers = [c for c in method.controllers if c in preset.controllers] or [method.controllers[0]]
    return [[s, c] for s in preset.splits if applies(env_id, s) for c in controllers]


def config_hash(cfg: dict) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]


def write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, json.dumps(obj, indent=1).encode())


def training_demos(
    results: Path, env: str, context: str, seed: int, compliant: bool = True, backend: str = "pybullet"
) -> list:
    """Demos for (env, context, seed, compliance, backend), cached in the results directory."""
    home = "" if backend == "pybullet" else f"__{backend}"
    # the scene's fingerprint in the name: demos collected in another geometry are never reused
    path = (
        results
        / "demos"
        / f"{env}__{context}__s{seed}{'' if compliant else '__stiff'}{home}__{scene_fingerprint(env)}.npz"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    # one collector per demo set: a worker that finds another collecting waits for its file (advisory lock;
    # where the storage has no flock, e.g. some network file systems, both collect the same demos, harmlessly)
    with open(path.with_name(path.name + ".lock"), "a") as lock:
        _lock(lock)
        if path.exists():
            try:
                return demos_mod.load(path)
            except ValueError:
                pass  # a damaged cache is rebuilt
        ds = demos_mod.collect(env, context, seed, env_kwargs={"compliant": compliant}, backend=backend)
        demos_mod.save(ds, path, context=context, seed=seed)
        return ds


def _lock(f) -> None:
    try:
        import fcntl

        fcntl.flock(f.fileno(), fcntl.LOCK_EX)  # released when the file is closed
    except (ImportError, OSError):
        pass


def train_tasks(context: str, seed: int) -> list[protocol.Task]:
    """The training demos' own tasks (Table II), from the context's specs: no physics needed."""
    return [
        protocol.Task(
            s["duration"],
            tuple(float(v) for v in s["goal_offset"]),
            round(100 * float(np.linalg.norm(s["goal_offset"])), 2),
        )
        for s in demos_mod.context_specs(context, seed)
    ]


def _rows(cell: Cell, split: str, results, backend: str | None = None, control_hz: float = 5.0) -> list[dict]:
    """Episode rows; ``backend`` and ``control_hz`` say where they were executed (default: the cell's home)."""
    from tirl_irl.evaluate import episode_row

    return [
        {
            "env": cell.env,
            "cost": cell.cost,
            "method": cell.method,
            "variant": cell.variant.label,
            "context": cell.context,
            "seed": cell.seed,
            "split": split,
            "trained_on": cell.backend,
            "backend": backend or cell.backend,
            "control_hz": control_hz,
            **episode_row(r),
        }
        for r in results
    ]


def run_cell(cell: Cell, preset: Preset, results: Path) -> dict:
    """Train and evaluate one cell; write its file; return its record. Single-threaded and deterministic."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        t0 = time.perf_counter()
        method = method_for(cell, preset)
        env_kwargs = {
            "compliant": cell.variant.compliant,
            **({} if cell.backend == "pybullet" else {"backend": cell.backend}),
        }
        tasks = protocol.test_tasks(
            cell.env,
            preset.task_seed,
            durations=preset.durations,
            bins_cm=preset.bins_cm,
            goals_per_bin=preset.goals_per_bin,
        )
        splits = [("test", tasks)] + ([("train", train_tasks(cell.context, cell.seed))] if preset.eval_train else [])
        demos = (
            training_demos(results, cell.env, cell.context, cell.seed, cell.variant.compliant, cell.backend)
            if method.needs_demos
            else None
        )
        t_demos = time.perf_counter() - t0
        if hasattr(method, "training_config"):  # a learned cost: trained once for every way it is planned
            training = method.train(demos, cell.seed, cache=trained_cache(results, cell, method))
        else:
            training = method.train(demos, cell.seed)
        t_train = time.perf_counter() - t0 - t_demos
        if hasattr(method, "save"):
            training["context"] = cell.context
            method.save(results / "cells" / cell.key / "cost")
        rows = [row for split, ts in splits for row in _rows(cell, split, method.act(cell.env, ts, env_kwargs))]
        if method.transfers:
            for backend, hz in cell.targets(preset):  # the same test tasks in another simulator or at another rate
                kwargs = {"compliant": cell.variant.compliant, "backend": backend, "control_hz": hz}
                rows += _rows(cell, "transfer", method.act(cell.env, tasks, kwargs), backend, hz)
        for controller, perturbation in robust_runs(preset, method) if preset.perturbations else []:
            results_ = method.act(
                cell.env,
                tasks,
                env_kwargs,
                perturbations=() if perturbation == "none" else (perturbation,),
                controller=controller,
            )
            rows += [
                {**row, "controller": controller, "perturbation": perturbation}
                for row in _rows(cell, "perturbed", results_)
            ]
        for split, controller in split_runs(preset, method, cell.env) if preset.splits else []:
            tasks_ = split_tasks(cell.env, split, preset.task_seed, goals_per_bin=preset.goals_per_bin)
            acted = method.act(cell.env, tasks_, env_kwargs, controller=None if controller == "policy" else controller)
            rows += [{**row, "controller": controller} for row in _rows(cell, split, acted)]
        t_eval = time.perf_counter() - t0 - t_demos - t_train
        cfg = cell_config(cell, preset, method)
        record = {
            "key": cell.key,
            **cell.to_dict(),
            "method": cell.method,
            "variant_label": cell.variant.label,
            "config_hash": config_hash(cfg),
            "config": cfg,
            **provenance(),
            "training": training,
            "base_horizon": getattr(getattr(method, "cost", None), "base_horizon", None),
            "train_loss": list(getattr(method, "train_loss", [])),
            "test": summarise([r for r in rows if r["split"] == "test"]),
            "train": summarise([r for r in rows if r["split"] == "train"]),
            "wall_time_s": {
                "demos": t_demos,
                "train": t_train,
                "eval": t_eval,
                **getattr(method, "timings", {}),  # eval's plan and physics parts, where the method splits them
                "total": time.perf_counter() - t0,
            },
            "rows": rows,
        }
        write_json(results / "cells" / f"{cell.key}.json", record)
        return record
    finally:
        torch.set_num_threads(threads)


def load_finished(results: Path, cell: Cell, config: dict) -> dict | None:
    """The cell's record if its file holds one made with ``config`` (same hash), else None."""
    path = results / "cells" / f"{cell.key}.json"
    if not path.exists():
        return None
    try:
        rec = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None  # a damaged cell file is recomputed
    if not isinstance(rec, dict) or not isinstance(rec.get("rows"), list):
        return None  # so is one that parses but is not a cell record (e.g. "[]")
    return rec if rec.get("config_hash") == config_hash(config) else None


def check_manifest(results: Path, preset: Preset) -> None:
    path = results / "manifest.json"
    if path.exists():
        try:
            m = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise ValueError(f"{path}: corrupt manifest; use another results directory") from None
        if m.get("format") != RESULTS_FORMAT or m.get("format_version") != RESULTS_FORMAT_VERSION:
            raise ValueError(
                f"{results} was written by an incompatible version (format {m.get('format')!r} "
                f"v{m.get('format_version')!r}, tirl {m.get('tirl_version')!r}); this tirl writes "
                f"{RESULTS_FORMAT!r} v{RESULTS_FORMAT_VERSION}. Use another --out directory."
            )
    write_json(
        path,
        {
            "format": RESULTS_FORMAT,
            "format_version": RESULTS_FORMAT_VERSION,
            **provenance(),
            "preset": preset.to_dict(),
        },
    )


EXECUTORS = ("process", "ray")


def run(
    preset: Preset,
    results: str | os.PathLike,
    *,
    workers: int = 1,
    progress: bool = True,
    max_cells: int | None = None,
    executor: str = "process",
    address: str | None = None,
    plots: bool = True,
) -> list[dict]:
    """Run (or resume) every cell of the preset; returns the cell records in grid order.

    ``executor="process"`` (the default) runs cells in a local process pool of ``workers``; ``"ray"`` runs
    each cell as one Ray task, on a local Ray instance with ``workers`` CPUs, or on the cluster at
    ``address``. Either way each cell writes its own atomic file under ``results``, so a killed run resumes
    the same way. ``max_cells`` stops after computing that many new cells (used to test resuming).
    ``plots=False`` writes the tables without the figures (a few seconds per run); a later run over the
    finished cells draws them."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}; known: {', '.join(EXECUTORS)}")
    if address is not None and executor != "ray":
        raise ValueError("address joins a Ray cluster; it needs executor='ray'")
    if address is not None:
        check_ray_address(address)
    from tirl_envs import require_extra  # every extra the preset needs, before any work

    if preset.primitives:
        require_extra("primitives", "movement_primitives", "pytransform3d", "scipy", what="the movement primitives")
    if "bc" in preset.baselines:
        require_extra("bc", "torchrl", what="the BC baseline")
    if "mujoco" in preset.backends or any(where == "other" for where, _ in preset.transfer):
        require_extra("mujoco", "mujoco", "robosuite", what="the MuJoCo backend")
    if executor == "ray":
        require_extra("distributed", "ray", what="the Ray executor")
    # Ray first: "auto" may find no cluster, and a refused run writes nothing
    with _ray_session(address, workers) if executor == "ray" else contextlib.nullcontext():
        results = Path(results)
        results.mkdir(parents=True, exist_ok=True)
        check_manifest(results, preset)
        cells = cells_of(preset)
        configs = {c.key: cell_config(c, preset) for c in cells}
        records = {c.key: load_finished(results, c, configs[c.key]) for c in cells}
        todo = [c for c in cells if records[c.key] is None]
        if max_cells is not None:
            todo = todo[:max_cells]
        reused = sum(rec is not None for rec in records.values())
        shown = Progress(reused + len(todo), reused, workers, enabled=progress)
        for rec in records.values():
            if rec is not None:
                shown.measured(kind_of(rec["config"]), rec["wall_time_s"]["total"])
        for c in todo:
            shown.queued(c.key, kind_of(configs[c.key]))
        by_key = {c.key: c for c in todo}
        order = [c.key for c in todo]

        def finished(key, rec):
            records[key] = rec
            order.remove(key)
            for k in order[:workers]:  # pools take cells in submission order
                shown.started(k, by_key[k].label)
            shown.finished(key, by_key[key].label, rec["wall_time_s"]["total"])

        for k in order[:workers]:
            shown.started(k, by_key[k].label)
        if executor == "ray" and todo:
            for key, rec in _run_on_ray(todo, preset, results):
                finished(key, rec)
        elif workers == 1 or len(todo) <= 1:
            for c in todo:
                finished(c.key, run_cell(c, preset, results))
        else:
            with process_pool(workers) as pool:
                futures = {pool.submit(run_cell, c, preset, results): c for c in todo}
                for f in as_completed(futures):
                    finished(futures[f].key, f.result())
        done = [records[c.key] for c in cells if records[c.key] is not None]
        write_outputs(results, done, plots=plots)
        return done


def check_ray_address(address: str, timeout_s: float = 5.0) -> None:
    """Refuse a Ray address where no Ray head answers, within ``timeout_s``, before any work (Ray itself
    retries for half a minute). A TCP connection is not enough: proxies accept any, and some speak HTTP/2, so
    one Ray RPC is sent (the GCS's ``GetClusterId`` for host:port, the client server's ``ClusterInfo`` for
    ray://host:port); a Ray head answers it, even when it then asks for its auth token. ``auto`` and
    ``local`` are Ray's to resolve."""
    import socket
    from urllib.parse import urlsplit

    if address in ("auto", "local"):
        return
    client = "://" in address
    parts = urlsplit(address if client else f"ray://{address}")
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host = port = None
    if not host or port is None:
        raise ValueError(f"Ray address {address!r} is not host:port, ray://host:port, auto or local")
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as e:
        raise ValueError(
            f"cannot reach the Ray cluster at {address!r} ({e.strerror or e}); is its head running?"
        ) from None
    code, details = _ray_rpc_status(f"{host}:{port}", client, timeout_s)
    if code not in ("OK", "UNAUTHENTICATED", "PERMISSION_DENIED"):
        raise ValueError(
            f"no Ray head answers at {address!r}: the port is open, but a Ray RPC got {code} ({details[:80]}); "
            "is this the head's address (GCS port 6379, or ray://host:10001 for Ray Client)?"
        )


def _ray_rpc_status(target: str, client: bool, timeout_s: float) -> tuple[str, str]:
    import grpc

    channel = grpc.insecure_channel(target)
    try:
        if client:
            from ray.core.generated import ray_client_pb2 as pb
            from ray.core.generated import ray_client_pb2_grpc as rpc

            request = pb.ClusterInfoRequest(type=pb.ClusterInfoType.PING)
            rpc.RayletDriverStub(channel).ClusterInfo(request, timeout=timeout_s)
        else:
            from ray.core.generated import gcs_service_pb2 as pb
            from ray.core.generated import gcs_service_pb2_grpc as rpc

            rpc.NodeInfoGcsServiceStub(channel).GetClusterId(pb.GetClusterIdRequest(), timeout=timeout_s)
        return "OK", ""
    except grpc.RpcError as e:
        return e.code().name, str(e.details() or "")
    finally:
        channel.close()


def _run_on_ray(todo: list[Cell], preset: Preset, results: Path):
    """Yield (cell key, record) as Ray tasks finish, on the Ray of ``_ray_session``."""
    import ray

    task = ray.remote(num_cpus=1, max_retries=0)(run_cell)
    pending = {task.remote(c, preset, results): c for c in todo}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        cell = pending.pop(done[0])
        yield cell.key, ray.get(done[0])


@contextlib.contextmanager
def _ray_session(address: str | None, workers: int):
    """Ray, connected: a local instance (``workers`` CPUs) unless Ray is already initialised or ``address``
    names a cluster; shuts down only what it started."""
    try:
        import ray
    except ImportError:
        from tirl_envs import MissingExtraError

        raise MissingExtraError('the Ray executor needs ray; install it with pip install -e ".[distributed]"') from None
    started = not ray.is_initialized()
    if started:
        kwargs = {"address": address} if address else {"num_cpus": workers}
        try:
            ray.init(include_dashboard=False, logging_level="ERROR", **kwargs)
        except ConnectionError as e:  # e.g. "auto" with no cluster running
            raise ValueError(f"Ray found no cluster at {address!r}: {str(e).splitlines()[0]}") from None
    try:
        yield
    finally:
        if started:
            ray.shutdown()


def write_outputs(results: Path, records: list[dict], *, plots: bool = True) -> None:
    """episodes.jsonl, cells.json, the leaderboard and the plots, from finished cell records."""
    from tirl_bench import leaderboard

    rows = [row for rec in records for row in rec["rows"]]
    atomic_write_bytes(results / "episodes.jsonl", "".join(json.dumps(r) + "\n" for r in rows).encode())
    write_json(results / "cells.json", [{k: v for k, v in rec.items() if k != "rows"} for rec in records])
    if not records:
        return
    lb = leaderboard.write(results, rows, records)
    from tirl_bench import robust

    robust.write(results, rows)
    from tirl_bench import hard

    hard.write(results, rows)
    if plots:
        from tirl_bench import plots as plots_mod

        plots_mod.write_all(results, rows, records, lb["headline_context"])


def main(args) -> int:
    """``tirl bench``: the preset, overridden by flags, run into ``--out``; prints a short summary."""
    import dataclasses as dc

    from tirl_bench import leaderboard, presets
    from tirl_irl.settings import TrainSettings

    p = presets.get(args.preset)
    variants = None if args.inner is None else tuple(presets.variant_for(r) for r in args.inner)
    baselines = None if args.baselines is None else tuple(b for b in args.baselines if b != "none")
    primitives = None if args.primitives is None else tuple(b for b in args.primitives if b != "none")
    flagged = tuple(
        (f.name, getattr(args, f.name)) for f in dc.fields(TrainSettings) if getattr(args, f.name, None) is not None
    )
    # a flag replaces the preset's change of that field, for every kind of cost
    flagged_names = {name for name, _ in flagged}
    changes = (
        None
        if not flagged
        else tuple((k, v) for k, v in p.train_changes if k.split(".")[-1] not in flagged_names) + flagged
    )
    p = presets.override(
        p,
        envs=args.envs,
        costs=args.costs,
        baselines=baselines,
        primitives=primitives,
        contexts=args.contexts,
        backends=args.backend,
        seeds=args.seeds,
        variants=variants,
        train_changes=changes,
        durations=args.durations,
        bins_cm=args.bins,
        goals_per_bin=args.goals_per_bin,
    )
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    out = Path(args.out or f"results/{p.name}")
    t0 = time.perf_counter()
    records = run(
        p,
        out,
        workers=workers,
        progress=not args.no_progress,
        executor=args.executor,
        address=args.address,
        plots=not args.no_plots,
    )
    wall = time.perf_counter() - t0
    cell_min = sum(r["wall_time_s"]["total"] for r in records) / 60
    print(leaderboard.summary((out / "leaderboard.json")))
    print(
        f"\n{len(records)} cells ({cell_min:.1f} cell-minutes) in {wall / 60:.1f} min wall with {workers} "
        f"workers; full leaderboard: {out / 'leaderboard.md'}"
    )
    return 0
