"""The documentation holds together: links resolve, the front page stays a front page, and the
configuration reference is what auv_sil/sections says now (docs/make_config_reference.py)."""

from __future__ import annotations

import importlib.util
import re
import unicodedata
from pathlib import Path
from urllib.parse import unquote

import pytest

REPO = Path(__file__).resolve().parents[1]

SETUP = ("python3.11 -m venv .venv && . .venv/bin/activate && pip install -e '.[dev]' && auv-sil up "
         "--config configs/line.yaml --agent dqnhe --trainer simulated --episodes 20 --save runs/line.rrd")
TESTS = ". .venv/bin/activate && python -m pytest -q"


def _pages() -> list[Path]:
    pages = [REPO / "README.md"]
    for folder in ("docs", "benchmarks"):
        pages += sorted((REPO / folder).rglob("*.md"))
    return [p for p in pages if ".venv" not in p.parts]


FENCE = re.compile(r"^(```|~~~)")
LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
CODE_SPAN = re.compile(r"(`+)(?:(?!\1).)+?\1")


def _prose(text: str) -> list[str]:
    """The lines outside fenced code blocks and indented code, inline code spans blanked."""
    lines, fenced, indented, previous = [], False, False, ""
    for line in text.splitlines():
        if FENCE.match(line.lstrip()):
            fenced = not fenced
            continue
        # an indented code block: 4 spaces after a blank line, until a line that is not
        indented = line.startswith("    ") and (indented or not previous.strip()) if line.strip() else indented
        previous = line
        if fenced or indented:
            continue
        lines.append(CODE_SPAN.sub("", line))
    return lines


def _anchor(heading: str) -> str:
    """GitHub's anchor for a heading's text."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # links: their text
    text = re.sub(r"<[^>]+>", "", text).strip().lower()
    kept = "".join(c for c in text if c in " -_" or unicodedata.category(c)[0] in "LN")
    return kept.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for line in _prose(path.read_text()):
        match = re.match(r"^(#{1,6})\s+(.*?)\s*#*\s*$", line)
        if not match:
            continue
        base = _anchor(match.group(2))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def _links(path: Path) -> list[str]:
    return [m.group(1) for line in _prose(path.read_text()) for m in LINK.finditer(line)]


@pytest.mark.parametrize("page", _pages(), ids=lambda p: p.relative_to(REPO).as_posix())
def test_relative_links_resolve(page: Path) -> None:
    broken = []
    for target in _links(page):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto:
            continue
        file_part, _, anchor = target.partition("#")
        dest = page if not file_part else (page.parent / unquote(file_part)).resolve()
        if not dest.exists():
            broken.append(f"{target}: no such file")
            continue
        if anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            broken.append(f"{target}: no heading with anchor #{anchor} in {dest.relative_to(REPO)}")
    assert not broken, f"{page.relative_to(REPO)}: " + "; ".join(broken)


def test_anchor_rule() -> None:
    assert _anchor("Firmware in the loop") == "firmware-in-the-loop"
    assert _anchor("`bench_lockstep.py`: lockstep throughput") == "bench_locksteppy-lockstep-throughput"
    assert _anchor("DQNH: two gradient steps per update (chosen 2026-12-23, adopted)") == \
        "dqnh-two-gradient-steps-per-update-chosen-2026-12-23-adopted"


def test_readme_is_a_front_page() -> None:
    readme = (REPO / "README.md").read_bytes()
    assert len(readme) <= 12 * 1024, f"README.md is {len(readme)} bytes, more than 12 KB: move detail into docs/"
    head = readme[:1536].decode("utf-8", errors="replace").splitlines()
    assert SETUP in head, "README.md's first 1.5 KB lack the set-up-and-run command, byte for byte"
    assert TESTS in head, "README.md's first 1.5 KB lack the test command, byte for byte"


def test_configuration_reference_is_generated() -> None:
    spec = importlib.util.spec_from_file_location("make_config_reference", REPO / "docs" / "make_config_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    page = (REPO / "docs" / "configuration.md").read_text()
    assert module.render(page) == page, "docs/configuration.md is out of date: python docs/make_config_reference.py"
    from auv_sil.sections import SECTIONS
    for name, cls in SECTIONS.items():
        assert f"### {name}\n" in page, f"section {name} missing from docs/configuration.md"
        for field in cls.__dataclass_fields__:
            assert f"| `{name}.{field}` |" in page, f"{name}.{field} missing from docs/configuration.md"
    assert "### envelope\n" in page
