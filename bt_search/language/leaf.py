"""The leaf base class: the one place a leaf type declares its arguments.

A leaf is a py_trees behaviour with a YAML name, a tuple of :class:`Arg` declarations and
the blackboard keys it reads and writes::

    class RankObjects(Leaf, leaf_name="rank_objects"):
        \"\"\"Orders the visible objects into the priority list.\"\"\"

        ARGS = (
            Arg("order", str, "largest_first", "how to order the others",
                choices=("random", "largest_first", "smallest_first", "highest_first")),
            Arg("target_first", bool, True, "put the recognised target first"),
        )
        READS = ("masks",)
        WRITES = ("priority",)

        def update(self) -> py_trees.common.Status:
            order = self.args["order"]
            ...

Defining the class registers it; the loader validates the YAML arguments against ``ARGS``
(unknown, missing, ill-typed, outside ``choices``, below ``minimum``) and reports mistakes
at the offending YAML value; ``bt-search leaves`` lists the same declarations.

Why not py_trees' own typed ports (``py_trees.ports.PortsMixin``)? Ports wire *blackboard
data* between behaviours (their XML parser turns constants into ``__const_`` placeholder
keys). Our leaf arguments are constant configuration fixed when the tree is loaded, and the
data the leaves exchange goes through the documented blackboard keys in ``READS`` and
``WRITES``; a small declaration of our own keeps validation, error locations and the
reference listing in one place.
"""

from __future__ import annotations

import copy
import importlib
import importlib.metadata
import inspect
import sys
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import py_trees

from bt_search.errors import Location, TreeError, did_you_mean

__all__ = [
    "ENTRY_POINT_GROUP",
    "REQUIRED",
    "RESERVED_NAMES",
    "Arg",
    "ArgWhere",
    "Leaf",
    "Origin",
    "get_leaf",
    "load_leaf_modules",
    "registry",
    "show_value",
    "type_label",
    "validate_arg_values",
    "validate_args",
]

ENTRY_POINT_GROUP = "bt_search.leaves"
STANDARD_LEAVES = "bt_search.leaves"

# Node types of the language itself; no leaf may take these names.
RESERVED_NAMES = frozenset(
    {
        "sequence",
        "selector",
        "parallel",
        "inverter",
        "success_is_running",
        "success_is_failure",
        "failure_is_success",
        "failure_is_running",
        "running_is_failure",
        "retry",
        "repeat",
        "timeout",
        "subtree",
    }
)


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


def _as_where(where: ArgWhere | Location | None) -> ArgWhere:
    if isinstance(where, ArgWhere):
        return where
    return ArgWhere(node=where)


def _fail(origin: Origin, message: str) -> TreeError:
    if origin.via:
        message = f"{message} ({origin.via})"
    return TreeError.at(origin.loc, message)


def _number_hint(value: object, expected: str) -> str:
    """A hint for strings such as ``1e-3`` that YAML 1.1 does not read as numbers."""
    if isinstance(value, str) and ("number" in expected or "integer" in expected):
        try:
            float(value)
        except ValueError:
            return ""
        return "; YAML reads it as a string: write a number such as 1.0e-3 without quotes"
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
    w = _as_where(where)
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


def validate_args(
    cls: type[Leaf], args: Mapping[str, object], where: ArgWhere | Location | None = None
) -> dict[str, object]:
    """Check a leaf's arguments against its ``ARGS``; return them with defaults filled.

    Raises :class:`TreeError` at the offending value (see :func:`validate_arg_values`), or
    at the node where the leaf's :meth:`Leaf.check_args` rejects a combination.
    """
    w = _as_where(where)
    owner = f"leaf '{cls.leaf_name}'"
    values = validate_arg_values(owner, cls.ARGS, args, w)
    try:
        cls.check_args(values, frozenset(args))
    except ValueError as exc:
        raise TreeError.at(w.node, f"{owner}: {exc}") from None
    return values


# ---------------------------------------------------------------------------------------
# The registry

_REGISTRY: dict[str, type[Leaf]] = {}
_PLUGINS = {"loaded": False, "loading": False}


def _register(cls: type[Leaf]) -> None:
    name = cls.leaf_name
    old = _REGISTRY.get(name)
    if old is not None and (old.__module__, old.__qualname__) != (
        cls.__module__,
        cls.__qualname__,
    ):
        raise TypeError(
            f"leaf name '{name}' is defined twice: by {old.__module__}.{old.__qualname__} "
            f"and by {cls.__module__}.{cls.__qualname__}"
        )
    _REGISTRY[name] = cls  # the same class again (a module reloaded) replaces itself


