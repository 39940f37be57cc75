"""BehaviorTree.CPP v4 XML: export a loaded tree, and load such XML back.

:func:`export_btcpp_xml` writes a tree as ``<root BTCPP_format="4">`` with one
``<BehaviorTree>`` for the main tree and one per included subtree (``<SubTree ID=...>``),
and a ``<TreeNodesModel>`` declaring every leaf (``Action``, or ``Condition`` for a leaf
that writes nothing) and custom decorator used, its ports generated from the leaf's
``ARGS`` (so Groot2 shows them). :func:`load_btcpp_xml` builds from such XML the same
py_trees tree the YAML loader builds, and reports mistakes as
``FILE:LINE:COL: error: message``.

The mapping to BT.CPP's nodes is one table, :data:`XML_NODES`, read both ways. py_trees'
``Sequence``/``Selector`` with memory resume at the RUNNING child and restart after a
FAILURE, which is BT.CPP v4's ``Sequence``/``Fallback``; without memory they restart every
tick, which is ``ReactiveSequence``/``ReactiveFallback``. Decorators BT.CPP lacks
(``success_is_running`` ...) are custom ``Decorator`` nodes declared in the model.

Params are resolved when a tree is loaded, so the XML carries their values; a subtree
included twice with different values becomes two ``BehaviorTree`` s (``part``,
``part_2``). Leaf values are BT.CPP strings: numbers, ``true``/``false``, and lists or
mappings as YAML flow text (``[suction, parallel_jaw]``).
"""

from __future__ import annotations

import re
import xml.parsers.expat
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import py_trees
import yaml

from bt_search.errors import Location, TreeError, did_you_mean
from bt_search.language.args import ArgWhere, type_label, validate_arg_values
from bt_search.language.leaf import Leaf, validate_args
from bt_search.language.loaded import LoadedTree
from bt_search.language.nodes import NODE_TYPES, NodeSpec, spec_of
from bt_search.language.registry import load_leaf_modules, registry, unknown_node_message

__all__ = [
    "XML_NODES",
    "XmlNode",
    "export_btcpp_xml",
    "load_btcpp_xml",
    "register_py_trees_nodes",
]

Behaviour = py_trees.behaviour.Behaviour
IMPORTS_ATTR = "bt_search_imports"
"""Attribute of ``<root>`` naming the Python leaf modules (the YAML ``imports:``)."""


@dataclass(frozen=True)
class XmlNode:
    """One BT.CPP element: which of our node types (and settings) it stands for.

    ``settings`` are the values of ``NodeSpec.settings`` it matches (``memory``, ``policy``);
    ``ports`` map a BT.CPP attribute to our argument, with the conversions both ways.
    ``custom``: not a BT.CPP built-in, so the model declares it.
    """

    tag: str
    type: str
    settings: tuple[tuple[str, object], ...] = ()
    ports: tuple[tuple[str, str, Callable[[object], str], Callable[[str], object]], ...] = ()
    custom: bool = False

    @property
    def spec(self) -> NodeSpec:
        return NODE_TYPES[self.type]


XML_NODES: tuple[XmlNode, ...] = (
    XmlNode("Sequence", "sequence", (("memory", True),)),
    XmlNode("ReactiveSequence", "sequence"),
    XmlNode("Fallback", "selector", (("memory", True),)),
    XmlNode("ReactiveFallback", "selector"),
    # py_trees' Parallel fails as soon as a child fails: failure_count 1.
    XmlNode("Parallel", "parallel", (("policy", "all"),)),
    XmlNode("Parallel", "parallel", (("policy", "one"),)),
    XmlNode("Inverter", "inverter"),
    XmlNode("ForceSuccess", "failure_is_success"),
    XmlNode("ForceFailure", "success_is_failure"),
    XmlNode("SuccessIsRunning", "success_is_running", custom=True),
    XmlNode("FailureIsRunning", "failure_is_running", custom=True),
    XmlNode("RunningIsFailure", "running_is_failure", custom=True),
    XmlNode("RetryUntilSuccessful", "retry", ports=(("num_attempts", "times", str, int),)),
    XmlNode("Repeat", "repeat", ports=(("num_cycles", "times", str, int),)),
    XmlNode(
        "Timeout",
        "timeout",
        ports=(
            (
                "msec",
                "seconds",
                lambda s: str(round(float(s) * 1000)),  # type: ignore[arg-type]
                lambda t: int(t) / 1000,
            ),
        ),
    ),
)
_PARALLEL_COUNTS = {"all": ("-1", "1"), "one": ("1", "1")}

