"""The repository speaks of the product: no development-log words, a README of a product page, links that resolve,
and every `uavnav ...` line the README quotes accepted by the command's parser."""

from __future__ import annotations

import re
import shlex
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LINTED = ("README.md", "docs", "src", "tests", "configs", "examples", "scripts", "research")
"""What the development-log lint reads (the folders whole)."""
SUFFIXES = {".md", ".py", ".toml", ".txt", ".sh", ".cfg", ".ini", ".yaml", ".yml", ".json", ".csv"}
"""The text files it reads."""
DEVLOG = re.compile(r"sessions? [0-9]|issues? #?[0-9]|\bpass(es)? [0-9]|this\x20session", re.IGNORECASE)
"""Words of a development log: who changed what when (a session, an issue or a pass by its number)."""
README_MAX_LINES = 160
README_SECTIONS = ("Two commands", "Install", "Quickstart", "Results", "Deploy", "Files", "Documentation")
"""The README's sections (level-2 headings start with these words)."""
SCRIPTS_MAX = 6


def devlog_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) of each line of ``text`` that narrates development rather than the product."""
    return [(i, line) for i, line in enumerate(text.splitlines(), 1) if DEVLOG.search(line)]


def _tracked_files() -> list[Path]:
    """The linted text files git tracks, plus untracked ones not ignored (what a commit would carry)."""
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "--", *LINTED],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [ROOT / p for p in out.splitlines() if Path(p).suffix in SUFFIXES and (ROOT / p).is_file()]


@pytest.mark.parametrize("line", ["Fixed in session\x207.", "issue\x20#12 asked for it", "Issue\x209: 8 envs",
                                  "pass\x2022 was slow", "passes\x2018-19 restarted", "as measured this\x20session"])
def test_the_lint_flags_development_log_lines(line: str) -> None:
    assert devlog_lines(f"A true sentence.\n{line}\n") == [(2, line)]


@pytest.mark.parametrize("line", ["the UAV's 16 sectors", "a bypass 3 m wide", "its path passes within 5 m",
                                  "sessions of training", "an issue tracker"])
def test_the_lint_leaves_product_sentences_alone(line: str) -> None:
    assert devlog_lines(line) == []


def test_no_development_log_words_in_the_repository() -> None:
    files = _tracked_files()
    assert any(p.name == "README.md" for p in files) and len(files) > 50
    found = [f"{p.relative_to(ROOT)}:{i}: {line.strip()[:100]}"
             for p in files for i, line in devlog_lines(p.read_text(encoding="utf-8", errors="replace"))]
    assert not found, "development-log words (state what is true of the product instead):\n" + "\n".join(found)


def test_readme_is_a_product_page() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= README_MAX_LINES
    headings = [h.strip() for h in re.findall(r"^## (.+)$", text, flags=re.MULTILINE)]
    for section in README_SECTIONS:
        assert any(h.startswith(section) for h in headings), f"README has no '## {section}' section: {headings}"
    assert "make demo" in text and "make test" in text
    assert (ROOT / "LICENSE").is_file()


def test_the_per_pass_log_is_gone_and_scripts_are_a_users_tools() -> None:
    assert not (ROOT / "docs" / "deploy-latency.md").exists()
    scripts = sorted(p for p in (ROOT / "scripts").iterdir() if p.is_file())
    assert len(scripts) <= SCRIPTS_MAX, [p.name for p in scripts]
    docs = (ROOT / "README.md").read_text(encoding="utf-8") + "".join(
        p.read_text(encoding="utf-8") for p in (ROOT / "docs").glob("*.md"))
    for p in scripts:
        assert f"scripts/{p.name}" in docs, f"scripts/{p.name} is in neither the README nor a doc"


def _markdown_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "research").glob("*.md"))]


@pytest.mark.parametrize("doc", _markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(doc: Path) -> None:
    text = doc.read_text(encoding="utf-8")
    broken = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        path = (doc.parent / target.split("#", 1)[0]).resolve()
        if not path.exists():
            broken.append(target)
    assert not broken, f"{doc.name}: links to missing files: {broken}"


def readme_commands() -> list[str]:
    """Every `uavnav ...` command the README quotes: lines of its code blocks and inline code spans."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    commands = []
    for block in re.findall(r"```[a-z]*\n(.*?)```", text, flags=re.DOTALL):
        commands += [line.strip() for line in block.splitlines() if line.strip().startswith("uavnav ")]
    prose = re.sub(r"```.*?```", "", text, flags=re.DOTALL)
    commands += [span.strip() for span in re.findall(r"`(uavnav [^`]+)`", prose)]
    return [shlex.split(c, comments=True)[1:] for c in commands]


def test_readme_quotes_commands() -> None:
    assert len(readme_commands()) >= 8


def _subcommand(parser, words: list[str]):
    """The parser of subcommand ``words`` (e.g. ["bench", "act"]), or None if there is none."""
    import argparse

    for word in words:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or word not in subs[0].choices:
            return None
        parser = subs[0].choices[word]
    return parser


@pytest.mark.parametrize("argv", readme_commands(), ids=lambda a: " ".join(a)[:60])
def test_readme_commands_are_accepted_by_the_parser(argv: list[str]) -> None:
    from uavnav.cli.main import build_parser

    parser = build_parser()
    if len(argv) <= 2 and not any(a.startswith("-") for a in argv) and _subcommand(parser, argv) is not None:
        return                                   # a command named in prose ("`uavnav train` writes ...")
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:
        pytest.fail(f"`uavnav {' '.join(argv)}` is rejected by the parser (exit {e.code})")
    assert callable(args.func)
