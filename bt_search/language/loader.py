"""Load a YAML tree file into a py_trees tree (the language contract of DESIGN.md).

The file is composed with ``yaml.compose`` (SafeLoader) so every node keeps its line and
column, and every mistake becomes a :class:`~bt_search.errors.TreeError` at the offending
text: ``FILE:LINE:COL: error: message``.

Every behaviour built here carries two extra attributes: ``bt_type`` (the YAML node type,
e.g. ``"sequence"`` or ``"rank_objects"``) and ``bt_source`` (the
:class:`~bt_search.errors.Location` where the node was written).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import py_trees
import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from bt_search.errors import Location, TreeError, did_you_mean
from bt_search.leaf import (
    RESERVED_NAMES,
    Arg,
    ArgWhere,
    Leaf,
    Origin,
    load_leaf_modules,
    registry,
    show_value,
    validate_arg_values,
    validate_args,
)

__all__ = [
    "COMPOSITES",
    "DECORATORS",
    "NODE_TYPES",
    "SUBTREE",
    "LoadedTree",
    "NodeSpec",
    "load_tree",
    "load_tree_text",
    "parse_overrides",
    "validate_file",
]

TOP_LEVEL_KEYS = ("name", "description", "params", "imports", "root")
_NULL_TAG = "tag:yaml.org,2002:null"
_MERGE_TAG = "tag:yaml.org,2002:merge"


@dataclass
class LoadedTree:
    """A loaded tree: its name, description, effective params and the built root."""

    name: str
    description: str
    params: dict[str, object]
    root: py_trees.behaviour.Behaviour
    path: Path
    imports: list[str] = field(default_factory=list)


# ---------------------------------------------------------------------------------------
# The node types of the language (leaves come from the registry)


class _NodeArg:
    """Marker type of the ``child`` / ``children`` arguments (nodes, not values)."""

    def __init__(self, label: str) -> None:
        self.label = label

    def __repr__(self) -> str:
        return self.label


NODE = _NodeArg("node")
NODES = _NodeArg("list[node]")

_NAME_ARG = Arg("name", str, None, "display name in renderings and traces")


@dataclass(frozen=True)
class NodeSpec:
    """A composite, decorator or ``subtree``: its arguments and how to build it."""

    type: str
    kind: str  # "composite" | "decorator" | "subtree"
    doc: str
    args: tuple[Arg, ...]
    build: Callable[..., py_trees.behaviour.Behaviour] | None = None

    @property
    def value_args(self) -> tuple[Arg, ...]:
        """The arguments that are values (not ``child``/``children``)."""
        return tuple(a for a in self.args if not isinstance(a.type, _NodeArg))

    @property
    def needs_values(self) -> bool:
        """True where a value argument is required (so there is no node shorthand)."""
        return any(a.required for a in self.value_args)


def _children_arg(doc: str) -> Arg:
    return Arg("children", NODES, doc=doc)


_CHILD_ARG = Arg("child", NODE, doc="the decorated node")
_MEMORY_ARG = Arg(
    "memory",
    bool,
    False,
    "resume from the child that was RUNNING instead of starting again from the first",
)


def _policy(value: str) -> py_trees.common.ParallelPolicy.Base:
    if value == "one":
        return py_trees.common.ParallelPolicy.SuccessOnOne()
    return py_trees.common.ParallelPolicy.SuccessOnAll()


COMPOSITES: dict[str, NodeSpec] = {
    "sequence": NodeSpec(
        "sequence",
        "composite",
        "Tick the children in order: FAILURE or RUNNING at the first child that gives it, "
        "SUCCESS when all succeed. Shorthand: 'sequence: [child, ...]'.",
        (_children_arg("the children, in order"), _MEMORY_ARG, _NAME_ARG),
        lambda name, children, memory: py_trees.composites.Sequence(
            name=name, memory=memory, children=children
        ),
    ),
    "selector": NodeSpec(
        "selector",
        "composite",
        "Tick the children in order until one does not fail: SUCCESS or RUNNING at the first "
        "that gives it, FAILURE when all fail. Shorthand: 'selector: [child, ...]'.",
        (_children_arg("the children, in priority order"), _MEMORY_ARG, _NAME_ARG),
        lambda name, children, memory: py_trees.composites.Selector(
            name=name, memory=memory, children=children
        ),
    ),
    "parallel": NodeSpec(
        "parallel",
        "composite",
        "Tick every child each tick: FAILURE as soon as one fails, SUCCESS by the policy, "
        "else RUNNING. Shorthand: 'parallel: [child, ...]'.",
        (
            _children_arg("the children, all ticked every tick"),
            Arg(
                "policy",
                str,
                "all",
                "'all': SUCCESS when every child has succeeded; 'one': when one has",
                choices=("all", "one"),
            ),
            _NAME_ARG,
        ),
        lambda name, children, policy: py_trees.composites.Parallel(
            name=name, policy=_policy(policy), children=children
        ),
    ),
}


def _simple_decorator(type_name: str, cls: type, doc: str) -> NodeSpec:
    return NodeSpec(
        type_name,
        "decorator",
        doc + f" Shorthand: '{type_name}: child'.",
        (_CHILD_ARG, _NAME_ARG),
        lambda name, child: cls(name=name, child=child),
    )


_D = py_trees.decorators
DECORATORS: dict[str, NodeSpec] = {
    "inverter": _simple_decorator("inverter", _D.Inverter, "Swap the child's SUCCESS and FAILURE."),
    "success_is_running": _simple_decorator(
        "success_is_running", _D.SuccessIsRunning, "The child's SUCCESS becomes RUNNING."
    ),
    "success_is_failure": _simple_decorator(
        "success_is_failure", _D.SuccessIsFailure, "The child's SUCCESS becomes FAILURE."
    ),
    "failure_is_success": _simple_decorator(
        "failure_is_success", _D.FailureIsSuccess, "The child's FAILURE becomes SUCCESS."
    ),
    "failure_is_running": _simple_decorator(
        "failure_is_running", _D.FailureIsRunning, "The child's FAILURE becomes RUNNING."
    ),
    "running_is_failure": _simple_decorator(
        "running_is_failure", _D.RunningIsFailure, "The child's RUNNING becomes FAILURE."
    ),
    "retry": NodeSpec(
        "retry",
        "decorator",
        "Tick the child again after a FAILURE (RUNNING meanwhile), up to 'times' failures; "
        "then FAILURE.",
        (
            Arg("times", int, doc="failures allowed before failing", minimum=1),
            _CHILD_ARG,
            _NAME_ARG,
        ),
        lambda name, child, times: _D.Retry(name=name, child=child, num_failures=times),
    ),
    "repeat": NodeSpec(
        "repeat",
        "decorator",
        "Tick the child again after a SUCCESS (RUNNING meanwhile) until it has succeeded "
        "'times' times; FAILURE at once if it fails.",
        (
            Arg("times", int, doc="successes needed", minimum=1),
            _CHILD_ARG,
            _NAME_ARG,
        ),
        lambda name, child, times: _D.Repeat(name=name, child=child, num_success=times),
    ),
    "timeout": NodeSpec(
        "timeout",
        "decorator",
        "FAILURE if the child is still RUNNING 'seconds' after it started (wall-clock time).",
        (
            Arg("seconds", float, doc="time allowed, in seconds", minimum=0.0),
            _CHILD_ARG,
            _NAME_ARG,
        ),
        lambda name, child, seconds: _D.Timeout(name=name, child=child, duration=seconds),
    ),
}

SUBTREE = NodeSpec(
    "subtree",
    "subtree",
    "Include another tree file's root, its params overridden by 'params'. "
    "Shorthand: 'subtree: path.yaml'.",
    (
        Arg("file", str, doc="the tree file, relative to the including file"),
        Arg("params", dict, None, "values for the included tree's params ($p allowed)"),
        Arg("name", str, None, "display name of the included root (default: the tree's name)"),
    ),
)

NODE_TYPES: dict[str, NodeSpec] = {**COMPOSITES, **DECORATORS, "subtree": SUBTREE}
assert set(NODE_TYPES) == RESERVED_NAMES  # leaf.py keeps leaves off these names


# ---------------------------------------------------------------------------------------
# Params


@dataclass
class _Param:
    value: object
    origin: str = ""  # "" for the file's own default; else how it was set


@dataclass
class _Override:
    value: object
    key_loc: Location | None  # where the param's name was written (None: command line)
    origin: str


def parse_overrides(items: list[str]) -> dict[str, object]:
    """``["t_high=0.5", ...]`` (``--set``) as a dict; values are read as YAML (0.5 a float).

    A value may be a scalar or a flow list (``policies=[suction]``); it is taken literally
    (no ``$p`` substitution). Malformed items are a TreeError at ``<command line>``.
    """
    out: dict[str, object] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise TreeError(f"--set expects KEY=VALUE, got {item!r}")
        if not key.isidentifier():
            raise TreeError(f"--set {item!r}: {key!r} is not a param name")
        try:
            value = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError as exc:
            problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
            raise TreeError(f"--set {item!r}: cannot read the value: {problem}") from None
        if isinstance(value, dict) or not _is_plain(value):
            raise TreeError(f"--set {item!r}: the value must be a number, string, bool or list")
        out[key] = value
    return out


def _is_plain(value: object) -> bool:
    if value is None or isinstance(value, bool | int | float | str):
        return True
    if isinstance(value, list):
        return all(_is_plain(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and _is_plain(v) for k, v in value.items())
    return False


# ---------------------------------------------------------------------------------------
# Loading


def load_tree(path: str | Path, overrides: dict[str, object] | None = None) -> LoadedTree:
    """Load a tree file; ``overrides`` (from ``--set``) replace its params' defaults.

    Raises :class:`TreeError` (and nothing else) for any mistake in the file.
    """
    path = Path(path)
    cli = _cli_overrides(overrides)
    return _TreeFile.load(path, str(path), cli, chain=())


def load_tree_text(
    text: str,
    file: str = "<string>",
    base_dir: str | Path | None = None,
    overrides: dict[str, object] | None = None,
) -> LoadedTree:
    """Load a tree from YAML text; ``file`` names it in errors, subtrees are relative to
    ``base_dir`` (default: the working directory)."""
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    return _TreeFile.from_text(
        text, base / "__string__.yaml", file, _cli_overrides(overrides), chain=()
    )


def validate_file(path: str | Path) -> None:
    """Check a tree file (``bt-search validate``): build it, TreeError on any mistake."""
    load_tree(path)


def _cli_overrides(overrides: dict[str, object] | None) -> dict[str, _Override]:
    return {
        key: _Override(value, None, "set on the command line")
        for key, value in (overrides or {}).items()
    }


def _loc(file: str, node: Node) -> Location:
    return Location(file, node.start_mark.line + 1, node.start_mark.column + 1)


def _yaml_error(file: str, exc: yaml.YAMLError) -> TreeError:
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


class _TreeFile:
    """One tree file being loaded: its YAML, its params, its place in the include chain."""

    def __init__(self, path: Path, display: str, chain: tuple[tuple[Path, str], ...]) -> None:
        self.path = path
        self.file = display
        self.chain = chain
        self.params: dict[str, _Param] = {}
        self.imports: list[str] = []
        self._constructor = yaml.constructor.SafeConstructor()
        self._active: set[int] = set()

    # -- entry points -------------------------------------------------------------------

    @classmethod
    def load(
        cls,
        path: Path,
        display: str,
        overrides: dict[str, _Override],
        chain: tuple[tuple[Path, str], ...],
        include_loc: Location | None = None,
    ) -> LoadedTree:
        try:
            raw = path.read_bytes()
        except OSError as exc:
            reason = exc.strerror or str(exc)
            if include_loc is not None:
                raise TreeError.at(
                    include_loc, f"cannot read subtree '{display}': {reason}"
                ) from None
            raise TreeError(f"cannot read tree file: {reason}", display) from None
        try:
            text = raw.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            raise TreeError(f"not a UTF-8 text file ({exc.reason})", display) from None
        return cls.from_text(text, path, display, overrides, chain)

    @classmethod
    def from_text(
        cls,
        text: str,
        path: Path,
        display: str,
        overrides: dict[str, _Override],
        chain: tuple[tuple[Path, str], ...],
    ) -> LoadedTree:
        me = cls(path, display, (*chain, (path.resolve(), display)))
        try:
            return me._load_text(text, overrides)
        except RecursionError:
            raise TreeError("the tree is nested too deeply", display) from None

    # -- top level ----------------------------------------------------------------------

    def _load_text(self, text: str, overrides: dict[str, _Override]) -> LoadedTree:
        try:
            top = yaml.compose(text, Loader=yaml.SafeLoader)
        except yaml.YAMLError as exc:
            raise _yaml_error(self.file, exc) from None
        if top is None:
            raise TreeError("the tree file is empty (it needs 'name' and 'root')", self.file, 1, 1)
        if not isinstance(top, MappingNode):
            raise self._error(
                top,
                "a tree file is a mapping with 'name', 'root' and optional "
                "'description', 'params', 'imports'",
            )
        entries: dict[str, tuple[Node, Node]] = {}
        for key_node, value_node in self._items(top):
            key = self._key(key_node)
            if key not in TOP_LEVEL_KEYS:
                hint = did_you_mean(key, TOP_LEVEL_KEYS) or (
                    " (a tree file has " + ", ".join(TOP_LEVEL_KEYS) + ")"
                )
                raise self._error(key_node, f"unknown top-level key '{key}'{hint}")
            entries[key] = (key_node, value_node)

        if "name" not in entries:
            raise self._error(top, "the tree has no 'name' (add 'name: my_tree')")
        name_node = entries["name"][1]
        name = self._scalar(name_node)
        if not isinstance(name, str) or not name.isidentifier():
            raise self._error(
                name_node,
                f"'name' must be an identifier (like largest_first), got {show_value(name)}",
            )

        description = ""
        if "description" in entries:
            node = entries["description"][1]
            value = self._scalar(node) if isinstance(node, ScalarNode) else node
            if value is None:
                value = ""
            if not isinstance(value, str):
                raise self._error(node, "'description' must be a string")
            description = value

        if "params" in entries:
            self._read_params(entries["params"][1])
        self._apply_overrides(overrides)

        if "imports" in entries:
            self._read_imports(entries["imports"][1])

        if "root" not in entries:
            raise self._error(top, "the tree has no 'root' (add 'root: <node>')")
        key_node, root_node = entries["root"]
        if _is_null(root_node):
            raise self._error(key_node, "'root' is empty: it needs a node")
        root = self.build(root_node)
        return LoadedTree(
            name=name,
            description=description,
            params={k: p.value for k, p in self.params.items()},
            root=root,
            path=self.path,
            imports=list(self.imports),
        )

    def _read_params(self, node: Node) -> None:
        if _is_null(node):
            return
        if not isinstance(node, MappingNode):
            raise self._error(node, "'params' must be a mapping of name: value")
        for key_node, value_node in self._items(node):
            key = self._key(key_node)
            if not key.isidentifier():
                raise self._error(key_node, f"param name '{key}' is not an identifier")
            value, _ = self._value(value_node, scope=None)
            self.params[key] = _Param(value)

    def _apply_overrides(self, overrides: dict[str, _Override]) -> None:
        for key, override in overrides.items():
            if key not in self.params:
                if override.key_loc is None:
                    subject = f"unknown param '{key}'"
                else:
                    subject = f"subtree '{self.file}' has no param '{key}'"
                hint = did_you_mean(key, self.params) or (
                    " (the tree has no params)"
                    if not self.params
                    else " (params: " + ", ".join(self.params) + ")"
                )
                raise TreeError.at(override.key_loc, subject + hint)
            self.params[key] = _Param(override.value, override.origin)

    def _read_imports(self, node: Node) -> None:
        if _is_null(node):
            return
        items = node.value if isinstance(node, SequenceNode) else [node]
        names: list[str] = []
        where: list[Location | None] = []
        for item in items:
            value = self._scalar(item) if isinstance(item, ScalarNode) else None
            if not isinstance(value, str):
                raise self._error(item, "'imports' is a list of Python module names")
            names.append(value)
            where.append(self._loc(item))
        load_leaf_modules(names, where, search_dir=self.path.parent)
        self.imports.extend(names)

    # -- YAML helpers -------------------------------------------------------------------

    def _loc(self, node: Node) -> Location:
        return _loc(self.file, node)

    def _error(self, node: Node, message: str) -> TreeError:
        return TreeError.at(self._loc(node), message)

    def _scalar(self, node: Node) -> object:
        """The Python value of a scalar node (int, float, bool, None, str)."""
        if not isinstance(node, ScalarNode):
            raise self._error(node, "expected a single value here")
        try:
            return self._constructor.construct_object(node, deep=True)
        except yaml.YAMLError as exc:
            raise _yaml_error(self.file, exc) from None
        except (ValueError, TypeError, OverflowError) as exc:
            raise self._error(node, f"cannot read this value: {exc}") from None

    def _key(self, node: Node) -> str:
        if node.tag == _MERGE_TAG:
            raise self._error(node, "YAML merge keys ('<<') are not supported")
        key = self._scalar(node) if isinstance(node, ScalarNode) else node
        if not isinstance(key, str):
            text = node.value if isinstance(node, ScalarNode) else "this key"
            raise self._error(node, f"a key must be a name, got {show_value(text)} (quote it?)")
        return key

    def _items(self, node: MappingNode) -> list[tuple[Node, Node]]:
        """The key/value pairs of a mapping, rejecting duplicate keys."""
        seen: dict[object, Node] = {}
        for key_node, _ in node.value:
            if isinstance(key_node, ScalarNode):
                key = self._key(key_node)
                if key in seen:
                    first = seen[key].start_mark.line + 1
                    raise self._error(key_node, f"duplicate key '{key}' (first on line {first})")
                seen[key] = key_node
        return list(node.value)

    def _enter(self, node: Node) -> None:
        if id(node) in self._active:
            raise self._error(node, "a YAML alias refers to itself")
        self._active.add(id(node))

    # -- values and params --------------------------------------------------------------

    def _value(self, node: Node, scope: dict[str, _Param] | None) -> tuple[object, str]:
        """A plain value with ``$p`` replaced from ``scope`` (None: references not allowed).

        Returns the value and, where the whole value came from a param, the words that say
        so (for error messages)."""
        self._enter(node)
        try:
            if isinstance(node, ScalarNode):
                value = self._scalar(node)
                if isinstance(value, str) and value.startswith("$"):
                    return self._reference(node, value, scope)
                return value, ""
            if isinstance(node, SequenceNode):
                return [self._value(item, scope)[0] for item in node.value], ""
            out: dict[str, object] = {}
            for key_node, value_node in self._items(node):
                out[self._key(key_node)] = self._value(value_node, scope)[0]
            return out, ""
        finally:
            self._active.discard(id(node))

    def _reference(
        self, node: Node, text: str, scope: dict[str, _Param] | None
    ) -> tuple[object, str]:
        if text.startswith("$$"):
            return text[1:], ""
        name = text[1:]
        if not name.isidentifier():
            raise self._error(
                node,
                f"{text!r} is not a param reference: '$' must be followed by a param name "
                "(write '$$' for a literal '$')",
            )
        if scope is None:
            raise self._error(
                node, f"a param's value cannot refer to a param ({text!r}; '$$' is a literal '$')"
            )
        if name not in scope:
            hint = did_you_mean(name, scope) or (
                " (the tree has no params)" if not scope else " (params: " + ", ".join(scope) + ")"
            )
            raise self._error(node, f"unknown param '{name}'{hint}")
        param = scope[name]
        via = f"from param '{name}'" + (f", {param.origin}" if param.origin else "")
        return param.value, via

    def _args(
        self, node: Node | None, key_node: Node, owner: str
    ) -> tuple[ArgWhere, dict[str, Node]]:
        """The ``{arg: value}`` mapping of a node: where each name is, and each value's node."""
        where = ArgWhere(node=self._loc(key_node))
        nodes: dict[str, Node] = {}
        if node is None or _is_null(node):
            return where, nodes
        if not isinstance(node, MappingNode):
            raise self._error(node, f"the arguments of {owner} go in a mapping {{arg: value}}")
        for arg_key, arg_node in self._items(node):
            name = self._key(arg_key)
            where.keys[name] = self._loc(arg_key)
            nodes[name] = arg_node
        return where, nodes

    def _resolve(self, name: str, node: Node, where: ArgWhere) -> object:
        """Resolve one argument value (``$p`` substituted) and record where it was written."""
        value, via = self._value(node, self.params)
        where.values[name] = Origin(self._loc(node), via)
        if isinstance(node, SequenceNode):
            where.items[name] = [
                Origin(self._loc(item), self._value(item, self.params)[1]) for item in node.value
            ]
        return value

    # -- nodes --------------------------------------------------------------------------

    def build(self, node: Node) -> py_trees.behaviour.Behaviour:
        """Build the py_trees behaviour for one YAML node."""
        self._enter(node)
        try:
            return self._build(node)
        finally:
            self._active.discard(id(node))

    def _build(self, node: Node) -> py_trees.behaviour.Behaviour:
        if isinstance(node, ScalarNode):
            value = self._scalar(node)
            if not isinstance(value, str):
                raise self._error(
                    node,
                    f"expected a node (a leaf name or a one-key mapping), got {show_value(value)}",
                )
            if value.startswith("$"):
                raise self._error(
                    node, f"a node cannot be a param reference ({value!r}): params are values"
                )
            return self._typed(value, node, None)
        if isinstance(node, SequenceNode):
            raise self._error(
                node,
                "expected a node, got a list (several nodes go under 'sequence:' or 'selector:')",
            )
        items = self._items(node)
        if not items:
            raise self._error(node, "expected a node, got an empty mapping")
        if len(items) > 1:
            first = self._key(items[0][0])
            second = self._key(items[1][0])
            hint = ""
            if _is_null(items[0][1]):
                hint = f" (are the arguments of '{first}' indented under it?)"
            raise self._error(
                items[1][0],
                f"a node is a one-key mapping {{type: args}}, but this one also has "
                f"'{second}' after '{first}'{hint}",
            )
        key_node, value_node = items[0]
        return self._typed(self._key(key_node), key_node, value_node)

    def _typed(
        self, type_name: str, key_node: Node, value_node: Node | None
    ) -> py_trees.behaviour.Behaviour:
        if type_name in COMPOSITES:
            behaviour = self._composite(COMPOSITES[type_name], key_node, value_node)
        elif type_name in DECORATORS:
            behaviour = self._decorator(DECORATORS[type_name], key_node, value_node)
        elif type_name == "subtree":
            behaviour = self._subtree(key_node, value_node)
        else:
            leaves = registry()
            if type_name not in leaves:
                choices = [*NODE_TYPES, *leaves]
                raise self._error(
                    key_node, f"unknown node type '{type_name}'{did_you_mean(type_name, choices)}"
                )
            behaviour = self._leaf(leaves[type_name], key_node, value_node)
        if getattr(behaviour, "bt_source", None) is None:
            behaviour.bt_type = type_name
            behaviour.bt_source = self._loc(key_node)
        return behaviour

    def _is_node_type(self, name: str) -> bool:
        return name in NODE_TYPES or name in registry()

    def _split(
        self, spec: NodeSpec, key_node: Node, value_node: Node | None, structural: str
    ) -> tuple[dict[str, object], Node | None]:
        """Validate a composite's or decorator's value arguments; return them and the node
        under ``structural`` (``children`` / ``child``), if any."""
        owner = f"'{spec.type}'"
        where, nodes = self._args(value_node, key_node, owner)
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
        raw = {name: self._resolve(name, n, where) for name, n in nodes.items()}
        values = validate_arg_values(owner, spec.value_args, raw, where)
        if structural_node is None:
            raise self._error(key_node, f"{owner} is missing '{structural}'")
        return values, structural_node

    def _composite(
        self, spec: NodeSpec, key_node: Node, value_node: Node | None
    ) -> py_trees.behaviour.Behaviour:
        if value_node is None or _is_null(value_node):
            raise self._error(
                key_node, f"'{spec.type}' needs children: write '{spec.type}: [child, ...]'"
            )
        if isinstance(value_node, SequenceNode):
            values = validate_arg_values(f"'{spec.type}'", spec.value_args, {})
            children_node: Node = value_node
        elif isinstance(value_node, MappingNode):
            values, children_node = self._split(spec, key_node, value_node, "children")
        else:
            raise self._error(
                value_node,
                f"'{spec.type}' takes a list of children or a mapping with 'children:', got "
                f"{show_value(self._scalar(value_node))}",
            )
        if not isinstance(children_node, SequenceNode):
            raise self._error(children_node, f"'children' of '{spec.type}' must be a list of nodes")
        if not children_node.value:
            raise self._error(children_node, f"'{spec.type}' needs at least one child")
        children = [self.build(child) for child in children_node.value]
        name = values.pop("name") or spec.type
        assert spec.build is not None
        return spec.build(name=name, children=children, **values)

    def _decorator(
        self, spec: NodeSpec, key_node: Node, value_node: Node | None
    ) -> py_trees.behaviour.Behaviour:
        if value_node is None or _is_null(value_node):
            if spec.needs_values:
                raise self._error(key_node, f"'{spec.type}' needs {_usage(spec)}")
            raise self._error(key_node, f"'{spec.type}' needs a child: write '{spec.type}: child'")
        args_mode = False
        if isinstance(value_node, MappingNode):
            keys = [self._key(k) for k, _ in self._items(value_node)]
            args_mode = (
                "child" in keys
                or spec.needs_values
                or len(keys) != 1
                or keys[0] == "name"
                or (not self._is_node_type(keys[0]) and bool(did_you_mean(keys[0], ["child"])))
            )
        elif spec.needs_values:
            raise self._error(value_node, f"'{spec.type}' needs {_usage(spec)}")
        if args_mode:
            values, child_node = self._split(spec, key_node, value_node, "child")
        else:
            values, child_node = (
                validate_arg_values(f"'{spec.type}'", spec.value_args, {}),
                value_node,
            )
        assert child_node is not None
        if isinstance(child_node, SequenceNode):
            raise self._error(
                child_node,
                f"'{spec.type}' takes one child, got a list (wrap them in a sequence or selector)",
            )
        child = self.build(child_node)
        name = values.pop("name") or spec.type
        assert spec.build is not None
        return spec.build(name=name, child=child, **values)

    def _leaf(
        self, cls: type[Leaf], key_node: Node, value_node: Node | None
    ) -> py_trees.behaviour.Behaviour:
        owner = f"leaf '{cls.leaf_name}'"
        if (
            value_node is not None
            and not _is_null(value_node)
            and not isinstance(value_node, MappingNode)
        ):
            got = (
                "a list"
                if isinstance(value_node, SequenceNode)
                else show_value(self._scalar(value_node))
            )
            example = f"{cls.ARGS[0].name}: ..." if cls.ARGS else ""
            raise self._error(
                value_node,
                f"the arguments of {owner} go in a mapping "
                f"('{cls.leaf_name}: {{{example}}}'), got {got}",
            )
        where, nodes = self._args(value_node, key_node, owner)
        display = None
        if "name" in nodes:
            display = self._name(nodes.pop("name"))
        raw = {name: self._resolve(name, n, where) for name, n in nodes.items()}
        validate_args(cls, raw, where)
        try:
            return cls(name=display, **raw)
        except TreeError as exc:
            raise TreeError.at(self._loc(key_node), exc.message) from None
        except Exception as exc:
            message = f"{owner} could not be built: {type(exc).__name__}: {exc}"
            raise TreeError.at(self._loc(key_node), message) from exc

    def _name(self, node: Node) -> str:
        value, via = self._value(node, self.params)
        if not isinstance(value, str) or not value:
            message = f"'name' must be a non-empty string, got {show_value(value)}"
            raise self._error(node, message + (f" ({via})" if via else ""))
        return value

    def _subtree(self, key_node: Node, value_node: Node | None) -> py_trees.behaviour.Behaviour:
        if value_node is None or _is_null(value_node):
            raise self._error(key_node, "'subtree' needs a file: write 'subtree: {file: x.yaml}'")
        display_name = None
        overrides: dict[str, _Override] = {}
        if isinstance(value_node, MappingNode):
            where, nodes = self._args(value_node, key_node, "'subtree'")
            params_node = nodes.pop("params", None)
            name_node = nodes.pop("name", None)
            raw = {name: self._resolve(name, n, where) for name, n in nodes.items()}
            values = validate_arg_values("'subtree'", SUBTREE.args, raw, where)
            file_value = values["file"]
            file_node = nodes["file"]
            if name_node is not None:
                display_name = self._name(name_node)
            if params_node is not None and not _is_null(params_node):
                if not isinstance(params_node, MappingNode):
                    raise self._error(params_node, "'params' of 'subtree' must be a mapping")
                for pk, pv in self._items(params_node):
                    pname = self._key(pk)
                    value, via = self._value(pv, self.params)
                    origin = f"set at {self._loc(pv)}" + (f" {via}" if via else "")
                    overrides[pname] = _Override(value, self._loc(pk), origin)
        else:
            file_node = value_node
            file_value, via = self._value(value_node, self.params)
            if not isinstance(file_value, str):
                raise self._error(value_node, "'subtree' needs a file name")
        assert isinstance(file_value, str)
        if not file_value:
            raise self._error(file_node, "'file' of 'subtree' is empty")
        target = self.path.parent / file_value
        display = os.path.normpath(os.path.join(os.path.dirname(self.file), file_value))
        resolved = target.resolve()
        for seen_path, _ in self.chain:
            if seen_path == resolved:
                start = next(i for i, (p, _) in enumerate(self.chain) if p == resolved)
                names = [d for _, d in self.chain[start:]] + [display]
                raise self._error(file_node, "subtree cycle: " + " -> ".join(names))
        if not target.is_file():
            looked = f" (looked for {display})" if display != file_value else ""
            raise self._error(file_node, f"subtree file '{file_value}' not found{looked}")
        sub = _TreeFile.load(target, display, overrides, self.chain, self._loc(file_node))
        self.imports.extend(i for i in sub.imports if i not in self.imports)
        root = sub.root
        if display_name is not None:
            _rename(root, display_name)
        elif root.name == getattr(root, "bt_type", None):
            _rename(root, sub.name)
        root.bt_subtree = sub.name
        return root


def _rename(behaviour: py_trees.behaviour.Behaviour, name: str) -> None:
    behaviour.name = name
    behaviour.qualified_name = f"{type(behaviour).__qualname__}/{name}"


def _usage(spec: NodeSpec) -> str:
    parts = [f"{a.name}: ..." for a in spec.value_args if a.required]
    return f"arguments: write '{spec.type}: {{" + ", ".join([*parts, "child: ..."]) + "}'"


def _is_null(node: Node) -> bool:
    return isinstance(node, ScalarNode) and node.tag == _NULL_TAG
