"""The bench end to end: ``--set`` through worker processes and Ray tasks, the params a
record ran with, and errors (retried and replaced on resume, the command's exit
status; workers that die: tests/test_bench_faults.py). Heaps are built by hand
(tests/hand_heaps.py) and saved to a file, so every episode is known: Largest-First lifts
the target at once, and with ``t_thresh=1.01`` no grasp qualifies."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import TREES
from hand_heaps import A, B, hand_heap, two_boxes

import bt_search
from bt_search.cli import main
from bt_search.study.datasets import dataset_meta
from bt_search.study.results import RESULTS, read_results

TEST_TREES = Path(__file__).resolve().parent / "trees"
TREE = TREES / "largest_first.yaml"
PARAMS = {"t_thresh": 0.15, "t_r": 0.9, "steps_per_object": 2}
VOLATILE = ("timing", "wall_s", "worker", "pid", "worker_rss_mb", "heap_s")


def _other(backend):
    """A second heap of two: the target (0) above the centre, another box right below."""
    return hand_heap(backend, [(B, (0.0, 0.05)), (A, (0.12, -0.08))], target=0, seed=6)


def _save(backend, path: Path, heaps) -> Path:
    return bt_search.save_heaps(path, heaps, dataset_meta(backend, 2, 0))


@pytest.fixture(scope="module")
def heap_file(backend, tmp_path_factory) -> Path:
    """Two hand-made heaps of two boxes each."""
    path = tmp_path_factory.mktemp("heaps") / "hand.jsonl"
    return _save(backend, path, [two_boxes(backend, seed=5), _other(backend)])


def _lines(out: Path) -> list[dict]:
    return sorted(read_results(out / RESULTS), key=lambda r: (r["heap_file"], r["index"]))


def _stable(lines: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in VOLATILE} for r in lines]


def _check_set(heap_file: Path, plain: list[dict], raised: list[dict]) -> None:
    """Without --set every episode on the hand-made heaps lifts the target at once; with
    t_thresh=1.01 no episode can start, on those and on the generated heap."""
    keys = sorted([("generated:2:1:0", 0), (str(heap_file), 0), (str(heap_file), 1)])
    assert [(r["heap_file"], r["index"]) for r in plain] == keys
    assert [(r["heap_file"], r["index"]) for r in raised] == keys
    assert all(r["params"] == PARAMS for r in plain)
    for r in plain:
        if r["heap_file"] == str(heap_file):
            assert (r["success"], r["n_actions"]) == (True, 1)
    for r in raised:
        assert (r["success"], r["failure_mode"], r["n_actions"]) == (False, "no_action", 0)
        assert r["failure_message"].startswith("plan_grasp: no grasp reaches its threshold")
        assert r["params"] == {**PARAMS, "t_thresh": 1.01}


@pytest.fixture(scope="module")
def pool_runs(heap_file, tmp_path_factory) -> tuple[list[dict], list[dict]]:
    """The heap file benched by two worker processes, without and with --set."""
    runs = []
    for overrides in ([], ["t_thresh=1.01"]):
        out = tmp_path_factory.mktemp("pool")
        bt_search.run_bench([TREE], [heap_file, (2, 1)], out, 2, overrides, progress=False)
        runs.append(_lines(out))
    return runs[0], runs[1]


def test_set_reaches_bench_workers(heap_file, pool_runs):
    _check_set(heap_file, *pool_runs)
    assert all("error" not in r for r in pool_runs[0] + pool_runs[1])


def test_set_reaches_ray_tasks(heap_file, pool_runs, tmp_path):
    # one Ray instance for two benches: Ray reuses its worker processes, which must not
    # keep the first bench's overrides (or trees loaded with them) for the second
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        runs = []
        for overrides in ([], ["t_thresh=1.01"]):
            out = tmp_path / f"ray{len(runs)}"
            bt_search.run_bench(
                [TREE], [heap_file, (2, 1)], out, 2, overrides, progress=False, ray_address="local"
            )
            runs.append(_lines(out))
    finally:
        ray.shutdown()
    _check_set(heap_file, *runs)
    # the same episodes as the worker processes ran, record for record
    assert _stable(runs[0]) == _stable(pool_runs[0])
    assert _stable(runs[1]) == _stable(pool_runs[1])


def test_errors_are_retried_replaced_and_fail_the_command(backend, tmp_path, capsys):
    path = _save(backend, tmp_path / "h.jsonl", [two_boxes(backend, seed=5), _other(backend)])
    flag = tmp_path / "raise"
    flag.write_text("")
    out = tmp_path / "out"
    tree = TEST_TREES / "raise_on_flag.yaml"
    argv = ["bench", str(tree), "--heaps", str(path), "--workers", "1", "--out", str(out)]
    argv += ["--set", f"flag={flag}", "--set", "seed=6"]  # heap 1 (seed 6) raises
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "1 episode(s) raised" in err and "RuntimeError: raise_on_heap: heap seed 6" in err
    first = _lines(out)
    assert [("error" in r) for r in first] == [False, True]  # the finished record is kept
    assert first[0]["success"] is True
    # the cause is gone; the same command runs the errored episode again and its record
    # replaces the error line: one line per episode
    flag.unlink()
    assert main(argv) == 0
    second = _lines(out)
    assert len(second) == 2 and all("error" not in r for r in second)
    assert second[0] == first[0]
    assert (second[1]["index"], second[1]["success"], second[1]["seed"]) == (1, True, 6)
    assert json.loads((out / "summary.json").read_text())["errors"] == 0