def _check_declaration(cls: type[Leaf]) -> None:
    """Catch mistakes in a leaf class's declarations when the class is defined."""
    where = f"{cls.__module__}.{cls.__qualname__}"
    name = cls.leaf_name
    if not isinstance(name, str) or not name.isidentifier():
        raise TypeError(f"{where}: leaf_name must be an identifier, got {name!r}")
    if name in RESERVED_NAMES:
        raise TypeError(f"{where}: '{name}' is a node type of the language, not a leaf name")
    if inspect.isabstract(cls):
        raise TypeError(f"{where}: a registered leaf must implement update()")
    if not isinstance(cls.ARGS, tuple) or not all(isinstance(a, Arg) for a in cls.ARGS):
        raise TypeError(f"{where}: ARGS must be a tuple of Arg")
    seen: set[str] = set()
    for arg in cls.ARGS:
        if not arg.name.isidentifier():
            raise TypeError(f"{where}: argument name {arg.name!r} is not an identifier")
        if arg.name == "name":
            raise TypeError(f"{where}: 'name' is the display name every node takes")
        if arg.name in seen:
            raise TypeError(f"{where}: argument '{arg.name}' is declared twice")
        seen.add(arg.name)
        if arg.choices is not None and not isinstance(arg.choices, tuple):
            raise TypeError(f"{where}: choices of '{arg.name}' must be a tuple")
        if not arg.required:
            try:
                validate_arg_values(f"leaf '{name}'", (arg,), {arg.name: arg.default})
            except TreeError as exc:
                raise TypeError(f"{where}: bad default: {exc.message}") from None
    for attr in ("READS", "WRITES"):
        keys = getattr(cls, attr)
        if not isinstance(keys, tuple) or not all(isinstance(k, str) and k for k in keys):
            raise TypeError(f"{where}: {attr} must be a tuple of blackboard key names")


def _load_plugins() -> None:
    """Import the standard leaves and the ``bt_search.leaves`` entry points, once."""
    if _PLUGINS["loaded"] or _PLUGINS["loading"]:
        return
    _PLUGINS["loading"] = True
    try:
        try:
            importlib.import_module(STANDARD_LEAVES)
        except ModuleNotFoundError as exc:
            if exc.name != STANDARD_LEAVES:  # a dependency of the leaves is missing
                raise TreeError(
                    f"cannot import the standard leaves: {exc}", file=STANDARD_LEAVES
                ) from exc
        except TreeError:
            raise
        except Exception as exc:
            raise TreeError(
                f"cannot import the standard leaves: {type(exc).__name__}: {exc}",
                file=STANDARD_LEAVES,
            ) from exc
        for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
            try:
                ep.load()
            except Exception as exc:
                raise TreeError(
                    f"cannot load leaf plugin '{ep.name}' ({ep.value}) from entry point group "
                    f"'{ENTRY_POINT_GROUP}': {type(exc).__name__}: {exc}",
                    file=f"<entry point {ep.name}>",
                ) from exc
        _PLUGINS["loaded"] = True
    finally:
        _PLUGINS["loading"] = False


def registry() -> dict[str, type[Leaf]]:
    """Every registered leaf type by YAML name (standard leaves and plugins loaded first)."""
    _load_plugins()
    return dict(sorted(_REGISTRY.items()))


def get_leaf(name: str) -> type[Leaf]:
    """The leaf type registered as ``name``; TreeError (with a did-you-mean) if none."""
    leaves = registry()
    try:
        return leaves[name]
    except KeyError:
        raise TreeError(f"unknown leaf '{name}'{did_you_mean(name, leaves)}") from None


def _is_module_name(name: object) -> bool:
    return isinstance(name, str) and bool(name) and all(p.isidentifier() for p in name.split("."))


