"""The docs are a reference a user of the repository can follow.

- every relative link in README.md and docs/**/*.md resolves to a file inside the repository;
- the reference pages (docs/*.md) carry no ISO dates, no /tmp scripts and no lock files (history
  belongs in CHANGELOG.md and git, figures with their dates in docs/validation/) and are at most
  MAX_LINES lines long;
- no file of the repository sends the reader to notes outside it (the shared reference folder
  next to the checkout, which a user of the repository does not have).
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
MAX_LINES = 300

# [text](target) and ![alt](target); the target ends at whitespace or ")"
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^\s*(```|~~~)")
INLINE_CODE = re.compile(r"`[^`]*`")
ISO_DATE = re.compile(r"\b\d{4}-(0[1-9]|1[0-2])-(0[1-9]|[12]\d|3[01])\b")
# built from parts so that this file does not match itself
OUTSIDE = [
    ("..", "/shared/"),
    ("shared", "/reference"),
    ("shared", "/DESIGN.md"),
]
OUTSIDE_NOTES = re.compile(
    "reference" + r"/(musculoskeletal(_params)?|dynamics_cost|fe_foot|surrogate|zenoh)\.(md|json)"
)
NOTEBOOK = [("/tmp", "/"), ("f", "lock ")]


def markdown_files() -> list[Path]:
    return [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]


def reference_pages() -> list[Path]:
    return sorted(DOCS.glob("*.md"))


def prose(text: str) -> str:
    """The text outside fenced code blocks and inline code spans."""
    out, fenced = [], False
    for line in text.splitlines():
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            out.append(INLINE_CODE.sub("", line))
    return "\n".join(out)


def repository_files() -> list[Path]:
    """The tracked files (git), or every file but the venv and git's own when git is missing."""
    try:
        run = subprocess.run(
            ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, timeout=60, check=True
        )
        names = [n for n in run.stdout.decode().split("\0") if n]
        return [ROOT / n for n in names if (ROOT / n).is_file()]
    except (OSError, subprocess.SubprocessError):
        skip = {".git", ".venv", "__pycache__", "runs", ".fefarm"}
        return [
            p for p in ROOT.rglob("*") if p.is_file() and not skip & set(p.relative_to(ROOT).parts)
        ]


@pytest.mark.parametrize("page", markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve_inside_the_repository(page: Path) -> None:
    bad = []
    for target in LINK.findall(prose(page.read_text(encoding="utf-8"))):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith("#"):
            continue  # a URL (https:, mailto:) or an anchor in the same page
        path = target.split("#", 1)[0].split("?", 1)[0]
        resolved = (page.parent / path).resolve()
        if not resolved.is_relative_to(ROOT) or not resolved.exists():
            bad.append(target)
    assert not bad, f"{page.relative_to(ROOT)}: links that do not resolve: {bad}"


@pytest.mark.parametrize("page", reference_pages(), ids=lambda p: p.name)
def test_reference_pages_are_short_and_carry_no_history(page: Path) -> None:
    text = page.read_text(encoding="utf-8")
    lines = text.count("\n") + (not text.endswith("\n"))
    assert lines <= MAX_LINES, f"{page.name}: {lines} lines (at most {MAX_LINES})"
    dates = [m.group(0) for m in ISO_DATE.finditer(text)]
    assert not dates, f"{page.name}: dates {dates} (history: CHANGELOG.md; figures: validation/)"
    marks = [a + b for a, b in NOTEBOOK if a + b in text]
    assert not marks, f"{page.name}: lab-notebook marks {marks}"


def test_every_page_is_reachable_from_the_index() -> None:
    index = (DOCS / "index.md").read_text(encoding="utf-8")
    linked = {(DOCS / t.split("#")[0]).resolve() for t in LINK.findall(index)}
    missing = [
        str(p.relative_to(ROOT))
        for p in DOCS.rglob("*.md")
        if p.name != "index.md" and p.resolve() not in linked
    ]
    assert not missing, f"docs/index.md does not link {missing}"


def test_no_file_sends_the_reader_outside_the_repository() -> None:
    needles = [(a + b).encode() for a, b in OUTSIDE]
    bad = []
    for path in repository_files():
        data = path.read_bytes()
        hits = [n.decode() for n in needles if n in data]
        if OUTSIDE_NOTES.search(data.decode("utf-8", "replace")):
            hits.append("reference/<notes>")
        if hits:
            bad.append(f"{path.relative_to(ROOT)}: {hits}")
    assert not bad, "files pointing to notes outside the repository:\n" + "\n".join(bad)
