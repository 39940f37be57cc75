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
from bt_search.language.args import Arg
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
SHIPPED = sorted((ROOT / "trees").glob("*.yaml")) + sorted(
    (ROOT / "trees" / "beyond").glob("*.yaml")
)
TREES = SHIPPED + [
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


def test_a_subtree_included_twice_alike_is_one_behavior_tree(tmp_path: Path) -> None:
    tree = tmp_path / "twice.yaml"
    tree.write_text(
        "name: twice\nroot:\n  sequence:\n"
        f"    - subtree: {{file: {TEST_TREES}/sub/part.yaml}}\n"
        f"    - subtree: {{file: {TEST_TREES}/sub/part.yaml, name: again}}\n"
    )
    xml_file, text = export_to(tmp_path, tree)
    root = ET.fromstring(text)
    ids = [bt.attrib["ID"] for bt in root.findall("BehaviorTree")]
    assert ids == ["twice", "leaf_only", "part"]  # one 'part' for both includes
    assert '<SubTree ID="part" name="part"/>' in text
    assert '<SubTree ID="part" name="again"/>' in text
    part = next(bt for bt in root.findall("BehaviorTree") if bt.attrib["ID"] == "part")
    assert "name" not in part[0].attrib  # the including node's name is the SubTree's
    back = load_btcpp_xml(xml_file)
    assert [c.name for c in back.root.children] == ["part", "again"]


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
        f"{path}:5:7: error: unknown node type 'dumy_writer' (did you mean 'dummy_writer'?); "
        "a leaf of your own needs its module in the bt_search_imports attribute of <root>"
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


@pytest.mark.parametrize(
    "tree_file",
    [*SHIPPED, TEST_TREES / "all_nodes.yaml"],
    ids=lambda p: p.name,
)
def test_py_trees_own_parser_builds_the_same_tree(tmp_path: Path, tree_file: Path) -> None:
    register_py_trees_nodes()
    xml_file, _ = export_to(tmp_path, tree_file)
    parsed = parse_behaviour_tree_xml(str(xml_file))  # node_registry "auto"
    assert_same_as_parsed(load_tree(tree_file).root, parsed)


def test_xml_trees_run_the_same_episode(tmp_path: Path, convex_backend, planner) -> None:
    """singulate_first from XML, through our reader and through py_trees' parser, does what
    the YAML tree does on the convex set's generate_heap(5, seed=2) (tests/test_episodes.py)."""
    backend = convex_backend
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


# ---------------------------------------------------------------------------------------
# What the reader refuses, and why (issue 19, section 5)

IN_A_SEQUENCE = """
    <root BTCPP_format="4">
      <BehaviorTree ID="t">
        <Sequence>
          {leaf}
        </Sequence>
      </BehaviorTree>
    </root>
    """


@pytest.mark.parametrize(
    ("leaf", "message"),
    [
        (
            '<dummy_writer value="{limit}"/>',
            "'value' of <dummy_writer> is '{limit}', a blackboard remapping, which is not "
            "supported: leaves here take constant arguments and exchange data through their "
            "documented blackboard keys; write the value itself",
        ),
        (
            '<dummy_config count="1" label="{=}"/>',
            "'label' of <dummy_config> is '{=}', a blackboard",
        ),
        ('<dummy_config count="{@n}"/>', "'count' of <dummy_config> is '{@n}', a blackboard"),
        (
            '<RetryUntilSuccessful num_attempts="{n}"><dummy_status/></RetryUntilSuccessful>',
            "'num_attempts' of <RetryUntilSuccessful> is '{n}', a blackboard remapping",
        ),
        (
            "<SequenceWithMemory><dummy_status/></SequenceWithMemory>",
            "<SequenceWithMemory> (BehaviorTree.CPP) is not supported: it keeps its place after "
            "a FAILURE too, and py_trees' sequence with memory starts again from the first "
            "child; that sequence is <Sequence>",
        ),
        ("<ParallelAll><dummy_status/></ParallelAll>", "<ParallelAll> (BehaviorTree.CPP) is not"),
        ("<Switch3/>", "<Switch3> (BehaviorTree.CPP) is not supported: it switches on a"),
        ("<LoopInt/>", "<LoopInt> (BehaviorTree.CPP) is not supported: it loops over"),
        (
            "<KeepRunningUntilFailure><dummy_status/></KeepRunningUntilFailure>",
            "write <SuccessIsRunning>",
        ),
        ('<Script code="x:=1"/>', "<Script> (BehaviorTree.CPP) is not supported: it runs BT.CPP's"),
        (
            '<dummy_status _skipIf="x == 1"/>',
            "'_skipIf' of <dummy_status> is a BT.CPP pre- or post-condition, which is not "
            "supported: it is BT.CPP's scripting language, which py_trees does not have",
        ),
        ('<Inverter _onSuccess="y:=2"><dummy_status/></Inverter>', "'_onSuccess' of <Inverter>"),
        (
            '<SubTree ID="t" target="{goal}"/>',
            "'target' of <SubTree>: port remapping is not supported",
        ),
    ],
)
def test_what_the_reader_does_not_support_says_why(tmp_path: Path, leaf: str, message: str) -> None:
    text = error_of(write(tmp_path, IN_A_SEQUENCE.replace("{leaf}", leaf)))
    assert text.startswith(f"{tmp_path}/bad.xml:4:7: error: "), text
    assert message in text, text
    assert "did you mean" not in text


def test_a_flow_mapping_is_not_a_remapping(tmp_path: Path) -> None:
    path = write(
        tmp_path, IN_A_SEQUENCE.replace("{leaf}", '<dummy_config count="1" extra="{a: 1}"/>')
    )
    assert load_btcpp_xml(path).root.children[0].args["extra"] == {"a": 1}


def test_a_leaf_of_a_module_the_xml_does_not_import(tmp_path: Path) -> None:
    (tmp_path / "xml_leaves.py").write_text(
        "import py_trees\nfrom bt_search import Leaf\n\n"
        'class X(Leaf, leaf_name="lang_xml_only_leaf"):\n'
        "    def update(self):\n        return py_trees.common.Status.SUCCESS\n"
    )
    path = write(tmp_path, IN_A_SEQUENCE.replace("{leaf}", "<lang_xml_only_leaf/>"))
    assert error_of(path).endswith(
        "unknown node type 'lang_xml_only_leaf': it is a leaf of module 'xml_leaves' "
        f"({_shown(tmp_path / 'xml_leaves.py')}), which this tree does not import: add "
        "'xml_leaves' to the bt_search_imports attribute of <root>"
    )
    path.write_text(path.read_text().replace("<root ", '<root bt_search_imports="xml_leaves" '))
    assert load_btcpp_xml(path).root.children[0].name == "lang_xml_only_leaf"


def _shown(path: Path) -> str:
    import os

    rel = os.path.relpath(path)
    return str(path.resolve()) if rel.startswith("..") else rel


# ---------------------------------------------------------------------------------------
# Every check of the reader and the writer (issue 23)


@pytest.mark.parametrize(
    ("leaf", "message"),
    [
        (
            '<dummy_writer zzz="1"/>',
            "unknown attribute 'zzz' of <dummy_writer> (attributes: name, value)",
        ),
        ('<dummy_config count="1" enabled="yes"/>', "must be true or false, got string 'yes'"),
        ('<dummy_config count="1" weights="[1, 2"/>', "cannot read '[1, 2' as YAML flow text"),
        (
            "<RetryUntilSuccessful><dummy_status/></RetryUntilSuccessful>",
            "<RetryUntilSuccessful> is missing 'num_attempts'",
        ),
        (
            '<Repeat num_cycles="0"><dummy_status/></Repeat>',
            "argument 'times' of <Repeat> must be >= 1, got 0",
        ),
        ("<ReactiveSequence/>", "<ReactiveSequence> needs at least one child"),
        (
            '<Parallel success_count="all"><dummy_status/></Parallel>',
            "'success_count' of <Parallel> must be an integer, got 'all'",
        ),
        (
            '<Parallel failure_count="2"><dummy_status/><dummy_status/></Parallel>',
            "'failure_count' of <Parallel> must be 1 (py_trees' Parallel fails as soon as a "
            "child fails), got '2'",
        ),
        ("<SubTree/>", "<SubTree> needs an 'ID'"),
        ('<SubTree Id="t"/>', "unknown attribute 'Id' of <SubTree> (did you mean 'ID'?)"),
    ],
)
def test_more_bad_elements(tmp_path: Path, leaf: str, message: str) -> None:
    text = error_of(write(tmp_path, IN_A_SEQUENCE.replace("{leaf}", leaf)))
    assert text.startswith(f"{tmp_path}/bad.xml:4:7: error: "), text
    assert message in text, text


@pytest.mark.parametrize(
    ("body", "where", "message"),
    [
        ("<tree/>", (1, 1), "the top element must be <root>, got <tree>"),
        (
            "<root><BehaviorTree ID='t'><dummy_status/></BehaviorTree></root>",
            (1, 1),
            '<root> needs BTCPP_format="4"',
        ),
        (
            '<root BTCPP_format="4">\n<BehaviorTree><dummy_status/></BehaviorTree></root>',
            (2, 1),
            "<BehaviorTree> needs an 'ID'",
        ),
        (
            '<root BTCPP_format="4">\n<BehaviorTree ID="t"><dummy_status/></BehaviorTree>\n'
            '<BehaviorTree ID="t"><dummy_status/></BehaviorTree></root>',
            (3, 1),
            "a second <BehaviorTree ID='t'>",
        ),
        (
            '<root BTCPP_format="4">\n<BehaviorTree ID="a"><dummy_status/></BehaviorTree>\n'
            '<BehaviorTree ID="b"><dummy_status/></BehaviorTree></root>',
            (1, 1),
            "several <BehaviorTree>s: name one in main_tree_to_execute",
        ),
        (
            '<root BTCPP_format="4" main_tree_to_execute="mian">\n'
            '<BehaviorTree ID="main"><dummy_status/></BehaviorTree></root>',
            (1, 1),
            "main_tree_to_execute 'mian' is not a <BehaviorTree> (did you mean 'main'?)",
        ),
        (
            '<root BTCPP_format="4">\n<BehaviorTree ID="t"/></root>',
            (2, 1),
            "<BehaviorTree ID='t'> must have exactly one child (the root node), found 0",
        ),
        (
            '<root BTCPP_format="4">\n<BehaviorTree ID="t"><dummy_status/><dummy_status/>'
            "</BehaviorTree></root>",
            (2, 1),
            "found 2",
        ),
    ],
)
def test_more_bad_files(tmp_path: Path, body: str, where: tuple[int, int], message: str) -> None:
    path = write(tmp_path, body)
    with pytest.raises(TreeError) as info:
        load_btcpp_xml(path)
    assert (info.value.line, info.value.col) == where, str(info.value)
    assert message in info.value.message, str(info.value)


def test_a_missing_xml_file(tmp_path: Path) -> None:
    path = tmp_path / "nowhere.xml"
    assert error_of(path) == f"{path}: error: cannot read tree file: No such file or directory"


def test_reader_details(tmp_path: Path) -> None:
    """BT.CPP's <Action ID=...> form, ignored '_' attributes, a lone tree without
    main_tree_to_execute, the description comment only before <root>, counts of
    <Parallel>."""
    path = write(
        tmp_path,
        """
        <!-- description: the real one -->
        <root BTCPP_format="4">
          <!-- description: not this one -->
          <BehaviorTree ID="only">
            <ReactiveSequence _uid="7">
              <Action ID="dummy_writer" value="4" name="w"/>
              <Condition ID="dummy_status" status="failure"/>
              <Parallel success_count="1"><dummy_status/></Parallel>
              <Parallel success_count="-1"><dummy_status/></Parallel>
              <Parallel success_count="2"><dummy_status/><dummy_status/></Parallel>
              <dummy_status name="{braces}"/>
            </ReactiveSequence>
          </BehaviorTree>
        </root>
        """,
    )
    tree = load_btcpp_xml(path)
    assert (tree.name, tree.description) == ("only", "the real one")
    writer, status, one, lone, both, braces = tree.root.children
    assert braces.name == "{braces}"  # a name is no port: braces are only text
    assert (writer.name, writer.args["value"], status.args["status"]) == ("w", 4, "failure")
    assert (writer.bt_type, status.bt_type) == ("dummy_writer", "dummy_status")
    policies = [type(p.policy).__name__ for p in (one, lone, both)]
    assert policies == ["SuccessOnOne", "SuccessOnAll", "SuccessOnAll"]


def test_writer_details(tmp_path: Path) -> None:
    """A description with '--' (not allowed in an XML comment), no comment without one, a
    long list on one line, two imports."""
    tree = tmp_path / "t.yaml"
    weights = ", ".join(str(i + 0.5) for i in range(40))
    tree.write_text(
        "name: t\ndescription: push -- then grasp\nimports: [crash_leaves, leaves_for_tests]\n"
        f"root: {{dummy_config: {{count: 1, weights: [{weights}]}}}}\n"
    )
    xml_file, text = export_to(tmp_path, tree)
    ET.fromstring(text)  # well-formed
    assert "<!-- description: push - - then grasp -->" in text
    assert 'bt_search_imports="crash_leaves leaves_for_tests"' in text
    line = next(x for x in text.splitlines() if "<dummy_config" in x)
    assert f'weights="[{weights}]"' in line
    back = load_btcpp_xml(xml_file)
    assert back.imports == ["crash_leaves", "leaves_for_tests"]
    assert back.root.args["weights"] == [i + 0.5 for i in range(40)]
    tree.write_text("name: t\nroot: dummy_status\n")
    assert "<!--" not in export_to(tmp_path, tree)[1]


def test_every_node_type_has_a_btcpp_element() -> None:
    from bt_search.language.nodes import NODE_TYPES

    mapped = {x.type for x in XML_NODES}
    assert mapped == set(NODE_TYPES) - {"subtree"}


class _PickyLeaf(Leaf, leaf_name="lang_picky_leaf"):
    """A user leaf whose own __init__ refuses some of its arguments."""

    ARGS = (Arg("mode", str, "ok", "ok, tree or crash"),)

    def __init__(self, name: str | None = None, **args: object) -> None:
        super().__init__(name=name, **args)
        if self.args["mode"] == "tree":
            raise TreeError("mode 'tree' needs a second leaf")
        if self.args["mode"] == "crash":
            raise ValueError("no crashing today")

    def update(self) -> py_trees.common.Status:
        return py_trees.common.Status.SUCCESS


def test_a_leaf_that_refuses_its_arguments_in_init_is_one_line(tmp_path: Path) -> None:
    for mode, message in [
        ("tree", "mode 'tree' needs a second leaf"),
        ("crash", "leaf 'lang_picky_leaf' could not be built: ValueError: no crashing today"),
    ]:
        leaf = f'<lang_picky_leaf mode="{mode}"/>'
        path = write(tmp_path, IN_A_SEQUENCE.replace("{leaf}", leaf))
        assert error_of(path) == f"{path}:4:7: error: {message}"
    path = write(tmp_path, IN_A_SEQUENCE.replace("{leaf}", "<lang_picky_leaf/>"))
    assert load_btcpp_xml(path).root.children[0].args == {"mode": "ok"}
