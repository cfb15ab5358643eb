"""Every relative link in the README, docs/ and the benchmarks' READMEs points at a file that exists."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [
    ROOT / "README.md",
    ROOT / "CHANGELOG.md",
    ROOT / "benchmarks" / "README.md",
    *sorted((ROOT / "docs").rglob("*.md")),
    *sorted((ROOT / "benchmarks" / "studies").glob("*/README.md")),
]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page):
    links = re.findall(r"\]\(([^)\s]+)\)", page.read_text())
    missing = [
        t
        for t in links
        if not t.startswith(("http:", "https:", "#", "mailto:")) and not (page.parent / t.split("#")[0]).exists()
    ]
    assert not missing, missing


def test_docs_stay_small():
    assert len([p for p in (ROOT / "docs").rglob("*") if p.is_file()]) <= 40
