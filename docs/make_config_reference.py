"""Write docs/configuration.md's key reference from auv_sil/sections, so it cannot drift.

Every config section is a frozen dataclass in auv_sil/sections/<section>.py (auv_sil.sections.SECTIONS
names them in order); each field is a key, and the string literal right after a field in the source
is that key's docstring. This script walks each dataclass's fields (name, type as written in the
source, default), takes the docstrings by parsing the section's module with `ast`, and writes the
reference between the markers of docs/configuration.md; the hand-written text outside the markers
stays as it is. tests/test_docs.py checks that the page is what this writes now.

    python docs/make_config_reference.py          # rewrite docs/configuration.md
    python docs/make_config_reference.py --check  # exit 1 if it is out of date
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "configuration.md"
BEGIN = "<!-- config-reference: docs/make_config_reference.py -->"
END = "<!-- /config-reference -->"


def _field_source(cls: type) -> tuple[str, dict[str, tuple[str, str]]]:
    """The class docstring and, per field, (annotation as written, docstring after it)."""
    source = Path(inspect.getsourcefile(cls)).read_text()
    tree = ast.parse(source)
    node = next(n for n in ast.walk(tree) if isinstance(n, ast.ClassDef) and n.name == cls.__name__)
    fields: dict[str, tuple[str, str]] = {}
    body = node.body
    for i, stmt in enumerate(body):
        if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name):
            doc = ""
            following = body[i + 1] if i + 1 < len(body) else None
            if (isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant)
                    and isinstance(following.value.value, str)):
                doc = inspect.cleandoc(following.value.value)
            fields[stmt.target.id] = (ast.unparse(stmt.annotation), doc)
    return inspect.cleandoc(ast.get_docstring(node) or ""), fields


def _default(field: dataclasses.Field) -> str:
    if field.default is not dataclasses.MISSING:
        value = field.default
    elif field.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        value = field.default_factory()  # type: ignore[misc]
    else:
        return "(required)"
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value)


def _cell(text: str) -> str:
    """One markdown table cell: one line, pipes escaped."""
    return " ".join(text.split()).replace("|", "\\|")


def reference() -> str:
    """The generated part of docs/configuration.md (without the markers)."""
    from auv_sil.sections import SECTIONS

    out: list[str] = []
    out.append("Sections: " + ", ".join(f"[`{name}`](#{name})" for name in SECTIONS) + ".")
    for name, cls in SECTIONS.items():
        module = sys.modules[cls.__module__]
        path = Path(inspect.getsourcefile(cls)).resolve().relative_to(REPO).as_posix()
        class_doc, sources = _field_source(cls)
        out.append("")
        out.append(f"### {name}")
        out.append("")
        module_doc = inspect.cleandoc(module.__doc__ or "")
        first = module_doc.split("\n\n", 1)[0]
        out.append(f"`{cls.__name__}` in [{path}](../{path}). " + " ".join(first.split()))
        if class_doc:
            out.append("")
            out.append(" ".join(class_doc.split()))
        out.append("")
        out.append("| key | type | default | what it is |")
        out.append("|---|---|---|---|")
        for field in dataclasses.fields(cls):
            annotation, doc = sources.get(field.name, (str(field.type), ""))
            out.append(f"| `{name}.{field.name}` | `{_cell(annotation)}` | `{_cell(_default(field))}` | {_cell(doc)} |")
    return "\n".join(out) + "\n"


def render(page: str) -> str:
    """`page` with the reference between its markers replaced by what the sections say now."""
    if BEGIN not in page or END not in page:
        raise SystemExit(f"{PAGE}: no {BEGIN} ... {END} markers")
    head, rest = page.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{reference()}{END}{tail}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="exit 1 if docs/configuration.md is out of date")
    args = parser.parse_args()
    page = PAGE.read_text()
    new = render(page)
    if args.check:
        if new != page:
            print("docs/configuration.md is out of date: run python docs/make_config_reference.py", file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(new)
    print(f"docs/configuration.md: {sum(len(dataclasses.fields(c)) for c in _sections())} keys")
    return 0


def _sections() -> list[type]:
    from auv_sil.sections import SECTIONS
    return list(SECTIONS.values())


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    sys.exit(main())
