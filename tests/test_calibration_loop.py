"""The GQ-CNNs' calibration meets the loop: its plans are made on the learned segmenter's
masks of the noisy image, and a rollout succeeds when an object leaves the bin (issue 21)."""

from __future__ import annotations

import numpy as np
import pytest

from bt_search.cli import main
from bt_search.learning import data as ds
from bt_search.learning import grasps
from primitives.learned import gqcnn as gq
from primitives.learned.checkpoint import default_path


@pytest.fixture(scope="module")
def scene():
    it = ds.scenes(1, 7, "train", sizes=(8, 8), objects="convex")
    i, b, obs = next(it)
    yield b, obs
    it.close()


def test_plan_masks_are_the_segmenters_or_the_simulators(scene):
    b, obs = scene
    learned = grasps.plan_masks(obs, "learned")
    true = grasps.plan_masks(obs, "true")
    assert 1 <= len(learned) <= grasps.ROLLOUT_OBJECTS and len(true) == grasps.ROLLOUT_OBJECTS
    areas = [int(m.sum()) for _, m in learned]
    assert areas == sorted(areas, reverse=True) and areas[-1] >= grasps.ROLLOUT_MIN_AREA
    # true masks are the simulator's visible masks, by object id
    modal = {o.id: o.modal for o in obs.ground_truth.objects}
    assert all(np.array_equal(m, modal[i]) for i, m in true)
    # learned ones are the segmenter's segments of the image, by mask id
    from bt_search.run.perception import Perception

    segs = {m.id: m.mask for m in Perception().segment(obs, "learned", 1)}
    assert all(np.array_equal(m, segs[i]) for i, m in learned)
    with pytest.raises(ValueError, match="unknown masks 'modal'"):
        grasps.plan_masks(obs, "modal")


def test_a_learned_mask_rollout_counts_any_object_lifted(scene):
    b, obs = scene
    policy = gq.load_gqcnn(default_path("gqcnn-suction"), "gqcnn-suction")
    mid, mask = grasps.plan_masks(obs, "learned")[0]
    g, why = policy.plan(obs.depth, obs.K, obs.T_world_camera, mask, mid, obs.bin.floor_z)
    assert g is not None, why
    b.reset(b.heap)
    b.start(g)
    r = b.poll()
    b.reset(b.heap)
    lifted = r is not None and r.lifted is not None
    assert grasps.rollout(b, g, of_object=False) is lifted
    # read as a true id, the mask id names whatever object has that id
    assert grasps.rollout(b, g, of_object=True) is (lifted and r.lifted == mid)


def _obs_of(seed: int):
    """The first calibration scene of ``seed`` (what ``calibrate(count=1)`` plans on)."""
    it = ds.scenes(1, seed, "train", objects="convex")
    _, _, obs = next(it)
    it.close()
    return obs


def test_calibrate_records_the_masks_it_planned_on(monkeypatch):
    seen = []
    real = grasps.plan_masks
    monkeypatch.setattr(
        grasps,
        "plan_masks",
        lambda obs, m, limit=grasps.ROLLOUT_OBJECTS: seen.append((m, limit)) or real(obs, m, limit),
    )
    policy = gq.load_gqcnn(default_path("gqcnn-suction"), "gqcnn-suction")
    out = grasps.calibrate(policy, count=1, seed=3, objects="convex")
    # every segment's chosen grasp, one rollout each
    assert seen == [("learned", None)] and out["calibration_heaps"]["masks"] == "learned"
    assert 0 < out["calibration_rollouts"] <= len(real(_obs_of(3), "learned", None))


def test_train_calibrate_usage_errors(tmp_path, capsys):
    assert main(["train", "gqcnn-pj"]) == 2
    assert "--data and --out required (or --calibrate FILE)" in capsys.readouterr().err
    assert main(["train", "segmenter", "--calibrate", str(tmp_path / "x.pt")]) == 2
    assert "--calibrate is for the GQ-CNNs" in capsys.readouterr().err
    assert main(["train", "gqcnn-pj", "--calibrate", str(tmp_path / "x.pt")]) == 2
    assert f"--calibrate {tmp_path / 'x.pt'}: no such checkpoint" in capsys.readouterr().err
    p = tmp_path / "x.pt"
    p.write_bytes(b"")
    assert main(["train", "gqcnn-pj", "--calibrate", str(p), "--out", str(p)]) == 2
    assert "give no --data or --out" in capsys.readouterr().err


