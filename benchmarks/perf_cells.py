"""Where a benchmark grid's time goes, from the wall times its cells recorded.

    python -m benchmarks.perf_cells results/paper [results/quick ...]

Prints, per method and inner rule, the median training seconds per cell, and then the share of the grid's
cell time spent collecting demos, training, planning and in physics. Cells record ``wall_time_s`` with
``demos``, ``train`` and ``eval``; learned costs also split ``eval`` into ``plan`` and ``physics`` (cells
written before that split count their whole ``eval`` as "eval, not split").
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path


def _records(results: Path) -> list[dict]:
    cells = sorted((results / "cells").glob("*.json"))
    if not cells:
        raise SystemExit(f"{results}: no cells/*.json (run `tirl bench --out {results}` first)")
    return [json.loads(p.read_text()) for p in cells]


def _label(rec: dict) -> tuple[str, str]:
    method = rec.get("config", {}).get("method", {})
    if isinstance(method, dict) and method.get("method") == "learned-cost":
        s = method.get("settings", {})
        return method.get("cost", "?"), f"{s.get('inner_rule', '?')}/{s.get('profile', '?')}"
    return rec.get("cost", "?"), "-"


def report(records: list[dict]) -> str:
    train = defaultdict(list)
    parts = defaultdict(float)
    for rec in records:
        t = rec["wall_time_s"]
        train[_label(rec)].append(t["train"])
        parts["demos"] += t["demos"]
        parts["train"] += t["train"]
        if "plan" in t:
            parts["plan"] += t["plan"]
            parts["physics"] += t["physics"]
            parts["eval, other"] += max(0.0, t["eval"] - t["plan"] - t["physics"])
        else:
            parts["eval, not split"] += t["eval"]
    lines = [
        f"{len(records)} cells, {sum(parts.values()) / 60:.1f} cell-minutes",
        "",
        "| method | rule | cells | median train s | max train s |",
        "|---|---|---|---|---|",
    ]
    for (method, rule), ts in sorted(train.items()):
        lines.append(f"| {method} | {rule} | {len(ts)} | {statistics.median(ts):.1f} | {max(ts):.1f} |")
    total = sum(parts.values())
    lines += ["", "| part | cell-minutes | share |", "|---|---|---|"]
    for part, seconds in parts.items():
        lines.append(f"| {part} | {seconds / 60:.2f} | {100 * seconds / total:.1f}% |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", nargs="+", type=Path, help="bench results folders (each with cells/)")
    args = ap.parse_args(argv)
    for results in args.results:
        print(f"## {results}\n\n{report(_records(results))}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
