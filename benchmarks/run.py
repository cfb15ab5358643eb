"""The experiment grid: env x cost x context x seed, each cell trained and evaluated, resumable.

Results directory layout (every file written atomically):

    manifest.json          format, tirl version, preset
    demos/<env>__<ctx>__s<seed>.npz   cached training demos
    cells/<cell>.json      one finished cell: config hash, metrics, history, wall times, episode rows
    cells/<cell>/cost/     the trained cost's checkpoint
    episodes.jsonl         every evaluated episode, with its cell keys and task fields
    cells.json             per-cell training metrics and wall times
    leaderboard.md/.json, *.png

A rerun on the same directory skips cells whose file exists with the same config, so a killed run loses
at most the cells in flight. Each cell is deterministic and single-threaded, so results do not depend on
the worker count.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from concurrent.futures import as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from benchmarks.pool import process_pool
from benchmarks.presets import Preset, Variant
from tirl_envs import demos as demos_mod
from tirl_envs import protocol
from tirl_envs.demos import atomic_write_bytes
from tirl_envs.naive import NAIVE_MOVERS
from tirl_envs.tasks import scene_fingerprint
from tirl_irl import __version__
from tirl_irl.names import BASELINE_NAMES

RESULTS_FORMAT = "tirl-bench"
RESULTS_FORMAT_VERSION = 1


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
        home = "" if self.backend == "pybullet" else f"__{self.backend}"  # PyBullet cells keep their keys
        return f"{self.env}__{self.cost}__{self.context}__s{self.seed}__{self.variant.slug}{home}"

    @property
    def method(self) -> str:
        """The row name in the leaderboard: the cost, how it was trained, and on which simulator if not PyBullet."""
        return f"{self.cost} [{self.variant.label}]" + ("" if self.backend == "pybullet" else f" ({self.backend})")

    @property
    def naive(self) -> bool:
        return self.cost in NAIVE_MOVERS

    @property
    def baseline(self) -> bool:
        return self.cost in BASELINE_NAMES

    def to_dict(self) -> dict:
        return {"env": self.env, "cost": self.cost, "context": self.context, "seed": self.seed,
                "variant": self.variant.to_dict(), **({} if self.backend == "pybullet" else {"backend": self.backend})}

    def targets(self, preset: Preset) -> list[tuple[str, float]]:
        """The (backend, control_hz) of each transfer evaluation of this cell."""
        from tirl_envs.robot import BACKENDS
        other = next(b for b in BACKENDS if b != self.backend)
        return [(self.backend if where == "home" else other, float(hz)) for where, hz in preset.transfer]


def cells_of(preset: Preset) -> list[Cell]:
    """Every cost under every variant; then the baselines (bc) per env, context, seed and compliance; then,
    when ``preset.naive``, the naive movers once per context and compliance (they use no demos and no seed,
    so the first seed stands for all)."""
    cells = []
    for be in preset.backends:
        cells += [Cell(e, c, x, s, v, be) for v in preset.variants for e in preset.envs for x in preset.contexts
                  for s in preset.seeds for c in preset.costs]
        compliances = list(dict.fromkeys(v.compliant for v in preset.variants))
        cells += [Cell(e, b, x, s, Variant("none", "baseline", compliant), be) for compliant in compliances
                  for e in preset.envs for x in preset.contexts for s in preset.seeds for b in preset.baselines]
        if preset.naive:
            for compliant in compliances:
                cells += [Cell(e, m, x, preset.seeds[0], Variant("none", "none", compliant), be) for e in preset.envs
                          for x in preset.contexts for m in NAIVE_MOVERS]
    return cells


def cell_config(cell: Cell, preset: Preset) -> dict:
    """Everything that determines a cell's result, including the resolved training settings."""
    from tirl_irl.rules import defaults_for
    if cell.naive:
        settings, epochs = None, None
    elif cell.baseline:
        settings, epochs = bc_settings(preset), preset.bc_epochs
    else:
        settings, epochs = defaults_for(cell.cost, cell.variant.inner, cell.variant.settings), preset.epochs_for(cell.cost)
        if preset.select_epoch is not None:
            settings = {**settings, "select_epoch": preset.select_epoch}
        if doublings_for(cell, preset) is not None:
            settings = {**settings, "step_doublings": preset.step_doublings}
        settings = {**settings, **mlp_overrides(cell, preset)}
        if cell.variant.augment and settings.get("select_epoch") == "rotated":
            # augmented cells once kept their last epoch under the same settings; this keeps their hashes apart
            settings = {**settings, "selection_kind": "rotated-between"}
    return {"cell": cell.to_dict(), "epochs": epochs,
            "settings": settings, "durations": list(preset.durations), "bins_cm": list(preset.bins_cm),
            "goals_per_bin": preset.goals_per_bin, "task_seed": preset.task_seed, "eval_train": preset.eval_train,
            "tirl_version": __version__, "scene": scene_fingerprint(cell.env),
            **({"transfer": cell.targets(preset)} if preset.transfer and not (cell.naive or cell.baseline) else {})}


