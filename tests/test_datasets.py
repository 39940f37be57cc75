"""Heap datasets: save/load round trip, per-heap seeds, corrupt files, the ``heaps`` CLI."""

from __future__ import annotations

import gzip
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

from backends.pybullet.heaps import Heap
from bt_search.errors import DatasetError
from bt_search.study.datasets import (
    FORMAT,
    VERSION,
    dataset_meta,
    generate_heaps,
    heap_seed,
    load_heaps,
    save_heaps,
)

SIZE, COUNT, SEED = 3, 3, 7


@pytest.fixture(scope="module")
def heaps(backend) -> list[Heap]:
    return generate_heaps(backend, SIZE, COUNT, SEED)


@pytest.fixture()
def saved(tmp_path, heaps, backend) -> Path:
    return save_heaps(tmp_path / "heaps.jsonl", heaps, dataset_meta(backend, SIZE, SEED))


def cli(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "bt_search.cli", *args], cwd=cwd, capture_output=True, text=True
    )


# -- round trip and seeds -----------------------------------------------------------------
@pytest.mark.parametrize("name", ["heaps.jsonl", "heaps.jsonl.gz"])
def test_round_trip_bit_for_bit(tmp_path, heaps, backend, name):
    path = save_heaps(tmp_path / name, heaps, dataset_meta(backend, SIZE, SEED))
    ds = load_heaps(path)
    assert ds.path == path
    assert ds.heaps == heaps  # Heap.__eq__ compares poses bit for bit
    assert ds.meta["format"] == FORMAT and ds.meta["version"] == VERSION
    assert ds.meta["count"] == COUNT and ds.meta["heap_size"] == SIZE
    assert ds.meta["seed"] == SEED and ds.meta["backend"] == "pybullet"
    assert [p.name for p in tmp_path.iterdir()] == [name]  # no temp file left behind
    if name.endswith(".gz"):
        assert gzip.decompress(path.read_bytes()).startswith(b'{"format"')


def test_loaded_heap_observes_the_same_depth(saved, heaps, backend):
    loaded = load_heaps(saved).heaps[1]
    backend.reset(heaps[1])
    a = backend.observe().depth
    backend.reset(loaded)
    b = backend.observe().depth
    assert np.array_equal(a, b)


def test_heap_seeds_reproduce_one_heap_alone(heaps, backend):
    assert [h.seed for h in heaps] == [heap_seed(SEED, i) for i in range(COUNT)]
    assert len({h.seed for h in heaps}) == COUNT
    assert backend.generate_heap(SIZE, heap_seed(SEED, 2)) == heaps[2]
    assert heap_seed(SEED, 0) != heap_seed(SEED + 1, 0)


def test_parallel_generation_gives_the_same_heaps(heaps, backend):
    assert generate_heaps(backend, SIZE, COUNT, SEED, workers=2) == heaps


def test_saving_again_is_byte_identical(tmp_path, heaps, backend):
    meta = dataset_meta(backend, SIZE, SEED)
    for name in ("a.jsonl.gz", "b.jsonl.gz"):
        save_heaps(tmp_path / name, heaps, meta)
    assert (tmp_path / "a.jsonl.gz").read_bytes() == (tmp_path / "b.jsonl.gz").read_bytes()


# -- corrupt files ------------------------------------------------------------------------
def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines(keepends=True)


def _edit_heap(path: Path, lineno: int, **changes) -> None:
    lines = _lines(path)
    d = json.loads(lines[lineno - 1])
    for k, v in changes.items():
        if v is None:
            d.pop(k)
        else:
            d[k] = v
    lines[lineno - 1] = json.dumps(d) + "\n"
    path.write_text("".join(lines))


