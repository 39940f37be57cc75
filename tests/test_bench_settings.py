"""A resume runs what the records there ran, or nothing: the tree file, its params
(--set), the backend options (--perception, --split), the supervisor and the checkpoints
must match the records already in --out, else the command stops with one line naming the
difference (exit 2) and the directory is left as it was. summary.md and summary.json name
all of them for every tree.

Heaps are built by hand (tests/hand_heaps.py): two boxes, the target lifted at once, in
a file of the default (concave) set, whose procedural boxes are the convex set's."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from conftest import TREES
from hand_heaps import two_boxes

import bt_search
from backends.pybullet.objects import object_set
from bt_search.cli import main
from bt_search.study.datasets import dataset_meta
from bt_search.study.results import RESULTS, read_results

PUSH_PARAMS = {"t_thresh": 0.15, "t_high": 0.3, "t_r": 0.9, "push_limit": 3, "steps_per_object": 2}
SCRIPT = "script:largest_visible_target_first"


@pytest.fixture(scope="module")
def heap_file(backend, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("heaps") / "two.jsonl"
    heaps = [two_boxes(backend, seed=5), two_boxes(backend, seed=6)]
    return bt_search.save_heaps(path, heaps, dataset_meta(backend, 2, 0))


@pytest.fixture(scope="module")
def bench(heap_file, tmp_path_factory) -> tuple[Path, list[str]]:
    """Largest-First + Pushing (a copy of the tree file, so a test can edit it) on the two
    heaps: the directory and the command that made it."""
    tmp = tmp_path_factory.mktemp("bench")
    tree = tmp / "largest_first_push.yaml"
    shutil.copy(TREES / "largest_first_push.yaml", tree)
    out = tmp / "out"
    argv = ["bench", str(tree), "--heaps", str(heap_file), "--workers", "1", "--out", str(out)]
    assert main(argv) == 0
    return out, argv


def _state(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.is_file()}


def test_the_summaries_name_every_setting_of_every_tree(bench):
    out, argv = bench
    tree = argv[1]
    (entry,) = json.loads((out / "summary.json").read_text())["trees"]
    assert entry["tree"] == "largest_first_push" and entry["tree_file"] == tree
    assert len(entry["tree_sha256"]) == 16 and entry["params"] == PUSH_PARAMS
    # the heaps are the default (concave) set's, as their file says: the bench names it
    stamp = {"name": "concave", "digest": object_set("concave").digest()}
    assert (entry["perception"], entry["split"], entry["backend_options"]) == (
        "ground_truth",
        "all",
        {"object_set": "concave"},
    )
    assert entry["object_set"] == stamp
    assert (entry["supervisor"], entry["models"], entry["episodes"]) == (None, None, 2)
    md = (out / "summary.md").read_text()
    assert "## Trees and settings" in md
    assert (
        f"| largest_first_push | `{tree}` | `{entry['tree_sha256']}` | t_thresh=0.15, t_high=0.3,"
        f" t_r=0.9, push_limit=3, steps_per_object=2 | ground_truth (objects concave"
        f" `{stamp['digest']}`) | – | – | 2 |"
    ) in md
    for r in read_results(out / RESULTS):
        assert (r["tree_sha256"], r["params"], r["supervisor"]) == (
            entry["tree_sha256"],
            PUSH_PARAMS,
            None,
        )


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (
            ["--set", "t_high=0.9"],
            "ran there with t_high=0.3; this command gives t_high=0.9: give the same --set,"
            " or use another --out",
        ),
        (
            ["--perception", "image"],
            "ran there with the default backend options (ground-truth perception, all"
            " models); this command gives --perception image: use another --out",
        ),
        (["--split", "test"], "this command gives --split test: use another --out"),
    ],
    ids=["set", "perception", "split"],
)
def test_a_resume_with_other_settings_is_refused(bench, extra, says, capsys):
    out, argv = bench
    before = _state(out)
    capsys.readouterr()
    assert main(argv + extra) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith(f"bt-search: error: {out / RESULTS}:1: {argv[1]} "), err
    assert says in err, err
    assert _state(out) == before  # nothing ran, nothing was rewritten


def test_a_resume_after_the_tree_file_changed_is_refused(bench, capsys):
    out, argv = bench
    tree = Path(argv[1])
    text = tree.read_text()
    before = _state(out)
    try:
        tree.write_text(text + "# an edit\n")
        capsys.readouterr()
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
    finally:
        tree.write_text(text)
    assert len(err.splitlines()) == 1, err
    assert err.startswith(
        f"bt-search: error: {out / RESULTS}:1: {tree} has changed since its records there were"
        " made (tree sha256 "
    ), err
    assert _state(out) == before


def test_the_same_settings_resume_and_another_tree_joins(bench, tmp_path, capsys):
    out0, argv = bench
    out = tmp_path / "out"
    shutil.copytree(out0, out)
    argv = [*argv[:-1], str(out)]
    before = (out / RESULTS).read_bytes()
    assert main(argv) == 0  # the same command: nothing to run, nothing added
    assert (out / RESULTS).read_bytes() == before
    other = str(TREES / "largest_first.yaml")  # its own params; the same backend options
    assert main([argv[0], other, *argv[1:]]) == 0
    records = read_results(out / RESULTS)
    assert len(records) == 4 and (out / RESULTS).read_bytes().startswith(before)
    trees = json.loads((out / "summary.json").read_text())["trees"]
    assert [(e["tree"], e["episodes"]) for e in trees] == [
        ("largest_first_push", 2),
        ("largest_first", 2),
    ]


def test_the_supervisor_is_recorded_for_the_trees_that_ask(heap_file, tmp_path, capsys):
    """trees/human.yaml asks (human_select): its records name the scripted clicker;
    Largest-First in the same bench does not ask, so it has none and resumes without
    one. Records that do not say (an older bt_search) cannot be resumed."""
    human, plain = str(TREES / "human.yaml"), str(TREES / "largest_first.yaml")
    out = tmp_path / "out"
    tail = ["--heaps", str(heap_file), "--workers", "1", "--out", str(out)]
    assert main(["bench", human, plain, "--supervisor", SCRIPT, *tail]) == 0
    by_tree = {e["tree"]: e for e in json.loads((out / "summary.json").read_text())["trees"]}
    assert (by_tree["human"]["supervisor"], by_tree["largest_first"]["supervisor"]) == (
        SCRIPT,
        None,
    )
    assert f"| {SCRIPT} |" in (out / "summary.md").read_text()
    assert main(["bench", plain, *tail]) == 0
    # as an older bt_search wrote them: no supervisor in the records
    records = read_results(out / RESULTS)
    old = [{k: v for k, v in r.items() if k != "supervisor"} for r in records]
    (out / RESULTS).write_text("".join(json.dumps(r) + "\n" for r in old))
    capsys.readouterr()
    assert main(["bench", human, "--supervisor", SCRIPT, *tail]) == 2
    err = capsys.readouterr().err.strip()
    assert "this record does not say which supervisor it ran with" in err, err
    assert len(err.splitlines()) == 1


@pytest.mark.slow
def test_a_resume_with_other_checkpoints_is_refused(heap_file, tmp_path, capsys, monkeypatch):
    """An image-only bench records its checkpoints' digests; the same command with
    BT_SEARCH_MODELS naming a folder where one checkpoint differs is refused, naming it."""
    from primitives.learned.checkpoint import digests

    out = tmp_path / "out"
    argv = ["bench", str(TREES / "largest_first.yaml"), "--heaps", str(heap_file)]
    argv += ["--perception", "image", "--workers", "1", "--out", str(out)]
    assert main(argv) == 0
    shipped = digests()
    (entry,) = json.loads((out / "summary.json").read_text())["trees"]
    assert (entry["perception"], entry["models"]) == ("image", shipped)
    assert f"recognizer `{shipped['recognizer']}`" in (out / "summary.md").read_text()
    err = _resume_with_a_checkpoint_changed("recognizer", argv, out, tmp_path, monkeypatch, capsys)
    assert f"ran there with other checkpoints (recognizer={shipped['recognizer']}; now" in err


def _resume_with_a_checkpoint_changed(kind, argv, out, tmp_path, monkeypatch, capsys) -> str:
    """Run ``argv`` again with BT_SEARCH_MODELS naming a copy of models/ whose ``kind``
    checkpoint differs: it must stop with one line (returned), leaving the records."""
    from primitives.learned.checkpoint import FILES, MODELS_DIR

    other = tmp_path / "models"
    shutil.copytree(MODELS_DIR, other)
    with open(other / FILES[kind], "ab") as fh:
        fh.write(b"another")
    monkeypatch.setenv("BT_SEARCH_MODELS", str(other))
    before = (out / RESULTS).read_bytes()
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and (out / RESULTS).read_bytes() == before
    return err


def test_a_ground_truth_bench_names_the_checkpoints_its_leaves_load(
    heap_file, tmp_path, capsys, monkeypatch
):
    """With ground truth, a tree whose leaves load a learned model (xray.yaml: the
    occupancy network) records that checkpoint's digest and the paper's trees record
    none; a resume after the file changed is refused, naming it."""
    from primitives.learned.checkpoint import MODELS_DIR, file_digest

    shipped = file_digest(MODELS_DIR / "occupancy.pt")
    out = tmp_path / "out"
    trees = [str(TREES / "beyond" / "xray.yaml"), str(TREES / "largest_first.yaml")]
    argv = ["bench", *trees, "--heaps", str(heap_file), "--workers", "1", "--out", str(out)]
    assert main(argv) == 0
    records = read_results(out / RESULTS)
    by_tree = {r["tree"]: r for r in records}
    assert by_tree["xray"]["models"] == {"occupancy": shipped}
    assert "models" not in by_tree["largest_first"]
    entries = {e["tree"]: e for e in json.loads((out / "summary.json").read_text())["trees"]}
    assert entries["xray"]["models"] == {"occupancy": shipped}
    assert f"occupancy `{shipped}`" in (out / "summary.md").read_text()
    err = _resume_with_a_checkpoint_changed("occupancy", argv, out, tmp_path, monkeypatch, capsys)
    assert f"xray.yaml ran there with other checkpoints (occupancy={shipped}; now" in err


def test_the_tree_digest_covers_its_subtree_files(tmp_path):
    """A subtree file is part of the tree: editing it changes the tree's sha256 (so a
    resume of its records is refused), as editing the main file does."""
    from bt_search.language.loader import load_tree
    from bt_search.study.bench import tree_digest

    (tmp_path / "part.yaml").write_text("name: part\nroot: target_extracted\n")
    main_file = tmp_path / "main.yaml"
    main_file.write_text("name: main\nroot:\n  sequence: [subtree: part.yaml, target_in_bin]\n")
    first = tree_digest(load_tree(main_file))
    assert first == tree_digest(load_tree(main_file))  # the same files, the same digest
    (tmp_path / "part.yaml").write_text("name: part\nroot: target_extracted  # edited\n")
    second = tree_digest(load_tree(main_file))
    main_file.write_text(main_file.read_text() + "# edited\n")
    third = tree_digest(load_tree(main_file))
    assert len({first, second, third}) == 3
