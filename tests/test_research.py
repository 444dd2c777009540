"""Every script in research/ and scripts/ still starts: ``--help`` prints its usage and exits 0 (no run, no model).

research/ holds the measurements behind the docs' numbers (research/README.md is its index); scripts/ a user's
tools. Both are run from the repository root, as their usage lines show.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = sorted([*(ROOT / "research").glob("*.py"), *(ROOT / "scripts").glob("*.py")])


def test_there_are_scripts_to_check() -> None:
    assert len(SCRIPTS) >= 10


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_script_help(script: Path) -> None:
    res = subprocess.run([sys.executable, str(script.relative_to(ROOT)), "--help"], cwd=ROOT, capture_output=True,
                         text=True, timeout=180)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip(), "--help printed nothing"


def test_research_index_lists_every_research_script() -> None:
    index = (ROOT / "research" / "README.md").read_text(encoding="utf-8")
    missing = [p.name for p in (ROOT / "research").glob("*.py") if f"`{p.name}`" not in index]
    assert not missing, f"research/README.md does not list {missing}"
