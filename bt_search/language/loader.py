"""Load a YAML tree file into a py_trees tree (the language contract of DESIGN.md).

The file is composed with ``yaml.compose`` (SafeLoader) so every node keeps its line and
column, and every mistake becomes a :class:`~bt_search.errors.TreeError` at the offending
text: ``FILE:LINE:COL: error: message``. This module reads a file's top level (name,
description, params, imports, root) and includes subtrees; the parts it uses are the YAML
reader (:mod:`~bt_search.language.yaml_reader`), the params
(:mod:`~bt_search.language.params`) and the node builder (:mod:`~bt_search.language.build`).

Every behaviour built here carries two extra attributes: ``bt_type`` (the YAML node type,
e.g. ``"sequence"`` or ``"rank_objects"``) and ``bt_source`` (the
:class:`~bt_search.errors.Location` where the node was written).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import py_trees
import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from bt_search.errors import Location, TreeError, did_you_mean
from bt_search.language.args import show_value, validate_arg_values
from bt_search.language.build import NodeBuilder
from bt_search.language.loaded import LoadedTree
from bt_search.language.nodes import SUBTREE
from bt_search.language.params import CliOverrides, Override, Params
from bt_search.language.registry import load_leaf_modules
from bt_search.language.yaml_reader import YamlReader, is_null, yaml_error

__all__ = ["LoadedTree", "load_tree", "load_tree_text", "validate_file"]

TOP_LEVEL_KEYS = ("name", "description", "params", "imports", "root")


def load_tree(path: str | Path, overrides: dict[str, object] | None = None) -> LoadedTree:
    """Load a tree file; ``overrides`` (from ``--set``) replace its params' defaults
    (``sub.k``: param ``k`` of the subtrees addressed as ``sub``).

    The tree's ``params`` are the file's own, effective, and each ``sub.k`` of
    ``overrides`` as given. A ``.xml`` file is read as BehaviorTree.CPP v4 XML
    (:mod:`~bt_search.language.btcpp`).
    Raises :class:`TreeError` (and nothing else) for any mistake in the file.
    """
    path = Path(path)
    if path.suffix.lower() == ".xml":
        from bt_search.language.btcpp import load_btcpp_xml  # it imports this module

        return load_btcpp_xml(path, overrides)
    tree = _TreeFile.load(path, str(path), {}, chain=(), cli_for=_top_level(overrides))
    return _with_subtree_overrides(tree, overrides)


def load_tree_text(
    text: str,
    file: str = "<string>",
    base_dir: str | Path | None = None,
    overrides: dict[str, object] | None = None,
) -> LoadedTree:
    """Load a tree from YAML text; ``file`` names it in errors, subtrees are relative to
    ``base_dir`` (default: the working directory)."""
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    tree = _TreeFile.from_text(
        text, base / "__string__.yaml", file, {}, chain=(), cli_for=_top_level(overrides)
    )
    return _with_subtree_overrides(tree, overrides)


def _top_level(overrides: dict[str, object] | None) -> Callable[[str], CliOverrides]:
    return lambda _name: CliOverrides(overrides)


def _with_subtree_overrides(tree: LoadedTree, overrides: dict[str, object] | None) -> LoadedTree:
    """``tree`` with each ``--set sub.k`` of ``overrides`` in its params (records say
    which params ran: a subtree's set from the command line too)."""
    tree.params.update({k: v for k, v in (overrides or {}).items() if "." in k})
    return tree


def validate_file(path: str | Path) -> None:
    """Check a tree file (``bt-search validate``): build it, TreeError on any mistake."""
    load_tree(path)


class _TreeFile:
    """One tree file being loaded: its top level, its imports, its place in the include
    chain and the subtrees it includes (its YAML, params and nodes have helpers of their
    own: ``reader``, ``params``, ``builder``)."""

    def __init__(self, path: Path, display: str, chain: tuple[tuple[Path, str], ...]) -> None:
        self.path = path
        self.file = display
        self.chain = chain
        self.imports: list[str] = []
        self.reader = YamlReader(display)
        self.params = Params(self.reader)
        self.builder = NodeBuilder(self.reader, self.params, self._subtree, path.parent)
        self.cli = CliOverrides(None)

    # -- entry points -------------------------------------------------------------------

    @classmethod
    def load(
        cls,
        path: Path,
        display: str,
        overrides: dict[str, Override],
        chain: tuple[tuple[Path, str], ...],
        cli_for: Callable[[str], CliOverrides],
        include_loc: Location | None = None,
    ) -> LoadedTree:
        """Load the file at ``path``; ``overrides`` set its params from the including
        file, ``cli_for(tree_name)`` gives the ``--set`` values that reach it."""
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
        return cls.from_text(text, path, display, overrides, chain, cli_for)

    @classmethod
    def from_text(
        cls,
        text: str,
        path: Path,
        display: str,
        overrides: dict[str, Override],
        chain: tuple[tuple[Path, str], ...],
        cli_for: Callable[[str], CliOverrides],
    ) -> LoadedTree:
        me = cls(path, display, (*chain, (path.resolve(), display)))
        try:
            return me._load_text(text, overrides, cli_for)
        except RecursionError:
            raise TreeError("the tree is nested too deeply", display) from None

    # -- top level ----------------------------------------------------------------------

    def _load_text(
        self,
        text: str,
        overrides: dict[str, Override],
        cli_for: Callable[[str], CliOverrides],
    ) -> LoadedTree:
        r = self.reader
        try:
            top = yaml.compose(text, Loader=yaml.SafeLoader)
        except yaml.YAMLError as exc:
            raise yaml_error(self.file, exc) from None
        if top is None:
            raise TreeError("the tree file is empty (it needs 'name' and 'root')", self.file, 1, 1)
        if not isinstance(top, MappingNode):
            raise r.error(
                top,
                "a tree file is a mapping with 'name', 'root' and optional "
                "'description', 'params', 'imports'",
            )
        entries: dict[str, tuple[Node, Node]] = {}
        for key_node, value_node in r.items(top):
            key = r.key(key_node)
            if key not in TOP_LEVEL_KEYS:
                hint = did_you_mean(key, TOP_LEVEL_KEYS) or (
                    " (a tree file has " + ", ".join(TOP_LEVEL_KEYS) + ")"
                )
                raise r.error(key_node, f"unknown top-level key '{key}'{hint}")
            entries[key] = (key_node, value_node)

        if "name" not in entries:
            raise r.error(top, "the tree has no 'name' (add 'name: my_tree')")
        name_node = entries["name"][1]
        name = r.scalar(name_node)
        if not isinstance(name, str) or not name.isidentifier():
            raise r.error(
                name_node,
                f"'name' must be an identifier (like largest_first), got {show_value(name)}",
            )

        description = ""
        if "description" in entries:
            node = entries["description"][1]
            value = r.scalar(node) if isinstance(node, ScalarNode) else node
            if value is None:
                value = ""
            if not isinstance(value, str):
                raise r.error(node, "'description' must be a string")
            description = value

        self.cli = cli_for(name)
        if "params" in entries:
            self.params.read(entries["params"][1])
        self.params.apply({**overrides, **self.cli.own})  # the command line wins

        if "imports" in entries:
            self._read_imports(entries["imports"][1])

        if "root" not in entries:
            raise r.error(top, "the tree has no 'root' (add 'root: <node>')")
        key_node, root_node = entries["root"]
        if is_null(root_node):
            raise r.error(key_node, "'root' is empty: it needs a node")
        root = self.builder.build(root_node)
        self.cli.check_all_used()
        return LoadedTree(
            name=name,
            description=description,
            params=self.params.effective(),
            root=root,
            path=self.path,
            imports=list(self.imports),
        )

    def _read_imports(self, node: Node) -> None:
        r = self.reader
        if is_null(node):
            return
        items = node.value if isinstance(node, SequenceNode) else [node]
        names: list[str] = []
        where: list[Location | None] = []
        for item in items:
            value = r.scalar(item) if isinstance(item, ScalarNode) else None
            if not isinstance(value, str):
                raise r.error(item, "'imports' is a list of Python module names")
            names.append(value)
            where.append(r.loc(item))
        load_leaf_modules(names, where, search_dir=self.path.parent)
        self.imports.extend(names)

    # -- subtrees -----------------------------------------------------------------------

    def _subtree(self, key_node: Node, value_node: Node | None) -> py_trees.behaviour.Behaviour:
        """Build a ``subtree`` node: load the other file (its params overridden) and
        return its root, renamed."""
        r = self.reader
        if value_node is None or is_null(value_node):
            raise r.error(key_node, "'subtree' needs a file: write 'subtree: {file: x.yaml}'")
        display_name = None
        overrides: dict[str, Override] = {}
        if isinstance(value_node, MappingNode):
            where, nodes = self.builder.args(value_node, key_node, "'subtree'")
            params_node = nodes.pop("params", None)
            name_node = nodes.pop("name", None)
            raw = {name: self.params.resolve(name, n, where) for name, n in nodes.items()}
            values = validate_arg_values("'subtree'", SUBTREE.args, raw, where)
            file_value = values["file"]
            file_node = nodes["file"]
            if name_node is not None:
                display_name = self.builder.name(name_node)
            if params_node is not None and not is_null(params_node):
                if not isinstance(params_node, MappingNode):
                    raise r.error(params_node, "'params' of 'subtree' must be a mapping")
                for pk, pv in r.items(params_node):
                    pname = r.key(pk)
                    value, via = self.params.value(pv)
                    origin = f"set at {r.loc(pv)}" + (f" {via}" if via else "")
                    overrides[pname] = Override(value, r.loc(pk), origin)
        else:
            file_node = value_node
            file_value, via = self.params.value(value_node)
            if not isinstance(file_value, str):
                raise r.error(value_node, "'subtree' needs a file name")
        assert isinstance(file_value, str)
        if not file_value:
            raise r.error(file_node, "'file' of 'subtree' is empty")
        target = self.path.parent / file_value
        display = os.path.normpath(os.path.join(os.path.dirname(self.file), file_value))
        resolved = target.resolve()
        for seen_path, _ in self.chain:
            if seen_path == resolved:
                start = next(i for i, (p, _) in enumerate(self.chain) if p == resolved)
                names = [d for _, d in self.chain[start:]] + [display]
                raise r.error(file_node, "subtree cycle: " + " -> ".join(names))
        if not target.is_file():
            looked = f" (looked for {display})" if display != file_value else ""
            raise r.error(file_node, f"subtree file '{file_value}' not found{looked}")

        def cli_for(tree_name: str) -> CliOverrides:
            return self.cli.for_subtree(display_name if display_name is not None else tree_name)

        sub = _TreeFile.load(target, display, overrides, self.chain, cli_for, r.loc(file_node))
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
