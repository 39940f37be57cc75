"""Episode traces (docs/traces.md): a round trip on a real pybullet episode, results the
same with and without a trace, ``run --heaps FILE --index I`` reproducing a bench record,
``bench --trace-first``, each look's camera model (and version 1 traces, which have none,
still read), and the pictures of a fully hidden target."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import TREES

import bt_search
from bt_search.cli import main
from bt_search.study.datasets import dataset_meta, heap_seed
from bt_search.study.results import RESULTS, read_results
from bt_search.watch.trace import NO_LABEL, NOT_TICKED, load_trace

TREE = TREES / "largest_first_push.yaml"
SIZE = 5
DATASET_SEED = 3


def _stable(record: dict) -> dict:
    """A result without what varies from run to run (timing) or is not the result."""
    skip = ("timing", "environment", "tree_file", "heap_file", "index", "pid", "wall_s")
    skip += ("tree_sha256", "supervisor")  # where a bench record says what it ran with
    return {k: v for k, v in record.items() if k not in skip and not k.startswith("worker")}


@pytest.fixture(scope="module")
def backend(convex_backend):
    """The convex set's bin: the episode described below was found on its heaps (and its
    records name no set, as a trace's result does not)."""
    return convex_backend


@pytest.fixture(scope="module")
def heap_file(backend, tmp_path_factory) -> Path:
    """Two generated heaps of five of the convex set, saved as a dataset (seed 3: on heap 1
    Largest-First + Pushing grasps, pushes and grasps the target, 4 actions)."""
    heaps = [backend.generate_heap(SIZE, heap_seed(DATASET_SEED, i)) for i in range(2)]
    path = tmp_path_factory.mktemp("heaps") / "five.jsonl"
    return bt_search.save_heaps(path, heaps, dataset_meta(backend, SIZE, DATASET_SEED))


@pytest.fixture(scope="module")
def traced(heap_file, tmp_path_factory) -> tuple[Path, dict]:
    """Heap 1 of the dataset run with a trace (and ``--json``)."""
    import contextlib
    import io

    trace = tmp_path_factory.mktemp("trace") / "t"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(
            ["run", str(TREE), "--heaps", str(heap_file), "--index", "1"]
            + ["--trace", str(trace), "--json"]
        )
    assert rc == 0
    return trace, json.loads(buf.getvalue())


def test_trace_round_trip(traced):
    trace_dir, result = traced
    t = load_trace(trace_dir)
    assert t.header["format"] == "bt_search-trace" and t.header["version"] == 2
    assert t.header["seed"] == result["seed"] and "commit" in t.header["environment"]
    ids = [n["id"] for n in t.nodes]
    assert len(ids) == len(set(ids)) and ids[0].startswith("largest_first_push.yaml:")
    # every tick's record, in order, and the end record is the result
    assert [r["tick"] for r in t.ticks] == list(range(1, len(t.ticks) + 1))
    assert t.result is not None and _stable(t.result) == _stable(result)
    assert len(t.ticks) >= result["n_actions"]
    assert t.ticks[-1]["status"] == ("SUCCESS" if result["success"] else "FAILURE")
    for r in t.ticks:
        assert set(r["nodes"]) == set(ids)
    # the last tick (SUCCESS: only target_extracted ticks) shows the timestep not ticked
    by_name = {n["id"]: n["name"] for n in t.nodes}
    last = t.ticks[-1]["nodes"]
    if result["success"]:
        ticked = {by_name[i] for i, s in last.items() if s["status"] != NOT_TICKED}
        assert ticked == {"selector", "target_extracted"}
        assert all(s["message"] == "" for s in last.values() if s["status"] == NOT_TICKED)
    # actions and their choosers match the result's steps
    acted = [r for r in t.ticks if r["outcome"] is not None]
    assert result["success"] and "push" in [s["primitive"] for s in result["steps"]]
    assert [(r["action"]["primitive"], r["action"]["object"]) for r in acted] == [
        (s["primitive"], s["object"]) for s in result["steps"]
    ]
    for r, s in zip(acted, result["steps"], strict=True):
        assert r["quality"] == pytest.approx(s["quality"], abs=1e-6)
        assert r["outcome"]["outcome"] == s["outcome"]
        chooser = "plan_push" if s["primitive"] == "push" else "plan_grasp"
        assert r["chooser"]["name"] == chooser and by_name[r["chooser"]["id"]] == chooser
        assert r["nodes"][r["chooser"]["id"]]["status"] == "SUCCESS"
        if chooser == "plan_grasp":  # the push branch did not tick, whatever it said before
            for nid in (i for i, n in by_name.items() if n in ("plan_push", "push_streak_below")):
                assert r["nodes"][nid] == {"status": NOT_TICKED, "message": ""}
    # the blackboard summary is plain JSON of the look
    bb = t.ticks[0]["blackboard"]
    assert {m["id"] for m in bb["masks"]} <= set(range(SIZE)) and bb["priority"]
    assert bb["episode"]["heap_size"] == SIZE
    # images load with the right shapes and values
    colour, depth, labels = (t.image(1, k) for k in ("colour", "depth", "labels"))
    h, w = colour.shape[:2]
    assert colour.shape == (h, w, 3) and colour.dtype == np.uint8
    assert depth.shape == (h, w) and 0.3 < float(np.median(depth)) < 3.0
    assert labels.shape == (h, w) and set(np.unique(labels)) <= set(range(SIZE)) | {NO_LABEL}
    for m in bb["masks"]:
        assert int((labels == m["id"]).sum()) == m["area"]
    assert t.image(1, "target_amodal").shape == (h, w)