def test_learned_sampling_masks_are_segments_labelled_by_their_majority_object(scene):
    b, obs = scene
    from bt_search.run.perception import Perception

    pairs = grasps.sampling_masks(obs, "learned")
    segs = [m.mask for m in Perception().segment(obs, "learned", grasps.MIN_AREA)]
    assert pairs and all(any(np.array_equal(m, s) for s in segs) for _, m in pairs)
    for o, m in pairs:
        share = np.count_nonzero(m & o.modal) / np.count_nonzero(m)
        others = [np.count_nonzero(m & p.modal) for p in obs.ground_truth.objects if p.id != o.id]
        assert share >= grasps.MAJORITY and all(x <= np.count_nonzero(m & o.modal) for x in others)
    true = grasps.sampling_masks(obs, "true")
    assert all(m is o.modal for o, m in true)


def test_grasps_data_on_learned_masks_differs_and_is_labelled(tmp_path):
    out = {}
    for masks in ("true", "learned"):
        arrays = grasps.generate(1, 11, "train", objects="convex", masks=masks)
        out[masks] = arrays
        assert len(arrays["suction_label"]) > 0
        assert set(np.unique(arrays["suction_label"])) <= {0, 1}
    # the same scene, candidates drawn in other masks: other crops
    assert not np.array_equal(out["true"]["suction_crops"], out["learned"]["suction_crops"])


def test_data_masks_is_for_grasps_only(tmp_path, capsys):
    argv = ["data", "segmentation", "--count", "1", "--out", str(tmp_path / "d")]
    assert main([*argv, "--masks", "learned"]) == 2
    assert "--masks is for grasps data" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_mined_samples_are_the_policys_best_scored_candidates(scene):
    """--from-policy: each learned segment's samples are the top candidates of the loop's
    own plan there (the network scores the mined crops as the plan scored them), labelled
    on the segment's majority object."""
    b, obs = scene
    policies = grasps.loop_policies()
    labeller = grasps.Labeller()
    out = grasps.policy_samples(b, obs, 0, 3, labeller, policies)
    pairs = grasps.sampling_masks(obs, "learned")
    assert out["suction_crops"] and out["pj_crops"]
    for prefix, policy in policies.items():
        got = np.concatenate(out[f"{prefix}_quality"])
        assert len(got) <= len(pairs) * grasps.POLICY_TOP[prefix]
        objects = {int(x) for a in out[f"{prefix}_object"] for x in a}
        assert objects <= {o.id for o, _ in pairs}
        # the crops are the plan's: the network's scores of them are the plan's best ones
        crops = np.concatenate(out[f"{prefix}_crops"]).astype(np.float32)
        scal = np.concatenate(out[f"{prefix}_scalars"])
        scored = policy.predict(crops, scal)
        assert scored.min() >= 0
        o, mask = pairs[0]
        k = len(out[f"{prefix}_quality"][0])
        rng = np.random.default_rng([3, 0, int(o.id), 0x3F0C])
        seeds = [int(rng.integers(2**31)) for _ in range(2 if prefix == "pj" else 4)]
        g, _ = policy.plan(
            obs.depth,
            obs.K,
            obs.T_world_camera,
            mask,
            o.id,
            obs.bin.floor_z,
            seed=seeds[0] if prefix == "pj" else seeds[2],
        )
        best = np.sort(policy.last[2])[::-1][:k]
        np.testing.assert_allclose(np.sort(scored[:k])[::-1], best, atol=2e-3)
        assert {0, 1} >= set(np.unique(np.concatenate(out[f"{prefix}_label"])))


def test_rollout_labels_are_what_the_simulator_lifts(scene):
    """--labels rollout: a candidate's label is whether it, executed from the heap at rest
    through the backend's own protocol (its noise seeded per candidate), lifts an object
    out; the same seed gives the same labels, and the backend is left at its heap."""
    b, obs = scene
    img = gq.DepthImage.of(obs.depth, obs.K, obs.T_world_camera, obs.bin.floor_z)
    rng = np.random.default_rng(0)
    sets = []  # the most visible object with both kinds of candidate
    for o in sorted(obs.ground_truth.objects, key=lambda o: -int(o.modal.sum())):
        geom = gq.MaskGeometry(o.modal)
        sets = [
            ("suction", gq.sample_suction_candidates(img, geom, 6, rng)),
            ("jaws", gq.sample_jaw_candidates(img, geom, 6, rng)),
        ]
        if all(len(c) for _, c in sets):
            break
    found = {}
    for name, cand in sets:
        assert len(cand) > 0
        q = grasps.rollout_labels(b, img, cand, seed=5)
        assert set(np.unique(q)) <= {0.0, 1.0}
        np.testing.assert_array_equal(q, grasps.rollout_labels(b, img, cand, seed=5))
        assert len(b.world.bodies) == len(b.heap.poses)  # reset to the heap, nothing gone
        for k in range(len(cand)):
            b.reset(b.heap, 5 + k)
            b.start(gq.candidate_grasp(img, cand, k, object_id=-1))
            r = b.poll()
            assert (r.lifted is not None) == bool(q[k]), (name, k, r.outcome)
        found[name] = q
    b.reset(b.heap)
    # suction on a well visible object of a heap of 8 lifts something
    assert found["suction"].any()


