"""The YAML tree language: every node kind, params, includes, plugins and every error."""

from __future__ import annotations

import importlib.metadata
import pickle
import random
import shutil
import textwrap
from collections.abc import Iterator
from pathlib import Path

import leaves_for_tests  # noqa: F401  (registers the dummy_* leaves)
import py_trees
import pytest

import bt_search.language.registry as registry_module
from bt_search.errors import Location, TreeError, did_you_mean
from bt_search.language.args import REQUIRED, Arg, ArgWhere, Origin
from bt_search.language.leaf import Leaf, validate_args
from bt_search.language.loader import LoadedTree, load_tree, load_tree_text, validate_file
from bt_search.language.params import parse_overrides
from bt_search.language.reference import leaves_markdown, leaves_reference
from bt_search.language.registry import get_leaf, load_leaf_modules, registry
from bt_search.language.render import ascii_tree, dot_tree

TREES = Path(__file__).parent / "trees"
ERRORS = TREES / "errors"
Status = py_trees.common.Status
D = py_trees.decorators
C = py_trees.composites


@pytest.fixture(autouse=True)
def isolated_registry(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Only the dummy leaves (not the standard ones); leaves a test registers are dropped."""
    monkeypatch.setitem(registry_module._PLUGINS, "loaded", True)
    monkeypatch.setattr(registry_module, "_REGISTRY", dict(registry_module._REGISTRY))
    yield
    py_trees.blackboard.Blackboard.clear()


def error_of(path: Path | str, overrides: dict | None = None) -> TreeError:
    with pytest.raises(TreeError) as info:
        load_tree(path, overrides)
    return info.value


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text))
    return path


# ---------------------------------------------------------------------------------------
# Errors and did-you-mean


def test_tree_error_formats() -> None:
    assert str(TreeError("bad", "a.yaml", 3, 7)) == "a.yaml:3:7: error: bad"
    assert str(TreeError("bad")) == "<command line>: error: bad"
    assert str(TreeError("bad", "a.yaml")) == "a.yaml: error: bad"
    e = TreeError.at(Location("b.yaml", 1, 2), "oops")
    assert (e.file, e.line, e.col, e.message) == ("b.yaml", 1, 2, "oops")
    assert e.location == Location("b.yaml", 1, 2)
    assert str(pickle.loads(pickle.dumps(e))) == "b.yaml:1:2: error: oops"


def test_did_you_mean() -> None:
    assert did_you_mean("rank_object", ["rank_objects", "observe"]) == (
        " (did you mean 'rank_objects'?)"
    )
    assert did_you_mean("zzz", ["rank_objects"]) == ""
    assert did_you_mean("Sequence", ["sequence"]) == " (did you mean 'sequence'?)"


# ---------------------------------------------------------------------------------------
# Every node kind


def children_by_name(tree: LoadedTree) -> dict[str, py_trees.behaviour.Behaviour]:
    return {c.name: c for c in tree.root.children}


def test_every_node_kind_builds_the_right_class() -> None:
    tree = load_tree(TREES / "all_nodes.yaml")
    assert tree.name == "all_nodes"
    assert tree.description == "Every node kind of the language, once."
    assert tree.path == TREES / "all_nodes.yaml"
    root = tree.root
    assert isinstance(root, C.Selector) and root.name == "root" and root.memory is False
    kids = root.children
    # sequence with memory, children in a list of mixed shorthand
    assert type(kids[0]) is C.Sequence and kids[0].memory is True
    assert [c.args["status"] for c in kids[0].children] == ["success", "failure"]
    # list shorthand: memory defaults to false
    assert type(kids[1]) is C.Sequence and kids[1].memory is False
    assert [type(c).__name__ for c in kids[1].children] == ["DummyStatus", "DummyWriter"]
    assert type(kids[2]) is C.Selector and kids[2].memory is False
    assert type(kids[3]) is C.Selector and kids[3].memory is True
    assert kids[3].name == "remembering"
    # parallel policies
    policy = py_trees.common.ParallelPolicy
    assert type(kids[4]) is C.Parallel and isinstance(kids[4].policy, policy.SuccessOnAll)
    assert isinstance(kids[5].policy, policy.SuccessOnOne) and kids[5].name == "any"
    assert isinstance(kids[6].policy, policy.SuccessOnAll)
    # decorators, node shorthand and args form
    assert type(kids[7]) is D.Inverter and kids[7].name == "inverter"
    assert type(kids[8]) is D.Inverter and kids[8].name == "flip"
    assert type(kids[9]) is D.SuccessIsRunning
    assert kids[9].decorated.args["status"] == "success"
    assert type(kids[10]) is D.SuccessIsFailure and type(kids[10].decorated) is C.Sequence
    assert type(kids[11]) is D.FailureIsSuccess and kids[11].name == "forgive"
    assert kids[11].decorated.args["status"] == "failure"
    assert type(kids[12]) is D.FailureIsRunning
    assert type(kids[13]) is D.RunningIsFailure
    assert type(kids[14]) is D.Retry and kids[14].num_failures == 3
    assert type(kids[15]) is D.Repeat and kids[15].num_success == 2 and kids[15].name == "twice"
    assert type(kids[16]) is D.Timeout and kids[16].duration == 2.0
    assert isinstance(kids[16].duration, float)
    # leaves with a display name and with null args
    assert kids[17].name == "write seven" and kids[17].args == {"value": 7}
    assert kids[18].name == "dummy_reader" and kids[18].args == {"expect": 1}
    # every node remembers its YAML type and where it was written
    assert kids[14].bt_type == "retry"
    assert kids[14].bt_source == Location(str(TREES / "all_nodes.yaml"), 30, 9)


def test_tree_ticks() -> None:
    tree = load_tree_text(
        """
        name: tick
        root:
          sequence:
            - dummy_writer: {value: 4}
            - dummy_reader: {expect: 4}
            - inverter: {dummy_status: {status: failure}}
        """
    )
    bt = py_trees.trees.BehaviourTree(tree.root)
    bt.setup(backend="the backend", seed=3)
    leaf = tree.root.children[0]
    assert leaf.backend == "the backend"
    assert leaf.services == {"backend": "the backend", "seed": 3}
    bt.tick()
    assert tree.root.status == Status.SUCCESS


def test_shorthand_mapping_of_a_node_versus_args() -> None:
    tree = load_tree_text(
        """
        name: shorthand
        root:
          sequence:
            - failure_is_success: {dummy_status: {status: failure}}
            - failure_is_success: {child: dummy_status}
            - failure_is_success: {name: named, child: dummy_status}
            - failure_is_success:
                sequence: [dummy_status]
        """
    )
    kids = tree.root.children
    assert kids[0].decorated.args["status"] == "failure"
    assert kids[1].name == "failure_is_success"
    assert kids[2].name == "named"
    assert type(kids[3].decorated) is C.Sequence


# ---------------------------------------------------------------------------------------
# Params, $$ and --set


def test_params_substitution_keeps_types() -> None:
    tree = load_tree(TREES / "params.yaml")
    first, second, third, fourth = tree.root.children
    assert first.args["count"] == 4 and type(first.args["count"]) is int
    assert first.args["threshold"] == 0.25
    assert first.args["enabled"] is True
    assert first.args["label"] == "hello"
    assert first.args["policies"] == ["suction"]
    assert first.args["weights"] == [1.0, 2.5]
    assert all(type(w) is float for w in first.args["weights"])
    assert first.args["limit"] is None
    # an int param where a float is declared becomes a float
    assert second.args["threshold"] == 1.0 and type(second.args["threshold"]) is float
    # $$ escapes, in an argument and in a param's default
    assert second.args["label"] == "$money"
    assert third.args["label"] == "$literal"
    assert fourth.args["label"] == "$"
    # $p inside a list
    assert fourth.args["policies"] == ["parallel_jaw", "suction"]
    assert tree.params["dollar"] == "$literal"


def test_parse_overrides() -> None:
    values = parse_overrides(["t_high=0.5", "n = 3", "flag=true", "label=hi", "p=[a, b]", "z="])
    assert values == {
        "t_high": 0.5,
        "n": 3,
        "flag": True,
        "label": "hi",
        "p": ["a", "b"],
        "z": None,
    }
    assert type(values["t_high"]) is float and type(values["n"]) is int


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("t_high", "--set expects KEY=VALUE, got 't_high'"),
        ("=3", "--set expects KEY=VALUE, got '=3'"),
        ("1x=3", "--set '1x=3': '1x' is not a param name"),
        ("x=[1, 2", "--set 'x=[1, 2': cannot read the value"),
        ("x={a: 1}", "the value must be a number, string, bool or list"),
    ],
)
def test_parse_overrides_errors(item: str, message: str) -> None:
    with pytest.raises(TreeError) as info:
        parse_overrides([item])
    assert str(info.value).startswith("<command line>: error: ")
    assert message in info.value.message


def test_set_overrides_params() -> None:
    tree = load_tree(TREES / "params.yaml", parse_overrides(["count=9", "threshold=1"]))
    first = tree.root.children[0]
    assert first.args["count"] == 9
    assert first.args["threshold"] == 1.0
    assert tree.params["count"] == 9


def test_unknown_set_key() -> None:
    e = error_of(ERRORS / "unknown_param.yaml", {"t_hihg": 0.5})
    assert str(e) == "<command line>: error: unknown param 't_hihg' (did you mean 't_high'?)"
    e = error_of(TREES / "all_nodes.yaml", {"zzz": 1})
    assert str(e) == "<command line>: error: unknown param 'zzz' (params: tries, wait)"


def test_ill_typed_set_value_points_at_the_use_and_names_the_param() -> None:
    e = error_of(TREES / "params.yaml", {"threshold": "high"})
    assert (e.line, e.col) == (17, 20)
    assert e.message == (
        "argument 'threshold' of leaf 'dummy_config' must be a number, got string 'high' "
        "(from param 'threshold', set on the command line)"
    )


# ---------------------------------------------------------------------------------------
# Subtrees and imports


def test_subtree_include_with_param_override_and_relative_path() -> None:
    tree = load_tree(TREES / "subtree_main.yaml")
    writer, first, second, common = tree.root.children
    assert writer.args["value"] == 5
    # the included root, renamed after the included tree
    assert type(first) is C.Sequence and first.name == "part"
    reader, retry, leaf = first.children
    assert reader.args["expect"] == 5  # from the include's params: $outer_value
    assert retry.num_failures == 3
    assert leaf.name == "from common"  # sub/part.yaml includes common/leaf.yaml (relative)
    # the same file again, its own defaults, renamed by the include's name:
    assert second.name == "second copy"
    assert second.children[0].args["expect"] == 1
    assert second.children[1].num_failures == 1
    # string shorthand: subtree: path
    assert common.name == "from common"
    assert leaf is not common and leaf.bt_source == common.bt_source  # new behaviours each time
    # errors inside the subtree point into the subtree's file
    assert reader.bt_source.file.endswith("sub/part.yaml")


def test_subtree_param_type_error_points_into_the_subtree(tmp_path: Path) -> None:
    write(
        tmp_path / "main.yaml",
        """\
        name: main
        params: {v: word}
        root:
          subtree: {file: part.yaml, params: {x: $v}}
        """,
    )
    write(
        tmp_path / "part.yaml",
        """\
        name: part
        params: {x: 1}
        root:
          dummy_writer: {value: $x}
        """,
    )
    e = error_of(tmp_path / "main.yaml")
    assert e.file == str(tmp_path / "part.yaml")
    assert (e.line, e.col) == (4, 25)
    assert "must be an integer, got string 'word' (from param 'x', set at " in e.message
    assert f"{tmp_path / 'main.yaml'}:4:42 from param 'v')" in e.message


def test_user_leaf_module_via_imports(tmp_path: Path) -> None:
    write(
        tmp_path / "my_plugin_leaves.py",
        """\
        import py_trees
        from bt_search import Arg, Leaf

        class Wave(Leaf, leaf_name="plugin_wave"):
            \"\"\"Waves at the camera.\"\"\"
            ARGS = (Arg("times", int, 1, "how often", minimum=1),)

            def update(self):
                return py_trees.common.Status.SUCCESS
        """,
    )
    write(
        tmp_path / "uses_plugin.yaml",
        """\
        name: uses_plugin
        imports: [my_plugin_leaves]
        root:
          sequence: [plugin_wave: {times: 2}, dummy_status]
        """,
    )
    tree = load_tree(tmp_path / "uses_plugin.yaml")
    assert tree.imports == ["my_plugin_leaves"]
    assert tree.root.children[0].args == {"times": 2}
    assert "plugin_wave" in registry()
    assert "(from my_plugin_leaves)" in leaves_reference()


def test_subtree_imports_are_loaded(tmp_path: Path) -> None:
    write(
        tmp_path / "sub_plugin_leaves.py",
        """\
        import py_trees
        from bt_search import Leaf

        class Nod(Leaf, leaf_name="plugin_nod"):
            def update(self):
                return py_trees.common.Status.SUCCESS
        """,
    )
    write(tmp_path / "part.yaml", "name: part\nimports: [sub_plugin_leaves]\nroot: plugin_nod\n")
    write(tmp_path / "main.yaml", "name: main\nroot: {subtree: part.yaml}\n")
    tree = load_tree(tmp_path / "main.yaml")
    assert tree.root.bt_type == "plugin_nod"
    assert tree.imports == ["sub_plugin_leaves"]


@pytest.mark.parametrize(
    ("source", "message"),
    [
        ("def broken(:\n", "syntax error in leaf module"),
        ("import no_such_dependency_xyz\n", "No module named 'no_such_dependency_xyz'"),
        ("raise RuntimeError('boom')\n", "RuntimeError: boom"),
        (
            "from bt_search import Leaf\n"
            "class Bad(Leaf, leaf_name='sequence'):\n"
            "    def update(self): pass\n",
            "'sequence' is a node type of the language",
        ),
    ],
)
def test_broken_user_module(tmp_path: Path, source: str, message: str) -> None:
    module = f"broken_{abs(hash(source))}"
    write(tmp_path / f"{module}.py", source)
    tree_file = write(tmp_path / "t.yaml", f"name: t\nimports: [{module}]\nroot: dummy_status\n")
    e = error_of(tree_file)
    assert message in e.message
    if "syntax" in message:
        assert e.file == str(tmp_path / f"{module}.py") and e.line == 1
    else:
        assert (e.file, e.line, e.col) == (str(tree_file), 2, 11)


def test_bad_import_name(tmp_path: Path) -> None:
    e = error_of(write(tmp_path / "t.yaml", "name: t\nimports: ['not a module']\nroot: x\n"))
    assert (e.line, e.col) == (2, 11)
    assert e.message == "'not a module' is not a Python module name"


# ---------------------------------------------------------------------------------------
# Every error, at its exact line:col

ERROR_CASES = [
    (
        "syntax.yaml",
        5,
        4,
        "invalid YAML: expected <block end>, but found '<block sequence start>' "
        "(while parsing a block mapping on line 3)",
    ),
    ("tab.yaml", 3, 1, "invalid YAML: found character '\\t' that cannot start any token"),
    ("unknown_node.yaml", 5, 7, "unknown node type 'dummy_confg' (did you mean 'dummy_config'?)"),
    (
        "unknown_arg.yaml",
        4,
        32,
        "unknown argument 'treshold' for leaf 'dummy_config' (did you mean 'threshold'?)",
    ),
    (
        "ill_typed.yaml",
        6,
        18,
        "argument 'enabled' of leaf 'dummy_config' must be true or false, got string 'yes please'",
    ),
    (
        "ill_typed_param.yaml",
        5,
        39,
        "argument 'threshold' of leaf 'dummy_config' must be a number, got string 'high' "
        "(from param 't')",
    ),
    ("missing_arg.yaml", 5, 7, "leaf 'dummy_config' is missing required argument 'count'"),
    (
        "choices.yaml",
        4,
        39,
        "argument 'order' of leaf 'dummy_config' must be one of 'random', 'largest_first'; "
        "got 'largest' (did you mean 'largest_first'?)",
    ),
    (
        "choices_list.yaml",
        5,
        25,
        "element 2 of argument 'policies' of leaf 'dummy_config' must be one of 'suction', "
        "'parallel_jaw'; got 'paralel_jaw' (did you mean 'parallel_jaw'?)",
    ),
    ("minimum.yaml", 3, 25, "argument 'count' of leaf 'dummy_config' must be >= 1, got 0"),
    ("unknown_param.yaml", 6, 43, "unknown param 't_hihg' (did you mean 't_high'?)"),
    ("missing_subtree.yaml", 4, 23, "subtree file '../sub/nope.yaml' not found"),
    ("missing_root.yaml", 1, 1, "the tree has no 'root' (add 'root: <node>')"),
    ("missing_name.yaml", 1, 1, "the tree has no 'name' (add 'name: my_tree')"),
    (
        "bad_name.yaml",
        1,
        7,
        "'name' must be an identifier (like largest_first), got 'not an identifier'",
    ),
    ("unknown_top.yaml", 2, 1, "unknown top-level key 'parms' (did you mean 'params'?)"),
    (
        "bad_import.yaml",
        3,
        5,
        "cannot import leaf module 'no_such_leaf_module_xyz': "
        "no module named 'no_such_leaf_module_xyz'",
    ),
    ("duplicate_key.yaml", 5, 5, "duplicate key 'count' (first on line 4)"),
    (
        "misindented.yaml",
        5,
        7,
        "a node is a one-key mapping {type: args}, but this one also has 'count' after "
        "'dummy_config' (are the arguments of 'dummy_config' indented under it?)",
    ),
    (
        "subtree_bad_param.yaml",
        5,
        14,
        "has no param 'expcet' (did you mean 'expect'?)",
    ),
    ("composite_no_children.yaml", 3, 3, "'sequence' is missing 'children'"),
    (
        "decorator_list.yaml",
        3,
        13,
        "'inverter' takes one child, got a list (wrap them in a sequence or selector)",
    ),
    ("check_args.yaml", 3, 3, "leaf 'dummy_exclusive': 'low' must not be above 'high'"),
    (
        "param_as_node.yaml",
        4,
        14,
        "a node cannot be a param reference ('$leaf'): params are values",
    ),
    (
        "not_mapping.yaml",
        1,
        1,
        "a tree file is a mapping with 'name', 'root' and optional 'description', 'params', "
        "'imports'",
    ),
]


@pytest.mark.parametrize(("name", "line", "col", "message"), ERROR_CASES)
def test_error_location_and_message(name: str, line: int, col: int, message: str) -> None:
    path = ERRORS / name
    e = error_of(path)
    assert (e.file, e.line, e.col) == (str(path), line, col)
    assert message in e.message
    assert str(e).startswith(f"{path}:{line}:{col}: error: ")


def test_subtree_cycle_names_the_chain() -> None:
    a, b = TREES / "cycle_a.yaml", TREES / "cycle_b.yaml"
    e = error_of(a)
    assert (e.file, e.line, e.col) == (str(b), 5, 15)
    assert e.message == f"subtree cycle: {a} -> {b} -> {a}"


def test_self_include_is_a_cycle(tmp_path: Path) -> None:
    path = write(tmp_path / "me.yaml", "name: me\nroot:\n  subtree: me.yaml\n")
    e = error_of(path)
    assert (e.line, e.col) == (3, 12)
    assert e.message == f"subtree cycle: {path} -> {path}"


def test_same_subtree_twice_is_not_a_cycle(tmp_path: Path) -> None:
    write(tmp_path / "leaf.yaml", "name: leaf\nroot: dummy_status\n")
    path = write(
        tmp_path / "twice.yaml",
        "name: twice\nroot:\n  sequence: [subtree: leaf.yaml, subtree: leaf.yaml]\n",
    )
    assert len(load_tree(path).root.children) == 2


def test_missing_tree_file(tmp_path: Path) -> None:
    e = error_of(tmp_path / "nope.yaml")
    assert (
        str(e)
        == f"{tmp_path / 'nope.yaml'}: error: cannot read tree file: No such file or directory"
    )


@pytest.mark.parametrize(
    ("text", "where", "message"),
    [
        ("name: x\nroot:\n", (2, 1), "'root' is empty: it needs a node"),
        ("", (1, 1), "the tree file is empty"),
        ("name: x\nroot: [dummy_status]\n", (2, 7), "expected a node, got a list"),
        ("name: x\nroot: 5\n", (2, 7), "expected a node (a leaf name or a one-key mapping), got 5"),
        ("name: x\nroot: {}\n", (2, 7), "expected a node, got an empty mapping"),
        ("name: x\nroot: sequence\n", (2, 7), "'sequence' needs children"),
        ("name: x\nroot: {sequence: []}\n", (2, 18), "'sequence' needs at least one child"),
        ("name: x\nroot: {sequence: 3}\n", (2, 18), "'sequence' takes a list of children"),
        ("name: x\nroot: inverter\n", (2, 7), "'inverter' needs a child"),
        ("name: x\nroot: {retry: dummy_status}\n", (2, 15), "'retry' needs arguments"),
        (
            "name: x\nroot: {retry: {child: dummy_status}}\n",
            (2, 8),
            "missing required argument 'times'",
        ),
        ("name: x\nroot: {retry: {times: 0, child: dummy_status}}\n", (2, 23), "must be >= 1"),
        ("name: x\nroot: {timeout: {seconds: soon, child: dummy_status}}\n", (2, 27), "a number"),
        ("name: x\nroot: {inverter: {chlid: dummy_status}}\n", (2, 19), "(did you mean 'child'?)"),
        (
            "name: x\nroot: {sequence: {dummy_status: null}}\n",
            (2, 19),
            "children go in a list",
        ),
        (
            "name: x\nroot: {sequence: {children: [dummy_status], policy: one}}\n",
            (2, 45),
            "unknown argument 'policy' for 'sequence'",
        ),
        (
            "name: x\nroot: {parallel: {policy: most, children: [dummy_status]}}\n",
            (2, 27),
            "one of 'all', 'one'",
        ),
        (
            "name: x\nroot: {sequence: {memory: 1, children: [dummy_status]}}\n",
            (2, 27),
            "true or false",
        ),
        ("name: x\nroot: {dummy_status: fail}\n", (2, 22), "go in a mapping"),
        (
            "name: x\nroot: {dummy_status: {name: 3}}\n",
            (2, 29),
            "'name' must be a non-empty string",
        ),
        (
            "name: x\nroot: {dummy_writer: {value: 1e3}}\n",
            (2, 30),
            "must be an integer, got string '1e3'; YAML 1.1 reads 1e3 as a string, not a "
            "number: write 1000",
        ),
        ("name: x\nroot: {dummy_status: {status: $ x}}\n", (2, 31), "is not a param reference"),
        ("name: x\nparams: {a: $b}\nroot: dummy_status\n", (2, 13), "cannot refer to a param"),
        ("name: x\nparams: [a]\nroot: dummy_status\n", (2, 9), "'params' must be a mapping"),
        ("name: x\nparams: {1a: 2}\nroot: dummy_status\n", (2, 10), "not an identifier"),
        (
            "name: x\nroot: {dummy_status: {status: $s}}\n",
            (2, 31),
            "unknown param 's' (the tree has no params)",
        ),
        ("name: x\nroot: &a {sequence: [*a]}\n", (2, 7), "a YAML alias refers to itself"),
        ("name: x\nroot: {dummy_status: {<<: {status: failure}}}\n", (2, 23), "merge keys"),
        ("name: x\nroot: {dummy_status: {1: failure}}\n", (2, 23), "a key must be a name"),
        (
            "name: x\ndescription: [a]\nroot: dummy_status\n",
            (2, 14),
            "'description' must be a string",
        ),
        ("name: x\nroot: {dummy_status: !!python/name:os.system x}\n", (2, 22), "invalid YAML"),
        ("name: x\nroot: {subtree: {params: {}}}\n", (2, 8), "missing required argument 'file'"),
        (
            "name: x\nroot: {subtree: {file: a.yaml, paramz: {}}}\n",
            (2, 32),
            "(did you mean 'params'?)",
        ),
        ("name: x\nroot: subtree\n", (2, 7), "'subtree' needs a file"),
        ("name: x\nimports: [3]\nroot: dummy_status\n", (2, 11), "a list of Python module names"),
        (
            "name: x\n---\nname: y\n",
            (2, 1),
            "invalid YAML: expected a single document in the stream on line 1, but found another",
        ),
    ],
)
def test_more_errors(tmp_path: Path, text: str, where: tuple[int, int], message: str) -> None:
    path = tmp_path / "t.yaml"
    path.write_text(text)
    e = error_of(path)
    assert (e.line, e.col) == where, str(e)
    assert message in e.message, str(e)


def test_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "t.yaml"
    path.write_bytes(b"name: x\nroot: \xff\xfe\n")
    assert "not a UTF-8 text file" in error_of(path).message


def test_validate_file() -> None:
    validate_file(TREES / "all_nodes.yaml")
    with pytest.raises(TreeError):
        validate_file(ERRORS / "unknown_node.yaml")


def _mutations(text: str, rng: random.Random) -> list[str]:
    out = [text[:i] for i in range(0, len(text), 11)]
    lines = text.splitlines(keepends=True)
    for i in range(len(lines)):
        out.append("".join(lines[:i] + lines[i + 1 :]))  # a line deleted
        out.append("".join(lines[:i] + [lines[i]] * 2 + lines[i + 1 :]))  # doubled
        out.append("".join(lines[:i] + ["  " + lines[i]] + lines[i + 1 :]))  # indented
    tokens = [":", "-", "[", "]", "{", "}", "$", "$$", " ", "\n", "0", "null", "'", ",", "&a", "*a"]
    for _ in range(120):
        i = rng.randrange(len(text))
        out.append(text[:i] + rng.choice(tokens) + text[i + rng.randrange(3) :])
    return out


@pytest.mark.parametrize("name", ["all_nodes.yaml", "params.yaml", "subtree_main.yaml"])
def test_broken_files_raise_only_tree_errors(tmp_path: Path, name: str) -> None:
    shutil.copytree(TREES, tmp_path / "trees")
    path = tmp_path / "trees" / name
    original = path.read_text()
    rng = random.Random(name)
    for text in _mutations(original, rng):
        path.write_text(text)
        try:
            load_tree(path)
        except TreeError as e:
            assert str(e).count(": error: ") >= 1
        except Exception as e:  # pragma: no cover - the failure message is the point
            pytest.fail(f"{type(e).__name__}: {e} for:\n{text}")


# ---------------------------------------------------------------------------------------
# The Leaf base class and the registry


def test_registry_and_get_leaf() -> None:
    leaves = registry()
    assert leaves["dummy_config"] is leaves_for_tests.DummyConfig
    assert get_leaf("dummy_status") is leaves_for_tests.DummyStatus
    with pytest.raises(TreeError, match=r"unknown leaf 'dummy_stat' \(did you mean 'dummy_status'"):
        get_leaf("dummy_stat")


def test_leaf_constructed_in_python() -> None:
    leaf = leaves_for_tests.DummyConfig(count=2, threshold=1)
    assert leaf.name == "dummy_config"
    assert leaf.args["threshold"] == 1.0 and leaf.args["policies"] == ["suction", "parallel_jaw"]
    assert leaf.given_args == {"count", "threshold"}
    leaf.args["policies"].append("x")  # defaults are copies, not shared
    assert leaves_for_tests.DummyConfig(count=1).args["policies"] == ["suction", "parallel_jaw"]
    with pytest.raises(TreeError, match="missing required argument 'count'"):
        leaves_for_tests.DummyConfig()
    with pytest.raises(TreeError, match="must be an integer, got boolean true"):
        leaves_for_tests.DummyConfig(count=True)  # bool is not an int


def test_validate_args_points_at_values() -> None:
    cls = leaves_for_tests.DummyConfig
    where = ArgWhere(
        node=Location("f", 1, 1),
        keys={"count": Location("f", 2, 3), "weights": Location("f", 3, 3)},
        values={"count": Origin(Location("f", 2, 10)), "weights": Origin(Location("f", 3, 12))},
        items={"weights": [Origin(Location("f", 3, 13)), Origin(Location("f", 3, 16), "x")]},
    )
    with pytest.raises(TreeError) as info:
        validate_args(cls, {"count": 1, "weights": [1, "a"]}, where)
    assert str(info.value) == (
        "f:3:16: error: element 2 of argument 'weights' of leaf 'dummy_config' must be a "
        "number, got string 'a' (x)"
    )
    with pytest.raises(TreeError) as info:
        validate_args(cls, {"count": 1, "threshold": 2}, where)
    assert "must be <= 1, got 2.0" in info.value.message
    assert validate_args(cls, {"count": 1, "limit": None})["limit"] is None
    assert validate_args(cls, {"count": 1}, Location("f", 1, 1))["label"] == "plain"


def test_blackboard_access_from_reads_and_writes() -> None:
    writer = leaves_for_tests.DummyWriter(value=3)
    reader = leaves_for_tests.DummyReader(expect=3)
    writer.tick_once()
    reader.tick_once()
    assert reader.status == Status.SUCCESS
    assert "/dummy_value" in writer.bb.write
    assert "/dummy_value" in reader.bb.read and "/dummy_value" in reader.bb.write
    assert reader.bb in reader.blackboards


def test_declaration_mistakes_are_caught_when_the_class_is_defined() -> None:
    def define(**body: object) -> None:
        body.setdefault("update", lambda self: Status.SUCCESS)
        type("X", (Leaf,), dict(body), leaf_name=body.pop("leaf_name_", "decl_probe"))

    with pytest.raises(TypeError, match="bad default"):
        define(ARGS=(Arg("n", int, "three"),))
    with pytest.raises(TypeError, match="display name"):
        define(ARGS=(Arg("name", str, "x"),))
    with pytest.raises(TypeError, match="declared twice"):
        define(ARGS=(Arg("a", int, 1), Arg("a", int, 2)))
    with pytest.raises(TypeError, match="node type of the language"):
        define(leaf_name_="retry")
    with pytest.raises(TypeError, match="must be an identifier"):
        define(leaf_name_="two words")
    with pytest.raises(TypeError, match="defined twice"):
        define(leaf_name_="dummy_status")
    with pytest.raises(TypeError, match="READS"):
        define(READS="episode")
    with pytest.raises(TypeError, match="implement update"):
        type("Y", (Leaf,), {}, leaf_name="no_update")
    assert REQUIRED is type(REQUIRED)() and repr(REQUIRED) == "REQUIRED"


def test_unregistered_helper_base() -> None:
    class Base(Leaf):
        ARGS = (Arg("k", int, 1),)

    class Concrete(Base, leaf_name="helper_concrete"):
        def update(self) -> Status:
            return Status.SUCCESS

    assert "helper_concrete" in registry() and Concrete().args == {"k": 1}
    assert Base not in registry().values()


def test_standard_leaves_and_entry_points(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    write(
        tmp_path / "ep_plugin_leaves.py",
        """\
        import py_trees
        from bt_search import Leaf

        class FromEntryPoint(Leaf, leaf_name="ep_leaf"):
            def update(self):
                return py_trees.common.Status.SUCCESS
        """,
    )
    write(tmp_path / "ep_broken.py", "raise ImportError('nope')\n")
    write(tmp_path / "std_broken.py", "import no_such_dependency_abc\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    group = registry_module.ENTRY_POINT_GROUP
    points = [importlib.metadata.EntryPoint("mine", "ep_plugin_leaves", group)]
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group: points)

    # a standard-leaves package that does not exist (yet) is skipped; entry points load
    monkeypatch.setattr(registry_module, "STANDARD_LEAVES", "bt_search_no_such_leaves")
    monkeypatch.setitem(registry_module._PLUGINS, "loaded", False)
    assert "ep_leaf" in registry()

    # a broken entry point is a TreeError naming it
    points[:] = [importlib.metadata.EntryPoint("bad", "ep_broken", group)]
    monkeypatch.setitem(registry_module._PLUGINS, "loaded", False)
    with pytest.raises(TreeError, match="cannot load leaf plugin 'bad' \\(ep_broken\\)"):
        registry()

    # standard leaves whose own import fails are an error, not silently skipped
    points[:] = []
    monkeypatch.setattr(registry_module, "STANDARD_LEAVES", "std_broken")
    monkeypatch.setitem(registry_module._PLUGINS, "loaded", False)
    with pytest.raises(TreeError, match="no_such_dependency_abc"):
        registry()


def test_load_leaf_modules_directly(tmp_path: Path) -> None:
    write(tmp_path / "direct_leaves.py", "X = 1\n")
    (module,) = load_leaf_modules(["direct_leaves"], search_dir=tmp_path)
    assert module.X == 1
    assert str(tmp_path) not in __import__("sys").path
    with pytest.raises(TreeError) as info:
        load_leaf_modules(["nope_nope"], [Location("t.yaml", 4, 5)])
    assert str(info.value).startswith("t.yaml:4:5: error: cannot import leaf module 'nope_nope'")


# ---------------------------------------------------------------------------------------
# Rendering and the reference listing


def test_ascii_tree_shows_types_names_settings_and_args() -> None:
    tree = load_tree(TREES / "all_nodes.yaml")
    text = ascii_tree(tree.root)
    lines = text.splitlines()
    assert lines[0] == 'selector "root"'
    assert lines[1] == "|-- sequence {memory: true}"
    assert "|   |-- dummy_status" in lines
    assert "|   `-- dummy_status {status: failure}" in lines
    assert '|-- parallel "any" {policy: one}' in lines
    assert "|-- retry {times: 3}" in lines
    assert "|-- timeout {seconds: 2.0}" in lines
    assert '|-- dummy_writer "write seven" {value: 7}' in lines
    assert lines[-1] == "`-- dummy_reader"
    bt = py_trees.trees.BehaviourTree(tree.root)
    bt.setup()
    bt.tick()
    after = ascii_tree(tree.root, show_status=True)
    assert after.splitlines()[0] == 'selector "root" [SUCCESS]'
    assert "[INVALID]" in after


def test_dot_tree() -> None:
    tree = load_tree(TREES / "subtree_main.yaml")
    dot = dot_tree(tree.root)
    assert dot.startswith('digraph "sequence" {')
    assert dot.rstrip().endswith("}")
    assert 'label="dummy_writer\\nvalue: 5", shape=box, style="rounded,filled"' in dot
    assert 'label="sequence\\n\\"part\\"", shape=box, style="filled", fillcolor="#ffcc80"' in dot
    assert 'label="retry\\ntimes: 3", shape=ellipse' in dot
    assert dot.count(" -> ") == sum(1 for _ in tree.root.iterate()) - 1
    tree.root.tick_once()
    assert "penwidth" in dot_tree(tree.root, show_status=True)


def test_leaves_reference_lists_every_leaf_and_node_type() -> None:
    text = leaves_reference()
    for name in ["sequence", "selector", "parallel", "retry", "timeout", "subtree", "inverter"]:
        assert f"\n  {name}\n" in text
    assert "\n  dummy_config\n" in text
    assert "Has one argument of every kind the language validates; succeeds." in text
    assert "count: int (required)" in text
    assert "policies: list[str] = [suction, parallel_jaw]" in text
    assert "each one of: suction, parallel_jaw" in text
    assert "threshold: float = 0.5" in text and ">= 0; <= 1" in text
    assert "limit: int = null" in text
    assert "reads: dummy_value; writes: dummy_value" in text
    assert all(len(line) <= 100 for line in text.splitlines())
    md = leaves_markdown()  # docs/leaves.md: the standard leaves only, wherever it is made
    assert "## Leaves" in md and "dummy_config" not in md
    md = leaves_markdown(["leaves_for_tests"], "t.yaml")  # bt-search leaves --markdown TREE
    assert "### `dummy_config`" in md and "| `count` | `int` | required |" in md
