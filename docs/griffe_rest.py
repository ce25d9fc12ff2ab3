"""Griffe extension of the API reference: our docstrings' reStructuredText markup as Markdown.

Our docstrings are written for ``help()`` and Sphinx-style readers: ````literal````, roles such as
``:func:`name```, ``:class:``, ``:data:``, ``:mod:``, ``:meth:``, ``:attr:``, literal blocks after ``::``,
section titles underlined with ``---`` and simple tables between ``====`` rules. mkdocstrings renders
docstrings as Markdown, so before it parses them (numpy style, for our few ``Parameters`` sections) this
extension rewrites, in every docstring of a loaded package:

* ````x```` -> ```x``` (inline code);
* a role -> a cross-reference to the object it names, resolved like Python names from the docstring's
  object outwards (its members, its parents', its module's, imported names to their targets); one that
  names nothing rendered on the site stays inline code (an optional autorefs reference, no warning);
  ``~a.b.c`` shows ``c``, ``title <a.b>`` shows ``title``;
* ``text::`` before a literal block -> ``text:`` (the indented block is a Markdown code block already);
* a section title underlined with ``---`` or ``===`` (not one of numpy's sections) -> a bold line;
* a simple table -> a Markdown table (a row whose first cell is empty continues the row above).
"""
from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?(?:func|class|data|mod|meth|attr|exc|obj|const):`([^`]+)`")
LITERAL = re.compile(r"``(.+?)``")
RULE = re.compile(r"^\s*=+(\s+=+)+\s*$")
UNDERLINE = re.compile(r"^\s*(-{3,}|={3,})\s*$")
#: section titles griffe's numpy parser reads itself
NUMPY_SECTIONS = {"parameters", "other parameters", "returns", "yields", "receives", "raises", "warns",
                  "warnings", "attributes", "functions", "methods", "classes", "modules", "examples", "notes",
                  "references", "see also", "deprecated", "type aliases", "type parameters"}


def resolve(name: str, obj) -> str:
    """The full path of ``name`` as seen from the object ``obj`` (its members, then its parents'); ``name``
    itself if no scope holds its first part."""
    head, _, rest = name.partition(".")
    scope = obj
    while scope is not None:
        member = scope.members.get(head) if hasattr(scope, "members") else None
        if member is not None:
            base = member.target_path if member.is_alias else member.path
            return f"{base}.{rest}" if rest else base
        scope = scope.parent
    return name


def role(match: re.Match, obj) -> str:
    text = match.group(1).strip()
    explicit = re.fullmatch(r"(.*?)\s*<([^<>]+)>", text)
    if explicit:
        title, target = explicit.group(1), explicit.group(2)
    else:
        target = text.lstrip("~.")
        title = target.rsplit(".", 1)[-1] if text.startswith("~") else target
    return f'<autoref identifier="{resolve(target, obj)}" optional>`{title}`</autoref>'


def literal(match: re.Match) -> str:
    code = match.group(1)
    return f"`` {code} ``" if "`" in code else f"`{code}`"


def _cells(line: str, spans) -> list:
    cells = []
    for i, (start, end) in enumerate(spans):
        stop = spans[i + 1][0] if i + 1 < len(spans) else len(line)
        cells.append(line[start:stop].strip())
    return cells


def tables(lines: list) -> list:
    """``lines`` with each simple table (rule, header, rule, rows, rule) as a Markdown table."""
    out, i = [], 0
    while i < len(lines):
        rules = [j for j in range(i, min(len(lines), i + 200)) if RULE.match(lines[j])][:3] if RULE.match(lines[i]) \
            else []
        if len(rules) < 3 or rules[0] != i:
            out.append(lines[i])
            i += 1
            continue
        spans = [m.span() for m in re.finditer(r"=+", lines[i])]
        header = [_cells(line, spans) for line in lines[rules[0] + 1:rules[1]]]
        rows: list = []
        for line in lines[rules[1] + 1:rules[2]]:
            if not line.strip():
                continue
            cells = _cells(line, spans)
            if rows and not cells[0]:
                rows[-1] = [f"{a} {b}".strip() for a, b in zip(rows[-1], cells)]
            else:
                rows.append(cells)
        head = [" ".join(col).strip() for col in zip(*header)] if header else [""] * len(spans)
        out += ["", "| " + " | ".join(head) + " |", "|" + "---|" * len(spans),
                *("| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in rows), ""]
        i = rules[2] + 1
    return out


def headings(lines: list) -> list:
    """Section titles underlined with --- or === (not numpy's sections) as bold lines."""
    out: list = []
    for line in lines:
        title = out[-1].strip() if out else ""
        if UNDERLINE.match(line) and title and not UNDERLINE.match(out[-1]) \
                and title.lower() not in NUMPY_SECTIONS and len(line.strip()) >= len(title) - 2:
            out[-1] = f"**{title}**"
            out.append("")
            continue
        out.append(line)
    return out


def to_markdown(text: str, obj) -> str:
    lines = headings(tables(text.splitlines()))
    text = "\n".join(lines)
    text = re.sub(r"(\S)::$", r"\1:", text, flags=re.M)
    text = re.sub(r"^\s*::$", "", text, flags=re.M)
    text = ROLE.sub(lambda m: role(m, obj), text)
    return LITERAL.sub(literal, text)


def _objects(obj):
    yield obj
    for member in obj.members.values():
        if not member.is_alias:
            yield from _objects(member)


class RestToMarkdown(griffe.Extension):
    """Rewrites every docstring of a loaded package (:func:`to_markdown`)."""

    def on_package(self, *, pkg, **kwargs) -> None:
        for obj in _objects(pkg):
            if obj.docstring is not None:
                obj.docstring.value = to_markdown(obj.docstring.value, obj)