def mlp_overrides(cell: Cell, preset: Preset) -> dict:
    """The preset's MLP settings that are set (``mlp_init``, ``feature_scale``) for the MLP costs' cells, else {}."""
    from tirl_irl.costs import is_structured
    if cell.naive or cell.baseline or is_structured(cell.cost):
        return {}
    chosen = {"mlp_init": preset.mlp_init, "feature_scale": preset.mlp_feature_scale}
    return {k: v for k, v in chosen.items() if v is not None}


def doublings_for(cell: Cell, preset: Preset) -> int | None:
    """The preset's step_doublings where the cell's rule has a line search to lengthen, else None."""
    from tirl_irl.rules import defaults_for
    if preset.step_doublings is None or cell.naive or cell.baseline or cell.variant.inner != "gn":
        return None
    return preset.step_doublings if defaults_for(cell.cost, "gn", cell.variant.settings).get("line_search") else None


def bc_settings(preset: Preset) -> dict:
    from tirl_irl.bc import DEFAULT_SETTINGS
    return {**DEFAULT_SETTINGS, **({} if preset.bc_epochs is None else {"epochs": preset.bc_epochs})}


def config_hash(cfg: dict) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]


def write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, json.dumps(obj, indent=1).encode())


def training_demos(results: Path, env: str, context: str, seed: int, compliant: bool = True,
                   backend: str = "pybullet") -> list:
    """Demos for (env, context, seed, compliance, backend), cached in the results directory."""
    home = "" if backend == "pybullet" else f"__{backend}"
    # the scene's fingerprint in the name: demos collected in another geometry are never reused
    path = (results / "demos" /
            f"{env}__{context}__s{seed}{'' if compliant else '__stiff'}{home}__{scene_fingerprint(env)}.npz")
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
        demos_mod.save(ds, path)
        return ds


def _lock(f) -> None:
    try:
        import fcntl
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)  # released when the file is closed
    except (ImportError, OSError):
        pass


def train_tasks(context: str, seed: int) -> list[protocol.Task]:
    """The training demos' own tasks (Table II), from the context's specs: no physics needed."""
    return [protocol.Task(s["duration"], tuple(float(v) for v in s["goal_offset"]),
                          round(100 * float(np.linalg.norm(s["goal_offset"])), 2))
            for s in demos_mod.context_specs(context, seed)]


def _rows(cell: Cell, split: str, results, backend: str | None = None, control_hz: float = 5.0) -> list[dict]:
    """Episode rows; ``backend`` and ``control_hz`` say where they were executed (default: the cell's home)."""
    from tirl_irl.evaluate import episode_row
    return [{"env": cell.env, "cost": cell.cost, "method": cell.method, "variant": cell.variant.label,
             "context": cell.context, "seed": cell.seed, "split": split, "trained_on": cell.backend,
             "backend": backend or cell.backend, "control_hz": control_hz, **episode_row(r)} for r in results]


