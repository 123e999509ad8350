"""The project's documentation stays true: the API page runs, citations and links resolve.

- every `>>>` example of docs/api.md runs and prints what the page says;
- every citation of a design section in the code, the scenarios and the Markdown files (the
  forms "docs/design.md §N", "design.md §N" and the older "DESIGN §N", optionally followed by a
  quoted subsection name, e.g. §4 "Cell") names a section of docs/design.md that exists, and
  the quoted subsection is a heading of that section;
- every Markdown link to a local file, and every path to a `.md` file named in the sources,
  points at a file of the repository.
"""

from __future__ import annotations

import doctest
import re
from pathlib import Path

import pytest

from .conftest import ROOT

DESIGN = ROOT / "docs" / "design.md"
API = ROOT / "docs" / "api.md"
SKIP_DIRS = {".git", ".venv", "runs", "build", "__pycache__", ".pytest_cache", ".ruff_cache"}
TEXT_SUFFIXES = {".py", ".md", ".toml"}

# A citation: the document's name, then one or more section numbers, each optionally followed by
# a quoted subsection name: `DESIGN §4 "Cell"`, `docs/design.md §4, §7`, `DESIGN §7, §9`.
_CITATION = re.compile(
    r"(?:\bDESIGN\b|(?:docs/)?design\.md)"
    r"((?:\s*(?:,|and)?\s*§\s*\d+(?:\s*\"[^\"\n]+\")?)+)"
)
_SECTION = re.compile(r"§\s*(\d+)(?:\s*\"([^\"\n]+)\")?")
_HEADING = re.compile(r"^## (\d+)\. ", re.MULTILINE)
_LINK = re.compile(r"!?\[[^\]\n]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_REF_LINK = re.compile(r"^\s*\[[^\]\n]+\]:\s*<?(\S+?)>?(?:\s|$)", re.MULTILINE)
_FENCE = re.compile(r"^(```|~~~).*?^\1", re.MULTILINE | re.DOTALL)
_CODE_SPAN = re.compile(r"`[^`\n]*`")
_MD_PATH = re.compile(r"(?<![\w./-])((?:\.{1,2}/)?[\w.-]+(?:/[\w.-]+)+\.md)\b")


def repo_files(suffixes=TEXT_SUFFIXES) -> list[Path]:
    """Every text file of the repository with one of `suffixes` (no virtualenv, no run folders)."""
    out = []
    for path in ROOT.rglob("*"):
        rel = path.relative_to(ROOT)
        if any(part in SKIP_DIRS or part.endswith(".egg-info") for part in rel.parts):
            continue
        if path.is_file() and path.suffix in suffixes:
            out.append(path)
    return sorted(out)


def design_sections() -> dict[int, list[str]]:
    """Section number -> the `###` headings inside it, from docs/design.md."""
    text = DESIGN.read_text(encoding="utf-8")
    marks = list(_HEADING.finditer(text))
    sections = {}
    for k, m in enumerate(marks):
        end = marks[k + 1].start() if k + 1 < len(marks) else len(text)
        body = text[m.end():end]
        sections[int(m.group(1))] = re.findall(r"^### (.+)$", body, re.MULTILINE)
    return sections


def citations() -> list[tuple[str, int, int, str | None]]:
    """(file, line, section, subsection or None) of every design citation in the repository."""
    found = []
    for path in repo_files():
        if path == Path(__file__).resolve():
            continue
        text = path.read_text(encoding="utf-8")
        for m in _CITATION.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            for sec in _SECTION.finditer(m.group(1)):
                found.append((str(path.relative_to(ROOT)), line, int(sec.group(1)), sec.group(2)))
    return found


def test_api_page_examples_run():
    result = doctest.testfile(
        str(API),
        module_relative=False,
        optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE,
        verbose=False,
    )
    assert result.attempted >= 40, result  # the page is mostly examples: they must be found
    assert result.failed == 0, result


def test_design_has_the_ten_sections_in_order():
    text = DESIGN.read_text(encoding="utf-8")
    assert [int(n) for n in _HEADING.findall(text)] == list(range(1, 11))


def test_every_design_citation_names_an_existing_section():
    sections = design_sections()
    found = citations()
    assert len(found) >= 20, found  # the code cites the design in many places
    bad = []
    for where, line, number, sub in found:
        if number not in sections:
            bad.append(f"{where}:{line}: §{number} is not a section of docs/design.md")
        elif sub is not None and not any(sub.lower() in h.lower() for h in sections[number]):
            bad.append(f"{where}:{line}: §{number} has no subsection {sub!r}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("text, expected", [
    ('see DESIGN §4 "Cell".', [(4, "Cell")]),
    ("(docs/design.md §7, §9)", [(7, None), (9, None)]),
    ("design.md §1 and §3", [(1, None), (3, None)]),
    ("DESIGN STYLE 8", []),
])
def test_the_citation_pattern(text, expected):
    got = [(int(s.group(1)), s.group(2)) for m in _CITATION.finditer(text)
           for s in _SECTION.finditer(m.group(1))]
    assert got == expected


def _without_code(text: str) -> str:
    """Markdown with fenced blocks and inline code removed (links there are not links)."""
    return _CODE_SPAN.sub("", _FENCE.sub("", text))


def _is_local(target: str) -> bool:
    return not (target.startswith("#") or re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target))


def _resolves(source: Path, target: str) -> bool:
    target = target.split("#", 1)[0].split("?", 1)[0]
    base = ROOT if target.startswith("/") else source.parent
    path = (base / target.lstrip("/")).resolve()
    return path.is_relative_to(ROOT) and path.exists()


def test_markdown_links_point_at_files_of_the_repository():
    checked, bad = 0, []
    for path in repo_files({".md"}):
        text = _without_code(path.read_text(encoding="utf-8"))
        for target in _LINK.findall(text) + _REF_LINK.findall(text):
            if not _is_local(target):
                continue
            checked += 1
            if not _resolves(path, target):
                bad.append(f"{path.relative_to(ROOT)}: link to {target!r} finds no file")
    assert checked >= 5, checked  # the README's figures, the docs' links to each other
    assert not bad, "\n".join(bad)


def test_paths_to_markdown_files_exist():
    """A path such as docs/design.md named anywhere must be a file of the repository."""
    bad = []
    for path in repo_files():
        if path == Path(__file__).resolve():
            continue
        text = path.read_text(encoding="utf-8")
        for m in _MD_PATH.finditer(text):
            target = m.group(1)
            if not (_resolves(path, target) or (ROOT / target).exists()):
                line = text.count("\n", 0, m.start()) + 1
                bad.append(f"{path.relative_to(ROOT)}:{line}: {target} is not in the repository")
    assert not bad, "\n".join(bad)