_SCRIPTS = "BT.CPP's scripting language, which py_trees does not have"
_CONSTANT_ARGS = (
    "leaves here take constant arguments and exchange data through their documented blackboard keys"
)
_BLACKBOARD = f"it works on BT.CPP blackboard ports, and {_CONSTANT_ARGS}"
UNSUPPORTED_NODES: dict[str, str] = {
    "SequenceWithMemory": (
        "it keeps its place after a FAILURE too, and py_trees' sequence with memory "
        "starts again from the first child; that sequence is <Sequence>"
    ),
    "AsyncSequence": (
        "it returns RUNNING after each child that succeeds, and py_trees has no such "
        "sequence; write <Sequence> (which ticks on within the tick)"
    ),
    "AsyncFallback": (
        "it returns RUNNING after each child that fails, and py_trees has no such "
        "selector; write <Fallback> (which ticks on within the tick)"
    ),
    "ParallelAll": (
        "it ticks every child to the end and counts failures (max_failures), and "
        "py_trees' parallel fails at the first failure; that one is <Parallel "
        'failure_count="1">'
    ),
    "IfThenElse": "py_trees has no such composite",
    "WhileDoElse": "py_trees has no such composite",
    **{f"Switch{n}": f"it switches on a blackboard variable; {_BLACKBOARD}" for n in range(2, 7)},
    "KeepRunningUntilFailure": (
        "write <SuccessIsRunning>, this exporter's custom decorator for success_is_running, "
        "which does the same (SUCCESS becomes RUNNING)"
    ),
    "Delay": "the language has no delay decorator",
    "RunOnce": "the language has no run-once decorator",
    "Precondition": f"it evaluates {_SCRIPTS}",
    "Script": f"it runs {_SCRIPTS}",
    "ScriptCondition": f"it evaluates {_SCRIPTS}",
    "SetBlackboard": _BLACKBOARD,
    "UnsetBlackboard": _BLACKBOARD,
    "SkipUnlessUpdated": _BLACKBOARD,
    "WaitValueUpdate": _BLACKBOARD,
    "WasEntryUpdated": _BLACKBOARD,
    **{
        f"Loop{t}": f"it loops over a blackboard queue; {_BLACKBOARD}"
        for t in ("Int", "Bool", "Double", "String")
    },
    "AlwaysSuccess": "the language has no constant leaves (ForceSuccess over a leaf is one)",
    "AlwaysFailure": "the language has no constant leaves (ForceFailure over a leaf is one)",
    "Sleep": "the language has no sleep leaf",
}
"""BehaviorTree.CPP v4 built-in nodes that the reader refuses, each with the reason."""

SCRIPT_ATTRIBUTES = (
    "_skipIf",
    "_successIf",
    "_failureIf",
    "_while",
    "_onSuccess",
    "_onFailure",
    "_onHalted",
    "_post",
)
"""BT.CPP v4's pre- and post-conditions: scripts, which the reader refuses rather than
ignores (other attributes that start with ``_``, such as ``_uid``, are ignored)."""

_REMAPPING = re.compile(r"\{[^{}:,\s]*\}")
_BY_TAG: dict[str, list[XmlNode]] = {}
for _x in XML_NODES:
    _BY_TAG.setdefault(_x.tag, []).append(_x)


def _xml_node_for(spec: NodeSpec, settings: dict[str, object]) -> XmlNode:
    for x in XML_NODES:
        if x.type == spec.type and all(settings.get(k, False) == v for k, v in x.settings):
            return x
    raise AssertionError(f"no BT.CPP element for {spec.type} {settings}")  # pragma: no cover


# ---------------------------------------------------------------------------------------
# Values


