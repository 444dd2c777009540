"""The package's size rule: no function or method is 60 lines or longer (docstring included)."""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "uavnav"
LIMIT = 60


def lengths(root: Path = SRC) -> list[tuple[int, str, str]]:
    """(lines, file, name) of every function and method under ``root``, longest first."""
    rows = []
    for p in root.rglob("*.py"):
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
                rows.append((n.end_lineno - n.lineno + 1, str(p.relative_to(root)), n.name))
    return sorted(rows, reverse=True)


def test_every_function_is_under_the_limit():
    rows = lengths()
    assert len(rows) > 300                                   # the walk found the package
    too_long = [r for r in rows if r[0] >= LIMIT]
    assert not too_long, too_long


def test_the_count_sees_a_long_function(tmp_path):
    (tmp_path / "m.py").write_text("def f():\n" + "    x = 1\n" * LIMIT)
    assert lengths(tmp_path)[0] == (LIMIT + 1, "m.py", "f")
