"""Reading composed YAML nodes with their places: the loader's lowest level.

A tree file is composed with ``yaml.compose`` (SafeLoader), so every node keeps its line
and column. :class:`YamlReader` turns nodes of one file into Python values, keys and
key/value pairs, and every problem into a :class:`~bt_search.errors.TreeError` at the
node (duplicate keys, merge keys, values YAML cannot construct, an alias that refers to
itself).
"""

from __future__ import annotations

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode

from bt_search.errors import Location, TreeError
from bt_search.language.args import show_value

__all__ = ["YamlReader", "is_null", "yaml_error"]

_NULL_TAG = "tag:yaml.org,2002:null"
_MERGE_TAG = "tag:yaml.org,2002:merge"


def is_null(node: Node) -> bool:
    """True for a YAML ``null`` (written or left empty)."""
    return isinstance(node, ScalarNode) and node.tag == _NULL_TAG


def yaml_error(file: str, exc: yaml.YAMLError) -> TreeError:
    """A YAML syntax error as a TreeError at its mark, with a hint for the usual slips."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None)
    context = getattr(exc, "context", None)
    if problem is None:
        lines = str(exc).strip().splitlines()
        problem = lines[0] if lines else type(exc).__name__
    message = f"invalid YAML: {problem}"
    if context:
        context_mark = getattr(exc, "context_mark", None)
        where = f" on line {context_mark.line + 1}" if context_mark is not None else ""
        if problem.startswith("but "):  # "expected a single document ..., but found another"
            message = f"invalid YAML: {context}{where}, {problem}"
        else:
            message += f" ({context}{where})"
    if problem == "mapping values are not allowed here":
        message += " (a ': ' inside a value? put the value in quotes)"
    if mark is not None:
        return TreeError(message, file, mark.line + 1, mark.column + 1)
    return TreeError(message, file)


class YamlReader:
    """The nodes of one file (``file`` names it in errors)."""

    def __init__(self, file: str) -> None:
        self.file = file
        self._constructor = yaml.constructor.SafeConstructor()
        self._active: set[int] = set()

    def loc(self, node: Node) -> Location:
        """Where ``node`` starts (1-based line and column)."""
        return Location(self.file, node.start_mark.line + 1, node.start_mark.column + 1)

    def error(self, node: Node, message: str) -> TreeError:
        """A TreeError at ``node``."""
        return TreeError.at(self.loc(node), message)

    def scalar(self, node: Node) -> object:
        """The Python value of a scalar node (int, float, bool, None, str)."""
        if not isinstance(node, ScalarNode):
            raise self.error(node, "expected a single value here")
        try:
            return self._constructor.construct_object(node, deep=True)
        except yaml.YAMLError as exc:
            raise yaml_error(self.file, exc) from None
        except (ValueError, TypeError, OverflowError) as exc:
            raise self.error(node, f"cannot read this value: {exc}") from None

    def key(self, node: Node) -> str:
        """A mapping key, which must be a name."""
        if node.tag == _MERGE_TAG:
            raise self.error(node, "YAML merge keys ('<<') are not supported")
        key = self.scalar(node) if isinstance(node, ScalarNode) else node
        if not isinstance(key, str):
            text = node.value if isinstance(node, ScalarNode) else "this key"
            raise self.error(node, f"a key must be a name, got {show_value(text)} (quote it?)")
        return key

    def items(self, node: MappingNode) -> list[tuple[Node, Node]]:
        """The key/value pairs of a mapping, rejecting duplicate keys."""
        seen: dict[object, Node] = {}
        for key_node, _ in node.value:
            if isinstance(key_node, ScalarNode):
                key = self.key(key_node)
                if key in seen:
                    first = seen[key].start_mark.line + 1
                    raise self.error(key_node, f"duplicate key '{key}' (first on line {first})")
                seen[key] = key_node
        return list(node.value)

    def enter(self, node: Node) -> None:
        """Mark ``node`` as being read (an alias back to it is an error) until :meth:`leave`."""
        if id(node) in self._active:
            raise self.error(node, "a YAML alias refers to itself")
        self._active.add(id(node))

    def leave(self, node: Node) -> None:
        """``node`` is read."""
        self._active.discard(id(node))
