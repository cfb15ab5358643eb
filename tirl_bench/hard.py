"""The headroom leaderboard (``hard.md``): each method and controller on each split of ``tirl_envs.splits``.

Rows come from a preset with ``splits``: a row's ``split`` names its split and ``controller`` how it ran; the
home test rows (split ``test``, the paper's protocol at the preset's size) are the "paper" column. Success
is the env's (Place: within 2 cm with the grasp held; PegHole: inserted with the grasp held). Each entry is
the mean over seeds, with the spread over seeds in brackets where there are several. The expert row
(``tirl_envs.expert.ExpertPolicy``, privileged on the model-mismatch split) is the ceiling.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from tirl_envs.demos import atomic_write_bytes
from tirl_envs.spec import SPLITS

MEASURES = (  # (row field, header, scale, decimals)
    ("success", "success %", 100.0, 1),
    ("final_distance", "final cm", 100.0, 2),
    ("peak_contact_force", "peak force N", 1.0, 1),
    ("flange_jerk", "jerk m²/s⁶", 1.0, 1),
    ("arrival_error", "arrival s", 1.0, 2),
    ("touched", "touched %", 100.0, 1),  # the obstacle split's post; "–" elsewhere
)


def _own(row: dict) -> str:
    return "policy" if row["variant"] == "baseline" else "open-loop"


def _by(rows: list[dict]):
    by = defaultdict(lambda: defaultdict(list))  # (env, split, method, controller) -> seed -> rows
    for r in rows:
        if r["split"] == "test":
            by[(r["env"], "paper", r["method"], _own(r))][r["seed"]].append(r)
        elif r["split"] in SPLITS:
            by[(r["env"], r["split"], r["method"], r["controller"])][r["seed"]].append(r)
    return by


def _cell(seeds: dict, field: str, scale: float, decimals: int) -> str:
    values = []
    for rs in seeds.values():
        v = np.array([float(r.get(field, np.nan)) for r in rs], dtype=np.float64)
        if np.isfinite(v).any():
            values.append(scale * float(np.nanmean(v)))
    if not values:
        return "–"
    if len(values) == 1:
        return f"{values[0]:.{decimals}f}"
    return f"{np.mean(values):.{decimals}f} ({np.std(values, ddof=1):.{decimals}f})"


def _order(keys):
    """The expert first (the ceiling), then the methods as named, the naive floor last."""
    return sorted(keys, key=lambda k: (not k[0].startswith("expert"), "[naive]" in k[0], k))


def summary(rows: list[dict]) -> str:
    """Success % per method and controller: the paper's protocol beside each split, one table per env."""
    by = _by(rows)
    columns = ["paper", *[s for s in SPLITS if any(k[1] == s for k in by)]]
    lines = []
    for env in sorted({k[0] for k in by}, key=lambda e: ("PegHole" in e, e)):
        lines += [f"**{env}**: success %", "", "| method | controller | " + " | ".join(columns) + " |"]
        lines.append("|---|---|" + "---|" * len(columns))
        for method, controller in _order({(k[2], k[3]) for k in by if k[0] == env}):
            cells = [_cell(by.get((env, c, method, controller), {}), "success", 100.0, 1) for c in columns]
            lines.append(f"| {method} | {controller} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def table(rows: list[dict]) -> str:
    by = _by(rows)
    lines = []
    for split in ["paper", *SPLITS]:
        for env in sorted({k[0] for k in by if k[1] == split}, key=lambda e: ("PegHole" in e, e)):
            lines += [f"### {split}: {env}", "", "| method | controller | " + " | ".join(m[1] for m in MEASURES) + " |"]
            lines.append("|---|---|" + "---|" * len(MEASURES))
            for method, controller in _order({(k[2], k[3]) for k in by if k[:2] == (env, split)}):
                seeds = by[(env, split, method, controller)]
                lines.append(
                    f"| {method} | {controller} | " + " | ".join(_cell(seeds, *m[0:1], *m[2:]) for m in MEASURES) + " |"
                )
            lines.append("")
    return "\n".join(lines)


def write(results: Path, rows: list[dict]) -> bool:
    """Write ``hard.md`` if the rows hold any split's; return whether it was written."""
    if not any(r["split"] in SPLITS for r in rows):
        return False
    text = "\n".join(
        [
            "# Headroom: every method on each test split",
            "",
            (__doc__ or "").split("\n\n", 1)[1].strip(),
            "",
            "## Success by split",
            "",
            summary(rows),
            "## Every measure, per split and env",
            "",
            "Peak force: the largest normal force between the held object and the fixtures in an episode (N);",
            "jerk: the flange's mean squared jerk; arrival: when success first holds for good, minus the",
            "commanded end (s; over the episodes that arrive). `tirl_envs.measures`. Touched: the episodes in",
            "which the arm or the held object touched the obstacle split's post (which fails them).",
            "",
            table(rows),
        ]
    )
    atomic_write_bytes(Path(results) / "hard.md", text.encode())
    return True
