"""The house rules that keep the code easy to read (issue 22): no source file over about 400
lines, so that each module stays one idea a reader can hold.

The limit counts every line (docstrings and blank lines too) of every ``.py`` file in the
project's packages, its tests and its scripts. A file that grows past it is split along a real
seam, not allowed more lines.
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LIMIT_LINES = 420
"""'about 400 lines': a few lines of slack so that a small fix does not force a split"""
TREES = ("harvest_core", "perception", "calibration", "harvest", "tests", "scripts")


def _sources() -> list[Path]:
    return sorted(p for tree in TREES for p in (ROOT / tree).rglob("*.py"))


def test_the_trees_hold_source_files():
    files = _sources()
    assert len(files) > 100  # the glob sees the project (a wrong ROOT would pass the next test vacuously)
    assert ROOT / "harvest" / "cli.py" in files


def test_no_source_file_is_over_about_400_lines():
    long = {str(p.relative_to(ROOT)): n for p in _sources()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > LIMIT_LINES}
    assert not long, f"files over {LIMIT_LINES} lines (split them along a seam): {long}"
