"""The Siamese target recognizer: data, network, training, checkpoints, the shipped model."""

from __future__ import annotations

# first: importing primitives pins the CPU kernels before numpy loads
import primitives  # noqa: F401

# isort: split

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from bt_search.errors import SearchError  # noqa: E402
from bt_search.learning import recognition as rec  # noqa: E402
from primitives.learned.checkpoint import CheckpointError, default_path  # noqa: E402
from primitives.learned.recognizer import (  # noqa: E402
    N_STATS,
    SIZE,
    crop,
    load_recognizer,
    make_network,
    network_input,
)
from primitives.types import Observation, TargetView  # noqa: E402

SHIPPED = default_path("recognizer")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def blob_image(colour, centre, radii, shape=(240, 320)):
    """A colour image with one ellipse of ``colour`` on the bin's grey, and its mask."""
    H, W = shape
    v, u = np.mgrid[:H, :W]
    mask = ((v - centre[0]) / radii[0]) ** 2 + ((u - centre[1]) / radii[1]) ** 2 <= 1
    rgb = np.full((H, W, 3), 31, np.uint8)
    rgb[mask] = colour
    return rgb, mask


def fake_data(path: Path, models: int = 6, seed: int = 0) -> Path:
    """A small recognition data set of coloured ellipses (no simulator), in the real format."""
    rng = np.random.default_rng(seed)
    colours = rng.integers(40, 255, size=(models, 3))
    radii = rng.integers(6, 20, size=(models, 2))
    bank_col, bank_cov, bank_model = [], [], []
    crop_col, crop_cov, crop_model, crop_scene, crop_target = [], [], [], [], []
    for j in range(models):
        for _ in range(3):
            rgb, m = blob_image(colours[j], (120, 160), radii[j])
            c, v = crop(rgb, m)
            bank_col.append(rec._u8(c))
            bank_cov.append(rec._u8(v))
            bank_model.append(j)
        for s in range(2):
            rgb, m = blob_image(colours[j], (100 + 20 * s, 150), radii[j] * 0.9)
            c, v = crop(rgb, m)
            crop_col.append(rec._u8(c))
            crop_cov.append(rec._u8(v))
            crop_model.append(j)
            crop_scene.append(s + 1)
            crop_target.append(j == 0)
    arrays = {
        "crop_col": np.stack(crop_col),
        "crop_cov": np.stack(crop_cov),
        "crop_model": np.array(crop_model, np.int32),
        "crop_scene": np.array(crop_scene, np.int32),
        "crop_visible": np.ones(len(crop_model), np.float32),
        "crop_target": np.array(crop_target),
        "tview_col": np.stack(bank_col[:3]),
        "tview_cov": np.stack(bank_cov[:3]),
        "tview_scene": np.array([1, 1, 1], np.int32),
        "bank_col": np.stack(bank_col),
        "bank_cov": np.stack(bank_cov),
        "bank_model": np.array(bank_model, np.int32),
    }
    path.mkdir(parents=True)
    np.savez_compressed(path / "shard_000.npz", **arrays)
    meta = {
        "kind": "recognition",
        "count": 2,
        "seed": seed,
        "split": "train",
        "models": [f"m{j}" for j in range(models)],
        "colors": (colours / 255.0).tolist(),
    }
    (path / "meta.json").write_text(json.dumps(meta))
    return path


def test_data_is_a_function_of_the_seed(tmp_path, monkeypatch):
    monkeypatch.setattr(rec, "VIEWS_PER_MODEL", 1)
    monkeypatch.setattr(rec, "SHARD_SCENES", 1)
    a = rec.make_data(tmp_path / "a", 2, 5, "train")
    b = rec.make_data(tmp_path / "b", 2, 5, "train")
    assert a["crops"] == b["crops"] > 0
    da, db = rec.load_data(tmp_path / "a"), rec.load_data(tmp_path / "b")
    keys = [k for k in da if k != "meta"]
    assert {"crop_col", "crop_cov", "bank_col", "tview_col"} <= set(keys)
    for k in keys:
        np.testing.assert_array_equal(da[k], db[k], err_msg=k)
    assert da["crop_col"].shape[1:] == (3, SIZE, SIZE)
    assert da["meta"]["models"] == db["meta"]["models"]
    assert da["meta"]["split"] == "train"
    assert len(da["bank_model"]) == len(da["meta"]["models"])  # one view per model


