"""The README's result tables are the committed leaderboards' numbers: Table I is
``docs/results/leaderboard_paper.json`` and the quick preset's table is
``benchmarks/expected/quick_leaderboard.json`` (a copy of what ``make bench`` wrote to
``results/quick/leaderboard.json``), to the decimals printed (mean, and the std where a row shows one).
Both must come from the current ``RESULTS_VERSION``, so a bump without a rerun fails here."""

import json
import math
import re
from pathlib import Path

import pytest

from tirl_envs.version import RESULTS_VERSION

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text()
ENVS = ("TIRL-Place-v0", "TIRL-PegHole-v1")


def table_after(marker: str) -> list[list[str]]:
    """The cells of the first Markdown table after ``marker``, without its header and separator rows."""
    rest = README[README.index(marker) :]
    lines = rest[rest.index("\n|") + 1 :].splitlines()
    rows = []
    for line in lines:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip("|").split("|")])
    return rows[2:]


def numbers(cell: str) -> list[tuple[float, float | None, int]]:
    """'0.50 (0.11)' -> [(0.50, 0.11, 2)]; '20.73 / 0.004' -> [(20.73, None, 2), (0.004, None, 3)]: each number
    with the decimals it is printed to; bold removed."""
    out = []
    for part in cell.replace("*", "").split(" / "):
        m = re.fullmatch(r"(-?[\d.]+)(?: \(([\d.]+)\))?", part.strip())
        assert m, f"not a number in the README's table: {part!r}"
        decimals = len(m[1].split(".")[1]) if "." in m[1] else 0
        out.append((float(m[1]), None if m[2] is None else float(m[2]), decimals))
    return out


def methods(cell: str) -> list[str]:
    """'rbf / dtw-rbf [gn/tuned]' -> ['rbf [gn/tuned]', 'dtw-rbf [gn/tuned]']."""
    names, variant = cell.rsplit(" [", 1)
    return [f"{name.strip()} [{variant}" for name in names.split(" / ")]


def check(rows, leaderboard: Path) -> int:
    board = json.loads(leaderboard.read_text())
    assert board["results_version"] == RESULTS_VERSION, f"{leaderboard} is from an earlier RESULTS_VERSION: rerun"
    checked = 0
    for row in rows:
        names = methods(row[0])
        for env, cell in zip(ENVS, row[1:3]):
            shown = numbers(cell)
            assert len(shown) == len(names), row
            for name, (mean, std, decimals) in zip(names, shown):
                want_mean, want_std = board["envs"][env]["test"][name]
                tol = 0.6 * 10.0**-decimals  # to the decimals printed
                assert mean == pytest.approx(round(want_mean, decimals), abs=tol), (env, name)
                if std is not None:
                    assert not math.isnan(want_std) and std == pytest.approx(round(want_std, decimals), abs=tol)
                checked += 1
    return checked


def test_table_one_is_the_committed_paper_leaderboard():
    assert check(table_after("**Table I, the paper's protocol**"), ROOT / "docs/results/leaderboard_paper.json") == 36


def test_the_quick_table_is_the_expected_quick_leaderboard():
    board = ROOT / "benchmarks/expected/quick_leaderboard.json"
    assert check(table_after("**The quick preset**"), board) == 26
