"""A heap file names the object set its heaps were drawn from, and is run with that set.

``--objects SET`` on ``heaps generate``, ``run``, ``bench`` and ``data``; the header's
``object_set`` stamp (name and digest) is written, and checked whenever the heaps are
loaded: a run or bench on a heap file without ``--objects`` takes the set the file names,
an explicit other set is refused with one line naming both, and a file without a stamp
(every committed one) is the convex set's and reproduces its committed records. Real
heaps of 2-3 objects, real pybullet episodes, the CLI in this process.
"""

from __future__ import annotations

import gzip
import json
import shutil
from pathlib import Path

import pybullet_data
import pytest
from conftest import ROOT, TREES

from backends import get_backend
from backends.pybullet.objects import object_set
from bt_search.cli import main
from bt_search.errors import DatasetError
from bt_search.study.datasets import check_heaps, load_heaps
from bt_search.study.results import RESULTS

TREE = str(TREES / "largest_first_push.yaml")
DATA = Path(pybullet_data.getDataPath())
STUDY = ROOT / "results" / "paper_study_convex"


def _run(capsys, argv: list[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def _header(path: Path) -> dict:
    return json.loads(path.read_text().splitlines()[0])


@pytest.fixture(scope="module")
def concave_heaps(tmp_path_factory) -> Path:
    """Two heaps of three objects drawn from the concave set by the command line."""
    path = tmp_path_factory.mktemp("concave") / "heaps.jsonl"
    argv = ["heaps", "generate", "--objects", "concave", "--size", "3", "--count", "2"]
    assert main([*argv, "--workers", "1", "--out", str(path)]) == 0
    return path


@pytest.fixture()
def folder(tmp_path) -> Path:
    """pybullet_data's duck and teddy with a manifest, as docs/objects.md has them."""
    d = tmp_path / "my_objects"
    d.mkdir()
    shutil.copy(DATA / "teddy2_VHACD_CHs.obj", d / "teddy.obj")
    shutil.copy(DATA / "duck_vhacd.obj", d / "duck.obj")
    (d / "objects.yaml").write_text(
        "default: {scale: 0.05, density: 300}\n"
        "objects:\n  teddy.obj: {scale: 0.1, mass: 0.15, split: test}\n"
    )
    return d


def test_a_heap_file_records_the_object_set_it_was_drawn_from(concave_heaps):
    concave = object_set("concave")
    header = _header(concave_heaps)
    assert header["object_set"] == {"name": "concave", "digest": concave.digest()}
    assert header["object_set_size"] == len(concave)
    assert all(k in concave for h in load_heaps(concave_heaps) for k in h.models)
    assert concave.digest() != object_set("convex").digest()
    assert len(concave.digest()) == 16 and concave.n_loaded < len(concave)  # none built for it


def test_loading_heaps_into_another_object_set_is_refused_naming_both(concave_heaps):
    ds = load_heaps(concave_heaps)
    convex = get_backend("pybullet", object_set="convex")
    try:
        with pytest.raises(DatasetError) as e:
            check_heaps(ds, convex)
    finally:
        convex.close()
    digest = object_set("concave").digest()
    assert str(e.value) == (
        f"{concave_heaps}: its heaps were drawn from object set 'concave' (digest {digest}),"
        f" not 'convex' (digest {object_set('convex').digest()}): pass --objects concave"
    )
    same = get_backend("pybullet", object_set="concave")
    try:
        assert check_heaps(ds, same) is ds
    finally:
        same.close()


def test_without_objects_heaps_and_runs_are_drawn_from_the_concave_set(capsys, tmp_path):
    concave = object_set("concave")
    heaps = tmp_path / "default.jsonl"
    argv = ["heaps", "generate", "--size", "2", "--count", "1", "--workers", "1"]
    code, _, err = _run(capsys, [*argv, "--out", str(heaps)])
    assert code == 0, err
    assert _header(heaps)["object_set"] == {"name": "concave", "digest": concave.digest()}
    assert all(k in concave for k in load_heaps(heaps)[0].models)
    code, out, err = _run(capsys, ["run", TREE, "--heap-size", "2", "--seed", "1", "--json"])
    assert code == 0, err
    run = json.loads(out)
    assert run["backend_options"] == {"object_set": "concave"}
    assert run["heap_size"] == 2 and run["n_actions"] >= 1


def test_a_file_without_a_stamp_is_the_convex_sets_and_reproduces_its_records(capsys):
    heaps = STUDY / "heaps_n10.jsonl.gz"
    with gzip.open(heaps, "rt") as f:
        assert "object_set" not in json.loads(f.readline())
    argv = ["run", str(TREES / "random.yaml"), "--heaps", str(heaps), "--index", "0", "--json"]
    code, out, err = _run(capsys, argv)
    assert code == 0, err
    run = json.loads(out)
    assert "backend_options" not in run  # the convex set: nothing added, as in its records
    with gzip.open(STUDY / "results.jsonl.gz", "rt") as f:
        for line in f:
            rec = json.loads(line)
            if (rec["tree_file"], rec["index"]) == ("trees/random.yaml", 0) and "n10" in (
                rec["heap_file"]
            ):
                break
    for key in ("seed", "steps", "success", "n_actions", "target", "failure_mode"):
        assert run[key] == rec[key], key


def test_run_and_bench_on_a_concave_file_use_the_concave_set(concave_heaps, capsys, tmp_path):
    argv = ["run", TREE, "--heaps", str(concave_heaps), "--index", "1", "--json"]
    code, out, err = _run(capsys, argv)
    assert code == 0, err
    run = json.loads(out)
    assert run["backend_options"] == {"object_set": "concave"} and run["n_actions"] >= 1
    out_dir = tmp_path / "bench"
    argv = ["bench", TREE, "--heaps", str(concave_heaps), "--workers", "1", "--out", str(out_dir)]
    code, _, err = _run(capsys, argv)
    assert code == 0, err
    records = [json.loads(line) for line in (out_dir / RESULTS).read_text().splitlines()]
    stamp = _header(concave_heaps)["object_set"]
    assert len(records) == 2 and all(r["object_set"] == stamp for r in records)
    by_index = {r["index"]: r for r in records}
    assert by_index[1]["steps"] == run["steps"]  # the same episode as the run's
    (entry,) = json.loads((out_dir / "summary.json").read_text())["trees"]
    assert entry["object_set"] == stamp
    md = (out_dir / "summary.md").read_text()
    assert f"| ground_truth (objects concave `{stamp['digest']}`) |" in md


@pytest.mark.parametrize("command", ["run", "bench"])
def test_an_explicit_other_object_set_is_one_line_exit_2(concave_heaps, capsys, tmp_path, command):
    argv = [command, TREE, "--heaps", str(concave_heaps), "--objects", "convex"]
    argv += ["--index", "0"] if command == "run" else ["--workers", "1", "--out", str(tmp_path)]
    code, out, err = _run(capsys, argv)
    assert code == 2 and out == "" and len(err.splitlines()) == 1, err
    assert "drawn from object set 'concave'" in err and "not 'convex'" in err
    assert err.rstrip().endswith("pass --objects concave")
    assert not (tmp_path / RESULTS).exists()


def test_a_users_folder_goes_through_heaps_generate_and_run(folder, capsys, tmp_path):
    heaps = tmp_path / "user.jsonl"
    argv = ["heaps", "generate", "--objects", str(folder), "--size", "2", "--count", "1"]
    code, _, err = _run(capsys, [*argv, "--workers", "1", "--out", str(heaps)])
    assert code == 0, err
    stamp = _header(heaps)["object_set"]
    assert stamp["name"] == str(folder) and stamp["path"] == str(folder.resolve())
    assert sorted(load_heaps(heaps)[0].models) == ["user/duck", "user/teddy"]
    code, out, err = _run(capsys, ["run", TREE, "--heaps", str(heaps), "--index", "0", "--json"])
    assert code == 0, err
    run = json.loads(out)
    assert run["n_actions"] >= 1 and run["backend_options"] == {"object_set": str(folder.resolve())}
    # the folder changed: its digest is not the stamp's
    (folder / "objects.yaml").write_text("default: {scale: 0.05, density: 300}\n")
    code, out, err = _run(capsys, ["run", TREE, "--heaps", str(heaps), "--index", "0"])
    assert code == 2 and len(err.splitlines()) == 1, err
    assert f"(digest {stamp['digest']}), whose models have changed since" in err
    # the folder is gone
    shutil.rmtree(folder)
    code, out, err = _run(capsys, ["run", TREE, "--heaps", str(heaps), "--index", "0"])
    assert code == 2 and len(err.splitlines()) == 1, err
    assert f"and {folder.resolve()} is gone" in err


COMMANDS = {
    "heaps generate": ["heaps", "generate", "--count", "1", "--size", "2", "--workers", "1"],
    "run": ["run", TREE, "--heap-size", "2"],
    "bench": ["bench", TREE, "--heap-size", "2", "--count", "1", "--workers", "1"],
    "data": ["data", "segmentation", "--count", "1"],
}


@pytest.mark.parametrize("command", list(COMMANDS))
@pytest.mark.parametrize(
    ("objects", "says"),
    [
        ("concav", "unknown object set 'concav' (known: convex, concave); did you mean 'concave'?"),
        ("nothing/here.obj", "nothing/here.obj: no such file or folder"),
    ],
    ids=["name", "path"],
)
def test_a_bad_objects_is_one_line_exit_2(command, objects, says, capsys, tmp_path):
    out = tmp_path / "out"
    code, stdout, err = _run(capsys, [*COMMANDS[command], "--objects", objects, "--out", str(out)])
    assert code == 2 and stdout == "", err
    assert err == f"bt-search: error: {says}\n"
    assert not out.exists() or not any(out.iterdir())


def test_a_bench_resume_with_another_object_set_is_refused(capsys, tmp_path):
    out = tmp_path / "bench"
    argv = ["bench", TREE, "--heap-size", "2", "--count", "1", "--workers", "1", "--out", str(out)]
    code, _, err = _run(capsys, argv)  # no --objects: the default set, concave
    assert code == 0, err
    (record,) = [json.loads(line) for line in (out / RESULTS).read_text().splitlines()]
    assert record["object_set"] == {"name": "concave", "digest": object_set("concave").digest()}
    assert record["backend_options"] == {"object_set": "concave"}
    before = (out / RESULTS).read_bytes()
    code, _, err = _run(capsys, [*argv, "--objects", "concave"])  # the same set, named
    assert code == 0 and (out / RESULTS).read_bytes() == before, err
    code, _, err = _run(capsys, [*argv, "--objects", "convex"])
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "ran there with object set 'concave' (digest" in err
    assert "this command gives object set 'convex'" in err
    assert (out / RESULTS).read_bytes() == before
    # a bench of the convex set, whose records name no set (as every one before the stamp),
    # is not resumed by a command without --objects
    convex = tmp_path / "convex"
    argv = [*argv[:-1], str(convex)]
    code, _, err = _run(capsys, [*argv, "--objects", "convex"])
    assert code == 0, err
    (record,) = [json.loads(line) for line in (convex / RESULTS).read_text().splitlines()]
    assert "object_set" not in record and "backend_options" not in record
    before = (convex / RESULTS).read_bytes()
    code, _, err = _run(capsys, argv)
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "ran there with object set 'convex'; this command gives object set 'concave'" in err
    assert (convex / RESULTS).read_bytes() == before
