"""The README and docs/: relative links resolve, the set-up commands stay as promised."""

import re
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").rglob("*.md"))

#: the README's two set-up commands, contractual (issue 16: they stay the same)
SETUP_COMMANDS = (
    "python -m pip install -e . && python -m studies.gear_opt",
    'python -m pip install -e ".[test]" && python -m pytest -q -m "not slow"',
)

#: [text](target) and ![alt](target), target without spaces; an optional "title" after it
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^\s*(```|~~~)")


def _links(path: Path) -> list[tuple[int, str]]:
    """Return (line, target) of every Markdown link outside code fences."""
    out, fenced = [], False
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            out.extend((n, m.group(1)) for m in LINK.finditer(line))
    return out


def _is_relative(target: str) -> bool:
    return not re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target) and not target.startswith("#")


def _anchors(path: Path) -> set[str]:
    """GitHub-style anchors of a Markdown file's headings."""
    out = set()
    for line in path.read_text(encoding="utf-8").splitlines():
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m:
            text = re.sub(r"[`*_]", "", m.group(1)).strip().lower()
            out.add(re.sub(r"\s", "-", re.sub(r"[^\w\s-]", "", text)))
    return out


FILES = [README, *DOCS]


def test_docs_exist():
    assert DOCS, "docs/*.md missing"
    assert (ROOT / "docs" / "index.md") in DOCS


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(path):
    bad = []
    for line, target in _links(path):
        if not _is_relative(target):
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / unquote(file_part)).resolve() if file_part else path
        if not dest.exists():
            bad.append(f"{path.name}:{line}: {target} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            bad.append(f"{path.name}:{line}: {target} (no heading #{anchor})")
    assert not bad, "\n".join(bad)


def test_link_checker_sees_a_broken_link(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# Title\n[ok](page.md#title) [gone](nothing.md)\n```\n[x](skip.md)\n```\n")
    targets = [t for _, t in _links(page)]
    assert targets == ["page.md#title", "nothing.md"]
    assert "title" in _anchors(page)
    assert not (tmp_path / "nothing.md").exists()


@pytest.mark.parametrize("command", SETUP_COMMANDS)
def test_readme_setup_commands_verbatim(command):
    assert command in README.read_text(encoding="utf-8")
