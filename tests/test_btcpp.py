"""BehaviorTree.CPP v4 XML: export, the reverse loader, its errors and the node model."""

from __future__ import annotations

import re
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import leaves_for_tests  # noqa: F401  (registers the dummy_* leaves)
import py_trees
import pytest
from py_trees.parsers.behaviour_tree_xml import parse_behaviour_tree_xml

from bt_search.cli import main
from bt_search.errors import TreeError
from bt_search.language.btcpp import (
    XML_NODES,
    export_btcpp_xml,
    load_btcpp_xml,
    register_py_trees_nodes,
)
from bt_search.language.leaf import Leaf
from bt_search.language.loader import load_tree
from bt_search.language.nodes import spec_of
from bt_search.language.registry import registry

ROOT = Path(__file__).parent.parent
TEST_TREES = Path(__file__).parent / "trees"
TREES = sorted((ROOT / "trees").glob("*.yaml")) + [
    TEST_TREES / name
    for name in (
        "all_nodes.yaml",
        "subtree_main.yaml",
        "params.yaml",
        "push_then_grasp.yaml",
        "die_mid_episode.yaml",
    )
]
Behaviour = py_trees.behaviour.Behaviour


@pytest.fixture(autouse=True)
def clear_blackboard():
    yield
    py_trees.blackboard.Blackboard.clear()


def shape(b: Behaviour) -> tuple:
    """What makes two trees the same: class, name, node type, settings or leaf arguments,
    subtree, children, recursively."""
    spec = spec_of(b)
    if spec is not None:
        values: object = sorted(spec.settings(b))
    else:
        assert isinstance(b, Leaf), b
        values = sorted((k, repr(v)) for k, v in b.args.items())
    return (
        type(b).__name__,
        b.name,
        getattr(b, "bt_type", None),
        values,
        getattr(b, "bt_subtree", None) is not None,
        [shape(c) for c in b.children],
    )


def export_to(tmp_path: Path, tree_file: Path) -> tuple[Path, str]:
    text = export_btcpp_xml(load_tree(tree_file))
    out = tmp_path / (tree_file.stem + ".xml")
    out.write_text(text)
    return out, text


@pytest.mark.parametrize("tree_file", TREES, ids=lambda p: p.name)
def test_round_trip_builds_the_same_tree(tmp_path: Path, tree_file: Path) -> None:
    original = load_tree(tree_file)
    xml_file, text = export_to(tmp_path, tree_file)
    back = load_btcpp_xml(xml_file)
    assert shape(back.root) == shape(original.root)
    assert (back.name, back.description, back.imports) == (
        original.name,
        " ".join(original.description.split()),
        original.imports,
    )
    assert load_tree(xml_file).name == original.name  # load_tree dispatches on .xml
    # deterministic, and a fixed point: exporting the XML-loaded tree gives the same text
    assert export_btcpp_xml(load_tree(tree_file)) == text
    assert export_btcpp_xml(back) == text


@pytest.mark.parametrize("tree_file", TREES, ids=lambda p: p.name)
def test_model_declares_every_port_of_every_leaf_used(tmp_path: Path, tree_file: Path) -> None:
    _, text = export_to(tmp_path, tree_file)
    root = ET.fromstring(text)
    assert root.tag == "root" and root.attrib["BTCPP_format"] == "4"
    model = {el.attrib["ID"]: el for el in root.find("TreeNodesModel")}
    used = {el.tag for bt in root.findall("BehaviorTree") for el in bt.iter()}
    leaves = registry()
    for tag in used & set(leaves):
        cls = leaves[tag]
        el = model[tag]
        assert el.tag == ("Action" if cls.WRITES else "Condition")
        ports = {p.attrib["name"]: p for p in el.findall("input_port")}
        assert list(ports) == [a.name for a in cls.ARGS]
        for arg in cls.ARGS:
            assert (ports[arg.name].text or "") == arg.doc
    custom = {x.tag for x in XML_NODES if x.custom}
    for tag in used & custom:
        assert model[tag].tag == "Decorator"
    assert set(model) == (used & set(leaves)) | (used & custom)


def test_the_xml_of_singulate_first() -> None:
    text = export_btcpp_xml(load_tree(ROOT / "trees" / "singulate_first.yaml"))
    assert '<root BTCPP_format="4" main_tree_to_execute="singulate_first">' in text
    # memory: true is BT.CPP v4's Sequence; without memory, ReactiveFallback / ReactiveSequence
    assert '<Sequence name="timestep">' in text
    assert '<ReactiveFallback name="choose">' in text
    assert '<ReactiveSequence name="singulate target">' in text
    assert "<SuccessIsRunning>" in text and '<Decorator ID="SuccessIsRunning"/>' in text
    assert (
        '<plan_grasp name="grasp target" threshold="0.15" objects="target" avoid_failed="true"/>'
        in text
    )
    assert '<input_port name="policies" type="list[str]" default="[suction, parallel_jaw]">' in text


