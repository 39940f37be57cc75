"""The segmenter's data, training and evaluation (``bt-search data segmentation``, ``train
segmenter``, ``eval segmenter``).

Data: seeded heaps of 4-20 objects from the training split, seen through the sensor model;
per scene the network input (height, valid, inside; :func:`network_input`) and the modal
label image (object id + 1 per visible pixel). Training: random crops with flips and
quarter turns (the camera looks straight down, so they are views the bin could give),
binary cross-entropy on the foreground and on the centreness inside objects. Evaluation:
fresh test-split heaps, instance AP against the modal masks of objects with at least
``MIN_GT_AREA`` visible pixels, for the network and the classical baseline on the same
images.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from bt_search.learning import data as ds
from primitives.learned.segmenter import boundary, centreness, network_input

KIND = "segmentation"
SHARD = 100
MIN_GT_AREA = 30
"""Objects with fewer visible pixels are not counted (the segment leaf's min_area)."""
CROP = 128
TRAIN_THREADS = 1
"""torch threads for CPU training: on the 2-core machine, shared with data generation, one
thread trained 2.6x faster than two (the GQ-CNN's measurement; the segmenter's epochs went
from ~5 to ~1.3 minutes)."""
DEFAULTS = {"epochs": 12, "batch": 8, "lr": 3e-3, "width": 16}


def _scene_arrays(obs) -> tuple[np.ndarray, np.ndarray]:
    x, _ = network_input(obs.depth, obs.K, obs.T_world_camera, obs.bin)
    labels = np.zeros(obs.depth.shape, np.int16)
    for o in obs.ground_truth.objects:
        labels[o.modal] = o.id + 1
    return x, labels


def make_data(out: Path, count: int, seed: int, split: str, objects=None) -> dict:
    """``bt-search data segmentation``: ``count`` scenes of the object set ``objects`` (an
    ``ObjectSet``; default: concave): the network's input (from depth) and instance labels,
    in shards under ``out``."""
    t0 = time.perf_counter()
    xs, ls = [], []
    shard = 0
    for _, _, obs in ds.scenes(count, seed, split, objects=objects):
        x, labels = _scene_arrays(obs)
        xs.append(x.astype(np.float16))
        ls.append(labels)
        if len(xs) == SHARD:
            ds.write_shard(out, shard, {"x": np.stack(xs), "labels": np.stack(ls)})
            shard, xs, ls = shard + 1, [], []
    if xs:
        ds.write_shard(out, shard, {"x": np.stack(xs), "labels": np.stack(ls)})
    ds.write_meta(out, KIND, count, seed, split, objects)
    return {"kind": KIND, "scenes": count, "seconds": round(time.perf_counter() - t0, 1)}


def _targets(labels: np.ndarray) -> np.ndarray:
    """(3,H,W) float32: foreground, boundary, centreness."""
    return np.stack([(labels > 0).astype(np.float32), boundary(labels), centreness(labels)])


def _batch(x, y, idx, rng, crop: int):
    H, W = x.shape[-2:]
    bx, by = [], []
    for i in idx:
        inside = x[i, 2] > 0
        vs, us = np.nonzero(inside)
        v = int(rng.integers(max(vs.min() - 8, 0), max(vs.max() - crop + 9, 1)))
        u = int(rng.integers(max(us.min() - 8, 0), max(us.max() - crop + 9, 1)))
        v, u = min(v, H - crop), min(u, W - crop)
        sl = (slice(v, v + crop), slice(u, u + crop))
        a, t = x[i][(slice(None), *sl)], y[i][(slice(None), *sl)]
        k = int(rng.integers(4))
        a, t = np.rot90(a, k, (1, 2)), np.rot90(t, k, (1, 2))
        if rng.random() < 0.5:
            a, t = a[:, :, ::-1], t[:, :, ::-1]
        bx.append(np.ascontiguousarray(a, dtype=np.float32))
        by.append(np.ascontiguousarray(t))
    return np.stack(bx), np.stack(by)


def loss_fn(torch, logits, y):
    """Cross-entropy on the foreground, on the boundary (its pixels weighted 3x), and on the
    centreness inside objects."""
    F = torch.nn.functional
    fg, edge, ce = y[:, 0], y[:, 1], y[:, 2]
    l_fg = F.binary_cross_entropy_with_logits(logits[:, 0], fg)
    pos = torch.tensor(3.0, device=logits.device)
    l_edge = F.binary_cross_entropy_with_logits(logits[:, 1], edge, pos_weight=pos)
    w = fg + 0.05
    l_ce = (F.binary_cross_entropy_with_logits(logits[:, 2], ce, reduction="none") * w).sum()
    return l_fg + l_edge + l_ce / w.sum()


def train(
    kind: str,
    data: Path,
    out: Path,
    epochs: int | None,
    device: str,
    seed: int,
    settings: dict | None = None,
) -> dict:
    """Train the segmenter on data set ``data``, writing its checkpoint to ``out`` after
    every epoch; ``settings`` overrides :data:`DEFAULTS` (batch, lr, width)."""
    import torch

    from primitives.determinism import environment
    from primitives.learned.checkpoint import save
    from primitives.learned.segmenter import make_network

    meta = ds.read_meta(data, KIND)
    arrays = ds.read_shards(data)
    x = arrays["x"].astype(np.float32)
    labels = arrays["labels"]
    y = np.stack([_targets(lab) for lab in labels])
    dev = ds.torch_setup(seed, device, threads=TRAIN_THREADS if device == "cpu" else None)
    cfg = {**DEFAULTS, **(settings or {})}
    cfg["epochs"] = epochs or cfg["epochs"]
    net = make_network(cfg["width"]).to(dev)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg["lr"], weight_decay=1e-4)
    n = len(x)
    steps_per_epoch = max(1, n // cfg["batch"])
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=cfg["lr"], total_steps=cfg["epochs"] * steps_per_epoch
    )
    rng = np.random.default_rng([seed, 0x5E6])
    t0 = time.perf_counter()
    history = []
    net.train()
    for epoch in range(cfg["epochs"]):
        order = rng.permutation(n)
        total = 0.0
        for s in range(steps_per_epoch):
            idx = order[s * cfg["batch"] : (s + 1) * cfg["batch"]]
            bx, by = _batch(x, y, idx, rng, min(CROP, x.shape[-2] // 16 * 16))
            logits = net(torch.from_numpy(bx).to(dev))
            loss = loss_fn(torch, logits, torch.from_numpy(by).to(dev))
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach())
        history.append(round(total / steps_per_epoch, 5))
        print(f"epoch {epoch + 1}/{cfg['epochs']}: loss {history[-1]:.4f}", flush=True)
        # a checkpoint after every epoch: a run cut short leaves its last finished epoch
        metrics = {
            "loss": history,
            "epochs_done": epoch + 1,
            "train_seconds": round(time.perf_counter() - t0, 1),
            "scenes": n,
        }
        save(
            out,
            "segmenter",
            {"width": cfg["width"]},
            net.state_dict(),
            {
                "command": ds.command_line(),
                "data": {k: meta[k] for k in ("count", "seed", "split", "command") if k in meta}
                | {"object_set": ds.drawn_from(meta)},
                "settings": cfg,
                "metrics": metrics,
                "environment": environment(),
            },
        )
    return metrics


# ---- evaluation -------------------------------------------------------------------------


def iou_matrix(pred: list[np.ndarray], gt: list[np.ndarray]) -> np.ndarray:
    """(P, G) IoU of every predicted mask with every ground-truth mask."""
    if not pred or not gt:
        return np.zeros((len(pred), len(gt)))
    P = np.stack([p.ravel() for p in pred]).astype(np.float32)
    G = np.stack([g.ravel() for g in gt]).astype(np.float32)
    inter = P @ G.T
    union = P.sum(1)[:, None] + G.sum(1)[None, :] - inter
    return inter / np.maximum(union, 1)


def average_precision(scenes: list[tuple[np.ndarray, list[float], int]], iou: float) -> float:
    """COCO-style AP at one IoU threshold (101-point interpolation) over all scenes.

    ``scenes``: (IoU matrix, prediction scores, number of ground-truth objects) per scene;
    each prediction matches the unmatched ground truth it overlaps most (by score order).
    """
    hits: list[tuple[float, bool]] = []
    n_gt = 0
    for M, scores, g in scenes:
        n_gt += g
        used = np.zeros(g, bool)
        for p in np.argsort(-np.asarray(scores), kind="stable"):
            best, j = iou, -1
            for k in range(g):
                if not used[k] and M[p, k] >= best:
                    best, j = M[p, k], k
            if j >= 0:
                used[j] = True
            hits.append((float(scores[p]), j >= 0))
    if n_gt == 0:
        return 0.0
    hits.sort(key=lambda t: -t[0])
    tp = np.cumsum([h for _, h in hits])
    fp = np.cumsum([not h for _, h in hits])
    recall = tp / n_gt
    precision = tp / np.maximum(tp + fp, 1)
    # precision envelope, sampled at 101 recall points
    env = np.maximum.accumulate(precision[::-1])[::-1] if len(precision) else precision
    ap = 0.0
    for r in np.linspace(0, 1, 101):
        k = np.searchsorted(recall, r, side="left")
        ap += env[k] if k < len(env) else 0.0
    return float(ap / 101)


def evaluate(
    kind: str, count: int | None, seed: int, checkpoint: Path | None, objects: str | None = None
) -> dict:
    """Instance AP of the segmenter (and the classical baseline) on ``count`` fresh
    test-split scenes of the object set ``objects`` (default: the set the checkpoint was
    trained on, :func:`~bt_search.learning.data.trained_on`)."""
    import torch

    from primitives.learned.checkpoint import default_path
    from primitives.learned.segmenter import load_segmenter
    from primitives.segmentation import labels_to_masks, segment_classical

    torch.set_num_threads(1)
    model = load_segmenter(checkpoint or default_path("segmenter"))
    objects = objects or ds.trained_on(model.meta)
    count = count or 100
    learned, classical = [], []
    seconds = []
    for _, _, obs in ds.scenes(count, seed, "test", objects=objects):
        gt = [o.modal for o in obs.ground_truth.objects if int(o.modal.sum()) >= MIN_GT_AREA]
        t0 = time.perf_counter()
        labels, conf = model.segment_scored(obs.depth, obs.K, obs.T_world_camera, obs.bin)
        seconds.append(time.perf_counter() - t0)
        pred = labels_to_masks(labels)
        learned.append((iou_matrix(pred, gt), conf, len(gt)))
        base = labels_to_masks(segment_classical(obs.depth, obs.K, obs.T_world_camera, obs.bin))
        classical.append((iou_matrix(base, gt), [1.0] * len(base), len(gt)))
    thresholds = np.arange(0.5, 0.96, 0.05)
    return {
        "ap50": round(average_precision(learned, 0.5), 4),
        "ap": round(float(np.mean([average_precision(learned, t) for t in thresholds])), 4),
        "baseline_ap50": round(average_precision(classical, 0.5), 4),
        "baseline_ap": round(
            float(np.mean([average_precision(classical, t) for t in thresholds])), 4
        ),
        "seconds_per_image": round(float(np.median(seconds)), 4),
        "scenes": count,
        "seed": seed,
        "split": "test",
        "objects": objects,
    }
