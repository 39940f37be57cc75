"""The reference listing of the tree language (``bt-search leaves``), from the declarations.

Everything here is generated from the :class:`~bt_search.language.args.Arg` declarations
of the registered leaves and of the node-type table (composites, decorators, subtree), so
the listing cannot drift from what the loader accepts.
"""

from __future__ import annotations

import inspect
import textwrap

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


def leaves_reference() -> str:
    """Every node type and registered leaf with its arguments, readable in a terminal."""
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
    lines += ["", "LEAVES"]
    leaves = registry()
    if not leaves:
        lines.append("  (none registered)")
    for cls in leaves.values():
        lines.extend(_leaf_block(cls))
    return "\n".join(lines) + "\n"


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def leaves_markdown() -> str:
    """The leaves as Markdown (a table of arguments for each), for the documentation."""
    out = ["# Leaves", ""]
    for cls in registry().values():
        out.append(f"## `{cls.leaf_name}`")
        out.append("")
        doc = inspect.getdoc(cls) or ""
        if doc:
            out += [doc, ""]
        if cls.READS or cls.WRITES:
            out.append(
                f"Reads: {', '.join(cls.READS) or '-'}. Writes: {', '.join(cls.WRITES) or '-'}."
            )
            out.append("")
        if cls.ARGS:
            out += [
                "| argument | type | default | allowed | meaning |",
                "| --- | --- | --- | --- | --- |",
            ]
            for arg in cls.ARGS:
                default = "required" if arg.required else f"`{_yaml(arg.default)}`"
                cells = [
                    f"`{arg.name}`",
                    f"`{type_label(arg.type)}`",
                    default,
                    "; ".join(_constraints(arg)),
                    arg.doc,
                ]
                out.append("| " + " | ".join(_md_cell(c) for c in cells) + " |")
            out.append("")
    return "\n".join(out) + "\n"