def test_augmentation_is_seeded_and_occludes_20_to_80_percent(tmp_path):
    d = rec.load_data(fake_data(tmp_path / "d"))
    x = rec._to_input(d["bank_col"], d["bank_cov"], torch.device("cpu"))
    occ = np.ones(len(x), bool)
    outs = []
    for _ in range(2):
        g = torch.Generator()
        g.manual_seed(3)
        outs.append(rec.augment(x, g, occ, rotate=False))
    torch.testing.assert_close(outs[0], outs[1], rtol=0, atol=0)
    kept = outs[0][:, 3].sum(dim=(1, 2)) / x[:, 3].sum(dim=(1, 2))
    assert bool(((kept >= 0.18) & (kept <= 0.82)).all()), kept


def test_forward_shapes_and_scores():
    net = make_network(width=8, embed=16, hidden=32)
    x = torch.zeros(5, 4, SIZE, SIZE)
    e = net.embed(x)
    assert e.shape == (5, 16 + N_STATS)
    assert net.pair_logits(e, e[:3]).shape == (5, 3)
    assert net(x, x).shape == (5,)
    from primitives.learned.recognizer import Recognizer

    r = Recognizer(net)
    rgb, m = blob_image((200, 40, 40), (120, 160), (12, 18))
    views = [TargetView(rgb[100:140, 130:190].copy(), m[100:140, 130:190].copy())] * 5
    empty = np.zeros_like(m)
    s = r.scores(rgb, [m, empty, m], views)
    assert len(s) == 3 and all(0.0 <= v <= 1.0 for v in s)
    # the same mask twice in one batch: equal up to the kernels' row-dependent rounding
    assert s[1] == 0.0 and s[0] == pytest.approx(s[2], abs=1e-6)
    assert r.scores(rgb, [], views) == []
    assert r.scores(rgb, [m], []) == [0.0]


def test_crop_keeps_scale_and_masks_the_background():
    rgb, m = blob_image((10, 200, 30), (120, 160), (10, 10))
    c, v = crop(rgb, m)
    assert c.shape == (3, SIZE, SIZE) and v.shape == (SIZE, SIZE)
    assert abs(v.sum() * 9 - m.sum()) < 1e-3 * m.sum()  # pooled area = pixel area / POOL^2
    x = network_input(c[None], v[None])[0]
    assert float(x[:3][:, v == 0].abs().max()) == 0.0  # background: exactly the grey
    big_rgb, big = blob_image((10, 200, 30), (120, 160), (20, 20))
    assert crop(big_rgb, big)[1].sum() > 3 * v.sum()  # apparent size is kept


def _fixed_loss_and_auc(net, batches) -> tuple[float, float]:
    """Mean loss of ``batches``, each with its own fixed augmentation, without a step (the
    network in training mode: batch statistics, so the same batch gives the same loss), and
    the ROC AUC of their pair logits, same model against different models (the labels
    straight from the batches, not from the loss)."""
    cpu = torch.device("cpu")
    total, logits, same = 0.0, [], []
    for i, batch in enumerate(batches):
        g = torch.Generator()
        g.manual_seed(1000 + i)
        with torch.no_grad():
            loss, pair_logits, _ = rec._loss(net, batch, g, cpu)
        total += float(loss)
        logits.append(pair_logits.numpy().ravel())
        same.append((batch[2][:, None] == batch[5][None, :]).ravel())
    p, y = np.concatenate(logits), np.concatenate(same)
    auc = float((p[y][:, None] > p[~y][None, :]).mean())
    return total / len(batches), auc


def test_training_lowers_the_loss_by_a_wide_margin(tmp_path):
    """``rec.fit`` (the loop ``bt-search train recognizer`` runs) lowers the loss on two
    batches drawn before training and never trained on, and learns to tell the models
    apart there, for each of three seeds.

    A property with a margin, not one trajectory: on this CPU, 12 seeds pinned and 12 with
    native ATen and oneDNN gave after / before loss ratios of 0.11-0.48 (the mean over
    seeds 0-2: 0.16-0.18), 8 seeds AUCs of 0.996-1.0 (0.2-0.7 before); it passes under
    every setting of ``benchmarks/cpu_variants.py``. Skipping the optimiser step or
    shuffling the labels leaves the ratio near 1 (docs/perception.md, "Training on
    another CPU")."""
    d = rec.load_data(fake_data(tmp_path / "d"))
    cpu = torch.device("cpu")
    ratios, aucs = [], []
    for seed in range(3):
        torch.manual_seed(seed)
        net = make_network(width=8, embed=16, hidden=32)
        sampler = rec._Sampler(d, np.array([1, 2]), np.random.default_rng(seed))
        held_out = [sampler.batch(6) for _ in range(2)]
        before, _ = _fixed_loss_and_auc(net, held_out)
        g = torch.Generator()
        g.manual_seed(seed)
        losses = rec.fit(net, sampler, g, cpu, steps=40, lr=1e-2, group=6)
        assert len(losses) == 40 and all(np.isfinite(losses))
        after, auc = _fixed_loss_and_auc(net, held_out)
        ratios.append(after / before)
        aucs.append(auc)
    assert max(ratios) < 0.8 and float(np.mean(ratios)) < 0.5, ratios
    assert min(aucs) > 0.9, aucs