def value_text(value: object) -> str:
    """A value as a BT.CPP port string: ``true``, ``0.15``, ``[a, b]``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float | str):
        return str(value)
    return yaml.safe_dump(value, default_flow_style=True, width=10**9).strip()


def _text_value(tp: object, text: str, where: Location) -> object:
    """A port string back as a value of type ``tp`` (left as text where it does not fit,
    so argument validation reports it)."""
    if tp is str:
        return text
    if tp is bool:
        return {"true": True, "false": False}.get(text, text)
    if tp is int or tp is float:
        try:
            return tp(text)  # type: ignore[operator]
        except ValueError:
            return text
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        raise TreeError.at(where, f"cannot read {text!r} as YAML flow text") from None


_CPP_TYPES = {int: "int", float: "double", bool: "bool", str: "std::string"}


def _port_type(tp: object) -> str:
    return _CPP_TYPES.get(tp, type_label(tp))  # type: ignore[call-overload]


# ---------------------------------------------------------------------------------------
# Export


@dataclass
class _El:
    tag: str
    attrs: list[tuple[str, str]] = field(default_factory=list)
    children: list[_El] = field(default_factory=list)

    def lines(self, depth: int) -> list[str]:
        pad = "  " * depth
        attrs = "".join(f" {k}={quoteattr(v)}" for k, v in self.attrs)
        if not self.children:
            return [f"{pad}<{self.tag}{attrs}/>"]
        out = [f"{pad}<{self.tag}{attrs}>"]
        for c in self.children:
            out.extend(c.lines(depth + 1))
        out.append(f"{pad}</{self.tag}>")
        return out


class _Exporter:
    def __init__(self, main: str) -> None:
        self.trees: dict[str, _El] = {}  # ID -> <BehaviorTree>, in first-use order
        self.texts: dict[str, list[str]] = {}
        self.taken = {main}
        self.leaves: dict[str, type[Leaf]] = {}
        self.custom: dict[str, XmlNode] = {}

    def node(self, b: Behaviour) -> _El:
        sub = getattr(b, "bt_subtree", None)
        if sub is not None:
            return _El("SubTree", [("ID", self.subtree(sub, b)), ("name", b.name)])
        spec = spec_of(b)
        if spec is not None:
            settings = dict(spec.settings(b))
            x = _xml_node_for(spec, settings)
            if x.custom:
                self.custom[x.tag] = x
            el = _El(x.tag, self._name(b, spec.type))
            if spec.type == "parallel":
                success, failure = _PARALLEL_COUNTS[str(settings["policy"])]
                el.attrs += [("success_count", success), ("failure_count", failure)]
            for attr, ours, to_text, _ in x.ports:
                el.attrs.append((attr, to_text(settings[ours])))
            el.children = [self.node(c) for c in b.children]
            return el
        if isinstance(b, Leaf):
            cls = type(b)
            self.leaves[cls.leaf_name] = cls
            el = _El(cls.leaf_name, self._name(b, cls.leaf_name))
            for arg in cls.ARGS:
                value = b.args[arg.name]
                if arg.name in b.given_args and value is not None:
                    el.attrs.append((arg.name, value_text(value)))
            return el
        raise TreeError(
            f"cannot export {type(b).__name__} '{b.name}': it is not a node of the language"
        )

    @staticmethod
    def _name(b: Behaviour, default: str) -> list[tuple[str, str]]:
        return [] if b.name == default else [("name", b.name)]

    def subtree(self, base: str, b: Behaviour) -> str:
        inner = _El("BehaviorTree", [("ID", "")], [self._unnamed(b)])
        text = inner.children[0].lines(0)
        n = 1
        while True:
            tree_id = base if n == 1 else f"{base}_{n}"
            if self.texts.get(tree_id) == text:
                return tree_id
            if tree_id not in self.taken:
                break
            n += 1
        self.taken.add(tree_id)
        inner.attrs = [("ID", tree_id)]
        self.trees[tree_id] = inner
        self.texts[tree_id] = text
        return tree_id

    def _unnamed(self, b: Behaviour) -> _El:
        """The subtree's root, without the name the including node gave it."""
        saved = b.bt_subtree  # type: ignore[attr-defined]
        del b.bt_subtree  # type: ignore[attr-defined]
        try:
            el = self.node(b)
        finally:
            b.bt_subtree = saved  # type: ignore[attr-defined]
        el.attrs = [(k, v) for k, v in el.attrs if k != "name"]
        return el

    def model(self) -> _El:
        model = _El("TreeNodesModel")
        for name in sorted(self.leaves):
            cls = self.leaves[name]
            el = _El("Condition" if not cls.WRITES else "Action", [("ID", name)])
            for arg in cls.ARGS:
                attrs = [("name", arg.name), ("type", _port_type(arg.type))]
                if not arg.required and arg.default is not None:
                    attrs.append(("default", value_text(arg.default)))
                el.children.append(_Port(attrs, arg.doc))
            model.children.append(el)
        for tag in sorted(self.custom):
            model.children.append(_El("Decorator", [("ID", tag)]))
        return model