def _expect(path: Path, *needles: str) -> DatasetError:
    with pytest.raises(DatasetError) as info:
        load_heaps(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: "), msg
    assert "\n" not in msg
    for n in needles:
        assert n in msg, msg
    return info.value


def test_missing_and_empty(tmp_path):
    _expect(tmp_path / "nope.jsonl", "no such file")
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    _expect(empty, "empty")
    _expect(tmp_path, "directory")


def test_truncated_fewer_lines(saved):
    lines = _lines(saved)
    saved.write_text("".join(lines[:2]))
    _expect(saved, "line 2: truncated (expected 3 heaps, found 1)")


def test_truncated_cut_off_last_line(saved):
    text = saved.read_text()
    saved.write_text(text[: len(text) - 40])
    _expect(saved, "line 4: truncated", "cut off")


def test_damaged_gzip(tmp_path, heaps, backend):
    path = save_heaps(tmp_path / "h.jsonl.gz", heaps, dataset_meta(backend, SIZE, SEED))
    path.write_bytes(path.read_bytes()[:60])
    _expect(path, "gzip")


def test_bad_json_line(saved):
    lines = _lines(saved)
    lines[2] = lines[2].replace('"models"', "models", 1)
    saved.write_text("".join(lines))
    _expect(saved, "line 3: bad JSON")


def test_not_utf8(saved):
    saved.write_bytes(saved.read_bytes()[:-10] + b"\xff\xfe\n")
    _expect(saved, "UTF-8")


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"poses": None}, "no 'poses'"),
        ({"models": None}, "no 'models'"),
        ({"target": None}, "no 'target'"),
        ({"poses": [[0.0] * 7] * 2}, "shape (3, 7)"),
        ({"poses": [[0.0] * 6] * 3}, "shape (3, 7)"),
        ({"poses": [[0.0, "x", 0, 0, 0, 0, 1]] * 3}, "'poses'"),
        ({"poses": [[1, 2]] * 2 + [[1]]}, "'poses'"),
        ({"target": 5}, "target 5"),
        ({"target": "0"}, "'target' must be an integer"),
        ({"index": 4}, "index 4, expected 1"),
        ({"models": ["a", "b"], "poses": [[0.0] * 7] * 2}, "heap_size 3"),
        ({"visible_fraction": [1.0]}, "visible_fraction"),
        ({"format": "bt_search.heap/9"}, "unknown heap format"),
    ],
)
def test_corrupt_heap_line(saved, changes, needle):
    _edit_heap(saved, 3, **changes)
    _expect(saved, "line 3: ", needle)


def test_heap_line_not_an_object(saved):
    lines = _lines(saved)
    lines[1] = "[1, 2, 3]\n"
    saved.write_text("".join(lines))
    _expect(saved, "line 2: ", "JSON object")


def test_extra_and_blank_lines(saved):
    text = saved.read_text()
    saved.write_text(text + _lines(saved)[-1])
    _expect(saved, "line 5: more heaps than the header's count (3)")
    saved.write_text(text.replace("\n", "\n\n", 1))
    _expect(saved, "line 2: blank line")


def test_wrong_format_and_version(saved, tmp_path):
    _edit_heap(saved, 1, version=2)
    err = _expect(saved, "version 2 is not supported by this bt_search (reads version 1)")
    assert err.line is None
    _edit_heap(saved, 1, version=VERSION, format="something.else")
    _expect(saved, "not a heap dataset", "something.else")
    _edit_heap(saved, 1, format=FORMAT, count="many")
    _expect(saved, "line 1: ", "count")
    yaml = tmp_path / "tree.yaml"
    yaml.write_text("name: x\nroot: observe\n")
    _expect(yaml, "not a heap dataset")


