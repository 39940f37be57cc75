"""Render a loaded tree: plain text for the terminal, Graphviz DOT for pictures.

Both show each node as it was written in YAML: its type, its display name where that
differs, composite/decorator settings and the arguments given to leaves (params already
substituted). After a run, ``show_status`` adds each node's last status and feedback.
"""

from __future__ import annotations

import py_trees
import yaml

from bt_search.language.args import show_value
from bt_search.language.leaf import Leaf
from bt_search.language.nodes import spec_of

__all__ = ["ascii_tree", "dot_tree", "node_kind", "node_label", "node_type"]

_D = py_trees.decorators
_C = py_trees.composites


def node_type(b: py_trees.behaviour.Behaviour) -> str:
    """The YAML type of a behaviour (``sequence``, ``retry``, a leaf name, else its class)."""
    if isinstance(b, Leaf):
        return b.leaf_name
    spec = spec_of(b)
    if spec is not None:
        return spec.type
    bt_type = getattr(b, "bt_type", None)
    return bt_type if isinstance(bt_type, str) else type(b).__name__


def node_kind(b: py_trees.behaviour.Behaviour) -> str:
    """``composite``, ``decorator`` or ``leaf``."""
    if isinstance(b, _C.Composite):
        return "composite"
    if isinstance(b, _D.Decorator):
        return "decorator"
    return "leaf"


def _settings(b: py_trees.behaviour.Behaviour) -> str:
    """Composite/decorator settings or a leaf's given arguments, in YAML flow style."""
    pairs: list[tuple[str, object]] = []
    spec = spec_of(b, exact=False)
    if spec is not None:
        pairs.extend(spec.settings(b))
    elif isinstance(b, Leaf):
        pairs.extend((k, v) for k, v in b.args.items() if k in b.given_args)
    if not pairs:
        return ""
    return "{" + ", ".join(f"{k}: {_flow(v)}" for k, v in pairs) + "}"


def _flow(value: object) -> str:
    """A value in YAML flow style, strings unquoted where YAML allows it."""
    if isinstance(value, str):
        simple = value.replace("_", "").replace("-", "").replace(".", "").isalnum()
        plain = simple and value[0].isalpha() and yaml.safe_load(value) == value
        return value if plain else show_value(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_flow(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_flow(v)}" for k, v in value.items()) + "}"
    return show_value(value)


def node_label(b: py_trees.behaviour.Behaviour) -> str:
    """One line for a node: ``type "name" {settings}``."""
    kind = node_type(b)
    label = kind
    if b.name != kind:
        label += f' "{b.name}"'
    settings = _settings(b)
    if settings:
        label += " " + settings
    return label


def _status(b: py_trees.behaviour.Behaviour) -> str:
    text = f" [{b.status.value}]"
    if b.feedback_message:
        text += f" -- {b.feedback_message}"
    return text


def ascii_tree(root: py_trees.behaviour.Behaviour, show_status: bool = False) -> str:
    """The tree as indented plain-ASCII text, one node a line (statuses after a run)."""
    lines: list[str] = []

    def walk(b: py_trees.behaviour.Behaviour, prefix: str, branch: str) -> None:
        line = prefix + branch + node_label(b)
        if show_status:
            line += _status(b)
        lines.append(line)
        child_prefix = prefix + {"": "", "|-- ": "|   "}.get(branch, "    ")
        for i, child in enumerate(b.children):
            last = i == len(b.children) - 1
            walk(child, child_prefix, "`-- " if last else "|-- ")

    walk(root, "", "")
    return "\n".join(lines) + "\n"


_STYLE = {
    "sequence": 'shape=box, style="filled", fillcolor="#ffcc80"',
    "selector": 'shape=box, style="filled", fillcolor="#80deea"',
    "parallel": 'shape=box, style="filled", fillcolor="#fff176"',
    "decorator": 'shape=ellipse, style="filled", fillcolor="#eeeeee"',
    "leaf": 'shape=box, style="rounded,filled", fillcolor="#ffffff"',
}
_STATUS_COLOUR = {
    py_trees.common.Status.SUCCESS: "#2e7d32",
    py_trees.common.Status.FAILURE: "#c62828",
    py_trees.common.Status.RUNNING: "#1565c0",
}


def _dot_escape(text: str) -> str:
    return text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


def dot_tree(root: py_trees.behaviour.Behaviour, show_status: bool = False) -> str:
    """The tree as a Graphviz DOT digraph (``dot -Tpng tree.dot -o tree.png``).

    Composites are boxes (sequence orange, selector cyan, parallel yellow), decorators grey
    ellipses, leaves white rounded boxes with their arguments, one per line. With
    ``show_status`` each node's outline is coloured by its last status.
    """
    lines = [
        f'digraph "{_dot_escape(root.name)}" {{',
        '  graph [rankdir=TB, ordering=out, fontname="Helvetica"];',
        '  node [fontname="Helvetica", fontsize=11];',
        '  edge [arrowhead=none, color="#666666"];',
    ]
    counter = [0]

    def walk(b: py_trees.behaviour.Behaviour) -> str:
        node_id = f"n{counter[0]}"
        counter[0] += 1
        kind = node_kind(b)
        kind_key = node_type(b) if kind == "composite" else kind
        text = node_type(b)
        if b.name != text:
            text += f'\n"{b.name}"'
        if kind == "leaf" and isinstance(b, Leaf):
            for key, value in b.args.items():
                if key in b.given_args:
                    text += f"\n{key}: {_flow(value)}"
        else:
            settings = _settings(b)
            if settings:
                text += "\n" + settings[1:-1]
        if show_status:
            text += f"\n[{b.status.value}]"
        style = _STYLE.get(kind_key, _STYLE["leaf"])
        extra = ""
        if show_status and b.status in _STATUS_COLOUR:
            extra = f', color="{_STATUS_COLOUR[b.status]}", penwidth=2.5'
        lines.append(f'  {node_id} [label="{_dot_escape(text)}", {style}{extra}];')
        for child in b.children:
            child_id = walk(child)
            lines.append(f"  {node_id} -> {child_id};")
        return node_id

    walk(root)
    lines.append("}")
    return "\n".join(lines) + "\n"
