"""Argument declarations and their checking: :class:`Arg`, :data:`REQUIRED`, coercion.

A leaf (or a composite or decorator) declares its arguments as a tuple of :class:`Arg`;
:func:`validate_arg_values` checks the values written in a tree against them (unknown,
missing, ill-typed, outside ``choices``, below ``minimum``) and reports each mistake at the
offending YAML value (:class:`ArgWhere`, :class:`Origin`). :func:`type_label` and
:func:`show_value` put declared types and values into words for messages and listings.
"""

from __future__ import annotations

import copy
import math
import re
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import yaml

from bt_search.errors import Location, TreeError, did_you_mean

__all__ = [
    "REQUIRED",
    "Arg",
    "ArgWhere",
    "Origin",
    "as_where",
    "show_value",
    "type_label",
    "validate_arg_values",
]


class _Required:
    """The type of :data:`REQUIRED`."""

    _instance: _Required | None = None

    def __new__(cls) -> _Required:
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "REQUIRED"

    def __reduce__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()
"""Default of an argument that must be given."""


@dataclass(frozen=True)
class Arg:
    """One argument of a leaf (or of a composite or decorator, for the reference listing).

    ``type`` is ``int``, ``float`` (accepts integers), ``bool``, ``str``, ``list[X]``,
    ``dict`` / ``dict[str, X]``, a union such as ``float | None``, or ``object`` (anything).
    ``choices`` restricts the value (each element, for a list); ``minimum`` and ``maximum``
    bound a number (each element, for a list of numbers). A default of ``None`` makes
    the argument optional whatever its type: ``null`` (or leaving it out) means not given.
    """

    name: str
    type: object
    default: object = REQUIRED
    doc: str = ""
    choices: tuple | None = None
    minimum: float | None = None
    maximum: float | None = None

    @property
    def required(self) -> bool:
        """True where the argument has no default."""
        return self.default is REQUIRED


@dataclass(frozen=True)
class Origin:
    """Where a value was written and, if it came from a param, which (``via``)."""

    loc: Location | None = None
    via: str = ""


@dataclass
class ArgWhere:
    """Where a node's arguments were written, so errors point at the offending text.

    ``node``: the node itself (for missing arguments); ``keys``: each argument's name;
    ``values``: each argument's value (where ``$p`` was written, for a param); ``items``:
    each element of a list value.
    """

    node: Location | None = None
    keys: dict[str, Location] = field(default_factory=dict)
    values: dict[str, Origin] = field(default_factory=dict)
    items: dict[str, list[Origin]] = field(default_factory=dict)

    def value(self, name: str) -> Origin:
        """Where argument ``name``'s value is (the node if unknown)."""
        return self.values.get(name, Origin(self.keys.get(name, self.node)))

    def item(self, name: str, index: int) -> Origin:
        """Where element ``index`` of list argument ``name`` is (the whole value if unknown)."""
        items = self.items.get(name)
        if items is not None and 0 <= index < len(items):
            return items[index]
        return self.value(name)


# ---------------------------------------------------------------------------------------
# Types and values in words


def _is_union(tp: object) -> bool:
    return typing.get_origin(tp) in (typing.Union, types.UnionType)


def type_label(tp: object) -> str:
    """A compact name of a declared type: ``float``, ``list[str]``, ``float | null``."""
    if tp is None or tp is type(None):
        return "null"
    if tp is object or tp is Any:
        return "any"
    if _is_union(tp):
        return " | ".join(type_label(a) for a in typing.get_args(tp))
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return " | ".join(show_value(a) for a in typing.get_args(tp))
    if origin is not None:
        args = ", ".join(type_label(a) for a in typing.get_args(tp))
        return f"{getattr(origin, '__name__', str(origin))}[{args}]"
    if isinstance(tp, type):
        return tp.__name__
    return str(tp)


def _type_phrase(tp: object) -> str:
    """The declared type in words: ``a number``, ``a list of strings``."""
    if tp is None or tp is type(None):
        return "null"
    if tp is object or tp is Any:
        return "any value"
    if _is_union(tp):
        return " or ".join(_type_phrase(a) for a in typing.get_args(tp))
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return "one of " + ", ".join(show_value(a) for a in typing.get_args(tp))
    if origin in (list, tuple, Sequence):
        args = typing.get_args(tp)
        if args:
            inner = _type_phrase(args[0])
            for article in ("a ", "an "):
                if inner.startswith(article):
                    inner = inner[len(article) :]
            return f"a list of {_plural(inner)}"
        return "a list"
    if origin in (dict, Mapping):
        return "a mapping"
    phrases = {
        bool: "true or false",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "a list",
        tuple: "a list",
        dict: "a mapping",
    }
    if tp in phrases:
        return phrases[tp]  # type: ignore[index]
    return f"a {type_label(tp)}"