class _Port(_El):
    def __init__(self, attrs: list[tuple[str, str]], doc: str) -> None:
        super().__init__("input_port", attrs)
        self.doc = doc

    def lines(self, depth: int) -> list[str]:
        attrs = "".join(f" {k}={quoteattr(v)}" for k, v in self.attrs)
        return [f"{'  ' * depth}<input_port{attrs}>{escape(self.doc)}</input_port>"]


def export_btcpp_xml(tree: LoadedTree) -> str:
    """The tree as BehaviorTree.CPP v4 XML text (deterministic: same tree, same text)."""
    ex = _Exporter(tree.name)
    root_el = ex.node(tree.root)
    attrs = [("BTCPP_format", "4"), ("main_tree_to_execute", tree.name)]
    if tree.imports:
        attrs.append((IMPORTS_ATTR, " ".join(tree.imports)))
    doc = _El("root", attrs)
    doc.children = [
        _El("BehaviorTree", [("ID", tree.name)], [root_el]),
        *ex.trees.values(),
        ex.model(),
    ]
    lines = ['<?xml version="1.0" encoding="UTF-8"?>']
    if tree.description:
        text = " ".join(tree.description.split()).replace("--", "- -")
        lines.append(f"<!-- description: {text} -->")
    lines.extend(doc.lines(0))
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------
# Reading XML, with line numbers


@dataclass
class _XmlEl:
    tag: str
    attrs: dict[str, str]
    loc: Location
    children: list[_XmlEl] = field(default_factory=list)


def _parse(text: bytes, file: str) -> tuple[_XmlEl, str]:
    """The element tree of ``text`` (each element with its location) and the description
    comment, if any; TreeError at the mistake for malformed XML."""
    parser = xml.parsers.expat.ParserCreate()
    stack: list[_XmlEl] = []
    top: list[_XmlEl] = []
    comments: list[str] = []

    def start(tag: str, attrs: dict[str, str]) -> None:
        loc = Location(file, parser.CurrentLineNumber, parser.CurrentColumnNumber + 1)
        el = _XmlEl(tag, attrs, loc)
        (stack[-1].children if stack else top).append(el)
        stack.append(el)

    def end(tag: str) -> None:
        stack.pop()

    def comment(data: str) -> None:
        if not stack and not top:
            comments.append(data.strip())

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CommentHandler = comment
    try:
        parser.Parse(text, True)
    except xml.parsers.expat.ExpatError as exc:
        message = xml.parsers.expat.ErrorString(exc.code)
        raise TreeError(f"malformed XML: {message}", file, exc.lineno, exc.offset + 1) from None
    description = ""
    for c in comments:
        if c.startswith("description:"):
            description = c.removeprefix("description:").strip()
    return top[0], description


# ---------------------------------------------------------------------------------------
# Building


