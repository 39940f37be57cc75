"""Building py_trees behaviours from YAML nodes: composites, decorators and leaves.

A node is a leaf name (``observe``) or a one-key mapping ``{type: args}``; composites and
decorators come from the node-type table (:mod:`bt_search.language.nodes`), leaves from
the registry. Every behaviour built here carries ``bt_type`` (the YAML node type) and
``bt_source`` (the :class:`~bt_search.errors.Location` where it was written). A
``subtree`` node is handed to the ``include`` function the loader gives, which builds
the other file.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import py_trees
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from bt_search.errors import TreeError, did_you_mean
from bt_search.language.args import ArgWhere, show_value, validate_arg_values
from bt_search.language.leaf import Leaf, validate_args
from bt_search.language.nodes import NODE_TYPES, NodeSpec
from bt_search.language.params import Params
from bt_search.language.registry import registry, unknown_node_message
from bt_search.language.yaml_reader import YamlReader, is_null

__all__ = ["NodeBuilder"]

Behaviour = py_trees.behaviour.Behaviour


class NodeBuilder:
    """Builds the nodes of one file: ``reader`` reads its YAML, ``params`` resolve ``$p``,
    ``include(key_node, value_node)`` builds a ``subtree`` node; ``folder`` is the
    file's folder (where an unknown leaf's module is looked for, to name it)."""

    def __init__(
        self,
        reader: YamlReader,
        params: Params,
        include: Callable[[Node, Node | None], Behaviour],
        folder: Path | None = None,
    ) -> None:
        self.r = reader
        self.params = params
        self.include = include
        self.folder = folder

    def build(self, node: Node) -> Behaviour:
        """Build the py_trees behaviour for one YAML node."""
        self.r.enter(node)
        try:
            return self._build(node)
        finally:
            self.r.leave(node)

    def args(
        self, node: Node | None, key_node: Node, owner: str
    ) -> tuple[ArgWhere, dict[str, Node]]:
        """The ``{arg: value}`` mapping of a node: where each name is, and each value's node."""
        r = self.r
        where = ArgWhere(node=r.loc(key_node))
        nodes: dict[str, Node] = {}
        if node is None or is_null(node):
            return where, nodes
        if not isinstance(node, MappingNode):
            raise r.error(node, f"the arguments of {owner} go in a mapping {{arg: value}}")
        for arg_key, arg_node in r.items(node):
            name = r.key(arg_key)
            where.keys[name] = r.loc(arg_key)
            nodes[name] = arg_node
        return where, nodes

    def name(self, node: Node) -> str:
        """A display name (``name:``), which must be a non-empty string."""
        value, via = self.params.value(node)
        if not isinstance(value, str) or not value:
            message = f"'name' must be a non-empty string, got {show_value(value)}"
            raise self.r.error(node, message + (f" ({via})" if via else ""))
        return value

    # -- one node -----------------------------------------------------------------------

    def _build(self, node: Node) -> Behaviour:
        r = self.r
        if isinstance(node, ScalarNode):
            value = r.scalar(node)
            if not isinstance(value, str):
                raise r.error(
                    node,
                    f"expected a node (a leaf name or a one-key mapping), got {show_value(value)}",
                )
            if value.startswith("$"):
                raise r.error(
                    node, f"a node cannot be a param reference ({value!r}): params are values"
                )
            return self._typed(value, node, None)
        if isinstance(node, SequenceNode):
            raise r.error(
                node,
                "expected a node, got a list (several nodes go under 'sequence:' or 'selector:')",
            )
        items = r.items(node)
        if not items:
            raise r.error(node, "expected a node, got an empty mapping")
        if len(items) > 1:
            first = r.key(items[0][0])
            second = r.key(items[1][0])
            hint = ""
            if is_null(items[0][1]):
                hint = f" (are the arguments of '{first}' indented under it?)"
            raise r.error(
                items[1][0],
                f"a node is a one-key mapping {{type: args}}, but this one also has "
                f"'{second}' after '{first}'{hint}",
            )
        key_node, value_node = items[0]
        return self._typed(r.key(key_node), key_node, value_node)

    def _typed(self, type_name: str, key_node: Node, value_node: Node | None) -> Behaviour:
        spec = NODE_TYPES.get(type_name)
        if spec is None:
            leaves = registry()
            if type_name not in leaves:
                choices = [*NODE_TYPES, *leaves]
                message = unknown_node_message(type_name, choices, self.folder)
                raise self.r.error(key_node, message)
            behaviour = self._leaf(leaves[type_name], key_node, value_node)
        elif spec.kind == "composite":
            behaviour = self._composite(spec, key_node, value_node)
        elif spec.kind == "decorator":
            behaviour = self._decorator(spec, key_node, value_node)
        else:
            behaviour = self.include(key_node, value_node)
        if getattr(behaviour, "bt_source", None) is None:
            behaviour.bt_type = type_name
            behaviour.bt_source = self.r.loc(key_node)
        return behaviour

    def _is_node_type(self, name: str) -> bool:
        return name in NODE_TYPES or name in registry()

    def _split(
        self, spec: NodeSpec, key_node: Node, value_node: Node | None, structural: str
    ) -> tuple[dict[str, object], Node | None]:
        """Validate a composite's or decorator's value arguments; return them and the node
        under ``structural`` (``children`` / ``child``), if any."""
        owner = f"'{spec.type}'"
        where, nodes = self.args(value_node, key_node, owner)
        structural_node = nodes.pop(structural, None)
        known = [a.name for a in spec.args]
        for name in nodes:
            if name in known:
                continue
            if self._is_node_type(name):
                hint = (
                    f" (children go in a list: '{spec.type}: [{name}, ...]')"
                    if structural == "children"
                    else " (the child goes under 'child:')"
                )
            else:
                hint = did_you_mean(name, known) or " (arguments: " + ", ".join(known) + ")"
            raise TreeError.at(where.keys[name], f"unknown argument '{name}' for {owner}{hint}")
        raw = {name: self.params.resolve(name, n, where) for name, n in nodes.items()}
        values = validate_arg_values(owner, spec.value_args, raw, where)
        if structural_node is None:
            raise self.r.error(key_node, f"{owner} is missing '{structural}'")
        return values, structural_node

    def _composite(self, spec: NodeSpec, key_node: Node, value_node: Node | None) -> Behaviour:
        r = self.r
        if value_node is None or is_null(value_node):
            raise r.error(
                key_node, f"'{spec.type}' needs children: write '{spec.type}: [child, ...]'"
            )
        if isinstance(value_node, SequenceNode):
            values = validate_arg_values(f"'{spec.type}'", spec.value_args, {})
            children_node: Node = value_node
        elif isinstance(value_node, MappingNode):
            values, children_node = self._split(spec, key_node, value_node, "children")
        else:
            raise r.error(
                value_node,
                f"'{spec.type}' takes a list of children or a mapping with 'children:', got "
                f"{show_value(r.scalar(value_node))}",
            )
        if not isinstance(children_node, SequenceNode):
            raise r.error(children_node, f"'children' of '{spec.type}' must be a list of nodes")
        if not children_node.value:
            raise r.error(children_node, f"'{spec.type}' needs at least one child")
        children = [self.build(child) for child in children_node.value]
        name = values.pop("name") or spec.type
        assert spec.build is not None
        return spec.build(name=name, children=children, **values)

    def _decorator(self, spec: NodeSpec, key_node: Node, value_node: Node | None) -> Behaviour:
        r = self.r
        if value_node is None or is_null(value_node):
            if spec.needs_values:
                raise r.error(key_node, f"'{spec.type}' needs {_usage(spec)}")
            raise r.error(key_node, f"'{spec.type}' needs a child: write '{spec.type}: child'")
        args_mode = False
        if isinstance(value_node, MappingNode):
            keys = [r.key(k) for k, _ in r.items(value_node)]
            args_mode = (
                "child" in keys
                or spec.needs_values
                or len(keys) != 1
                or keys[0] == "name"
                or (not self._is_node_type(keys[0]) and bool(did_you_mean(keys[0], ["child"])))
            )
        elif spec.needs_values:
            raise r.error(value_node, f"'{spec.type}' needs {_usage(spec)}")
        if args_mode:
            values, child_node = self._split(spec, key_node, value_node, "child")
        else:
            values, child_node = (
                validate_arg_values(f"'{spec.type}'", spec.value_args, {}),
                value_node,
            )
        assert child_node is not None
        if isinstance(child_node, SequenceNode):
            raise r.error(
                child_node,
                f"'{spec.type}' takes one child, got a list (wrap them in a sequence or selector)",
            )
        child = self.build(child_node)
        name = values.pop("name") or spec.type
        assert spec.build is not None
        return spec.build(name=name, child=child, **values)

    def _leaf(self, cls: type[Leaf], key_node: Node, value_node: Node | None) -> Behaviour:
        r = self.r
        owner = f"leaf '{cls.leaf_name}'"
        if (
            value_node is not None
            and not is_null(value_node)
            and not isinstance(value_node, MappingNode)
        ):
            got = (
                "a list"
                if isinstance(value_node, SequenceNode)
                else show_value(r.scalar(value_node))
            )
            example = f"{cls.ARGS[0].name}: ..." if cls.ARGS else ""
            raise r.error(
                value_node,
                f"the arguments of {owner} go in a mapping "
                f"('{cls.leaf_name}: {{{example}}}'), got {got}",
            )
        where, nodes = self.args(value_node, key_node, owner)
        display = None
        if "name" in nodes:
            display = self.name(nodes.pop("name"))
        raw = {name: self.params.resolve(name, n, where) for name, n in nodes.items()}
        validate_args(cls, raw, where)
        try:
            return cls(name=display, **raw)
        except TreeError as exc:
            raise TreeError.at(r.loc(key_node), exc.message) from None
        except Exception as exc:
            message = f"{owner} could not be built: {type(exc).__name__}: {exc}"
            raise TreeError.at(r.loc(key_node), message) from exc


def _usage(spec: NodeSpec) -> str:
    parts = [f"{a.name}: ..." for a in spec.value_args if a.required]
    return f"arguments: write '{spec.type}: {{" + ", ".join([*parts, "child: ..."]) + "}'"