def test_rollout_labelled_data_records_how_it_was_labelled(tmp_path, capsys):
    out = tmp_path / "r"
    argv = ["data", "grasps", "--count", "1", "--seed", "4", "--objects", "convex"]
    assert main([*argv, "--labels", "rollout", "--out", str(out)]) == 0
    capsys.readouterr()
    meta = ds.read_meta(out, "grasps")
    assert meta["labels"] == "rollout"
    arrays = ds.read_shards(out)
    for prefix in ("pj", "suction"):
        q = arrays[f"{prefix}_quality"]
        assert len(q) > 0 and set(np.unique(q)) <= {0.0, 1.0}
        np.testing.assert_array_equal(arrays[f"{prefix}_label"], q.astype(np.uint8))
    # at most ROLLOUT_PER_OBJECT candidates an object, none thinned
    objects = len(np.unique(arrays["pj_object"]))
    assert len(arrays["pj_quality"]) <= objects * sum(grasps.ROLLOUT_PER_OBJECT["pj"])
    # --labels is for grasps data only
    bad = ["data", "segmentation", "--count", "1", "--labels", "rollout"]
    assert main([*bad, "--out", str(tmp_path / "s")]) == 2
    assert "--labels is for grasps data" in capsys.readouterr().err


def test_train_takes_several_grasps_data_sets_of_one_object_set(tmp_path, capsys):
    base, mined, other = tmp_path / "base", tmp_path / "mined", tmp_path / "other"
    assert (
        main(
            [
                "data",
                "grasps",
                "--count",
                "1",
                "--seed",
                "2",
                "--objects",
                "convex",
                "--out",
                str(base),
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "data",
                "grasps",
                "--count",
                "1",
                "--seed",
                "3",
                "--objects",
                "convex",
                "--from-policy",
                "--out",
                str(mined),
            ]
        )
        == 0
    )
    capsys.readouterr()
    meta = ds.read_meta(mined, "grasps")
    assert meta["masks"] == "learned" and meta["from_policy"]["gqcnn-pj"]
    metas, arrays = grasps.read_data("gqcnn-suction", [base, mined])
    n = [len(ds.read_shards(d)["suction_label"]) for d in (base, mined)]
    assert len(arrays["suction_label"]) == sum(n)
    scenes = arrays["suction_scene"]
    assert (scenes[: n[0]] < grasps.SCENE_OFFSET).all() and (
        scenes[n[0] :] >= grasps.SCENE_OFFSET
    ).all()
    # a data set of another object set is refused, in one line
    assert (
        main(
            [
                "data",
                "grasps",
                "--count",
                "1",
                "--seed",
                "2",
                "--objects",
                "concave",
                "--out",
                str(other),
            ]
        )
        == 0
    )
    capsys.readouterr()
    argv = [
        "train",
        "gqcnn-suction",
        "--data",
        str(base),
        "--data",
        str(other),
        "--out",
        str(tmp_path / "m.pt"),
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"--data {other}: drawn from the object set 'concave'" in err and "\n" not in err.strip()
    # several --data are for the GQ-CNNs only; --from-policy for grasps data only
    argv = ["train", "segmenter", "--data", str(base), "--data", str(mined), "--out", "x.pt"]
    assert main(argv) == 2 and "one --data" in capsys.readouterr().err
    argv = ["data", "segmentation", "--count", "1", "--from-policy", "--out", str(tmp_path / "s")]
    assert main(argv) == 2 and "--from-policy is for grasps data" in capsys.readouterr().err
    # --inputs is for the GQ-CNNs; a mask channel needs data that stored the masks
    argv = ["train", "segmenter", "--data", str(base), "--out", "x.pt", "--inputs", "depth"]
    assert main(argv) == 2 and "--inputs is for the GQ-CNNs" in capsys.readouterr().err
    assert ds.read_shards(mined)["pj_masks"].shape == ds.read_shards(mined)["pj_crops"].shape
    old = tmp_path / "old"
    arrays = {k: v for k, v in ds.read_shards(mined).items() if not k.endswith("_masks")}
    ds.write_shard(old, 0, arrays)
    (old / "meta.json").write_text((mined / "meta.json").read_text())
    argv = ["train", "gqcnn-pj", "--data", str(old), "--out", str(tmp_path / "m.pt")]
    assert main([*argv, "--inputs", "depth+mask"]) == 2
    err = capsys.readouterr().err
    assert "--inputs depth+mask: the data set has no pj_masks" in err and "\n" not in err.strip()


def _episode_bench(
    tmp_path, split: str, digest: str, n: int = 400, perception: str = "image", cem=None
):
    """A hand-made bench of image-only episodes on a real heap file of ``split``: suction
    steps whose lifts follow a known Platt map of the raw score."""
    import gzip
    import json as js

    from primitives.learned.gqcnn.calibration import calibrated

    heaps = tmp_path / f"heaps_{split}.jsonl.gz"
    if not heaps.exists():
        assert main(["heaps", "generate", "--size", "3", "--count", "1", "--seed", "1",
                     "--split", split, "--out", str(heaps)]) == 0  # fmt: skip
    rng = np.random.default_rng(0)
    cal = gq.load_gqcnn(tmp_path / "gqcnn_suction.pt", "gqcnn-suction").calibration
    steps = []
    for _ in range(n):
        p = float(rng.uniform(0.02, 0.98))
        true_q = float(calibrated(np.array([p]), (2.0, -1.0))[0])
        q = float(calibrated(np.array([p]), cal)[0])  # what the step records
        lifted = bool(rng.random() < true_q)
        steps.append({"primitive": "suction", "quality": round(q, 6),
                      "outcome": "lifted" if lifted else "failed"})  # fmt: skip
    rec = {"tree": "t", "tree_file": "t.yaml", "index": 0, "heap_file": str(heaps),
           "steps": steps, "backend_options": {"perception": perception},
           "models": {"gqcnn-suction": digest}}  # fmt: skip
    if cem is not None:  # what a bench records under BT_SEARCH_CEM
        rec["models"]["gqcnn-cem"] = cem
    run = tmp_path / f"run_{split}_{perception}_{digest[:4]}{'_' + cem if cem else ''}"
    run.mkdir()
    with gzip.open(run / "results.jsonl.gz", "wt") as f:
        f.write(js.dumps(rec) + "\n")
    return run


def test_calibration_from_episodes_fits_the_executed_grasps(tmp_path, capsys):
    """train --calibrate FILE --episodes RUN: the steps' qualities are mapped back to the
    network's probability and the Platt map is refitted on their outcomes; runs of another
    checkpoint, of test heaps or with ground truth are refused in one line."""
    import shutil

    ckpt = tmp_path / "gqcnn_suction.pt"
    shutil.copy(default_path("gqcnn-suction"), ckpt)
    digest = grasps._digest(ckpt)
    run = _episode_bench(tmp_path, "train", digest)
    from bt_search.study.compare import load_run
    from bt_search.study.datasets import read_header

    runs = [(str(run), load_run(run))]
    rows = grasps.episode_rows(runs, "gqcnn-suction", ckpt, lambda f: read_header(f)["split"])
    assert len(rows) == 400 and all(0 < p < 1 for p, _ in rows)
    argv = ["train", "gqcnn-suction", "--calibrate", str(ckpt), "--episodes", str(run)]
    assert main(argv) == 0
    capsys.readouterr()
    a, b = gq.load_gqcnn(ckpt, "gqcnn-suction").calibration
    assert abs(a - 2.0) < 0.5 and abs(b + 1.0) < 0.5  # the map the lifts were drawn from
    # the checkpoint changed: its episodes no longer match it
    assert main(argv) == 2
    assert "calibrate from episodes of the checkpoint as it is" in capsys.readouterr().err
    digest = grasps._digest(ckpt)
    bad_runs = (
        (_episode_bench(tmp_path, "test", digest), "not 'train'"),
        (_episode_bench(tmp_path, "train", digest, perception="ground_truth"), "not an image-only"),
    )
    capsys.readouterr()
    for bad, why in bad_runs:
        err_argv = ["train", "gqcnn-suction", "--calibrate", str(ckpt), "--episodes", str(bad)]
        assert main(err_argv) == 2
        err = capsys.readouterr().err
        assert why in err and err.count("\n") == 1
    assert main(["train", "gqcnn-pj", "--episodes", str(run)]) == 2
    assert "--episodes RUN is for --calibrate FILE" in capsys.readouterr().err


def test_eval_scores_the_network_against_rollout_labels_too():
    """``eval gqcnn-*`` reports the classification against rollout labels (the candidates
    of the loop's masks, each executed) beside the mesh labels' one."""
    out = grasps.evaluate("gqcnn-suction", 1, 1000, None, objects="convex")
    r = out["rollout_labels"]
    assert r is not None and r["samples"] > 0 and r["scenes"] == 1
    assert 0.0 <= r["positive_fraction"] <= 1.0
    assert 0.0 <= r["balanced_accuracy"] <= 1.0 and 0.0 <= r["auc"] <= 1.0
    assert out["test_samples"] > 0  # the mesh labels' classification is still there