def test_decorators_and_parallel_policies() -> None:
    text = export_btcpp_xml(load_tree(TEST_TREES / "all_nodes.yaml"))
    for fragment in (
        '<RetryUntilSuccessful num_attempts="3">',
        '<Repeat name="twice" num_cycles="2">',
        '<Timeout msec="2000">',
        '<ForceSuccess name="forgive">',
        "<ForceFailure>",
        '<Parallel success_count="-1" failure_count="1">',
        '<Parallel name="any" success_count="1" failure_count="1">',
    ):
        assert fragment in text


def test_subtrees_become_behavior_trees(tmp_path: Path) -> None:
    xml_file, text = export_to(tmp_path, TEST_TREES / "subtree_main.yaml")
    root = ET.fromstring(text)
    ids = [bt.attrib["ID"] for bt in root.findall("BehaviorTree")]
    # the same file with other params is another BehaviorTree; the same one is shared
    assert ids == ["subtree_main", "leaf_only", "part", "part_2"]
    assert '<SubTree ID="part_2" name="second copy"/>' in text
    assert '<dummy_reader expect="5"/>' in text


def test_list_and_dict_values_are_yaml_flow_text(tmp_path: Path) -> None:
    tree = tmp_path / "config.yaml"
    tree.write_text(
        "name: config\nroot:\n  dummy_config: {count: 2, weights: [0.5, 2], "
        "extra: {a: 1, b: [x, y]}, label: '3', enabled: true, limit: 7}\n"
    )
    xml_file, text = export_to(tmp_path, tree)
    assert 'weights="[0.5, 2.0]"' in text and 'extra="{a: 1, b: [x, y]}"' in text
    assert 'label="3"' in text  # a str argument stays a string
    back = load_btcpp_xml(xml_file)
    assert back.root.args == load_tree(tree).root.args


# ---------------------------------------------------------------------------------------
# Errors


