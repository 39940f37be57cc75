"""Nothing a bench meets is skipped silently: a corrupt line of results.jsonl stops it
(named, the file kept) unless --skip-corrupt, Ctrl-C says how to resume, and a worker
process that dies is replaced and its heap tried again, up to WORKER_TRIES deaths.

The trees are Largest-First with leaves that hurt their worker on chosen heaps
(tests/trees/bench_faults.yaml); the heaps are built by hand (tests/hand_heaps.py), two
boxes each, so every episode that runs lifts the target at once."""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hand_heaps import two_boxes

import bt_search
from bt_search.cli import main
from bt_search.study.bench import WORKER_TRIES
from bt_search.study.datasets import dataset_meta
from bt_search.study.results import RESULTS, read_results

ROOT = Path(__file__).resolve().parent.parent
FAULTS = Path(__file__).resolve().parent / "trees" / "bench_faults.yaml"
RAISE = Path(__file__).resolve().parent / "trees" / "raise_on_flag.yaml"


@pytest.fixture(scope="module")
def heap_file(backend, tmp_path_factory) -> Path:
    """Two hand-made heaps of two boxes, seeds 5 and 6."""
    path = tmp_path_factory.mktemp("heaps") / "two.jsonl"
    heaps = [two_boxes(backend, seed=5), two_boxes(backend, seed=6)]
    return bt_search.save_heaps(path, heaps, dataset_meta(backend, 2, 0))


def _records(out: Path, **kw) -> list[dict]:
    return sorted(read_results(out / RESULTS, **kw), key=lambda r: r["index"])


# -- a corrupt line ------------------------------------------------------------------------
def test_a_corrupt_line_stops_the_bench_and_the_report_unless_skipped(heap_file, tmp_path, capsys):
    flag = tmp_path / "raise"
    flag.write_text("")
    out = tmp_path / "out"
    argv = ["bench", str(RAISE), "--heaps", str(heap_file), "--workers", "1", "--out", str(out)]
    argv += ["--set", f"flag={flag}", "--set", "seed=6"]  # heap 1 (seed 6) raises
    assert main(argv) == 1
    first = (out / RESULTS).read_bytes().splitlines(keepends=True)
    assert len(first) == 2 and b'"error"' in first[1]
    # a line in the middle goes bad (a disk error, a hand edit, two writers)
    damaged = first[0] + b'{"tree_file": "x", "heap_f\n' + first[1]
    (out / RESULTS).write_bytes(damaged)
    flag.unlink()
    capsys.readouterr()
    for cmd in (argv, ["bench", "--report", str(out)]):
        assert main(cmd) == 2, cmd
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "Traceback" not in err, err
        assert err.startswith(f"bt-search: error: {out / RESULTS}:2: a corrupt line, not JSON")
        assert "--skip-corrupt" in err
        assert (out / RESULTS).read_bytes() == damaged  # the file is kept as it was
    # asked to skip it: the bench goes on (the error line of heap 1 is retried and
    # replaced) and the corrupt line stays where it was, byte for byte
    assert main([*argv, "--skip-corrupt"]) == 0
    err = capsys.readouterr().err
    assert f"bench: skipping {out / RESULTS}:2: a corrupt line, not JSON" in err
    lines = (out / RESULTS).read_bytes().splitlines(keepends=True)
    assert lines[:2] == damaged.splitlines(keepends=True)[:2] and len(lines) == 3
    records = _records(out, skip_corrupt=True)
    assert [(r["index"], "error" in r, r.get("success")) for r in records] == [
        (0, False, True),
        (1, False, True),
    ]
    doc = json.loads((out / "summary.json").read_text())
    assert (doc["episodes"], doc["errors"], doc["skipped_lines"]) == (2, 0, [2])
    assert (
        "1 corrupt line(s) of results.jsonl skipped (--skip-corrupt): line 2"
        in (out / "summary.md").read_text()
    )
    assert main(["bench", "--report", str(out), "--skip-corrupt"]) == 0
    assert json.loads((out / "summary.json").read_text())["skipped_lines"] == [2]


