"""The benchmark runner (bt_search.study.bench) and its report (bt_search.study.report)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from bt_search.cli import main
from bt_search.study.bench import run_bench
from bt_search.study.report import speed, summarize
from bt_search.study.results import RESULTS, item_key, read_results

ROOT = Path(__file__).resolve().parent.parent
TREES = [ROOT / "trees" / "largest_first.yaml", ROOT / "trees" / "random.yaml"]
SOURCES = [(3, 2)]
VOLATILE = ("timing", "wall_s", "worker", "pid", "worker_rss_mb", "heap_s")


def _step(primitive: str, outcome: str, reward: float = 0.0) -> dict:
    return {"primitive": primitive, "outcome": outcome, "reward": reward}


def _ep(tree: str, n: int, success: bool, steps: list[dict], mode: str | None = None) -> dict:
    counts = {"suction": 0, "parallel_jaw": 0, "push": 0}
    for s in steps:
        counts[s["primitive"]] += 1
    return {
        "tree": tree,
        "heap_size": n,
        "success": success,
        "failure_mode": None if success else mode,
        "n_actions": len(steps),
        "actions": counts,
        "steps": steps,
    }


def test_summarize_known_answers() -> None:
    results = [
        _ep("t", 5, True, [_step("suction", "nothing", -0.5), _step("suction", "lifted", 1.0)]),
        _ep(
            "t",
            5,
            True,
            [
                _step("push", "moved", 0.25),
                _step("parallel_jaw", "dropped"),
                _step("suction", "lifted", 0.25),
                _step("suction", "lifted"),
            ],
        ),
        _ep("t", 5, False, [_step("push", "nothing")], mode="no_grasp"),
        _ep("t", 5, False, [], mode="no_grasp"),
        _ep("t", 5, False, [], mode="step_limit"),
        _ep("t", 10, True, [_step("suction", "lifted")]),
        {"tree_file": "x", "heap_file": "y", "index": 0, "error": "boom"},
    ]
    s = summarize(results)
    assert s["episodes"] == 6
    row5, row10 = s["rows"]
    assert (row5["tree"], row5["heap_size"], row5["episodes"]) == ("t", 5, 5)
    assert row5["success_rate"] == pytest.approx(0.4)
    assert row5["mean_actions"] == pytest.approx(3.0)
    # actions of successes: 2 and 4 -> std (ddof 1) sqrt(2), SEM sqrt(2)/sqrt(2) = 1
    assert row5["sem_actions"] == pytest.approx(1.0)
    assert row5["actions"] == {"suction": 4, "parallel_jaw": 1, "push": 2}
    assert row5["failure_modes"] == {"no_grasp": 2, "step_limit": 1}
    assert row5["grasp_success"] == {"suction": 0.75, "parallel_jaw": 0.0, "push": 0.5}
    assert row5["mean_reward"] == pytest.approx(1.0 / 7)
    assert row10["mean_actions"] == 1.0 and row10["sem_actions"] == 0.0
    assert row10["grasp_success"] == {"suction": 1.0, "parallel_jaw": None, "push": None}
    assert not math.isnan(row10["success_rate"])


def _lines(out: Path) -> list[dict]:
    return read_results(out / RESULTS)


def _stable(lines: list[dict]) -> list[str]:
    return sorted(
        json.dumps({k: v for k, v in r.items() if k not in VOLATILE}, sort_keys=True) for r in lines
    )


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory) -> Path:
    """One two-worker bench: 2 trees x 2 heaps of 3 objects."""
    out = tmp_path_factory.mktemp("bench")
    run_bench(TREES, SOURCES, out, workers=2, overrides=[], seed=0, progress=False)
    return out


def test_speed_known_answers() -> None:
    timing = {
        "reset": 0.1,
        "physics": 0.5,
        "rendering": 0.1,
        "planning": 0.1,
        "perception": 0.0,
        "tree": 0.1,
    }  # 0.9 s of a 1.0 s episode: 0.1 s overhead
    a = {**_ep("t", 5, True, []), "wall_s": 1.0, "timing": timing, "heap_s": 1.0}
    b = {**_ep("t", 5, True, []), "wall_s": 1.0, "timing": timing}
    sp = speed([a, b, {"tree_file": "x", "heap_file": "y", "index": 0, "error": "boom"}])
    assert (sp["episodes"], sp["episode_s"], sp["heaps_generated"], sp["heap_s"]) == (2, 2, 1, 1)
    assert sp["episodes_per_core_s"] == pytest.approx(2 / 3, abs=1e-3)
    assert sp["split"]["physics"] == pytest.approx(1.0 / 3, abs=1e-3)
    assert sp["split"]["overhead"] == pytest.approx(0.2 / 3, abs=1e-3)
    assert sp["split"]["heap generation"] == pytest.approx(1 / 3, abs=1e-3)
    assert sum(sp["split"].values()) == pytest.approx(1.0, abs=1e-3)
    assert speed([_ep("t", 5, True, [])]) is None  # no timings: no speed section


def test_speed_shows_a_backends_own_timer() -> None:
    """A robot's motion time is a part of its own, not the workers' overhead."""
    timing = {"total": 1.0, "reset": 0.1, "motion": 0.6, "planning": 0.1, "tree": 0.1}
    sp = speed([{**_ep("t", 5, True, []), "wall_s": 1.0, "timing": timing}])
    assert sp["split"]["motion"] == pytest.approx(0.6, abs=1e-3)
    assert sp["split"]["overhead"] == pytest.approx(0.1, abs=1e-3)
    assert "total" not in sp["split"]


def test_two_workers_write_everything(bench_run: Path) -> None:
    lines = _lines(bench_run)
    assert len(lines) == 4
    keys = {item_key(r) for r in lines}
    assert keys == {(str(t), "generated:3:2:0", i) for t in TREES for i in range(2)}
    assert all("error" not in r and r["heap_size"] == 3 for r in lines)
    assert {r["tree"] for r in lines} == {"largest_first", "random"}
    # work goes out a heap at a time: each generated heap is made once for both trees
    assert sorted(r["index"] for r in lines if "heap_s" in r) == [0, 1]
    for name in (
        "summary.json",
        "summary.md",
        "cumulative_success.png",
        "actions_vs_heap_size.png",
    ):
        assert (bench_run / name).stat().st_size > 0
    doc = json.loads((bench_run / "summary.json").read_text())
    assert doc["episodes"] == 4 and doc["workers"] == 2
    assert {(r["tree"], r["heap_size"], r["episodes"]) for r in doc["rows"]} == {
        ("largest_first", 3, 2),
        ("random", 3, 2),
    }
    assert "| largest_first | 3 | 2 |" in (bench_run / "summary.md").read_text()
    memory = doc["worker_memory_mb"]  # every episode is counted against the worker that ran it
    assert sum(m["episodes"] for m in memory.values()) == 4
    assert all(50 < m["first"] <= m["last"] < 4000 for m in memory.values())
    assert "## Memory" in (bench_run / "summary.md").read_text()
    assert doc["speed"]["episodes"] == 4 and doc["speed"]["heaps_generated"] == 2
    assert "## Speed" in (bench_run / "summary.md").read_text()


def test_rerun_adds_nothing(bench_run: Path) -> None:
    before = (bench_run / RESULTS).read_bytes()
    run_bench(TREES, SOURCES, bench_run, workers=2, overrides=[], seed=0, progress=False)
    assert (bench_run / RESULTS).read_bytes() == before


def test_report_rebuild_gives_same_rows(bench_run: Path, capsys) -> None:
    rows = json.loads((bench_run / "summary.json").read_text())["rows"]
    (bench_run / "summary.json").unlink()
    assert main(["bench", "--report", str(bench_run)]) == 0
    assert json.loads((bench_run / "summary.json").read_text())["rows"] == rows


def test_resume_after_kill_and_determinism(bench_run: Path, tmp_path: Path) -> None:
    full = (bench_run / RESULTS).read_text().splitlines(keepends=True)
    # a killed run: two complete lines and half of a third
    (tmp_path / RESULTS).write_text(full[0] + full[1] + full[2][: len(full[2]) // 2])
    run_bench(TREES, SOURCES, tmp_path, workers=1, overrides=[], seed=0, progress=False)
    raw = (tmp_path / RESULTS).read_text()
    assert raw.endswith("\n")
    lines = [json.loads(t) for t in raw.splitlines()]  # every line is whole JSON
    assert len(lines) == 4 and len({item_key(r) for r in lines}) == 4
    assert lines[:2] == [json.loads(full[0]), json.loads(full[1])]
    # same seeds -> same results, whichever worker and order (1 worker here, 2 above)
    assert _stable(lines) == _stable(_lines(bench_run))


def test_cli_usage_errors(tmp_path: Path, capsys) -> None:
    tree = str(TREES[0])
    out = ["--out", str(tmp_path)]
    cases = [
        ["bench", tree, "--heap-size", "3", "--count", "0", *out],
        ["bench", tree, "--heap-size", "3", "--count", "1", "--workers", "0", *out],
        ["bench", tree, "--heap-size", "999", "--count", "1", *out],
        ["bench", "--heap-size", "3", "--count", "1", *out],
        ["bench", tree, "--heap-size", "3", *out],
        ["bench", tree, "--heap-size", "3", "--count", "1", "--ray", "auto", *out],
        ["bench", str(tmp_path / "missing.yaml"), "--heap-size", "3", "--count", "1", *out],
        ["bench", tree, "--heaps", str(tmp_path / "missing.jsonl"), *out],
    ]
    try:
        import ray  # noqa: F401

        cases.pop(5)
    except ImportError:
        pass
    for argv in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "Traceback" not in err, (argv, err)
    assert not (tmp_path / RESULTS).exists()


def test_dataset_file_source(tmp_path: Path) -> None:
    from backends import get_backend
    from bt_search.study.datasets import dataset_meta, generate_heaps, save_heaps

    backend = get_backend("pybullet")
    try:
        heaps = generate_heaps(backend, 3, 2, seed=0)
        path = save_heaps(tmp_path / "h3.jsonl", heaps, dataset_meta(backend, 3, 0))
    finally:
        backend.close()
    out = tmp_path / "out"
    run_bench(TREES[:1], [path], out, workers=1, overrides=[], seed=0, progress=False)
    lines = _lines(out)
    assert sorted(item_key(r) for r in lines) == [(str(TREES[0]), str(path), i) for i in range(2)]
    assert [r["seed"] for r in sorted(lines, key=item_key)] == [h.seed for h in heaps]


def test_episode_that_raises_is_an_error_line(tmp_path: Path) -> None:
    from backends import get_backend
    from bt_search.study.datasets import dataset_meta, generate_heaps, save_heaps

    backend = get_backend("pybullet")
    try:
        heaps = generate_heaps(backend, 3, 2, seed=1)
        path = save_heaps(tmp_path / "h.jsonl", heaps, dataset_meta(backend, 3, 1))
    finally:
        backend.close()
    flag = tmp_path / "raise"
    flag.write_text("")
    out = tmp_path / "out"
    tree = Path(__file__).resolve().parent / "trees" / "raise_on_flag.yaml"
    overrides = [f"flag={flag}", f"seed={heaps[1].seed}"]
    run_bench([tree], [path], out, workers=1, overrides=overrides, seed=0, progress=False)
    lines = sorted(_lines(out), key=item_key)
    assert ["error" in r for r in lines] == [False, True]
    assert lines[1]["error"].startswith("RuntimeError: raise_on_heap: heap seed")
    doc = json.loads((out / "summary.json").read_text())
    assert doc["episodes"] == 1 and doc["errors"] == 1
    assert "Episodes that raised" in (out / "summary.md").read_text()


def test_ray_unreachable_cluster_is_a_usage_error(tmp_path: Path, capsys) -> None:
    pytest.importorskip("ray")
    tree = str(TREES[0])
    code = main(
        [
            "bench",
            tree,
            "--heap-size",
            "3",
            "--count",
            "1",
            "--out",
            str(tmp_path),
            "--ray",
            "127.0.0.1:1",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "--ray 127.0.0.1:1" in err and len(err.strip().splitlines()) == 1