# -- command line -------------------------------------------------------------------------
def test_cli_generate_and_show(tmp_path):
    out = tmp_path / "h.jsonl"
    p = cli("heaps", "generate", "--size", "3", "--count", "2", "--seed", "5", "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert f"wrote {out}" in p.stdout
    assert "2 heaps of 3 objects (seed 5): median target visible fraction" in p.stdout
    assert "heaps" in p.stderr  # the progress bar
    ds = load_heaps(out)
    assert [h.seed for h in ds] == [heap_seed(5, 0), heap_seed(5, 1)]

    p = cli("heaps", "show", str(out))
    assert p.returncode == 0, p.stderr
    for needle in ("bt_search.heaps version 1", "2 heaps of 3 objects", "quartiles", "hidden"):
        assert needle in p.stdout, p.stdout

    p = cli("heaps", "show", str(out), "1", "--out", "x.png", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "[target]" in p.stdout and ds[1].models[0] in p.stdout
    png = tmp_path / "x.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _assert_one_line_error(p: subprocess.CompletedProcess, *needles: str) -> None:
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert "Traceback" not in p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("bt-search: error: ")
    for n in needles:
        assert n in lines[0], lines[0]


def test_cli_errors(saved, tmp_path):
    lines = _lines(saved)
    saved.write_text("".join(lines[:2]) + "{not json\n" + lines[3])
    _assert_one_line_error(cli("heaps", "show", str(saved)), str(saved), "line 3: bad JSON")
    out = str(tmp_path / "x.jsonl")
    _assert_one_line_error(
        cli("heaps", "generate", "--size", "999", "--count", "1", "--out", out), "max"
    )


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["3"], "heap index 3 is out of range"),
        (["-1"], "out of range"),
        (["--out", "x.png"], "give its INDEX"),
    ],
)
def test_cli_show_errors_in_process(saved, capsys, args, needle):
    from bt_search.cli import main

    assert main(["heaps", "show", str(saved), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("bt-search: error: ") and needle in err, err


def test_cli_missing_file_in_process(tmp_path, capsys):
    from bt_search.cli import main

    assert main(["heaps", "show", str(tmp_path / "no.jsonl")]) == 2
    assert "no.jsonl: no such file" in capsys.readouterr().err


# -- heaps show --out: a file, a directory, or one line of error ---------------------------
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("given", "written"),
    [
        ("pics", "pics/heap_1.png"),  # an existing directory
        ("new/", "new/heap_1.png"),  # a new directory, named as one
        ("fresh", "fresh/heap_1.png"),  # a new name without a suffix: a directory
        ("x.png", "x.png"),
        ("", "heap_1.png"),  # --out alone: in the current directory
    ],
)
def test_cli_show_draws_into_a_file_or_a_directory(
    saved, tmp_path, capsys, monkeypatch, given, written
):
    from bt_search.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "pics").mkdir()
    args = ["--out"] if given == "" else ["--out", given]
    assert main(["heaps", "show", str(saved), "1", *args]) == 0, capsys.readouterr().err
    assert f"picture: {written}" in capsys.readouterr().out
    assert (tmp_path / written).read_bytes()[:8] == PNG_MAGIC


@pytest.mark.parametrize(
    ("given", "needle"),
    [
        ("x.jpg", "--out x.jpg: a heap is drawn as PNG"),
        ("heaps.jsonl", "--out heaps.jsonl: a heap is drawn as PNG"),
        ("heaps.jsonl/", "--out heaps.jsonl/: is a file, not a directory"),
        ("heaps.jsonl/x.png", "--out heaps.jsonl/x.png: heaps.jsonl is a file, not a directory"),
    ],
)
def test_cli_show_out_errors_are_one_line(saved, tmp_path, capsys, monkeypatch, given, needle):
    from bt_search.cli import main

    monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["heaps", "show", str(saved), "1", "--out", given]) == 2
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and needle in captured.err, captured.err
    assert captured.out == ""  # refused before the heap is listed or drawn
    assert sorted(p.name for p in tmp_path.iterdir()) == before


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux's /proc")
def test_cli_show_out_that_cannot_be_written_is_one_line(saved):
    # nobody, root included, can make a file in /proc; a command-line run, so that a
    # crash would show as a traceback
    p = cli("heaps", "show", str(saved), "0", "--out", "/proc/bt_search_heap.png")
    _assert_one_line_error(p, "--out", "/proc")