def test_checkpoint_round_trip(tmp_path, monkeypatch):
    monkeypatch.setattr(rec, "STEPS_PER_EPOCH", 3)
    monkeypatch.setattr(rec, "CONFIG", {"width": 8, "embed": 16, "hidden": 32})
    data = fake_data(tmp_path / "d")
    out = tmp_path / "r.pt"
    metrics = rec.train("recognizer", data, out, 2, "cpu", 0)
    assert len(metrics["loss_history"]) == 2
    assert set(metrics["validation"]) >= {"auc", "found_rate", "false_target_rate"}
    model = load_recognizer(out)
    blob = torch.load(out, weights_only=True)
    assert blob["config"] == {"width": 8, "embed": 16, "hidden": 32}
    assert blob["meta"]["epochs"] == 2
    assert model.combine == blob["meta"]["combine"] and model.bias == blob["meta"]["logit_bias"]
    again = load_recognizer(out)
    rgb, m = blob_image((200, 40, 40), (120, 160), (12, 18))
    views = [TargetView(rgb, m)]
    assert model.scores(rgb, [m], views) == again.scores(rgb, [m], views)


def test_calibration_puts_the_threshold_between_targets_and_the_rest():
    # targets' pair logits near -1 (score 0.27), the others' near -6: only a bias of about
    # +3.2 or more calls the targets, and one of more than about +8 would call the rest
    rng = np.random.default_rng(0)
    heaps = []
    for _ in range(20):
        logits = np.concatenate([rng.normal(-1, 0.1, (1, 5)), rng.normal(-6, 0.1, (6, 5))])
        heaps.append((logits, np.array([True] + [False] * 6), 0.9))
    rule, bias, report = rec.calibrate(heaps)
    assert rule == "max" and 3.2 < bias <= 6.0
    assert report["max"]["found_rate"] == 1.0 and report["max"]["false_target_rate"] == 0.0
    assert report["max"]["at_bias_0"]["found_rate"] == 0.0


def test_missing_or_corrupt_checkpoint_is_a_one_line_error(tmp_path):
    with pytest.raises(CheckpointError) as e:
        load_recognizer(tmp_path / "none.pt")
    assert "\n" not in str(e.value) and "none.pt" in str(e.value)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError) as e:
        load_recognizer(bad)
    assert "\n" not in str(e.value) and "bad.pt" in str(e.value)

    from bt_search.run.perception import Perception
    from primitives.types import ObjectMask

    rgb, m = blob_image((200, 40, 40), (120, 160), (12, 18))
    obs = Observation(
        rgb=rgb,
        depth=np.zeros(m.shape, np.float32),
        K=np.eye(3),
        T_world_camera=np.eye(4),
        target_views=(TargetView(rgb, m),),
    )
    service = Perception(checkpoints={"recognizer": bad})
    with pytest.raises(SearchError) as e:
        service.scores(obs, (ObjectMask.from_mask(0, m),), "siamese")
    assert "\n" not in str(e.value) and "bad.pt" in str(e.value)


@pytest.mark.skipif(not SHIPPED.exists(), reason="no shipped recognizer checkpoint")
def test_shipped_checkpoint_finds_the_target_in_test_split_heaps():
    from bt_search.learning.data import scenes

    model = load_recognizer(SHIPPED)
    checked = 0
    for _, _, obs in scenes(6, 4, "test", sizes=(8, 10)):
        gt = obs.ground_truth
        target = gt.by_id(gt.target_id)
        if target.visible_fraction < 0.6:
            continue
        objs = [o for o in gt.objects if o.modal.sum() >= rec.MIN_AREA]
        scores = model.scores(obs.rgb, [o.modal for o in objs], obs.target_views)
        best = objs[int(np.argmax(scores))]
        assert best.id == gt.target_id, scores
        checked += 1
        if checked == 2:
            break
    assert checked >= 1
