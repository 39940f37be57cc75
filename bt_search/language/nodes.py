"""The node types of the language (composites, decorators, ``subtree``): one table.

Each node type is declared once, as a :class:`NodeSpec`: its name, kind, documentation,
arguments, how to build it, the py_trees class it builds and how to read its settings
back from a built behaviour. The loader builds from this table, the renderer names and
describes behaviours from it, the reference listing documents it, and no leaf may take
one of its names (:data:`RESERVED_NAMES`). Leaves come from the registry instead.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import py_trees

from bt_search.language.args import Arg

__all__ = [
    "COMPOSITES",
    "DECORATORS",
    "NODE",
    "NODES",
    "NODE_TYPES",
    "RESERVED_NAMES",
    "SUBTREE",
    "NodeSpec",
    "spec_of",
]

Behaviour = py_trees.behaviour.Behaviour


class _NodeArg:
    """Marker type of the ``child`` / ``children`` arguments (nodes, not values)."""

    def __init__(self, label: str) -> None:
        self.label = label

    def __repr__(self) -> str:
        return self.label


NODE = _NodeArg("node")
NODES = _NodeArg("list[node]")

_NAME_ARG = Arg("name", str, None, "display name in renderings and traces")


def _no_settings(b: Behaviour) -> list[tuple[str, object]]:
    return []


@dataclass(frozen=True)
class NodeSpec:
    """A composite, decorator or ``subtree``: its arguments and how to build it.

    ``cls`` is the py_trees class ``build`` makes (None for ``subtree``, which includes
    another file's root); ``settings`` gives back, from a built behaviour, the settings
    worth showing (``[("times", 3)]``) in renderings.
    """

    type: str
    kind: str  # "composite" | "decorator" | "subtree"
    doc: str
    args: tuple[Arg, ...]
    build: Callable[..., Behaviour] | None = None
    cls: type | None = None
    settings: Callable[[Behaviour], list[tuple[str, object]]] = _no_settings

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


def _memory_settings(b: Behaviour) -> list[tuple[str, object]]:
    return [("memory", True)] if b.memory else []


def _policy_settings(b: Behaviour) -> list[tuple[str, object]]:
    one = isinstance(b.policy, py_trees.common.ParallelPolicy.SuccessOnOne)
    return [("policy", "one" if one else "all")]


_C = py_trees.composites
COMPOSITES: dict[str, NodeSpec] = {
    "sequence": NodeSpec(
        "sequence",
        "composite",
        "Tick the children in order: FAILURE or RUNNING at the first child that gives it, "
        "SUCCESS when all succeed. Shorthand: 'sequence: [child, ...]'.",
        (_children_arg("the children, in order"), _MEMORY_ARG, _NAME_ARG),
        lambda name, children, memory: _C.Sequence(name=name, memory=memory, children=children),
        _C.Sequence,
        _memory_settings,
    ),
    "selector": NodeSpec(
        "selector",
        "composite",
        "Tick the children in order until one does not fail: SUCCESS or RUNNING at the first "
        "that gives it, FAILURE when all fail. Shorthand: 'selector: [child, ...]'.",
        (_children_arg("the children, in priority order"), _MEMORY_ARG, _NAME_ARG),
        lambda name, children, memory: _C.Selector(name=name, memory=memory, children=children),
        _C.Selector,
        _memory_settings,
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
        lambda name, children, policy: _C.Parallel(
            name=name, policy=_policy(policy), children=children
        ),
        _C.Parallel,
        _policy_settings,
    ),
}


def _simple_decorator(type_name: str, cls: type, doc: str) -> NodeSpec:
    return NodeSpec(
        type_name,
        "decorator",
        doc + f" Shorthand: '{type_name}: child'.",
        (_CHILD_ARG, _NAME_ARG),
        lambda name, child: cls(name=name, child=child),
        cls,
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
        _D.Retry,
        lambda b: [("times", b.num_failures)],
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
        _D.Repeat,
        lambda b: [("times", b.num_success)],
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
        _D.Timeout,
        lambda b: [("seconds", b.duration)],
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

RESERVED_NAMES = frozenset(NODE_TYPES)
"""Node types of the language itself; no leaf may take these names."""


def spec_of(b: Behaviour, exact: bool = True) -> NodeSpec | None:
    """The node type that builds behaviours like ``b``: of exactly its class, or (with
    ``exact`` False) the first whose class ``b`` is an instance of; None if none."""
    for spec in NODE_TYPES.values():
        if spec.cls is not None and (type(b) is spec.cls if exact else isinstance(b, spec.cls)):
            return spec
    return None