class _XmlBuilder:
    def __init__(self, file: str, trees: dict[str, _XmlEl], folder: Path | None = None) -> None:
        self.file = file
        self.trees = trees
        self.folder = folder  # where an unknown leaf's module is looked for

    def tree_root(self, bt: _XmlEl) -> _XmlEl:
        if len(bt.children) != 1:
            raise TreeError.at(
                bt.loc,
                f"<BehaviorTree ID='{bt.attrs.get('ID', '')}'> must have exactly one child "
                f"(the root node), found {len(bt.children)}",
            )
        return bt.children[0]

    def build(self, el: _XmlEl, chain: tuple[str, ...]) -> Behaviour:
        tag = el.tag
        if tag in ("Action", "Condition") and "ID" in el.attrs:
            attrs = dict(el.attrs)
            el = _XmlEl(attrs.pop("ID"), attrs, el.loc, el.children)
            tag = el.tag
        if tag == "SubTree":
            return self._subtree(el, chain)
        leaves = registry()
        if tag in _BY_TAG:
            b = self._control(el, chain)
            spec_type = b.bt_type  # type: ignore[attr-defined]
        elif tag in leaves:
            b = self.leaf(leaves[tag], el)
            spec_type = tag
        elif tag in UNSUPPORTED_NODES:
            raise TreeError.at(
                el.loc, f"<{tag}> (BehaviorTree.CPP) is not supported: {UNSUPPORTED_NODES[tag]}"
            )
        else:
            message = unknown_node_message(
                tag,
                [*_BY_TAG, "SubTree", *leaves],
                self.folder,
                f"the {IMPORTS_ATTR} attribute of <root>",
            )
            raise TreeError.at(el.loc, message)
        b.bt_type = spec_type  # type: ignore[attr-defined]
        b.bt_source = el.loc  # type: ignore[attr-defined]
        return b

    def _attrs(self, el: _XmlEl, known: list[str]) -> dict[str, str]:
        for key, value in el.attrs.items():
            if key in SCRIPT_ATTRIBUTES:
                raise TreeError.at(
                    el.loc,
                    f"'{key}' of <{el.tag}> is a BT.CPP pre- or post-condition, which is not "
                    f"supported: it is {_SCRIPTS}",
                )
            if key != "name" and _REMAPPING.fullmatch(value.strip()):
                raise TreeError.at(
                    el.loc,
                    f"'{key}' of <{el.tag}> is {value!r}, a blackboard remapping, which is not "
                    f"supported: {_CONSTANT_ARGS}; write the value itself",
                )
            if key not in known and not key.startswith("_"):
                hint = did_you_mean(key, known) or (
                    " (attributes: " + ", ".join(known) + ")" if known else ""
                )
                raise TreeError.at(el.loc, f"unknown attribute '{key}' of <{el.tag}>{hint}")
        return {k: v for k, v in el.attrs.items() if not k.startswith("_")}

    def _control(self, el: _XmlEl, chain: tuple[str, ...]) -> Behaviour:
        return self.control(el, [self.build(c, chain) for c in el.children])

    def control(self, el: _XmlEl, children: list[Behaviour]) -> Behaviour:
        """The composite or decorator of ``el``, over its built ``children``."""
        options = _BY_TAG[el.tag]
        x = options[0]
        spec = x.spec
        owner = f"<{el.tag}>"
        where = ArgWhere(node=el.loc)
        extra = ["success_count", "failure_count"] if spec.type == "parallel" else []
        attrs = self._attrs(el, ["name", *extra, *(p[0] for p in x.ports)])
        values: dict[str, object] = {}
        if spec.type == "parallel":
            values["policy"] = self._policy(el, attrs, len(children))
        for key, value in x.settings:
            if key != "policy":
                values[key] = value
        for attr, ours, _, from_text in x.ports:
            if attr not in attrs:
                raise TreeError.at(el.loc, f"{owner} is missing '{attr}'")
            try:
                values[ours] = from_text(attrs[attr])
            except ValueError:
                raise TreeError.at(
                    el.loc, f"'{attr}' of {owner} must be an integer, got {attrs[attr]!r}"
                ) from None
        values = validate_arg_values(owner, spec.value_args, values, where)
        name = attrs.get("name") or spec.type
        values.pop("name", None)
        assert spec.build is not None
        if spec.kind == "decorator":
            if len(children) != 1:
                raise TreeError.at(
                    el.loc, f"{owner} takes exactly one child, found {len(children)}"
                )
            b = spec.build(name=name, child=children[0], **values)
        else:
            if not children:
                raise TreeError.at(el.loc, f"{owner} needs at least one child")
            b = spec.build(name=name, children=children, **values)
        b.bt_type = spec.type  # type: ignore[attr-defined]
        return b

    def _policy(self, el: _XmlEl, attrs: dict[str, str], n: int) -> str:
        counts = []
        for key, default in (("success_count", "-1"), ("failure_count", "1")):
            text = attrs.get(key, default)
            try:
                count = int(text)
            except ValueError:
                raise TreeError.at(
                    el.loc, f"'{key}' of <Parallel> must be an integer, got {text!r}"
                ) from None
            counts.append(n if count < 0 else count)
        success, failure = counts
        if failure != 1:
            raise TreeError.at(
                el.loc,
                f"'failure_count' of <Parallel> must be 1 (py_trees' Parallel fails as soon "
                f"as a child fails), got {attrs.get('failure_count')!r}",
            )
        if success == 1 and attrs.get("success_count", "-1") != "-1":
            return "one"  # (a lone child's 1 is 'one', as exported)
        if success == n:
            return "all"
        raise TreeError.at(
            el.loc,
            f"'success_count' of <Parallel> must be 1 or -1 (all {n} children), "
            f"got {attrs.get('success_count')!r}",
        )

    def _subtree(self, el: _XmlEl, chain: tuple[str, ...]) -> Behaviour:
        for key in el.attrs:
            if key not in ("ID", "name") and not key.startswith("_"):
                if did_you_mean(key, ["ID", "name"]):
                    break  # a typo: _attrs says so
                raise TreeError.at(
                    el.loc,
                    f"'{key}' of <SubTree>: port remapping is not supported (a subtree's "
                    "params are resolved when the tree is written, and leaves read no ports)",
                )
        attrs = self._attrs(el, ["ID", "name"])
        tree_id = attrs.get("ID")
        if not tree_id:
            raise TreeError.at(el.loc, "<SubTree> needs an 'ID'")
        if tree_id not in self.trees:
            hint = did_you_mean(tree_id, self.trees)
            raise TreeError.at(el.loc, f"no <BehaviorTree ID='{tree_id}'> in this file{hint}")
        if tree_id in chain:
            raise TreeError.at(el.loc, "subtree cycle: " + " -> ".join([*chain, tree_id]))
        root = self.build(self.tree_root(self.trees[tree_id]), (*chain, tree_id))
        name = attrs.get("name") or tree_id
        root.name = name
        root.qualified_name = f"{type(root).__qualname__}/{name}"
        root.bt_subtree = tree_id  # type: ignore[attr-defined]
        return root

    def leaf(self, cls: type[Leaf], el: _XmlEl) -> Behaviour:
        declared = {a.name: a for a in cls.ARGS}
        attrs = self._attrs(el, ["name", *declared])
        name = attrs.pop("name", None)
        where = ArgWhere(node=el.loc, keys={k: el.loc for k in attrs})
        raw = {k: _text_value(declared[k].type, v, el.loc) for k, v in attrs.items()}
        validate_args(cls, raw, where)
        try:
            return cls(name=name or None, **raw)
        except TreeError as exc:
            raise TreeError.at(el.loc, exc.message) from None
        except Exception as exc:  # a user leaf's own __init__: one line, as from YAML
            message = f"leaf '{cls.leaf_name}' could not be built: {type(exc).__name__}: {exc}"
            raise TreeError.at(el.loc, message) from exc