def load_leaf_modules(
    names: Sequence[str],
    where: Sequence[Location | None] | None = None,
    search_dir: str | Path | None = None,
) -> list[types.ModuleType]:
    """Import user modules that define leaves (a tree file's ``imports:``).

    A module is looked for on the Python path, then in ``search_dir`` (the tree file's
    folder). ``where[i]`` is where ``names[i]`` was written; a module that cannot be
    imported (missing, a syntax error, a bad leaf declaration) is a :class:`TreeError` there.
    """
    _load_plugins()
    modules = []
    for i, name in enumerate(names):
        loc = where[i] if where is not None and i < len(where) else None
        if not _is_module_name(name):
            raise TreeError.at(loc, f"{show_value(name)} is not a Python module name")
        added = None
        if search_dir is not None and str(search_dir) not in sys.path:
            added = str(search_dir)
            sys.path.append(added)
        try:
            modules.append(importlib.import_module(name))
        except ModuleNotFoundError as exc:
            missing = exc.name or ""
            if missing and (name == missing or name.startswith(missing + ".")):
                looked = f" (looked on the Python path and in {search_dir})" if search_dir else ""
                message = f"cannot import leaf module '{name}': no module named '{missing}'"
                raise TreeError.at(loc, message + looked) from None
            message = f"cannot import leaf module '{name}': {exc}"
            raise TreeError.at(loc, message) from exc
        except SyntaxError as exc:
            message = f"syntax error in leaf module '{name}': {exc.msg}"
            if exc.filename and exc.lineno:
                raise TreeError(message, exc.filename, exc.lineno, exc.offset) from None
            raise TreeError.at(loc, message) from None
        except TreeError:
            raise
        except Exception as exc:
            message = f"cannot import leaf module '{name}': {type(exc).__name__}: {exc}"
            raise TreeError.at(loc, message) from exc
        finally:
            if added is not None and added in sys.path:
                sys.path.remove(added)
    return modules


# ---------------------------------------------------------------------------------------
# The base class


class Leaf(py_trees.behaviour.Behaviour):
    """Base class of every leaf: declared arguments, blackboard access, services.

    Subclass with ``class MyLeaf(Leaf, leaf_name="my_leaf")`` (or set ``leaf_name`` in the
    class body) to register it; a subclass with neither is an unregistered helper base.
    Implement ``update()`` (and, as py_trees allows, ``initialise``/``terminate``).

    - ``self.args``: the validated arguments, defaults filled; ``self.given_args``: the
      names that were written in the tree.
    - ``self.bb``: a blackboard client with read access to ``READS`` and write access to
      ``WRITES`` (write access also reads).
    - ``self.services`` / ``self.backend``: what ``tree.setup(backend=..., ...)`` passed.
    """

    leaf_name: ClassVar[str]
    ARGS: ClassVar[tuple[Arg, ...]] = ()
    READS: ClassVar[tuple[str, ...]] = ()
    WRITES: ClassVar[tuple[str, ...]] = ()

    def __init_subclass__(cls, leaf_name: str | None = None, **kwargs: Any) -> None:
        """Register a subclass under ``leaf_name`` (from the class keyword or its body)."""
        super().__init_subclass__(**kwargs)
        if leaf_name is not None:
            cls.leaf_name = leaf_name
        elif "leaf_name" not in cls.__dict__:
            return
        _check_declaration(cls)
        _register(cls)

    def __init__(self, name: str | None = None, **args: object) -> None:
        """Build the leaf; ``args`` are checked against ``ARGS`` (TreeError if wrong)."""
        cls = type(self)
        if getattr(cls, "leaf_name", None) is None:
            raise TypeError(f"{cls.__qualname__} has no leaf_name: it is not a registered leaf")
        self.args: dict[str, object] = validate_args(cls, args, Location(f"<{cls.leaf_name}>"))
        self.given_args: frozenset[str] = frozenset(args)
        super().__init__(name=cls.leaf_name if name is None else name)
        self.services: dict[str, object] = {}
        self.backend: object = None
        self.bb = self.attach_blackboard_client(name=self.name)
        for key in cls.READS:
            self.bb.register_key(key=key, access=py_trees.common.Access.READ)
        for key in cls.WRITES:
            self.bb.register_key(key=key, access=py_trees.common.Access.WRITE)

    @classmethod
    def check_args(cls, args: dict[str, object], given: frozenset[str]) -> None:
        """Override to check combinations of arguments: raise ``ValueError(message)``.

        ``args`` are the validated arguments with defaults filled; ``given`` the names
        written in the tree. The loader reports the message at the leaf's node.
        """

    def setup(self, **kwargs: Any) -> None:
        """Keep what ``tree.setup(**kwargs)`` passes: ``self.services``, ``self.backend``."""
        self.services = dict(kwargs)
        self.backend = kwargs.get("backend")