def write(tmp_path: Path, body: str, name: str = "bad.xml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(body).lstrip())
    return path


def error_of(path: Path) -> str:
    with pytest.raises(TreeError) as info:
        load_btcpp_xml(path)
    return str(info.value)


def test_malformed_xml_names_line_and_column(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        """
        <root BTCPP_format="4">
          <BehaviorTree ID="t">
            <Sequence>
              <dummy_status/>
            </Fallback>
          </BehaviorTree>
        </root>
        """,
    )
    assert error_of(path) == f"{path}:5:7: error: malformed XML: mismatched tag"


def test_unknown_node_has_did_you_mean(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        """
        <root BTCPP_format="4" main_tree_to_execute="t">
          <BehaviorTree ID="t">
            <ReactiveSequence>
              <dummy_status/>
              <dumy_writer value="3"/>
            </ReactiveSequence>
          </BehaviorTree>
        </root>
        """,
    )
    assert error_of(path) == (
        f"{path}:5:7: error: unknown node type 'dumy_writer' (did you mean 'dummy_writer'?)"
    )
    path.write_text(path.read_text().replace("ReactiveSequence", "ReactiveSequense"))
    assert "(did you mean 'ReactiveSequence'?)" in error_of(path)


def test_bad_port_values_name_the_element(tmp_path: Path) -> None:
    body = """
        <root BTCPP_format="4">
          <BehaviorTree ID="t">
            <Sequence>
              {leaf}
            </Sequence>
          </BehaviorTree>
        </root>
        """
    cases = {
        '<dummy_writer value="three"/>': (
            "argument 'value' of leaf 'dummy_writer' must be an integer, got string 'three'"
        ),
        '<dummy_status status="maybe"/>': "'status'",
        '<dummy_writer valu="3"/>': (
            "unknown attribute 'valu' of <dummy_writer> (did you mean 'value'?)"
        ),
        '<Timeout msec="soon"><dummy_status/></Timeout>': "'msec' of <Timeout> must be an integer",
        "<Inverter><dummy_status/><dummy_status/></Inverter>": "<Inverter> takes exactly one child",
        '<Parallel success_count="2" failure_count="1"><dummy_status/><dummy_status/>'
        "<dummy_status/></Parallel>": "'success_count' of <Parallel> must be 1 or -1",
        '<SubTree ID="nowhere"/>': "no <BehaviorTree ID='nowhere'>",
    }
    for leaf, message in cases.items():
        path = write(tmp_path, body.replace("{leaf}", leaf))
        text = error_of(path)
        assert text.startswith(f"{path}:4:7: error: "), text
        assert message in text, text


def test_top_level_errors(tmp_path: Path) -> None:
    path = write(tmp_path, '<root BTCPP_format="3"><BehaviorTree ID="t"/></root>')
    assert error_of(path) == f"{path}:1:1: error: only BTCPP_format=\"4\" is supported, got '3'"
    path = write(tmp_path, '<root BTCPP_format="4" main_tree_to_execute="x"></root>')
    assert "has no <BehaviorTree>" in error_of(path)
    path = write(
        tmp_path,
        '<root BTCPP_format="4">\n  <BehaviourTree ID="t"><dummy_status/></BehaviourTree>\n</root>',
    )
    assert error_of(path) == (
        f"{path}:2:3: error: unexpected <BehaviourTree> in <root> (did you mean 'BehaviorTree'?)"
    )
    cycle = write(
        tmp_path,
        """
        <root BTCPP_format="4" main_tree_to_execute="a">
          <BehaviorTree ID="a"><SubTree ID="b"/></BehaviorTree>
          <BehaviorTree ID="b"><SubTree ID="a"/></BehaviorTree>
        </root>
        """,
    )
    assert "subtree cycle: a -> b -> a" in error_of(cycle)


# ---------------------------------------------------------------------------------------
# Command line


def test_cli_export_validate_and_render(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "random.xml"
    tree = str(ROOT / "trees" / "random.yaml")
    assert main(["export", tree, "--format", "btcpp-xml", "-o", str(out)]) == 0
    assert main(["export", tree]) == 0
    printed = capsys.readouterr().out
    assert printed.split("\n", 1)[1] == out.read_text()
    assert main(["validate", str(out)]) == 0
    assert f"{out}: ok (random)" in capsys.readouterr().out
    assert main(["render", str(out)]) == 0
    assert "target_extracted" in capsys.readouterr().out
    bad = write(tmp_path, "<root>", "broken.xml")
    assert main(["validate", str(bad)]) == 2
    assert capsys.readouterr().err.startswith(f"{bad}:1:7: error: malformed XML")
    assert main(["render", str(out), "--set", "t=1"]) == 2
    assert "has no params" in capsys.readouterr().err


def test_the_example_in_docs_is_real_output() -> None:
    doc = (ROOT / "docs" / "language.md").read_text()
    example = doc.split("Real output of `bt-search export trees/largest_first.yaml`:", 1)[1]
    example = example.split("```xml\n", 1)[1].split("```", 1)[0]
    assert example == export_btcpp_xml(load_tree(ROOT / "trees" / "largest_first.yaml"))


# ---------------------------------------------------------------------------------------
# py_trees' own XML parser, as the independent check

UUID = r"_[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}"


def assert_same_as_parsed(ours: Behaviour, parsed: Behaviour, prefix: str = "") -> None:
    """py_trees' parser names nodes itself: an unnamed node TAG_<uuid4>, a named one with
    its named ancestors' names in front (``timestep.grasp target``); else the same tree."""
    assert type(parsed) is type(ours), (parsed.name, ours.name)
    spec = spec_of(ours)
    if spec is not None:
        assert sorted(spec.settings(parsed)) == sorted(spec.settings(ours)), ours.name
    else:
        assert parsed.args == ours.args and parsed.given_args == ours.given_args
    if ours.name != getattr(ours, "bt_type", None):
        assert parsed.name == prefix + ours.name
        prefix = prefix + ours.name + "."
    else:
        assert re.fullmatch(re.escape(prefix) + r"\w+" + UUID, parsed.name), parsed.name
    assert len(parsed.children) == len(ours.children)
    for mine, theirs in zip(ours.children, parsed.children, strict=True):
        assert_same_as_parsed(mine, theirs, prefix)


@pytest.mark.parametrize("tree_file", sorted((ROOT / "trees").glob("*.yaml")), ids=lambda p: p.name)
def test_py_trees_own_parser_builds_the_same_tree(tmp_path: Path, tree_file: Path) -> None:
    register_py_trees_nodes()
    xml_file, _ = export_to(tmp_path, tree_file)
    parsed = parse_behaviour_tree_xml(str(xml_file))  # node_registry "auto"
    assert_same_as_parsed(load_tree(tree_file).root, parsed)


def test_xml_trees_run_the_same_episode(tmp_path: Path, backend, planner) -> None:
    """singulate_first from XML, through our reader and through py_trees' parser, does what
    the YAML tree does on generate_heap(5, seed=2) (tests/test_episodes.py)."""
    from bt_search.language.loaded import LoadedTree
    from bt_search.run.episode import run_episode

    register_py_trees_nodes()
    xml_file, _ = export_to(tmp_path, ROOT / "trees" / "singulate_first.yaml")
    ours = load_tree(xml_file)
    parsed = LoadedTree(
        "singulate_first", "", {}, parse_behaviour_tree_xml(str(xml_file)), xml_file
    )
    for tree in (ours, parsed):
        heap = backend.generate_heap(5, seed=2)
        r = run_episode(tree, backend, heap, seed=2, planner=planner)
        assert r.success
        assert [(s.primitive, s.object) for s in r.steps] == [("suction", 2), ("parallel_jaw", 1)]