def load_btcpp_xml(path: str | Path, overrides: dict[str, object] | None = None) -> LoadedTree:
    """Build the tree of a BehaviorTree.CPP v4 XML file (as exported here).

    Raises :class:`TreeError` (``FILE:LINE:COL: error: ...``) for any mistake.
    """
    path = Path(path)
    file = str(path)
    if overrides:
        raise TreeError(f"--set: {file} is XML, which has no params to set")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise TreeError(f"cannot read tree file: {exc.strerror or exc}", file) from None
    top, description = _parse(raw, file)
    if top.tag != "root":
        raise TreeError.at(top.loc, f"the top element must be <root>, got <{top.tag}>")
    if top.attrs.get("BTCPP_format") != "4":
        got = top.attrs.get("BTCPP_format")
        raise TreeError.at(
            top.loc,
            f'only BTCPP_format="4" is supported, got {got!r}'
            if got
            else '<root> needs BTCPP_format="4"',
        )
    trees: dict[str, _XmlEl] = {}
    for child in top.children:
        if child.tag == "TreeNodesModel":
            continue
        if child.tag != "BehaviorTree":
            hint = did_you_mean(child.tag, ["BehaviorTree", "TreeNodesModel"])
            raise TreeError.at(child.loc, f"unexpected <{child.tag}> in <root>{hint}")
        tree_id = child.attrs.get("ID")
        if not tree_id:
            raise TreeError.at(child.loc, "<BehaviorTree> needs an 'ID'")
        if tree_id in trees:
            raise TreeError.at(child.loc, f"a second <BehaviorTree ID='{tree_id}'>")
        trees[tree_id] = child
    if not trees:
        raise TreeError.at(top.loc, "<root> has no <BehaviorTree>")
    main = top.attrs.get("main_tree_to_execute")
    if main is None:
        if len(trees) > 1:
            raise TreeError.at(top.loc, "several <BehaviorTree>s: name one in main_tree_to_execute")
        main = next(iter(trees))
    if main not in trees:
        hint = did_you_mean(main, trees)
        raise TreeError.at(top.loc, f"main_tree_to_execute '{main}' is not a <BehaviorTree>{hint}")
    imports = top.attrs.get(IMPORTS_ATTR, "").split()
    if imports:
        load_leaf_modules(imports, [top.loc] * len(imports), search_dir=path.parent)
    builder = _XmlBuilder(file, trees, path.parent)
    root = builder.build(builder.tree_root(trees[main]), (main,))
    return LoadedTree(
        name=main, description=description, params={}, root=root, path=path, imports=imports
    )