def run_cell(cell: Cell, preset: Preset, results: Path) -> dict:
    """Train and evaluate one cell; write its file; return its record. Single-threaded and deterministic."""
    from tirl_irl import save_cost
    from tirl_irl.evaluate import evaluate, execute_plans, summarise
    from tirl_irl.fit import fit
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        t0 = time.perf_counter()
        env_kwargs = {"compliant": cell.variant.compliant,
                      **({} if cell.backend == "pybullet" else {"backend": cell.backend})}
        tasks = protocol.test_tasks(cell.env, preset.task_seed, durations=preset.durations,
                                    bins_cm=preset.bins_cm, goals_per_bin=preset.goals_per_bin)
        splits = [("test", tasks)] + ([("train", train_tasks(cell.context, cell.seed))] if preset.eval_train else [])
        training = None
        if cell.naive:
            from tirl_envs.naive import naive_plan
            t_demos = t_train = 0.0
            cost, hist, rows = None, None, []
            for split, ts in splits:
                plans = [naive_plan(cell.env, cell.cost, t.duration, t.goal_offset, backend=cell.backend) for t in ts]
                rows += _rows(cell, split, execute_plans(cell.env, ts, plans, env_kwargs=env_kwargs))
        elif cell.baseline:
            from tirl_irl.bc import fit_bc
            from tirl_irl.evaluate import execute_policies
            train = training_demos(results, cell.env, cell.context, cell.seed, cell.variant.compliant, cell.backend)
            t_demos = time.perf_counter() - t0
            policy = fit_bc(train, settings=bc_settings(preset), seed=cell.seed)
            t_train = time.perf_counter() - t0 - t_demos
            cost, hist = None, None
            training = {"baseline": cell.cost, "settings": policy.settings, "train_loss": policy.train_loss}
            rows = [row for split, ts in splits for row in _rows(
                cell, split, execute_policies(cell.env, ts, policy.for_duration, env_kwargs=env_kwargs))]
        else:
            train = training_demos(results, cell.env, cell.context, cell.seed, cell.variant.compliant, cell.backend)
            t_demos = time.perf_counter() - t0
            cost, hist = fit(cell.cost, train, inner=cell.variant.inner, settings=cell.variant.settings,
                             epochs=preset.epochs_for(cell.cost), seed=cell.seed, augment=cell.variant.augment,
                             select_epoch=preset.select_epoch, step_doublings=doublings_for(cell, preset),
                             **mlp_overrides(cell, preset))
            t_train = time.perf_counter() - t0 - t_demos
            cost.training_info.update({"context": cell.context})
            save_cost(cost, results / "cells" / cell.key / "cost")
            rows = [row for split, ts in splits for row in _rows(cell, split,
                                                                  evaluate(cost, cell.env, ts, env_kwargs=env_kwargs))]
            for backend, hz in cell.targets(preset):  # the same test tasks in another simulator or at another rate
                kwargs = {"compliant": cell.variant.compliant, "backend": backend, "control_hz": hz}
                rows += _rows(cell, "transfer", evaluate(cost, cell.env, tasks, env_kwargs=kwargs), backend, hz)
        t_eval = time.perf_counter() - t0 - t_demos - t_train
        cfg = cell_config(cell, preset)
        record = {"key": cell.key, **cell.to_dict(), "method": cell.method, "variant_label": cell.variant.label,
                  "config_hash": config_hash(cfg), "config": cfg,
                  "training": training if cost is None else cost.training_info,
                  "base_horizon": None if cost is None else cost.base_horizon,
                  "train_loss": [] if hist is None else hist.train_loss,
                  "test": summarise([r for r in rows if r["split"] == "test"]),
                  "train": summarise([r for r in rows if r["split"] == "train"]),
                  "wall_time_s": {"demos": t_demos, "train": t_train, "eval": t_eval,
                                  "total": time.perf_counter() - t0},
                  "rows": rows}
        write_json(results / "cells" / f"{cell.key}.json", record)
        return record
    finally:
        torch.set_num_threads(threads)


def load_finished(results: Path, cell: Cell, preset: Preset) -> dict | None:
    path = results / "cells" / f"{cell.key}.json"
    if not path.exists():
        return None
    try:
        rec = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None  # a damaged cell file is recomputed
    if not isinstance(rec, dict) or not isinstance(rec.get("rows"), list):
        return None  # so is one that parses but is not a cell record (e.g. "[]")
    return rec if rec.get("config_hash") == config_hash(cell_config(cell, preset)) else None


def check_manifest(results: Path, preset: Preset) -> None:
    path = results / "manifest.json"
    if path.exists():
        try:
            m = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise ValueError(f"{path}: corrupt manifest; use another results directory") from None
        if m.get("format") != RESULTS_FORMAT or m.get("format_version") != RESULTS_FORMAT_VERSION:
            raise ValueError(f"{results} was written by an incompatible version (format {m.get('format')!r} "
                             f"v{m.get('format_version')!r}, tirl {m.get('tirl_version')!r}); this tirl writes "
                             f"{RESULTS_FORMAT!r} v{RESULTS_FORMAT_VERSION}. Use another --out directory.")
    write_json(path, {"format": RESULTS_FORMAT, "format_version": RESULTS_FORMAT_VERSION,
                      "tirl_version": __version__, "preset": preset.to_dict()})


EXECUTORS = ("process", "ray")


