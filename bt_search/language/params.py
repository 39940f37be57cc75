"""A tree's params: their defaults, their overrides and ``$p`` references to them.

A tree file's ``params:`` give defaults; ``--set K=V`` on the command line
(:func:`parse_overrides`) or a subtree's ``params:`` override them (:class:`Override`).
``--set SUB.K=V`` reaches param ``K`` of the subtrees addressed as ``SUB``
(:class:`CliOverrides`; the address is the subtree node's ``name:``, else the included
tree's ``name``; ``A.B.K`` goes one include deeper).
Anywhere a value is written, ``$p`` as the whole value is param ``p`` (its type kept) and
``$$`` starts a literal ``$``. :class:`Params` resolves them and remembers, for error
messages, which param a value came from and how that param was set.
"""

from __future__ import annotations

from dataclasses import dataclass

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from bt_search.errors import Location, TreeError, did_you_mean
from bt_search.language.args import ArgWhere, Origin
from bt_search.language.yaml_reader import YamlReader, is_null

__all__ = ["CliOverrides", "Override", "Param", "Params", "parse_overrides"]


@dataclass
class Param:
    """A param's effective value and how it was set."""

    value: object
    origin: str = ""  # "" for the file's own default; else how it was set


@dataclass
class Override:
    """A value for a param from outside the file (the command line or a subtree node)."""

    value: object
    key_loc: Location | None  # where the param's name was written (None: command line)
    origin: str
    cli_key: str = ""  # the name as --set wrote it (part.expect), for messages


def parse_overrides(items: list[str]) -> dict[str, object]:
    """``["t_high=0.5", ...]`` (``--set``) as a dict; values are read as YAML (0.5 a float).

    A value may be a scalar or a flow list (``policies=[suction]``); it is taken literally
    (no ``$p`` substitution). A key ``SUB.K`` (``A.B.K``...) is param ``K`` of a subtree
    (:class:`CliOverrides`). Malformed items are a TreeError at ``<command line>``.
    """
    out: dict[str, object] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise TreeError(f"--set expects KEY=VALUE, got {item!r}")
        *path, name = (part.strip() for part in key.split("."))
        if not name.isidentifier():
            raise TreeError(f"--set {item!r}: {name!r} is not a param name")
        if not all(path):
            raise TreeError(
                f"--set {item!r}: {key!r} has an empty subtree name (write SUBTREE.PARAM)"
            )
        key = ".".join([*path, name])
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


class CliOverrides:
    """The ``--set`` values that reach one tree file: those of its own params
    (:attr:`own`) and, by address, those for the subtrees it includes.

    ``overrides`` maps each ``--set`` name *below this file* (``k``, ``sub.k``) to its
    value; ``path`` is this file's address from the top (``()`` for the file named on the
    command line), for messages. The loader asks :meth:`for_subtree` for each subtree it
    includes and, once the file is built, :meth:`check_all_used`: an address that matched
    no subtree is an error.
    """

    def __init__(self, overrides: dict[str, object] | None, path: tuple[str, ...] = ()) -> None:
        self.path = path
        self.own: dict[str, Override] = {}
        self.below: dict[str, dict[str, object]] = {}
        for key, value in (overrides or {}).items():
            address, dot, rest = key.partition(".")
            if dot:
                self.below.setdefault(address, {})[rest] = value
            else:
                self.own[key] = Override(
                    value, None, "set on the command line", ".".join([*path, key])
                )
        self.addresses: list[str] = []  # every subtree address seen in this file

    def for_subtree(self, address: str) -> CliOverrides:
        """The ``--set`` values for a subtree of this file addressed as ``address``."""
        self.addresses.append(address)
        return CliOverrides(self.below.get(address), (*self.path, address))

    def check_all_used(self) -> None:
        """TreeError (at the command line) for a ``--set SUB.K`` whose ``SUB`` is not an
        address of a subtree of this file."""
        for address, values in self.below.items():
            if address in self.addresses:
                continue
            first = ".".join([*self.path, address, next(iter(values))])
            where = f"subtree '{'.'.join(self.path)}'" if self.path else "the tree"
            choices = dict.fromkeys(self.addresses)
            hint = did_you_mean(address, choices) or (
                " (subtrees: " + ", ".join(choices) + ")"
                if choices
                else " (it includes no subtree)"
            )
            raise TreeError(
                f"--set {first}: {where} has no subtree '{address}'{hint}; a subtree is "
                "addressed by its node's 'name:', else by the included tree's 'name'"
            )