# ---------------------------------------------------------------------------------------
# py_trees' own XML parser

# BT.CPP tags that py_trees' parser (py_trees.parsers.behaviour_tree_xml) already builds as
# we do: Sequence / Fallback default to memory, decorators by their class names.
_PY_TREES_BUILDS_ALIKE = frozenset(
    {"Sequence", "Fallback", "Inverter", "SuccessIsRunning", "FailureIsRunning", "RunningIsFailure"}
)
_PARSED = Location("<py_trees XML parser>")
_ADAPTERS: dict[tuple[str, object], type] = {}


def _no_ports(*args: object, **kwargs: object) -> None:
    """``setup_ports`` of a behaviour built for py_trees' parser: our nodes have no ports
    (their arguments are constants, given to the constructor)."""


def _adapter(tag: str, target: object) -> type:
    """A py_trees ``PortsMixin`` class for ``tag`` whose construction returns our own node
    (a leaf of class ``target``, or the composite/decorator of ``tag``), so the tree that
    py_trees' parser builds is made of the same classes as ours."""
    from py_trees.ports import PortsMixin

    key = (tag, target)
    if key in _ADAPTERS:
        return _ADAPTERS[key]
    if isinstance(target, type):
        base: type = Behaviour
    elif NODE_TYPES[_BY_TAG[tag][0].type].kind == "decorator":
        base = py_trees.decorators.Decorator
    else:
        base = py_trees.composites.Composite

    def __new__(  # noqa: N807
        cls: type,
        name: str,
        behaviour_class_name: str | None = None,
        child: Behaviour | None = None,
        children: list[Behaviour] | None = None,
        **attrs: str,
    ) -> Behaviour:
        el = _XmlEl(tag, {"name": name, **attrs}, _PARSED)
        builder = _XmlBuilder(_PARSED.file or "", {})
        if isinstance(target, type):
            b = builder.leaf(target, el)
            b.bt_type = tag  # type: ignore[attr-defined]
        else:
            b = builder.control(el, [child] if child is not None else list(children or []))
        b.setup_ports = _no_ports  # type: ignore[attr-defined]
        return b

    body = {
        "__new__": __new__,
        "INPUT_PORTS": {},
        "OUTPUT_PORTS": {},
        "__doc__": f"<{tag}> for py_trees' XML parser (builds bt_search's own node).",
    }
    cls = type(PortsMixin)(f"BtcppXml_{tag}", (PortsMixin, base), body, register=False)
    _ADAPTERS[key] = cls
    return cls


def register_py_trees_nodes() -> None:
    """Register, in py_trees' global ports registry, every leaf now known (the standard
    leaves, the entry points and those already imported) and the BT.CPP nodes py_trees'
    parser does not build as we do (``ReactiveSequence``, ``Parallel`` with counts,
    ``RetryUntilSuccessful`` ...), so that
    ``py_trees.parsers.behaviour_tree_xml.parse_behaviour_tree_xml(file)`` with its
    default ``"auto"`` registry builds our exports out of our own classes. Call it again
    after importing more leaf modules.
    """
    from py_trees.ports import get_ports_registry, register_ports_class

    known = get_ports_registry()
    for tag in _BY_TAG:
        if tag not in _PY_TREES_BUILDS_ALIKE:
            cls = _adapter(tag, None)
            if known.get(tag) is not cls:
                register_ports_class(tag, cls)
    for name, leaf_cls in registry().items():
        cls = _adapter(name, leaf_cls)
        if known.get(name) is not cls:
            register_ports_class(name, cls)
