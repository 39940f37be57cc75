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


# -- image-only perception: the depth the tree saw, its masks, the planner's candidates -----
IMAGE_HEAP = ["--heap-size", "5", "--seed", "16", "--objects", "convex"]  # test_mask_ids.py's
IMAGE = ["--perception", "image", "--split", "test"]
OLD_TICK_KEYS = {"kind", "tick", "status", "nodes", "blackboard", "observation", "action"}
OLD_TICK_KEYS |= {"quality", "chooser", "outcome", "step", "timing"}
OLD_LOOK_KEYS = {"index", "new", "camera", "colour", "depth", "labels", "target_id"}


@pytest.fixture(scope="module")
def image_traced(tmp_path_factory) -> tuple[Path, Path, dict]:
    """``bt-search run --perception image`` on a small convex heap with a trace and
    pictures: (trace folder, --out folder, result JSON)."""
    import contextlib
    import io

    tmp = tmp_path_factory.mktemp("image")
    buf = io.StringIO()
    argv = ["run", str(TREE), *IMAGE_HEAP, *IMAGE, "--json", "--out", str(tmp / "out")]
    with contextlib.redirect_stdout(buf):
        assert main([*argv, "--trace", str(tmp / "t")]) == 0
    return tmp / "t", tmp / "out", json.loads(buf.getvalue())


def _close(grasp: dict, action: dict) -> bool:
    keys = [k for k in grasp if k != "quality"]
    return abs(grasp["quality"] - action["quality"]) <= 1e-6 and all(
        np.allclose(grasp[k], action[k], atol=1e-6) for k in keys
    )


def test_image_looks_carry_the_depth_the_tree_saw_and_the_candidates(image_traced):
    """Each look of an image-only trace has the depth image the tree saw (the noisy one:
    the backend's own look, to the millimetre) beside the colour and the tree's masks; the
    ticks that planned carry the top scored candidates of each plan, best first, and the
    best of the chosen plan is the action the tree took."""
    from backends.pybullet.backend import PybulletBackend
    from bt_search.run.state import masks_are_objects

    trace_dir, _, result = image_traced
    t = load_trace(trace_dir)
    with PybulletBackend(perception="image", split="test", object_set="convex") as sim:
        sim.reset(sim.generate_heap(5, 16), seed=16)
        seen = sim.observe()
    assert not masks_are_objects(seen)
    want = np.nan_to_num(np.asarray(seen.depth, float) * 1000.0, nan=0.0, posinf=0.0)
    want = np.clip(want, 0, 65535)
    assert np.array_equal(t.image(1, "depth"), want.astype(np.uint16).astype(np.float32) / 1000)
    planned = 0
    for rec in t.ticks:
        obs = rec["observation"]
        if obs is not None and obs["new"]:
            assert (
                obs["labels_from"] == "segmentation" and t.image(rec["tick"], "depth") is not None
            )
        masks = {m["id"] for m in rec["blackboard"]["masks"] or ()}
        for plan in rec.get("candidates", ()):
            planned += 1
            assert plan["mask"] in masks and plan["policy"] in ("suction", "parallel_jaw")
            q = [g["quality"] for g in plan["grasps"]]
            assert 1 <= len(q) <= 5 and q == sorted(q, reverse=True)
            assert all(0.0 <= x <= 1.0 for x in q)
            geometry = {"suction": {"point", "approach"}}.get(
                plan["policy"], {"center", "axis", "approach", "width"}
            )
            assert all(set(g) == {"quality", *geometry} for g in plan["grasps"])
        a = rec["action"]
        if a is not None and a["primitive"] != "push":
            plans = {(p["mask"], p["policy"]): p for p in t.candidates(rec["tick"])}
            assert _close(plans[(a["mask"], a["primitive"])]["grasps"][0], a), rec["tick"]
    assert planned >= len(result["steps"]) >= 1


