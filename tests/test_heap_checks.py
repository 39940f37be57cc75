"""A heap file that names a model the backend lacks, or holds a pose no heap can have, is
refused when it is loaded: one line naming the file, the line and the object, status 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import ROOT

from bt_search import generate_heaps, save_heaps


@pytest.fixture(scope="module")
def heap_file(backend, tmp_path_factory) -> Path:
    """Two heaps of the default set, in a file that names it (as ``heaps generate``'s)."""
    heaps = generate_heaps(backend, size=3, count=2, seed=5)
    path = tmp_path_factory.mktemp("heaps") / "h.jsonl"
    meta = {"heap_size": 3, "seed": 5, "backend": "pybullet"}
    return save_heaps(path, heaps, {**meta, "object_set": backend.object_set_stamp()})


def _broken(heap_file: Path, tmp_path: Path, line: int, edit) -> Path:
    lines = heap_file.read_text().splitlines()
    heap = json.loads(lines[line - 1])
    edit(heap)
    lines[line - 1] = json.dumps(heap)
    out = tmp_path / "bad.jsonl"
    out.write_text("\n".join(lines) + "\n")
    return out


def _misspell(h: dict) -> None:
    h["models"][1] = h["models"][1].replace("/", "/x", 1)


def _tilt(h: dict) -> None:
    h["poses"][2][6] += 0.5


def _fly(h: dict) -> None:
    h["poses"][0][2] = 3.0


@pytest.mark.parametrize(
    ("line", "edit", "message"),
    [
        (3, _misspell, "line 3: heap 1: object 1: unknown object model '{model}'"),
        (2, _tilt, "line 2: heap 0: object 2 ({model}): orientation quaternion has length"),
        (3, _fly, "line 3: heap 1: object 0 ({model}): position ("),
    ],
)
def test_heaps_show_refuses_a_bad_heap(heap_file, tmp_path, capsys, line, edit, message):
    from bt_search.cli import main

    bad = _broken(heap_file, tmp_path, line, edit)
    heap = json.loads(bad.read_text().splitlines()[line - 1])
    obj = int(message.split("object ")[1].split()[0].rstrip(":"))
    assert main(["heaps", "show", str(bad)]) == 2
    captured = capsys.readouterr()
    err = captured.err
    assert err.count("\n") == 1, err
    want = f"bt-search: error: {bad}: " + message.format(model=heap["models"][obj])
    assert err.startswith(want), err
    assert captured.out == ""  # nothing is summarised before the error


def test_misspelt_model_gets_a_suggestion(heap_file, tmp_path, capsys):
    from bt_search.cli import main

    bad = _broken(heap_file, tmp_path, 3, _misspell)
    right = json.loads(heap_file.read_text().splitlines()[2])["models"][1]
    assert main(["heaps", "show", str(bad), "0"]) == 2
    assert capsys.readouterr().err.rstrip().endswith(f"did you mean {right!r}?")


def test_a_good_file_passes(heap_file, capsys):
    from bt_search.cli import main

    assert main(["heaps", "show", str(heap_file)]) == 0
    assert "2 heaps of 3 objects" in capsys.readouterr().out


def test_bench_refuses_a_bad_heap_before_any_episode(heap_file, tmp_path, capsys):
    from bt_search.cli import main

    bad = _broken(heap_file, tmp_path, 2, _misspell)
    out = tmp_path / "bench"
    tree = str(ROOT / "trees" / "largest_first.yaml")
    assert main(["bench", tree, "--heaps", str(bad), "--out", str(out), "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith(f"bt-search: error: {bad}: line 2: heap 0: object 1: unknown"), err
    assert not (out / "results.jsonl").exists()
