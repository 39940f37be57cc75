"""Every exported tree in BehaviorTree.CPP itself (the ``behaviortreepy`` bindings of
BT.CPP v4), ticked against our py_trees tree with the same scripted leaf outcomes.

The bindings cannot declare ports, so the leaves' attributes are stripped (their ``name``
stays) and each ``TreeNodesModel`` entry is registered as a node of its kind: an
``Action`` as a stateful action (it may return RUNNING), a ``Condition`` as a condition,
a ``Decorator`` (our custom ones) with the status change the language defines for it.
What this shows and what it cannot: docs/language.md, "BehaviorTree.CPP XML".
"""

from __future__ import annotations

import random
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path

import behaviortreepy as btcpp
import leaves_for_tests  # noqa: F401  (registers the dummy_* leaves)
import py_trees
import pytest
import yaml

from bt_search.language.btcpp import export_btcpp_xml
from bt_search.language.leaf import Leaf
from bt_search.language.loader import load_tree, load_tree_text

ROOT = Path(__file__).resolve().parent.parent
TREE_FILES = sorted((ROOT / "trees").rglob("*.yaml"))  # every file under trees/
TEST_TREES = Path(__file__).parent / "trees"
S = py_trees.common.Status
C = btcpp.NodeStatus
TO_BTCPP = {S.SUCCESS: C.SUCCESS, S.FAILURE: C.FAILURE, S.RUNNING: C.RUNNING}
FROM_BTCPP = {v: k for k, v in TO_BTCPP.items()}
# the language's custom decorators (docs/language.md, "Decorators"): the status they change
CUSTOM_DECORATORS = {
    "SuccessIsRunning": {S.SUCCESS: S.RUNNING},
    "FailureIsRunning": {S.FAILURE: S.RUNNING},
    "RunningIsFailure": {S.RUNNING: S.FAILURE},
}
SCRIPTS = 12  # scripted outcome sets per tree
TICKS = 3

Key = tuple[str, str]  # (leaf type, display name)
Outcome = Callable[[str, Key, int], S]


def for_btcpp(text: str) -> tuple[str, dict[str, str]]:
    """The exported XML with every leaf's attributes but its name stripped, and the
    model: node ID -> Action / Condition / Decorator."""
    root = ET.fromstring(text)
    model = {el.attrib["ID"]: el.tag for el in root.find("TreeNodesModel")}
    for bt in root.findall("BehaviorTree"):
        for el in bt.iter():
            if model.get(el.tag) in ("Action", "Condition"):
                name = el.attrib.get("name")
                el.attrib.clear()
                if name is not None:
                    el.attrib["name"] = name
    return ET.tostring(root, encoding="unicode"), model


def scripted(seed: int) -> Outcome:
    """Each leaf's status at each tick, drawn from ``seed`` (a condition never RUNNING)."""
    rng = random.Random(seed)
    table: dict[tuple[Key, int], S] = {}

    def outcome(kind: str, key: Key, tick: int) -> S:
        if (key, tick) not in table:
            options = [S.SUCCESS, S.FAILURE] + ([S.RUNNING] if kind == "Action" else [])
            table[key, tick] = rng.choice(options)
        return table[key, tick]

    return outcome


def _decorator(change: dict[S, S]) -> Callable:
    """A BT.CPP simple decorator's tick function: the child's status, changed."""

    def tick(status, node):
        ours = FROM_BTCPP[status]
        return TO_BTCPP[change.get(ours, ours)]

    return tick


def tick_btcpp(text: str, model: dict[str, str], outcome: Outcome, ticks: int):
    """Build ``text`` in BT.CPP, tick it; the root's statuses and the leaves ticked."""
    factory = btcpp.BehaviorTreeFactory()
    log: list[tuple[int, Key]] = []
    now = [0]
    for tag, kind in model.items():

        def leaf(node, tag=tag, kind=kind):
            key = (tag, node.name())
            log.append((now[0], key))
            return TO_BTCPP[outcome(kind, key, now[0])]

        if kind == "Action":
            factory.register_simple_stateful_action(tag, leaf, leaf)
        elif kind == "Condition":
            factory.register_simple_condition(tag, leaf)
        else:
            assert kind == "Decorator" and tag in CUSTOM_DECORATORS, (kind, tag)
            factory.register_simple_decorator(tag, _decorator(CUSTOM_DECORATORS[tag]))
    tree = factory.create_tree_from_text(text)
    statuses = []
    for t in range(ticks):
        now[0] = t
        statuses.append(FROM_BTCPP[tree.tick_once()])
    tree.halt_tree()
    return statuses, log