# -- Ctrl-C ---------------------------------------------------------------------------------
def test_an_interrupted_bench_says_how_to_resume(heap_file, tmp_path):
    """Ctrl-C (SIGINT to the command's process group, as a terminal sends it) while the
    second heap is held: exit 130, the finished episode kept, and the last line is the
    command that resumes; running it finishes the bench."""
    flag = tmp_path / "hold"
    flag.write_text("")
    out = tmp_path / "out"
    argv = ["bench", str(FAULTS), "--heaps", str(heap_file), "--workers", "1", "--out", str(out)]
    argv += ["--set", "block_seed=6", "--set", f"block_flag={flag}"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "bt_search.cli", *argv],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        # a shell's background job ignores SIGINT, and a child would inherit that
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 240  # a guard against a hang, not a measurement
        while not (out / RESULTS).is_file() or not (out / RESULTS).read_text().strip():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the first episode never finished"
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert "Traceback" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith(
        f"bt-search: interrupted; the finished episodes are kept in {out}/results.jsonl:"
        " to resume, run the same command again with the same --out: "
    ), last
    resume = shlex.split(last.split("with the same --out: ", 1)[1])
    assert resume == ["bt-search", *argv]
    kept = read_results(out / RESULTS)
    assert [(r["index"], r["success"]) for r in kept] == [(0, True)]
    flag.unlink()
    assert main(resume[1:]) == 0
    records = _records(out)
    assert [(r["index"], r["success"]) for r in records] == [(0, True), (1, True)]
    assert records[0] == kept[0]


def test_interrupted_other_commands_say_only_that():
    from bt_search.cli import build_parser, interrupted_message

    argv = ["bench", "--report", "runs/x"]
    assert interrupted_message(build_parser().parse_args(argv), argv) == "bt-search: interrupted"


# -- a worker process that dies -------------------------------------------------------------
def test_a_dead_worker_is_replaced_and_a_heap_that_kills_every_worker_is_named(
    heap_file, tmp_path, capsys
):
    """Heap 0 (seed 5) kills its first worker only; heap 1 (seed 6) kills every worker
    that runs it. Two workers: heap 0 runs again on a new worker and its record is
    whole; heap 1 is given up after WORKER_TRIES deaths, an error for heap 1 alone."""
    once = tmp_path / "once"
    once.write_text("")
    out = tmp_path / "out"
    argv = ["bench", str(FAULTS), "--heaps", str(heap_file), "--workers", "2", "--out", str(out)]
    argv += ["--set", "die_seed=6", "--set", "once_seed=5", "--set", f"once_flag={once}"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert not once.exists()  # heap 0 did kill a worker
    heap0, heap1 = _records(out)
    assert "error" not in heap0 and heap0["success"] is True and heap0["n_actions"] == 1
    assert heap0["worker_deaths"] == 1
    assert f"the worker running heap #0 of {heap_file} died (exit code 3);" in err
    deaths = ", ".join(["exit code 3"] * WORKER_TRIES)
    why = (
        f"heap #1 of {heap_file} killed its worker process {WORKER_TRIES} times ({deaths});"
        " its episodes are given up"
    )
    assert heap1["error"] == f"worker failed: WorkerDiedError: {why}"
    assert f"{FAULTS} {heap_file} #1: worker failed: WorkerDiedError: {why}" in err
    doc = json.loads((out / "summary.json").read_text())
    assert (doc["episodes"], doc["errors"]) == (1, 1)
    assert f"#1: worker failed: WorkerDiedError: {why}" in (out / "summary.md").read_text()


def test_workers_that_cannot_start_are_not_held_against_the_heaps(heap_file, tmp_path):
    """A script fed to Python on stdin: spawned workers cannot re-import its main module
    and die before they are set up. That is no heap's fault: after WORKER_TRIES such
    starts in a row the bench records the heaps left as 'could not start', and ends."""
    out = tmp_path / "out"
    script = (
        "import bt_search\n"
        f"bt_search.run_bench([{str(FAULTS)!r}], [{str(heap_file)!r}], {str(out)!r},"
        " workers=1, progress=False)\n"
    )
    done = subprocess.run(
        [sys.executable, "-"], input=script, cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    notes = [ln for ln in done.stderr.splitlines() if ln.startswith("bench: ")]
    why = "could not start a worker process (exit code 1)"
    assert notes == [f"bench: {why}"] * WORKER_TRIES
    records = _records(out)
    assert [(r["index"], r["error"]) for r in records] == [
        (0, f"worker failed: {why}"),
        (1, f"worker failed: {why}"),
    ]
