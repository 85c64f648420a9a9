"""The manual's links resolve, and the commands it shows exist."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from retrocam.cli.main import build_parser
from retrocam.config import parse_config

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
_FENCE = re.compile(r"^```.*?^```", re.DOTALL | re.MULTILINE)
_HEADING = re.compile(r"^#{1,6} +(.+?) *$", re.MULTILINE)


def _prose(text: str) -> str:
    """The page without its fenced code blocks (links and headings are outside them)."""
    return _FENCE.sub("", text)


def anchors(page: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    seen: dict[str, int] = {}
    out = set()
    for title in _HEADING.findall(_prose(page.read_text(encoding="utf-8"))):
        slug = re.sub(r"[^\w\- ]", "", title.lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def links(page: Path) -> list[str]:
    return [
        target
        for target in _LINK.findall(_prose(page.read_text(encoding="utf-8")))
        if not re.match(r"[a-z]+:", target)
    ]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page: Path) -> None:
    broken = []
    for target in links(page):
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(f"{target} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target} (no such heading)")
    assert not broken, f"{page.relative_to(ROOT)}: broken links: {', '.join(broken)}"


def test_the_readme_links_to_every_page_of_the_manual() -> None:
    linked = {Path(t.partition("#")[0]).name for t in links(ROOT / "README.md")}
    missing = [p.name for p in PAGES[1:] if p.name not in linked]
    assert not missing, f"README.md does not link to {', '.join(missing)}"


def _shown(text: str, command: str) -> list[str]:
    """The words after ``command`` where a code span or a line of a code block starts with it."""
    blocks = "\n".join(_FENCE.findall(text))
    word = r"([a-z][\w-]*)"
    return re.findall(rf"`{command} {word}", text) + re.findall(
        rf"^(?:\S*/)?{command} {word}", blocks, re.MULTILINE
    )


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_the_commands_shown_exist(page: Path) -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    known = set(sub.choices or ())
    text = page.read_text(encoding="utf-8")
    unknown = sorted({c for c in _shown(text, "retrocam") if c not in known})
    assert not unknown, f"{page.name} shows commands retrocam does not have: {unknown}"
    makefile = (ROOT / "Makefile").read_text(encoding="utf-8")
    rules = set(re.findall(r"^([a-z][\w-]*):", makefile, re.MULTILINE))
    missing = sorted({t for t in _shown(text, "make") if t not in rules})
    assert not missing, f"{page.name} shows make targets the Makefile lacks: {missing}"


def _yaml_examples() -> list[object]:
    return [
        pytest.param(block, id=f"{page.name}-{i}")
        for page in PAGES
        for i, block in enumerate(
            re.findall(r"^```yaml\n(.*?)^```", page.read_text(encoding="utf-8"), re.S | re.M)
        )
    ]


@pytest.mark.parametrize("block", _yaml_examples())
def test_the_configuration_examples_validate(block: str, tmp_path: Path) -> None:
    # Fragments (an outputs list, a section without cameras) get a camera to stand in a file.
    data = yaml.safe_load(block)
    if isinstance(data, list):
        data = {"outputs": data}
    data.setdefault("cameras", {"stand_in": {"backend": "synthetic"}})
    parse_config(data, "example", tmp_path)
