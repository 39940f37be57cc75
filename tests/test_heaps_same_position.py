"""Two objects of a heap at the same position (centres of mass within 1 mm) are an error,
wherever the heap comes from: a heap file (``heaps show``, ``bench``, ``run --heaps``:
one line naming the file, the line, the heap and the two objects, status 2), a heap built
in Python, or ``make_heap``'s explicit poses (refused before anything is placed)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from hand_heaps import flat_pose

from backends.pybullet.heaps import SAME_POSITION_TOLERANCE, Heap, coincident_objects
from bt_search import generate_heaps, save_heaps
from bt_search.cli import main

TREE = str(ROOT / "trees" / "largest_first.yaml")


@pytest.fixture(scope="module")
def heap_file(convex_backend, tmp_path_factory) -> Path:
    """Two heaps of the convex set, in a file that names it (as ``heaps generate``'s): two
    convex models cannot share a position (concave ones may: a ring's centre lies in its
    hole, tests/test_heaps_concave_share.py)."""
    backend = convex_backend
    heaps = generate_heaps(backend, size=3, count=2, seed=5)
    path = tmp_path_factory.mktemp("heaps") / "h.jsonl"
    meta = {"heap_size": 3, "seed": 5, "backend": "pybullet"}
    return save_heaps(path, heaps, {**meta, "object_set": backend.object_set_stamp()})


def _stacked(heap_file: Path, tmp_path: Path, offset: float = 0.0) -> tuple[Path, dict]:
    """The file with heap 1's object 2 moved onto object 0 (``offset`` m apart in x)."""
    lines = heap_file.read_text().splitlines()
    heap = json.loads(lines[2])
    heap["poses"][2] = list(heap["poses"][0])
    heap["poses"][2][0] += offset
    lines[2] = json.dumps(heap)
    bad = tmp_path / "same.jsonl"
    bad.write_text("\n".join(lines) + "\n")
    return bad, heap


def _one_line(capsys) -> str:
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1, captured.err
    assert "Traceback" not in captured.err
    return captured.err


@pytest.mark.parametrize("offset", [0.0, 0.0005])
def test_heaps_show_refuses_two_objects_in_one_place(heap_file, tmp_path, capsys, offset):
    bad, heap = _stacked(heap_file, tmp_path, offset)
    assert main(["heaps", "show", str(bad)]) == 2
    err = _one_line(capsys)
    m = heap["models"]
    want = (
        f"bt-search: error: {bad}: line 3: heap 1: objects 0 ({m[0]}) and 2 ({m[2]}) are at "
        f"the same position"
    )
    assert err.startswith(want), err
    assert f"({offset * 1000:.2f} mm apart, at most 1 mm)" in err


def test_bench_and_run_refuse_it_before_any_episode(heap_file, tmp_path, capsys):
    bad, _ = _stacked(heap_file, tmp_path)
    out = tmp_path / "bench"
    assert main(["bench", TREE, "--heaps", str(bad), "--out", str(out), "--workers", "1"]) == 2
    assert f"{bad}: line 3: heap 1: objects 0 (" in _one_line(capsys)
    assert not (out / "results.jsonl").exists()
    assert main(["run", TREE, "--heaps", str(bad), "--index", "0"]) == 2
    assert f"{bad}: line 3: heap 1: objects 0 (" in _one_line(capsys)


def test_a_good_file_still_loads(heap_file, capsys):
    assert main(["heaps", "show", str(heap_file)]) == 0
    assert "2 heaps of 3 objects" in capsys.readouterr().out


def test_a_heap_built_in_python_is_refused(backend):
    keys = ("procedural/box_000", "procedural/box_000")  # one box twice, pasted
    a = flat_pose(backend, keys[0], (0.0, 0.0))
    with pytest.raises(ValueError, match=r"objects 0 \(procedural/box_000\) and 1 "):
        Heap(seed=0, models=keys, poses=[a, a.copy()], target=0)
    b = a.copy()
    b[0] += 0.06  # side by side: a heap
    assert len(Heap(seed=0, models=keys, poses=[a, b], target=0)) == 2


def test_make_heap_refuses_before_placing_anything(backend):
    backend.reset(generate_heaps(backend, size=3, count=1, seed=9)[0])
    before = backend.object_ids_in_bin()
    pose = flat_pose(backend, "procedural/box_000", (0.02, 0.0))
    with pytest.raises(ValueError, match=r"objects 1 \(procedural/box_002\) and 2 "):
        backend.make_heap(
            ["procedural/box_000", "procedural/box_002", "procedural/box_003"],
            np.stack([pose + [0.1, 0, 0, 0, 0, 0, 0], pose, pose]),
        )
    assert backend.object_ids_in_bin() == before  # the world was not rebuilt


def test_generated_heaps_keep_well_clear_of_the_tolerance(backend):
    for heap in generate_heaps(backend, size=10, count=3, seed=1):
        assert coincident_objects(heap.poses, 10 * SAME_POSITION_TOLERANCE) is None