def test_results_are_the_same_with_and_without_a_trace(heap_file, traced, backend, planner):
    from bt_search.language.loader import load_tree
    from bt_search.run.episode import run_episode
    from bt_search.study.datasets import load_heaps

    heap = load_heaps(heap_file).heaps[1]
    plain = run_episode(load_tree(TREE), backend, heap, heap.seed, planner=planner)
    assert _stable(plain.to_json()) == _stable(traced[1])


def test_bench_trace_first_and_rerun_of_one_heap(heap_file, traced, tmp_path, capsys):
    out = tmp_path / "bench"
    rc = main(
        ["bench", str(TREE), "--heaps", str(heap_file), "--workers", "1"]
        + ["--out", str(out), "--trace-first", "1"]
    )
    assert rc == 0
    err = capsys.readouterr().err
    assert "differs" not in err and "no result record" not in err
    records = {r["index"]: r for r in read_results(out / RESULTS)}
    # run --heaps FILE --index I reproduces the bench's record of heap I
    assert _stable(traced[1]) == _stable(records[1])
    # --trace-first 1: the first episode by work order, its trace's result is the record
    dirs = sorted(p.name for p in (out / "traces").iterdir() if p.is_dir())
    assert dirs == ["largest_first_push-five-0"]
    assert (out / "traces" / "largest_first_push-five-0.html").is_file()  # its replay page
    t = load_trace(out / "traces" / dirs[0])
    assert t.header["heap_ref"] == {"heap_file": str(heap_file), "index": 0}
    assert _stable(t.result) == _stable(records[0])


def test_a_fully_hidden_target_is_drawn(backend, heap_file):
    import cv2

    from bt_search.study.datasets import load_heaps
    from bt_search.watch.pictures import TARGET_BGR, draw_observation

    heap = load_heaps(heap_file).heaps[0]
    backend.reset(heap, seed=heap.seed)
    obs = backend.observe()
    gt = obs.ground_truth
    target = gt.by_id(gt.target_id)
    amodal = target.amodal
    hidden = dataclasses.replace(target, modal=np.zeros_like(target.modal))
    objects = tuple(hidden if o.id == gt.target_id else o for o in gt.objects)
    obs = dataclasses.replace(obs, ground_truth=dataclasses.replace(gt, objects=objects))
    img = draw_observation(obs, caption="target hidden")
    up = cv2.resize(amodal.astype(np.uint8), None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
    near = cv2.dilate(up, np.ones((5, 5), np.uint8)).astype(bool)
    amber = np.all(img == np.array(TARGET_BGR, np.uint8), axis=-1)
    assert amber[near].sum() >= 10  # the dotted silhouette
    assert not amber[~near][50:].any()  # nowhere else (below the caption)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--heaps", "H"], "--heaps FILE and --index I go together"),
        (["--index", "0"], "--heaps FILE and --index I go together"),
        (["--heaps", "H", "--index", "0", "--seed", "1"], "takes the heap's own size and seed"),
        (["--heaps", "H", "--index", "2"], "--index 2: "),
    ],
)
def test_run_heaps_index_usage_errors(heap_file, args, message, capsys):
    args = [str(heap_file) if a == "H" else a for a in args]
    assert main(["run", str(TREE), *args]) == 2
    assert message in capsys.readouterr().err


def test_trace_carries_the_camera(heap_file, traced, backend, tmp_path):
    """Every look records K and T_world_camera (version 2), those of the backend's camera;
    a version 1 trace (no camera) still reads, a later version does not."""
    from bt_search.study.datasets import load_heaps
    from bt_search.watch.trace import READABLE, TRACE_FILE, VERSION

    trace_dir, _ = traced
    t = load_trace(trace_dir)
    heap = load_heaps(heap_file).heaps[1]
    backend.reset(heap, seed=heap.seed)
    obs = backend.observe()
    looks = [r for r in t.ticks if r["observation"] is not None]
    assert looks and VERSION == 2 and READABLE == (1, 2)
    for r in looks:
        K, T = t.camera(r["tick"])
        assert K.shape == (3, 3) and T.shape == (4, 4)
        assert np.allclose(K, obs.K, atol=1e-9) and np.allclose(T, obs.T_world_camera, atol=1e-9)
    lines = [json.loads(x) for x in (trace_dir / TRACE_FILE).read_text().splitlines()]
    for version, ok in ((1, True), (3, False)):
        old = tmp_path / f"v{version}"
        old.mkdir()
        (old / "images").symlink_to(trace_dir / "images")
        lines[0]["version"] = version
        for rec in lines[1:]:
            (rec.get("observation") or {}).pop("camera", None)
        (old / TRACE_FILE).write_text("".join(json.dumps(x) + "\n" for x in lines))
        if ok:
            v1 = load_trace(old)
            assert v1.camera(looks[0]["tick"]) is None and len(v1.ticks) == len(t.ticks)
            assert v1.image(1, "colour").shape == t.image(1, "colour").shape
        else:
            with pytest.raises(ValueError, match="trace version 3, expected 1 or 2"):
                load_trace(old)