def test_candidates_are_the_image_planners_and_change_no_plan(grasp_cache):
    """``GraspPlanner.candidates``: per (mask, policy) the k best scored grasps of the
    plan, best first, the first the grasp it chose; asking for them changes no plan (a
    second planner that never asks plans the same grasps, bit for bit, in the same order),
    and a mesh plan, a plan that found nothing and another look have none."""
    from backends.pybullet.backend import PybulletBackend
    from bt_search.run.planning import GRASP_POLICIES, GraspPlanner
    from primitives.types import ObjectMask

    with PybulletBackend(object_set="convex") as sim:
        sim.reset(sim.generate_heap(5, 3), seed=3)
        obs = sim.observe()
    masks = tuple(ObjectMask.from_mask(o.id, o.modal) for o in obs.ground_truth.objects)
    asking, plain = GraspPlanner(cache_dir=grasp_cache), GraspPlanner(cache_dir=grasp_cache)
    for p in (asking, plain):
        p.observe_masks(obs, masks)
    chosen, seen = {}, []
    for m in masks:
        for policy in GRASP_POLICIES:
            a, _ = asking.grasp(obs, m.id, policy, planner="image")
            cands = asking.candidates(obs)  # asked between plans: must change nothing
            b, _ = plain.grasp(obs, m.id, policy, planner="image")
            assert a == b
            if a is None:
                assert (m.id, policy) not in cands
                continue
            chosen[(m.id, policy)] = a
            top = cands[(m.id, policy)]
            assert top[0] == a and 1 <= len(top) <= 5
            assert [g.quality for g in top] == sorted((g.quality for g in top), reverse=True)
            assert all(g.object_id == m.id for g in top)
            seen.append(len(top))
    assert chosen and max(seen) == 5
    assert list(asking.candidates(obs)) == list(chosen)  # in the order planned
    assert [len(v) for v in asking.candidates(obs, k=2).values()] == [min(2, n) for n in seen]
    assert asking.candidates(dataclasses.replace(obs)) == {}  # another look
    mesh = GraspPlanner(cache_dir=grasp_cache)
    mesh.best_grasp(obs, masks[0].id, planner="mesh")
    assert mesh.candidates(obs) == {}


def test_a_ground_truth_trace_keeps_what_it_had(traced):
    """A ground-truth trace is what it was before candidates: the same keys in every tick
    and look, no candidates (the mesh planner scores none), the same image files."""
    trace_dir, _ = traced
    t = load_trace(trace_dir)
    assert t.header["version"] == 2
    assert t.header["images"] == {
        "colour": "RGB PNG",
        "depth": "16-bit PNG, millimetres (0: no reading)",
        "labels": f"8-bit PNG, object id per visible pixel, {NO_LABEL}: none",
        "target_amodal": "8-bit PNG, 255 inside the target's whole silhouette",
    }
    for rec in t.ticks:
        assert set(rec) == OLD_TICK_KEYS
        if rec["observation"] is not None:
            assert set(rec["observation"]) <= OLD_LOOK_KEYS | {"target_amodal"}
        assert t.candidates(rec["tick"]) == []
    names = {p.name.split("_", 2)[2] for p in (trace_dir / "images").iterdir()}
    assert names == {"colour.png", "depth.png", "labels.png", "target_amodal.png"}


def test_run_out_with_image_perception_draws_the_depth_with_the_masks(image_traced):
    """``run --out DIR --perception image`` writes ``before_depth.png`` and
    ``steps/step_NN_depth.png``: the depth the tree saw with each of the look's masks
    outlined in its id's colour (``pictures.mask_colour``); a ground-truth run writes none
    (its pictures are what they were)."""
    import cv2

    from bt_search.watch.pictures import mask_colour

    trace_dir, out, result = image_traced
    t = load_trace(trace_dir)
    looks = {}  # the look of each step: the tick whose action it executed
    for rec in t.ticks:
        if rec["outcome"] is not None:
            looks[rec["step"]] = rec["tick"]
    pictures = {0: out / "before_depth.png"}
    pictures |= {i: out / "steps" / f"step_{i:02d}_depth.png" for i in range(1, len(looks) + 1)}
    assert len(result["steps"]) == len(looks) >= 1
    for i, path in pictures.items():
        img = cv2.imread(str(path))
        assert img is not None and img.shape[:2] == (2 * 240, 2 * 320), path
        labels = t.image(looks.get(i, 1), "labels")
        ids = sorted(int(x) for x in np.unique(labels) if x != NO_LABEL)
        assert len(ids) >= 2
        colours = {tuple(int(c) for c in px) for px in img.reshape(-1, 3)}
        for mid in ids:
            assert mask_colour(mid) in colours, (path.name, mid)
        assert len({c for c in colours if c[0] == c[1] == c[2]}) > 50  # the depth's greys
    assert len({mask_colour(i) for i in range(12)}) == 12


def test_a_ground_truth_run_out_has_no_depth_pictures(tmp_path, convex_backend):
    assert main(["run", str(TREE), *IMAGE_HEAP, "--out", str(tmp_path)]) == 0
    assert (tmp_path / "before.png").is_file()
    assert not list(tmp_path.rglob("*_depth.png"))
