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

import inspect
from collections.abc import Mapping
from typing import Any, ClassVar

import py_trees

from bt_search.errors import Location, TreeError
from bt_search.language.args import Arg, ArgWhere, as_where, validate_arg_values
from bt_search.language.nodes import RESERVED_NAMES
from bt_search.language.registry import register

__all__ = ["Leaf", "validate_args"]


def validate_args(
    cls: type[Leaf], args: Mapping[str, object], where: ArgWhere | Location | None = None
) -> dict[str, object]:
    """Check a leaf's arguments against its ``ARGS``; return them with defaults filled.

    Raises :class:`TreeError` at the offending value (see :func:`validate_arg_values`), or
    at the node where the leaf's :meth:`Leaf.check_args` rejects a combination.
    """
    w = as_where(where)
    owner = f"leaf '{cls.leaf_name}'"
    values = validate_arg_values(owner, cls.ARGS, args, w)
    try:
        cls.check_args(values, frozenset(args))
    except ValueError as exc:
        raise TreeError.at(w.node, f"{owner}: {exc}") from None
    return values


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
        register(cls)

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

    def checkpoints(self) -> dict[str, str | None]:
        """The learned models this leaf loads with its arguments: {checkpoint kind: its
        path, or None for the shipped one}. A ground-truth bench records their digests
        (an image-only one records every shipped model's). None here."""
        return {}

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