def tick_ours(tree_file: Path, model: dict[str, str], outcome: Outcome, ticks: int):
    """Our py_trees tree of ``tree_file`` with every leaf's update scripted the same way."""
    root = load_tree(tree_file).root
    log: list[tuple[int, Key]] = []
    now = [0]
    for b in root.iterate():
        if isinstance(b, Leaf):
            key, kind = (b.leaf_name, b.name), model[b.leaf_name]

            def update(key=key, kind=kind):
                log.append((now[0], key))
                return outcome(kind, key, now[0])

            b.update = update
            b.initialise = lambda: None
            b.terminate = lambda new_status: None
    statuses = []
    for t in range(ticks):
        now[0] = t
        root.tick_once()
        statuses.append(root.status)
    root.stop(S.INVALID)
    return statuses, log


def exported(tree_file: Path) -> tuple[str, dict[str, str]]:
    return for_btcpp(export_btcpp_xml(load_tree(tree_file)))


@pytest.mark.parametrize("tree_file", TREE_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_btcpp_builds_every_tree_and_ticks_it_as_we_do(tree_file: Path) -> None:
    text, model = exported(tree_file)
    ticked_once = tick_btcpp(text, model, scripted(0), 1)
    assert ticked_once[1], "BT.CPP ticked no leaf"
    for seed in range(SCRIPTS):
        theirs = tick_btcpp(text, model, scripted(seed), TICKS)
        ours = tick_ours(tree_file, model, scripted(seed), TICKS)
        assert theirs == ours, f"script {seed}"


def _one_tree_per_node(tmp_path: Path) -> list[tuple[str, Path]]:
    """tests/trees/all_nodes.yaml cut into one tree per child of its root."""
    tree = yaml.safe_load((TEST_TREES / "all_nodes.yaml").read_text())
    out = []
    for i, child in enumerate(tree["root"]["selector"]["children"]):
        kind = child if isinstance(child, str) else next(iter(child))
        path = tmp_path / f"node_{i:02d}.yaml"
        path.write_text(yaml.safe_dump({"name": f"n{i}", "params": tree["params"], "root": child}))
        out.append((f"{i}:{kind}", path))
    return out


def test_every_node_kind_builds_in_btcpp_and_where_it_ticks_otherwise(tmp_path: Path) -> None:
    # every element and port the writer produces is BT.CPP's own (it refuses others)
    text, model = exported(TEST_TREES / "all_nodes.yaml")
    assert tick_btcpp(text, model, scripted(0), 1)[1]
    text, model = exported(TEST_TREES / "subtree_main.yaml")
    assert [k for _, k in tick_btcpp(text, model, scripted(0), 1)[1]]
    # the three known differences (docs/language.md): BT.CPP's Parallel stops ticking its
    # children at the first failure, RetryUntilSuccessful and Repeat tick their child
    # again within the same tick
    differ = []
    for label, path in _one_tree_per_node(tmp_path):
        text, model = exported(path)
        runs = [
            (
                tick_btcpp(text, model, scripted(s), TICKS),
                tick_ours(path, model, scripted(s), TICKS),
            )
            for s in range(SCRIPTS)
        ]
        if any(theirs != ours for theirs, ours in runs):
            differ.append(label)
    assert differ == ["4:parallel", "14:retry", "15:repeat"]


def test_retry_in_btcpp_retries_within_the_tick() -> None:
    """The difference, spelled out: retry times 3 over a child that always fails."""
    tree = load_tree_text("name: r\nroot: {retry: {times: 3, child: dummy_status}}\n")
    text, model = for_btcpp(export_btcpp_xml(tree))
    statuses, log = tick_btcpp(text, model, lambda kind, key, tick: S.FAILURE, 1)
    assert statuses == [S.FAILURE] and len(log) == 3  # BT.CPP: three tries in one tick
    for b in tree.root.iterate():
        if isinstance(b, Leaf):
            b.update = lambda: S.FAILURE
    tree.root.tick_once()
    assert tree.root.status == S.RUNNING  # py_trees: one try a tick