def _plural(word: str) -> str:
    if word.endswith("true or false"):
        return "booleans"
    if " or " in word:
        return word
    return word + "s" if not word.endswith("s") else word


def _kind(value: object) -> str:
    """The YAML kind of a value in words."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list | tuple):
        return "list"
    if isinstance(value, dict):
        return "mapping"
    return type(value).__name__


def _got(value: object) -> str:
    """``string 'high'``, ``integer 3``, ``null``: a value and its kind, for messages."""
    if value is None:
        return "null"
    return f"{_kind(value)} {show_value(value)}"


def show_value(value: object, limit: int = 60) -> str:
    """A value as it would be written in YAML (flow style), shortened to ``limit``."""
    if value is None:
        text = "null"
    elif isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, str):
        text = repr(value)
    elif isinstance(value, list | tuple):
        text = "[" + ", ".join(show_value(v, limit) for v in value) + "]"
    elif isinstance(value, dict):
        text = "{" + ", ".join(f"{k}: {show_value(v, limit)}" for k, v in value.items()) + "}"
    else:
        text = repr(value)
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return text


class _MismatchError(Exception):
    """A value does not fit a type: ``path`` is the list index (or mapping key) inside."""

    def __init__(self, path: tuple[object, ...], expected: str, got: object) -> None:
        super().__init__(expected)
        self.path = path
        self.expected = expected
        self.got = got


def _coerce(value: object, tp: object, path: tuple[object, ...] = ()) -> object:
    """``value`` as type ``tp`` (ints become floats where a float is declared), or raise."""
    if tp is object or tp is Any:
        return value
    if tp is None or tp is type(None):
        if value is None:
            return None
        raise _MismatchError(path, "null", value)
    if _is_union(tp):
        members = typing.get_args(tp)
        # An exact type match first, so ``int | float`` keeps an integer an integer.
        for member in members:
            if isinstance(member, type) and type(value) is member:
                return value
        for member in members:
            try:
                return _coerce(value, member, path)
            except _MismatchError:
                continue
        raise _MismatchError(path, _type_phrase(tp), value)
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        if value in typing.get_args(tp) and not isinstance(value, bool):
            return value
        raise _MismatchError(path, _type_phrase(tp), value)
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            try:
                return float(value)
            except OverflowError:
                pass
    elif tp is str:
        if isinstance(value, str):
            return value
    elif tp in (list, tuple) or origin in (list, tuple, Sequence):
        if isinstance(value, list | tuple):
            args = typing.get_args(tp)
            if not args:
                return list(value)
            return [_coerce(v, args[0], (*path, i)) for i, v in enumerate(value)]
    elif tp is dict or origin in (dict, Mapping):
        if isinstance(value, dict):
            args = typing.get_args(tp)
            if len(args) != 2:
                return dict(value)
            return {
                _coerce(k, args[0], (*path, k)): _coerce(v, args[1], (*path, k))
                for k, v in value.items()
            }
    elif isinstance(tp, type):
        if isinstance(value, tp):
            return value
    else:
        return value
    raise _MismatchError(path, _type_phrase(tp), value)


def _scalars(value: object) -> list[tuple[tuple[object, ...], object]]:
    """The scalar (non-list) values inside ``value``, with their index paths."""
    if isinstance(value, list | tuple):
        found: list[tuple[tuple[object, ...], object]] = []
        for i, item in enumerate(value):
            found.extend(((i, *p), v) for p, v in _scalars(item))
        return found
    return [((), value)]


# ---------------------------------------------------------------------------------------
# Validation


def as_where(where: ArgWhere | Location | None) -> ArgWhere:
    """``where`` as an :class:`ArgWhere` (a bare location is where the node is)."""
    if isinstance(where, ArgWhere):
        return where
    return ArgWhere(node=where)


def _fail(origin: Origin, message: str) -> TreeError:
    if origin.via:
        message = f"{message} ({origin.via})"
    return TreeError.at(origin.loc, message)


def _yaml_number(x: float) -> str:
    """``x`` written so that YAML 1.1 reads it as a number: ``0.001``, ``1.0e-10``."""
    text = repr(x)
    if "e" not in text:
        return text
    mantissa, exponent = text.split("e")
    if "." not in mantissa:
        mantissa += ".0"
    if exponent[0] not in "+-":
        exponent = "+" + exponent
    return f"{mantissa}e{exponent}"


_EXPONENT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _number_hint(value: object, expected: str) -> str:
    """Why a string that looks like a number is a string, where a number was expected.

    Either it was quoted (``"3"``: YAML reads any quoted value as a string; the same text
    unquoted is a number) or it is one of the exponent forms YAML 1.1 does not read as a
    number (``1e-3``, ``1.0e3``: it needs a dot and a signed exponent)."""
    if not isinstance(value, str) or not ("number" in expected or "integer" in expected):
        return ""
    text = value.strip()
    try:
        unquoted = yaml.safe_load(text) if text else None
    except yaml.YAMLError:
        unquoted = None
    if isinstance(unquoted, int | float) and not isinstance(unquoted, bool):
        return f"; quoted, it is a string: write {text} without quotes"
    if _EXPONENT.fullmatch(text):
        x = float(text)
        if math.isfinite(x):
            written = str(int(x)) if "integer" in expected and x.is_integer() else _yaml_number(x)
            return f"; YAML 1.1 reads {text} as a string, not a number: write {written}"
    return ""


def validate_arg_values(
    owner: str,
    specs: Sequence[Arg],
    args: Mapping[str, object],
    where: ArgWhere | Location | None = None,
) -> dict[str, object]:
    """Check ``args`` against ``specs`` and return them converted, with defaults filled.

    ``owner`` names what takes the arguments in messages (``"leaf 'plan_grasp'"``).
    Raises :class:`TreeError` at the offending place for an unknown argument (with a
    did-you-mean), a missing required one, a wrong type, a value outside ``choices`` or
    outside ``minimum``/``maximum``.
    """
    w = as_where(where)
    by_name = {spec.name: spec for spec in specs}
    out: dict[str, object] = {}
    for name, value in args.items():
        spec = by_name.get(name)
        if spec is None:
            if by_name:
                hint = did_you_mean(name, by_name) or (" (arguments: " + ", ".join(by_name) + ")")
            else:
                hint = " (it takes no arguments)"
            raise TreeError.at(
                w.keys.get(name, w.node), f"unknown argument '{name}' for {owner}{hint}"
            )
        out[name] = _check_value(owner, spec, value, w)
    for spec in specs:
        if spec.name not in out:
            if spec.required:
                raise TreeError.at(w.node, f"{owner} is missing required argument '{spec.name}'")
            out[spec.name] = copy.deepcopy(spec.default)
    return {spec.name: out[spec.name] for spec in specs}


def _check_value(owner: str, spec: Arg, value: object, w: ArgWhere) -> object:
    what = f"argument '{spec.name}' of {owner}"
    if value is None and spec.default is None:
        return None  # a None default makes the argument optional: null means "not given"
    try:
        converted = _coerce(value, spec.type)
    except _MismatchError as bad:
        origin, subject = w.value(spec.name), what
        if bad.path and isinstance(bad.path[0], int):
            origin = w.item(spec.name, bad.path[0])
            subject = f"element {bad.path[0] + 1} of {what}"
        elif bad.path:
            subject = f"entry {show_value(bad.path[0])} of {what}"
        hint = _number_hint(bad.got, bad.expected)
        message = f"{subject} must be {bad.expected}, got {_got(bad.got)}"
        raise _fail(origin, message + hint) from None
    for path, item in _scalars(converted):
        origin = w.item(spec.name, path[0]) if path else w.value(spec.name)
        subject = f"element {path[0] + 1} of {what}" if path else what
        if spec.choices is not None and item not in spec.choices:
            allowed = ", ".join(show_value(c) for c in spec.choices)
            hint = did_you_mean(item, [c for c in spec.choices if isinstance(c, str)])
            message = f"{subject} must be one of {allowed}; got {show_value(item)}{hint}"
            raise _fail(origin, message)
        if isinstance(item, int | float) and not isinstance(item, bool):
            if spec.minimum is not None and item < spec.minimum:
                message = f"{subject} must be >= {spec.minimum:g}, got {show_value(item)}"
                raise _fail(origin, message)
            if spec.maximum is not None and item > spec.maximum:
                message = f"{subject} must be <= {spec.maximum:g}, got {show_value(item)}"
                raise _fail(origin, message)
    return converted
