"""Image-only perception: the sensor model, the hidden ground truth, actions on masks, the
classical segmenter, and the segmenter's data, network and evaluation."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from hand_heaps import two_boxes

from backends.pybullet.backend import PybulletBackend
from backends.pybullet.sensor import SensorNoise
from bt_search.cli import main
from primitives.segmentation import labels_to_masks, segment_classical
from primitives.types import SuctionGrasp


@pytest.fixture(scope="module")
def image_backend():
    b = PybulletBackend(perception="image", target_views=3)
    yield b
    b.close()


def test_sensor_noise_is_seeded_grows_with_depth_and_drops_edges():
    noise = SensorNoise()
    depth = np.full((60, 80), 0.6, np.float32)
    depth[:, 40:] = 0.9  # a 30 cm step: the far side's first column is an occluding edge
    rgb = np.full((60, 80, 3), 128, np.uint8)
    K = np.array([[400.0, 0, 39.5], [0, 400.0, 29.5], [0, 0, 1]])
    a = noise.apply(rgb, depth, K, np.random.default_rng(3))
    b = noise.apply(rgb, depth, K, np.random.default_rng(3))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    d = a[1]
    near, far = d[:, 2:38], d[:, 44:78]
    near, far = near[near > 0] - 0.6, far[far > 0] - 0.9
    assert 0.7 * noise.sigma(0.6) < near.std() < 1.3 * noise.sigma(0.6)
    assert far.std() > near.std()  # sigma grows with depth
    edge = d[:, 40]
    assert (edge == 0).mean() > 0.3 > (d[:, 50] == 0).mean()  # dropout at the step's far side
    assert not np.array_equal(a[0], rgb)


def test_image_observation_hides_the_truth_and_is_reproducible(image_backend):
    heap = image_backend.generate_heap(8, 5)
    image_backend.reset(heap, seed=11)
    obs = image_backend.observe()
    assert obs.ground_truth is None
    assert len(obs.target_views) == 3
    assert all(v.mask.any() and v.rgb.shape[:2] == v.mask.shape for v in obs.target_views)
    assert (obs.depth == 0).any()  # dropout: the sensor returns nothing somewhere
    truth = image_backend.observe_with_truth()
    assert truth.ground_truth is not None and truth.ground_truth.target_id == heap.target
    image_backend.reset(heap, seed=11)
    again = image_backend.observe()
    assert np.array_equal(again.depth, obs.depth) and np.array_equal(again.rgb, obs.rgb)
    assert all(
        np.array_equal(x.rgb, y.rgb)
        for x, y in zip(obs.target_views, again.target_views, strict=True)
    )


def test_ground_truth_observations_keep_their_exact_images():
    with PybulletBackend() as b:
        heap = b.generate_heap(5, 2)
        clean = b.observe()
        assert clean.ground_truth is not None and not clean.target_views
        with PybulletBackend(perception="image") as img:
            img.reset(heap)
            exact = img.observe_with_truth(noisy=False)
        assert np.array_equal(clean.depth, exact.depth)
        assert np.array_equal(clean.rgb, exact.rgb)


def test_an_action_on_a_mask_acts_on_the_object_under_it(image_backend):
    heap = two_boxes(image_backend)
    image_backend.reset(heap)
    truth = image_backend.observe_with_truth(noisy=False)
    o = truth.ground_truth.by_id(1)
    top = o.pose[:3, 3]  # the ray comes down from 5 cm above the point
    # a mask id (7) that is no object id: the backend finds object 1 under the cup
    grasp = SuctionGrasp(object_id=7, point=tuple(top), quality=0.9)
    assert image_backend.touched(grasp) == 1
    image_backend.start(dataclasses.replace(grasp, point=(0.0, -0.12, 0.01)))
    result = image_backend.poll()
    assert result.touched is None and result.outcome == "nothing"
    assert "no object" in result.message


def test_classical_segmenter_separates_apart_objects(image_backend):
    heap = two_boxes(image_backend)
    image_backend.reset(heap)
    obs = image_backend.observe_with_truth()
    masks = labels_to_masks(segment_classical(obs.depth, obs.K, obs.T_world_camera, obs.bin), 30)
    assert len(masks) == 2
    for o in obs.ground_truth.objects:
        best = max(masks, key=lambda m: (m & o.modal).sum())
        iou = (best & o.modal).sum() / (best | o.modal).sum()
        assert iou > 0.85


def test_segmentation_data_are_seeded_and_train_writes_a_checkpoint(tmp_path, capsys):
    for name in ("a", "b"):
        assert main(["data", "segmentation", "--count", "3", "--seed", "4",
                     "--out", str(tmp_path / name)]) == 0  # fmt: skip
    za = np.load(tmp_path / "a" / "shard_000.npz")
    zb = np.load(tmp_path / "b" / "shard_000.npz")
    assert za["x"].shape == (3, 3, 240, 320) and za["labels"].shape == (3, 240, 320)
    assert np.array_equal(za["x"], zb["x"]) and np.array_equal(za["labels"], zb["labels"])
    meta = json.loads((tmp_path / "a" / "meta.json").read_text())
    assert meta["split"] == "train" and meta["kind"] == "segmentation"
    # without --objects: the set the shipped models were trained on (the bin's default)
    assert meta["object_set"]["name"] == "concave"
    capsys.readouterr()
    ckpt = tmp_path / "seg.pt"
    assert main(["train", "segmenter", "--data", str(tmp_path / "a"), "--epochs", "6",
                 "--out", str(ckpt)]) == 0  # fmt: skip
    loss = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["loss"]
    assert len(loss) == 6 and all(np.isfinite(loss))  # tests/test_segmenter_training.py: it learns
    from primitives.learned.segmenter import load_segmenter

    model = load_segmenter(ckpt)
    assert model.meta["data"]["object_set"] == meta["object_set"]  # what eval tests it on
    obs_x = za["x"][0].astype(np.float32)
    assert obs_x.shape[0] == 3
    import torch

    out = model.net(torch.zeros(2, 3, 64, 96))
    assert tuple(out.shape) == (2, 3, 64, 96)


def test_average_precision_scores_perfect_and_empty_predictions():
    from bt_search.learning.segmentation import average_precision, iou_matrix

    g = [np.zeros((4, 4), bool) for _ in range(2)]
    g[0][:2] = True
    g[1][2:] = True
    assert average_precision([(iou_matrix(g, g), [0.9, 0.8], 2)], 0.5) == pytest.approx(1.0)
    assert average_precision([(iou_matrix([], g), [], 2)], 0.5) == 0.0
    half = [g[0]]  # one of two found: recall 0.5 at precision 1
    assert average_precision([(iou_matrix(half, g), [0.9], 2)], 0.5) == pytest.approx(51 / 101)


def test_missing_and_corrupt_checkpoints_are_one_line_errors(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    for path, words in ((tmp_path / "none.pt", "no such model checkpoint"),
                        (bad, "not a readable model checkpoint")):  # fmt: skip
        assert main(["eval", "segmenter", "--checkpoint", str(path), "--count", "1"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and str(path) in err and words in err


def test_eval_checks_its_object_set_before_any_scene(capsys):
    assert main(["eval", "segmenter", "--count", "1", "--objects", "concav"]) == 2
    err = capsys.readouterr().err
    assert err == (
        "bt-search: error: unknown object set 'concav' (known: convex, concave);"
        " did you mean 'concave'?\n"
    )


def test_the_shipped_segmenter_beats_the_classical_baseline():
    from bt_search.learning.segmentation import evaluate

    m = evaluate("segmenter", 4, 2026, None)  # models/segmenter.pt on 4 test-split scenes
    # of the set it was trained on, which it records: the concave set
    assert m["split"] == "test" and m["scenes"] == 4 and m["objects"] == "concave"
    assert m["ap50"] > m["baseline_ap50"] + 0.05
    # 0.668 on 100 test scenes of the concave set (models/README.md; 0.954 on the convex
    # set, where issue 12's 0.8 was set): nested, hollow and ringed objects split and merge
    assert m["ap50"] >= 0.6