class Params:
    """The params of one tree file, read from its YAML through ``reader``."""

    def __init__(self, reader: YamlReader) -> None:
        self.reader = reader
        self.values: dict[str, Param] = {}

    def effective(self) -> dict[str, object]:
        """Every param's effective value."""
        return {k: p.value for k, p in self.values.items()}

    def read(self, node: Node) -> None:
        """The file's ``params:`` mapping (whose values cannot refer to params)."""
        r = self.reader
        if is_null(node):
            return
        if not isinstance(node, MappingNode):
            raise r.error(node, "'params' must be a mapping of name: value")
        for key_node, value_node in r.items(node):
            key = r.key(key_node)
            if not key.isidentifier():
                raise r.error(key_node, f"param name '{key}' is not an identifier")
            value, _ = self._value(value_node, scope=None)
            self.values[key] = Param(value)

    def apply(self, overrides: dict[str, Override]) -> None:
        """Replace defaults by ``overrides``; an unknown param is an error where it was set."""
        for key, override in overrides.items():
            if key not in self.values:
                if override.key_loc is None and "." in override.cli_key:
                    sub = override.cli_key.rpartition(".")[0]
                    subject = (
                        f"--set {override.cli_key}: subtree '{sub}' ({self.reader.file}) "
                        f"has no param '{key}'"
                    )
                elif override.key_loc is None:
                    subject = f"unknown param '{key}'"
                else:
                    subject = f"subtree '{self.reader.file}' has no param '{key}'"
                hint = did_you_mean(key, self.values) or (
                    " (the tree has no params)"
                    if not self.values
                    else " (params: " + ", ".join(self.values) + ")"
                )
                raise TreeError.at(override.key_loc, subject + hint)
            self.values[key] = Param(override.value, override.origin)

    def value(self, node: Node) -> tuple[object, str]:
        """A plain value with ``$p`` replaced by the params' values.

        Returns the value and, where the whole value came from a param, the words that say
        so (for error messages)."""
        return self._value(node, self.values)

    def resolve(self, name: str, node: Node, where: ArgWhere) -> object:
        """Resolve argument ``name``'s value (``$p`` substituted) and record in ``where``
        where it (and each element of a list) was written."""
        r = self.reader
        value, via = self.value(node)
        where.values[name] = Origin(r.loc(node), via)
        if isinstance(node, SequenceNode):
            where.items[name] = [Origin(r.loc(item), self.value(item)[1]) for item in node.value]
        return value

    def _value(self, node: Node, scope: dict[str, Param] | None) -> tuple[object, str]:
        """:meth:`value` from ``scope`` (None: references not allowed)."""
        r = self.reader
        r.enter(node)
        try:
            if isinstance(node, ScalarNode):
                value = r.scalar(node)
                if isinstance(value, str) and value.startswith("$"):
                    return self._reference(node, value, scope)
                return value, ""
            if isinstance(node, SequenceNode):
                return [self._value(item, scope)[0] for item in node.value], ""
            out: dict[str, object] = {}
            for key_node, value_node in r.items(node):
                out[r.key(key_node)] = self._value(value_node, scope)[0]
            return out, ""
        finally:
            r.leave(node)

    def _reference(
        self, node: Node, text: str, scope: dict[str, Param] | None
    ) -> tuple[object, str]:
        if text.startswith("$$"):
            return text[1:], ""
        name = text[1:]
        r = self.reader
        if not name.isidentifier():
            raise r.error(
                node,
                f"{text!r} is not a param reference: '$' must be followed by a param name "
                "(write '$$' for a literal '$')",
            )
        if scope is None:
            raise r.error(
                node, f"a param's value cannot refer to a param ({text!r}; '$$' is a literal '$')"
            )
        if name not in scope:
            hint = did_you_mean(name, scope) or (
                " (the tree has no params)" if not scope else " (params: " + ", ".join(scope) + ")"
            )
            raise r.error(node, f"unknown param '{name}'{hint}")
        param = scope[name]
        via = f"from param '{name}'" + (f", {param.origin}" if param.origin else "")
        return param.value, via
