"""The README, the documentation site and the package state what is true now: history (an
issue number, a numbered stop, a date, a commit hash) belongs in CHANGELOG.md and the research
log (`research/`). A docs table's measurement caption, one line starting with `*Measured`, may
name its machine and date."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from conftest import REPO

ORDINALS = "first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|last|next"
HISTORY = {
    "an issue number": re.compile(r"\bissues?\s*#?\d+|#\d{1,4}\b", re.IGNORECASE),
    "a numbered stop": re.compile(rf"\b(?:{ORDINALS}|\d+(?:st|nd|rd|th))\s+stop\b", re.IGNORECASE),
    "a date": re.compile(r"\b20\d\d-[01]\d-[0-3]\d\b"),
    # 7-12 or 40 hex digits, a digit and a letter among them; not a run folder's suffix (`-1c9fd707`)
    "a commit hash": re.compile(
        r"(?<![0-9a-zA-Z_-])(?=[0-9a-f]*\d)(?=[0-9a-f]*[a-f])(?:[0-9a-f]{7,12}|[0-9a-f]{40})(?![0-9a-zA-Z_])"
    ),
}
SUFFIXES = {".py", ".md", ".yaml", ".yml", ".html", ".js", ".css", ".jsonl", ".sh"}


def files() -> list[Path]:
    found = [REPO / "README.md", REPO / "mkdocs.yml"]
    for folder in ("docs", "src"):
        found += [p for p in sorted((REPO / folder).rglob("*")) if p.suffix in SUFFIXES]
    return [p for p in found if p.is_file()]


def history_in(text: str) -> list[tuple[int, str, str]]:
    """(line number, kind, line) of every line that tells history."""
    found = []
    for number, line in enumerate(text.splitlines(), 1):
        if line.lstrip().startswith("*Measured"):
            continue
        found += [
            (number, kind, line.strip())
            for kind, pattern in HISTORY.items()
            if pattern.search(line)
        ]
    return found


@pytest.mark.parametrize("path", files(), ids=lambda p: str(p.relative_to(REPO)))
def test_no_history_outside_the_changelog(path: Path) -> None:
    found = history_in(path.read_text(encoding="utf-8", errors="replace"))
    assert not found, "\n".join(f"{path.name}:{n}: {kind}: {line[:120]}" for n, kind, line in found)


def test_the_check_sees_each_kind_of_history() -> None:
    told = "issue 14 took it\nthe fifth stop\non 2026-12-17\nat `7631d2f`\n"
    assert [kind for _, kind, _ in history_in(told)] == list(HISTORY)
    lasting = "a chunk's convolution maps stay in cache\nsha256 " + "ab12" * 16 + "\n"
    assert history_in(lasting) == []
    assert history_in("*Measured on 2026-12-17, 2-core Xeon.*") == []


def test_the_readme_is_a_front_door() -> None:
    """At most 300 lines: the full tables and the experiments live on the documentation site."""
    assert len((REPO / "README.md").read_text(encoding="utf-8").splitlines()) <= 300