def run(preset: Preset, results: str | os.PathLike, *, workers: int = 1, progress: bool = True,
        max_cells: int | None = None, executor: str = "process", address: str | None = None) -> list[dict]:
    """Run (or resume) every cell of the preset; returns the cell records in grid order.

    ``executor="process"`` (the default) runs cells in a local process pool of ``workers``; ``"ray"`` runs
    each cell as one Ray task, on a local Ray instance with ``workers`` CPUs, or on the cluster at
    ``address``. Either way each cell writes its own atomic file under ``results``, so a killed run resumes
    the same way. ``max_cells`` stops after computing that many new cells (used to test resuming)."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}; known: {', '.join(EXECUTORS)}")
    if address is not None and executor != "ray":
        raise ValueError("address joins a Ray cluster; it needs executor='ray'")
    results = Path(results)
    results.mkdir(parents=True, exist_ok=True)
    check_manifest(results, preset)
    cells = cells_of(preset)
    records = {c.key: load_finished(results, c, preset) for c in cells}
    todo = [c for c in cells if records[c.key] is None]
    if max_cells is not None:
        todo = todo[:max_cells]
    bar = tqdm(total=len(cells), initial=len(cells) - len(todo) if max_cells is None else 0,
               desc="cells", disable=not progress, unit="cell")
    if executor == "ray" and todo:
        for key, rec in _run_on_ray(todo, preset, results, workers=workers, address=address):
            records[key] = rec
            bar.update()
    elif workers == 1 or len(todo) <= 1:
        for c in todo:
            records[c.key] = run_cell(c, preset, results)
            bar.update()
    else:
        with process_pool(workers) as pool:
            futures = {pool.submit(run_cell, c, preset, results): c for c in todo}
            for f in as_completed(futures):
                records[futures[f].key] = f.result()
                bar.update()
    bar.close()
    done = [records[c.key] for c in cells if records[c.key] is not None]
    write_outputs(results, done)
    return done


def _run_on_ray(todo: list[Cell], preset: Preset, results: Path, *, workers: int, address: str | None):
    """Yield (cell key, record) as Ray tasks finish. Starts a local Ray instance (``workers`` CPUs) unless
    Ray is already initialised or ``address`` names a cluster; shuts down only what it started."""
    try:
        import ray
    except ImportError:
        from tirl_envs import MissingExtraError
        raise MissingExtraError('the Ray executor needs ray; install it with pip install "tirl[distributed]"') from None
    started = not ray.is_initialized()
    if started:
        kwargs = {"address": address} if address else {"num_cpus": workers}
        ray.init(include_dashboard=False, logging_level="ERROR", **kwargs)
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(run_cell)
        pending = {task.remote(c, preset, results): c for c in todo}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            cell = pending.pop(done[0])
            yield cell.key, ray.get(done[0])
    finally:
        if started:
            ray.shutdown()


def write_outputs(results: Path, records: list[dict], *, plots: bool = True) -> None:
    """episodes.jsonl, cells.json, the leaderboard and the plots, from finished cell records."""
    from benchmarks import leaderboard
    rows = [row for rec in records for row in rec["rows"]]
    atomic_write_bytes(results / "episodes.jsonl", "".join(json.dumps(r) + "\n" for r in rows).encode())
    write_json(results / "cells.json", [{k: v for k, v in rec.items() if k != "rows"} for rec in records])
    if not records:
        return
    lb = leaderboard.write(results, rows, records)
    if plots:
        from benchmarks import plots as plots_mod
        plots_mod.write_all(results, rows, records, lb["headline_context"])


def main(args) -> int:
    """``tirl bench``: the preset, overridden by flags, run into ``--out``."""
    from benchmarks import presets
    p = presets.get(args.preset)
    variants = None if args.inner is None else tuple(presets.variant_for(r) for r in args.inner)
    baselines = None if args.baselines is None else tuple(b for b in args.baselines if b != "none")
    p = presets.override(p, envs=args.envs, costs=args.costs, baselines=baselines, contexts=args.contexts,
                         backends=args.backend,
                         seeds=args.seeds,
                         variants=variants, epochs_structured=args.epochs_structured, epochs_mlp=args.epochs_mlp,
                         select_epoch=args.select_epoch, step_doublings=args.step_doublings,
                         mlp_init=args.mlp_init, mlp_feature_scale=args.mlp_feature_scale,
                         durations=args.durations, bins_cm=args.bins,
                         goals_per_bin=args.goals_per_bin)
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    out = Path(args.out or f"results/{p.name}")
    t0 = time.perf_counter()
    records = run(p, out, workers=workers, progress=not args.no_progress, executor=args.executor,
                  address=args.address)
    wall = time.perf_counter() - t0
    print((out / "leaderboard.md").read_text())
    print(f"{len(records)} cells in {out} ({wall / 60:.1f} min wall with {workers} workers)")
    return 0
