"""`--set SUB.K=V` for a subtree's params, and messages that point the right way: a quoted
number, a leaf whose module the tree does not import (issue 19, sections 3 and 5)."""

from __future__ import annotations

import textwrap
from collections.abc import Iterator
from pathlib import Path

import leaves_for_tests  # noqa: F401  (registers the dummy_* leaves)
import py_trees
import pytest

import bt_search.language.registry as registry_module
from bt_search.cli import main
from bt_search.errors import TreeError
from bt_search.language.loader import load_tree, load_tree_text
from bt_search.language.params import parse_overrides

TREES = Path(__file__).parent / "trees"
MAIN = TREES / "subtree_main.yaml"  # includes sub/part.yaml twice (once named 'second copy')


@pytest.fixture(autouse=True)
def isolated_registry(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Leaves a test imports are dropped after it."""
    registry_module.registry()
    monkeypatch.setattr(registry_module, "_REGISTRY", dict(registry_module._REGISTRY))
    yield
    py_trees.blackboard.Blackboard.clear()


def error_of(path: Path, items: list[str] | None = None) -> str:
    with pytest.raises(TreeError) as info:
        load_tree(path, parse_overrides(items or []))
    return str(info.value)


def by_name(root: py_trees.behaviour.Behaviour) -> dict[str, py_trees.behaviour.Behaviour]:
    return {b.name: b for b in root.iterate()}


def readers(root: py_trees.behaviour.Behaviour) -> dict[str, int]:
    """What each copy of sub/part.yaml's dummy_reader expects, by the copy's name."""
    return {c.name: c.children[0].args["expect"] for c in root.children if c.children}


def retry_times(copy: py_trees.behaviour.Behaviour) -> int:
    return copy.children[1].num_failures


# ---------------------------------------------------------------------------------------
# --set SUB.K=V


def test_set_reaches_a_subtrees_param_by_its_address() -> None:
    plain = load_tree(MAIN)
    assert readers(plain.root) == {"part": 5, "second copy": 1}
    # 'part': the included tree's name; the node named 'second copy' by its name
    tree = load_tree(MAIN, parse_overrides(["part.expect=9", "second copy.expect=7"]))
    assert readers(tree.root) == {"part": 9, "second copy": 7}
    # the command line wins over the including node's params: (expect: $outer_value)
    tree = load_tree(MAIN, parse_overrides(["outer_value=2", "part.grace=4"]))
    assert readers(tree.root) == {"part": 2, "second copy": 1}
    parts = {c.name: c for c in tree.root.children}
    assert (retry_times(parts["part"]), retry_times(parts["second copy"])) == (4, 1)
    # records name what ran: the file's params and each subtree param set from outside
    assert tree.params == {"outer_value": 2, "part.grace": 4}


def test_set_goes_deeper_through_nested_subtrees(tmp_path: Path) -> None:
    (tmp_path / "inner.yaml").write_text(
        "name: inner\nparams: {v: 1}\nroot: {dummy_writer: {value: $v, name: w}}\n"
    )
    (tmp_path / "middle.yaml").write_text("name: middle\nroot: {subtree: inner.yaml}\n")
    (tmp_path / "top.yaml").write_text(
        "name: top\nroot:\n  sequence: [subtree: middle.yaml, {subtree: {file: inner.yaml}}]\n"
    )
    tree = load_tree(tmp_path / "top.yaml", parse_overrides(["middle.inner.v=6"]))
    writers = [b.args["value"] for b in tree.root.iterate() if b.name == "w"]
    assert writers == [6, 1]  # only the copy inside 'middle'
    tree = load_tree(tmp_path / "top.yaml", parse_overrides(["inner.v=3"]))
    assert [b.args["value"] for b in tree.root.iterate() if b.name == "w"] == [1, 3]
    # two unnamed includes of one file: one address, both set
    (tmp_path / "twice.yaml").write_text(
        "name: twice\nroot:\n  sequence: [subtree: inner.yaml, subtree: inner.yaml]\n"
    )
    tree = load_tree(tmp_path / "twice.yaml", parse_overrides(["inner.v=8"]))
    assert [b.args["value"] for b in tree.root.iterate() if b.name == "w"] == [8, 8]


def test_set_a_subtree_param_from_yaml_text_too() -> None:
    text = "name: t\nroot: {subtree: {file: sub/part.yaml}}\n"
    tree = load_tree_text(text, base_dir=TREES, overrides={"part.expect": 4})
    assert tree.root.children[0].args["expect"] == 4


@pytest.mark.parametrize(
    ("items", "message"),
    [
        (
            ["prat.expect=1"],
            "--set prat.expect: the tree has no subtree 'prat' (did you mean 'part'?); a "
            "subtree is addressed by its node's 'name:', else by the included tree's 'name'",
        ),
        (
            ["zzz.expect=1"],
            "--set zzz.expect: the tree has no subtree 'zzz' (subtrees: part, second copy, "
            "leaf_only)",
        ),
        (
            ["part.expct=1"],
            f"--set part.expct: subtree 'part' ({TREES}/sub/part.yaml) has no param 'expct' "
            "(did you mean 'expect'?)",
        ),
        (
            ["part.leaf_onl.x=1"],
            "--set part.leaf_onl.x: subtree 'part' has no subtree 'leaf_onl' (did you mean "
            "'leaf_only'?)",
        ),
        (
            ["leaf_only.x=1"],
            f"--set leaf_only.x: subtree 'leaf_only' ({TREES}/sub/common/leaf.yaml) has no "
            "param 'x' (the tree has no params)",
        ),
        (
            ["part.expect=high"],
            "argument 'expect' of leaf 'dummy_reader' must be an integer, got string 'high' "
            "(from param 'expect', set on the command line)",
        ),
    ],
)
def test_set_of_an_unknown_subtree_or_param_is_one_line(items: list[str], message: str) -> None:
    text = error_of(MAIN, items)
    assert message in text, text
    assert "\n" not in text


def test_a_tree_without_subtrees_says_so() -> None:
    text = error_of(TREES / "all_nodes.yaml", ["part.x=1"])
    assert text == (
        "<command line>: error: --set part.x: the tree has no subtree 'part' (it includes "
        "no subtree); a subtree is addressed by its node's 'name:', else by the included "
        "tree's 'name'"
    )


def test_parse_overrides_reads_subtree_addresses() -> None:
    assert parse_overrides(["part.expect=3", " second copy . grace = 2"]) == {
        "part.expect": 3,
        "second copy.grace": 2,
    }
    for item, message in [
        ("part..x=1", "'part..x' has an empty subtree name (write SUBTREE.PARAM)"),
        (".x=1", "'.x' has an empty subtree name"),
        ("part.1x=1", "'1x' is not a param name"),
    ]:
        with pytest.raises(TreeError) as info:
            parse_overrides([item])
        assert message in str(info.value)


def test_cli_set_of_a_subtree_param(capsys: pytest.CaptureFixture) -> None:
    assert main(["render", str(MAIN), "--set", "second copy.expect=8"]) == 0
    assert "dummy_reader {expect: 8}" in capsys.readouterr().out
    assert main(["render", str(MAIN), "--set", "nowhere.expect=8"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("<command line>: error: --set nowhere.expect: the tree has no subtree")
    assert err.count("\n") == 1


# ---------------------------------------------------------------------------------------
# A number in quotes; an exponent YAML 1.1 does not read


@pytest.mark.parametrize(
    ("text", "where", "message"),
    [
        (
            "name: x\nroot: {dummy_writer: {value: '3'}}\n",
            (2, 30),
            "argument 'value' of leaf 'dummy_writer' must be an integer, got string '3'; "
            "quoted, it is a string: write 3 without quotes",
        ),
        (
            'name: x\nparams: {v: "0.5"}\nroot: {dummy_config: {count: 1, threshold: $v}}\n',
            (3, 44),
            "must be a number, got string '0.5'; quoted, it is a string: write 0.5 without "
            "quotes (from param 'v')",
        ),
        (
            "name: x\nroot: {dummy_config: {count: 1, threshold: 1e-3}}\n",
            (2, 44),
            "must be a number, got string '1e-3'; YAML 1.1 reads 1e-3 as a string, not a "
            "number: write 0.001",
        ),
        (
            "name: x\nroot: {dummy_config: {count: 1, weights: [1.0e3]}}\n",
            (2, 43),
            "element 1 of argument 'weights' of leaf 'dummy_config' must be a number, got "
            "string '1.0e3'; YAML 1.1 reads 1.0e3 as a string, not a number: write 1000.0",
        ),
        (
            "name: x\nroot: {dummy_config: {count: 1, threshold: 1e-300}}\n",
            (2, 44),
            "write 1.0e-300",
        ),
    ],
)
def test_a_number_written_as_a_string_gets_the_right_hint(
    tmp_path: Path, text: str, where: tuple[int, int], message: str
) -> None:
    path = tmp_path / "t.yaml"
    path.write_text(text)
    with pytest.raises(TreeError) as info:
        load_tree(path)
    assert (info.value.line, info.value.col) == where, str(info.value)
    assert message in info.value.message, str(info.value)


def test_no_number_hint_for_words_or_string_arguments(tmp_path: Path) -> None:
    path = tmp_path / "t.yaml"
    path.write_text("name: x\nroot: {dummy_writer: {value: inf}}\n")
    with pytest.raises(TreeError) as info:
        load_tree(path)
    assert info.value.message.endswith("must be an integer, got string 'inf'")
    path.write_text("name: x\nroot: {dummy_config: {count: 1, label: '3'}}\n")
    assert load_tree(path).root.args["label"] == "3"  # a str argument takes it


# ---------------------------------------------------------------------------------------
# A leaf of a module the tree does not import


LEAF_MODULE = """
    from bt_search import Leaf
    import py_trees

    class NearestFirst(Leaf, leaf_name="lang_nearest_first"):
        def update(self):
            return py_trees.common.Status.SUCCESS
"""


def test_a_leaf_beside_the_tree_that_is_not_imported_names_its_module(tmp_path: Path) -> None:
    (tmp_path / "my_leaves.py").write_text(textwrap.dedent(LEAF_MODULE))
    tree = tmp_path / "t.yaml"
    tree.write_text("name: t\nroot:\n  sequence: [dummy_status, lang_nearest_first]\n")
    with pytest.raises(TreeError) as info:
        load_tree(tree)
    assert str(info.value) == (
        f"{tree}:3:28: error: unknown node type 'lang_nearest_first': it is a leaf of module "
        f"'my_leaves' ({_shown(tmp_path / 'my_leaves.py')}), which this tree does not import: "
        "add 'my_leaves' to 'imports:'"
    )
    assert "lang_nearest_first" not in registry_module.registry()  # read, not imported
    tree.write_text("name: t\nimports: [my_leaves]\n" + tree.read_text().split("\n", 1)[1])
    assert load_tree(tree).root.children[1].name == "lang_nearest_first"  # the fix works


def test_a_leaf_in_a_package_beside_the_tree(tmp_path: Path) -> None:
    pkg = tmp_path / "my_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "leaves.py").write_text(textwrap.dedent(LEAF_MODULE))
    tree = tmp_path / "t.yaml"
    tree.write_text("name: t\nroot: lang_nearest_first\n")
    with pytest.raises(TreeError) as info:
        load_tree(tree)
    assert "it is a leaf of module 'my_pkg.leaves'" in str(info.value)
    assert str(info.value).endswith("add 'my_pkg.leaves' to 'imports:'")


def test_a_leaf_defined_above_the_tree_is_named_with_its_file(tmp_path: Path) -> None:
    (tmp_path / "far_leaves.py").write_text(textwrap.dedent(LEAF_MODULE))
    tree = tmp_path / "trees" / "t.yaml"
    tree.parent.mkdir()
    tree.write_text("name: t\nroot: lang_nearest_first\n")
    with pytest.raises(TreeError) as info:
        load_tree(tree)
    assert str(info.value).endswith(
        f"unknown node type 'lang_nearest_first': it is a leaf defined in "
        f"{_shown(tmp_path / 'far_leaves.py')}, which this tree does not import: list its "
        "module in 'imports:' (a module beside the tree file or on the Python path)"
    )


def test_an_unknown_leaf_found_nowhere_says_leaves_need_imports(tmp_path: Path) -> None:
    tree = tmp_path / "t.yaml"
    tree.write_text("name: t\nroot: target_visible_area\n")
    with pytest.raises(TreeError) as info:
        load_tree(tree)
    assert info.value.message == (
        "unknown node type 'target_visible_area' (did you mean 'target_visible'?); a leaf "
        "of your own needs its module in 'imports:'"
    )


def _shown(path: Path) -> str:
    import os

    rel = os.path.relpath(path)
    return str(path.resolve()) if rel.startswith("..") else rel
