"""The reference listing of the tree language (``bt-search leaves``), from the declarations.

Everything here is generated from the :class:`~bt_search.language.args.Arg` declarations
of the registered leaves and of the node-type table (composites, decorators, subtree), so
the listing cannot drift from what the loader accepts.
"""

from __future__ import annotations

import inspect
import re
import textwrap
from collections.abc import Sequence

from bt_search.language.args import Arg, type_label
from bt_search.language.leaf import Leaf
from bt_search.language.nodes import NODE_TYPES, NodeSpec
from bt_search.language.registry import registry

__all__ = ["leaves_markdown", "leaves_reference"]

WIDTH = 100

_INTRO = (
    "A node is a leaf name ('observe') or a one-key mapping {type: args}. Every node takes "
    "'name:' (display name in renderings and traces). '$p' as a whole value is param p of "
    "the tree (its type kept); '$$' starts a literal '$'."
)


def _first_line(obj: object) -> str:
    doc = inspect.getdoc(obj) or ""
    return doc.strip().splitlines()[0] if doc.strip() else ""


def _yaml(value: object) -> str:
    """A default value as it is written in YAML."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_yaml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_yaml(v)}" for k, v in value.items()) + "}"
    return str(value)


def _constraints(arg: Arg) -> list[str]:
    parts = []
    if arg.choices is not None:
        each = "each " if "list" in type_label(arg.type) else ""
        parts.append(f"{each}one of: " + ", ".join(_yaml(c) for c in arg.choices))
    if arg.minimum is not None:
        parts.append(f">= {arg.minimum:g}")
    if arg.maximum is not None:
        parts.append(f"<= {arg.maximum:g}")
    return parts


def _signature(arg: Arg) -> str:
    head = f"{arg.name}: {type_label(arg.type)}"
    head += " (required)" if arg.required else f" = {_yaml(arg.default)}"
    return head


def _wrap(text: str, indent: int) -> list[str]:
    return textwrap.wrap(
        text, WIDTH, initial_indent=" " * indent, subsequent_indent=" " * indent
    ) or [""]


def _args_block(args: tuple[Arg, ...], indent: int) -> list[str]:
    lines: list[str] = []
    shown = [a for a in args if a.name != "name"]
    if not shown:
        lines.append(" " * indent + "(no arguments)")
    for arg in shown:
        lines.append(" " * indent + _signature(arg))
        detail = "; ".join([d for d in [arg.doc, *_constraints(arg)] if d])
        if detail:
            lines.extend(_wrap(detail, indent + 4))
    return lines


def _spec_block(spec: NodeSpec) -> list[str]:
    lines = [f"  {spec.type}"]
    lines.extend(_wrap(spec.doc, 6))
    lines.extend(_args_block(spec.args, 6))
    return lines


def _leaf_block(cls: type[Leaf]) -> list[str]:
    lines = [f"  {cls.leaf_name}"]
    doc = _first_line(cls)
    if not cls.__module__.startswith("bt_search."):
        doc = (doc + " " if doc else "") + f"(from {cls.__module__})"
    if doc:
        lines.extend(_wrap(doc, 6))
    keys = []
    if cls.READS:
        keys.append("reads: " + ", ".join(cls.READS))
    if cls.WRITES:
        keys.append("writes: " + ", ".join(cls.WRITES))
    mode = getattr(cls, "FAILURE_MODE", None)
    if mode:
        keys.append(f"failure mode: {mode}")
    if keys:
        lines.extend(_wrap("; ".join(keys), 6))
    lines.extend(_args_block(cls.ARGS, 6))
    return lines


STANDARD_MODULE = "bt_search.leaves"


def _from_modules(leaves: dict[str, type[Leaf]], modules: Sequence[str]) -> list[type[Leaf]]:
    """The leaves defined in ``modules`` (or in modules inside those packages)."""
    return [
        cls
        for cls in leaves.values()
        if any(cls.__module__ == m or cls.__module__.startswith(m + ".") for m in modules)
    ]


def leaves_reference(imports: Sequence[str] = (), tree: str = "") -> str:
    """Every node type and registered leaf with its arguments, readable in a terminal.

    With ``imports`` (a loaded tree's ``imports:``; ``tree`` names the file), the leaves
    those modules define are listed in a section of their own after the others.
    """
    lines = ["The bt_search tree language", ""]
    lines.extend(_wrap(_INTRO, 0))
    for title, kind in (
        ("COMPOSITES", "composite"),
        ("DECORATORS", "decorator"),
        ("INCLUDES", "subtree"),
    ):
        lines += ["", title]
        for spec in NODE_TYPES.values():
            if spec.kind == kind:
                lines.extend(_spec_block(spec))
    leaves = registry()
    imported = _from_modules(leaves, imports)
    lines += ["", "LEAVES"]
    others = [cls for cls in leaves.values() if cls not in imported]
    if not others:
        lines.append("  (none registered)")
    for cls in others:
        lines.extend(_leaf_block(cls))
    if imports:
        lines += ["", f"LEAVES FROM THE TREE'S IMPORTS ({tree}: {', '.join(imports)})"]
        if not imported:
            lines.append("  (the imported modules define no leaves)")
        for cls in imported:
            lines.extend(_leaf_block(cls))
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------
# Markdown (docs/leaves.md)

_MD_HEAD = """\
# Leaves, composites and decorators

<!-- Generated from the declarations in the code by `make docs` (`bt-search leaves
--markdown`). Do not edit: tests/test_docs.py fails when this file differs from what the
code makes. Change the leaf's docstring or ARGS instead. -->

Every node type of the tree language and every standard leaf, with its arguments:
the same declarations the loader validates against and `bt-search leaves` prints.
A node is a leaf name (`observe`) or a one-key mapping `{type: args}`; every node also
takes `name:` (its display name in renderings, failure messages and traces), which the
tables leave out. `$p` as a whole value is param `p` of the tree. The language itself is
described in [language.md](language.md), what the leaves do in an episode in
[episodes.md](episodes.md).
"""


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _md_text(doc: str) -> str:
    """A docstring as Markdown: reST's ``code`` becomes `code`, roles lose their prefix."""
    doc = re.sub(r":[a-z]+:`~?([^`]+)`", r"`\1`", doc)
    return doc.replace("``", "`")


def _md_args(args: Sequence[Arg]) -> list[str]:
    shown = [a for a in args if a.name != "name"]
    if not shown:
        return ["No arguments.", ""]
    out = [
        "| argument | type | default | allowed | meaning |",
        "| --- | --- | --- | --- | --- |",
    ]
    for arg in shown:
        default = "required" if arg.required else f"`{_yaml(arg.default)}`"
        cells = [
            f"`{arg.name}`",
            f"`{type_label(arg.type)}`",
            default,
            "; ".join(_constraints(arg)),
            arg.doc,
        ]
        out.append("| " + " | ".join(_md_cell(c) for c in cells) + " |")
    return [*out, ""]


def _md_leaf(cls: type[Leaf]) -> list[str]:
    out = [f"### `{cls.leaf_name}`", ""]
    doc = inspect.getdoc(cls) or ""
    if doc:
        out += [_md_text(doc), ""]
    facts = []
    if cls.READS:
        facts.append("Reads " + ", ".join(f"`{k}`" for k in cls.READS) + ".")
    if cls.WRITES:
        facts.append("Writes " + ", ".join(f"`{k}`" for k in cls.WRITES) + ".")
    mode = getattr(cls, "FAILURE_MODE", None)
    if mode:
        facts.append(f"Failure mode `{mode}`.")
    if facts:
        out += [" ".join(facts), ""]
    return out + _md_args(cls.ARGS)


def leaves_markdown(imports: Sequence[str] = (), tree: str = "") -> str:
    """The reference as Markdown: ``docs/leaves.md`` (``make docs``) with no arguments.

    Only the standard leaves are listed (not those of entry points or of modules imported
    earlier in this process), so the document is the same wherever it is made. With
    ``imports`` (a loaded tree's), the leaves of those modules follow in a section.
    """
    out = [_MD_HEAD]
    for title, kind in (
        ("Composites", "composite"),
        ("Decorators", "decorator"),
        ("Subtree", "subtree"),
    ):
        out += [f"## {title}", ""]
        for spec in NODE_TYPES.values():
            if spec.kind == kind:
                out += [f"### `{spec.type}`", "", _md_text(spec.doc), ""]
                out += _md_args(spec.args)
    leaves = registry()
    out += ["## Leaves", ""]
    for cls in _from_modules(leaves, [STANDARD_MODULE]):
        out += _md_leaf(cls)
    if imports:
        out += [f"## Leaves from the imports of {tree}", ""]
        out += ["Modules: " + ", ".join(f"`{m}`" for m in imports) + ".", ""]
        for cls in _from_modules(leaves, imports):
            out += _md_leaf(cls)
    return "\n".join(out).rstrip("\n") + "\n"
