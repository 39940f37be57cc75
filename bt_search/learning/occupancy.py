"""The occupancy network's data, training and evaluation (``bt-search data occupancy``,
``train occupancy``, ``eval occupancy``).

Data: seeded heaps of 4-20 objects from the training split, kept **biased towards a hidden
target**: a scene whose target shows more than ``KEEP_VISIBLE`` of its amodal silhouette
is kept only with probability ``KEEP_OTHERS`` (a seeded draw per scene), so that most
examples are the case the network is for, while some visible targets remain. Each scene is
seen as one of the two pipelines sees it (a seeded draw): through the sensor model with
the target descriptor from its reference views (``--perception image``), or, in a share
``EXACT_SHARE``, in the exact rendering with the descriptor from the target's mesh (the
ground-truth runs). Per scene: the network input (height, valid, inside), the target
evidence plane (its colour back-projected from the views, or its visible mask with the
mesh: :func:`~primitives.learned.occupancy.observation_evidence`), the descriptor, the
label (the simulator's amodal mask of the target, ``ObjectState.amodal``), the target's
visible fraction, the descriptor's source and the heap size.

Training: the whole bin window with random flips (the camera looks straight down at the
bin's centre, so flipped images are views the bin could give); the loss is the cross-
entropy of the predicted distribution with the uniform distribution over the label's
pixels plus ``-log`` of the predicted mass inside the label (the quantity evaluated). The
last ``VALIDATION_SHARE`` of the scenes are held out: each epoch prints their mean mass
inside the label.

Evaluation: fresh test-split heaps (or a heap file's, the same heaps as a bench), each seen
both ways (``image``: sensor model and views;
``ground_truth``: exact images and mesh), reports the mean predicted mass inside the true
amodal mask over all heaps and over the heaps whose target is at most ``HIDDEN`` visible,
the IoU with it of the most probable pixels holding half the mass, how often the visible
object covering the most mass lies on the target (against Largest-First's largest visible
object), a uniform-over-the-heap baseline, and the seconds per prediction.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from bt_search.errors import UsageError
from bt_search.learning import data as ds

KIND = "occupancy"
SHARD = 100
KEEP_VISIBLE = 0.5
"""Scenes whose target is at most this visible are always kept."""
KEEP_OTHERS = 0.25
"""The probability that a scene with a more visible target is kept."""
EXACT_SHARE = 0.3
"""Share of scenes seen as ground-truth runs see them (exact image, mesh descriptor)."""
MAX_DRAWS = 20
"""At most this many scenes are drawn per scene kept (a set whose targets all show)."""
HIDDEN = 0.1
"""Targets at most this visible are the evaluation's hidden case (issue 22's target)."""
MIN_AREA = 30
"""Visible objects with fewer pixels are not ranked (the segment leaf's min_area)."""
VALIDATION_SHARE = 0.1
TRAIN_THREADS = 1
"""torch threads for CPU training (the segmenter's measurement: one thread is fastest on
the shared 2-core machine)."""
DEFAULTS = {"epochs": 12, "batch": 8, "lr": 2e-3, "width": 16, "mass_weight": 30.0}
SOURCES = ("views", "mesh")
EVIDENCE = 1
"""Target-evidence planes of the networks trained here."""


def scene_arrays(obs, source: str) -> dict:
    """One scene's arrays from an observation with ground truth: the network input, the
    target descriptor from ``source`` (``views`` or ``mesh``), the target's amodal mask,
    its visible fraction."""
    from primitives.learned import occupancy as occ

    gt = obs.ground_truth
    target = gt.by_id(gt.target_id)
    x, _ = occ.network_input(obs.depth, obs.K, obs.T_world_camera, obs.bin)
    if source == "views":
        d = occ.descriptor_from_views(obs.target_views, obs.K, obs.T_world_camera, obs.bin)
    else:
        m = target.mesh
        d = occ.descriptor_from_mesh(
            m.vertices, m.faces, obs.K, obs.T_world_camera, obs.bin, obs.depth.shape
        )
    return {
        "x": x.astype(np.float16),
        "evidence": occ.observation_evidence(obs, source).astype(np.float16),
        "amodal": np.asarray(target.amodal, bool),
        "descriptor": d.astype(np.float32),
        "visible": np.float32(target.visible_fraction),
        "source": np.int8(SOURCES.index(source)),
        "objects": np.int16(len(gt.objects)),
    }


def _keep(seed: int, i: int, visible: float) -> tuple[bool, str]:
    """Whether scene ``i`` is kept, and the source it is seen with (seeded by (seed, i))."""
    rng = np.random.default_rng([int(seed), int(i), 0x0CC])
    keep_draw, exact_draw = rng.random(2)
    keep = visible <= KEEP_VISIBLE or keep_draw < KEEP_OTHERS
    return bool(keep), ("mesh" if exact_draw < EXACT_SHARE else "views")


def make_data(out: Path, count: int, seed: int, split: str, objects=None) -> dict:
    """``bt-search data occupancy``: ``count`` kept scenes of the object set ``objects``
    (default: convex), biased towards hidden targets (see the module docstring), in
    shards under ``out``."""
    t0 = time.perf_counter()
    rows: list[dict] = []
    shard = kept = drawn = 0
    for i, b, obs in ds.scenes(count * MAX_DRAWS, seed, split, objects=objects):
        drawn += 1
        gt = obs.ground_truth
        keep, source = _keep(seed, i, gt.by_id(gt.target_id).visible_fraction)
        if not keep:
            continue
        if source == "mesh":  # the ground-truth runs' exact image of the same heap
            obs = b.observe_with_truth(noisy=False)
        rows.append(scene_arrays(obs, source))
        kept += 1
        if len(rows) == SHARD:
            ds.write_shard(out, shard, _stack(rows))
            shard, rows = shard + 1, []
        if kept == count:
            break
    if rows:
        ds.write_shard(out, shard, _stack(rows))
    ds.write_meta(
        out,
        KIND,
        kept,
        seed,
        split,
        objects,
        drawn=drawn,
        keep_visible=KEEP_VISIBLE,
        keep_others=KEEP_OTHERS,
        exact_share=EXACT_SHARE,
    )
    return {
        "kind": KIND,
        "scenes": kept,
        "drawn": drawn,
        "seconds": round(time.perf_counter() - t0, 1),
    }


def _stack(rows: list[dict]) -> dict[str, np.ndarray]:
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


def loss_fn(torch, logits, inside, label, mass_weight: float):
    """Mean over the batch of the cross-entropy with the uniform distribution on
    ``label`` plus ``mass_weight`` x ``-log`` (predicted mass inside ``label``);
    (B,H,W) ``logits``, bool ``inside`` and ``label`` (label within inside, non-empty)."""
    from primitives.learned.occupancy import masked_log_softmax

    logp = masked_log_softmax(torch, logits, inside).flatten(1)
    lab = label.flatten(1)
    n = lab.sum(1).clamp(min=1)
    safe = torch.where(lab, logp, torch.zeros_like(logp))
    ce = -(safe.sum(1) / n)
    inside_mass = torch.logsumexp(logp.masked_fill(~lab, float("-inf")), 1)
    return (ce - mass_weight * inside_mass).mean()


def _read_cropped(sets: list[Path]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scenes of data sets ``sets``, in order, cropped to their bin window (the union
    of their insides), read one shard at a time so that no full-size copy is held:
    (N,4,h,w) float16 inputs (the depth planes, then the evidence plane), (N,h,w) bool
    labels and (N,D) float32 descriptors."""
    from primitives.learned.segmenter import bin_window

    union = None
    for d in sets:
        for shard in ds.iter_shards(d, ("x", "evidence")):
            if "evidence" not in shard:
                raise UsageError(
                    f"{d}: an occupancy data set without the target evidence plane (made "
                    "before it was added): make it again with bt-search data occupancy"
                )
            inside = (shard["x"][:, 2] > 0).any(0)
            union = inside if union is None else union | inside
    v0, v1, u0, u1 = bin_window(union)
    xs, labels, descs = [], [], []
    for d in sets:
        for shard in ds.iter_shards(d, ("x", "evidence", "amodal", "descriptor")):
            planes = [shard["x"][..., v0:v1, u0:u1], shard["evidence"][:, None, v0:v1, u0:u1]]
            xs.append(np.concatenate(planes, 1))
            labels.append(shard["amodal"][:, v0:v1, u0:u1])
            descs.append(shard["descriptor"].astype(np.float32))
    return np.concatenate(xs), np.concatenate(labels), np.concatenate(descs)


def train(
    kind: str,
    data: Path,
    out: Path,
    epochs: int | None,
    device: str,
    seed: int,
    settings: dict | None = None,
) -> dict:
    """Train the occupancy network on data set ``data`` (or a list of them, made from
    other seeds: concatenated in order, the last held out), writing its checkpoint to
    ``out`` after every epoch; ``settings`` overrides :data:`DEFAULTS`."""
    import torch

    from primitives.determinism import environment
    from primitives.learned.checkpoint import save
    from primitives.learned.occupancy import DESCRIPTOR_SIZE, POOL, make_network

    sets = [Path(d) for d in (data if isinstance(data, list | tuple) else [data])]
    metas = [ds.read_meta(d, KIND) for d in sets]
    for d, m in zip(sets, metas, strict=True):
        if ds.drawn_from(m) != ds.drawn_from(metas[0]):
            raise UsageError(f"{d}: drawn from another object set than {sets[0]}")
    x, label, desc = _read_cropped(sets)
    inside = x[:, 2] > 0
    label &= inside
    usable = np.flatnonzero(label.reshape(len(label), -1).any(1))
    n_val = int(len(usable) * VALIDATION_SHARE) if len(usable) >= 10 else 0
    train_idx, val_idx = usable[: len(usable) - n_val], usable[len(usable) - n_val :]
    dev = ds.torch_setup(seed, device, threads=TRAIN_THREADS if device == "cpu" else None)
    cfg = {**DEFAULTS, **(settings or {})}
    cfg["epochs"] = epochs or cfg["epochs"]
    net = make_network(cfg["width"], DESCRIPTOR_SIZE, POOL, EVIDENCE).to(dev)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg["lr"], weight_decay=1e-4)
    steps_per_epoch = max(1, len(train_idx) // cfg["batch"])
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=cfg["lr"], total_steps=cfg["epochs"] * steps_per_epoch
    )
    rng = np.random.default_rng([seed, 0x0CC])
    t0 = time.perf_counter()
    history, val_history = [], []

    def tensors(idx, flips=None):
        bx, bi, bl = x[idx].astype(np.float32), inside[idx], label[idx]
        if flips is not None:
            bi, bl = bi.copy(), bl.copy()
            for j, (fv, fu) in enumerate(flips):
                for axis, f in ((-2, fv), (-1, fu)):
                    if f:
                        bx[j] = np.flip(bx[j], axis)
                        bi[j] = np.flip(bi[j], axis)
                        bl[j] = np.flip(bl[j], axis)
        t = [torch.from_numpy(np.ascontiguousarray(a)).to(dev) for a in (bx, bi, bl)]
        return t[0], torch.from_numpy(desc[idx]).to(dev), t[1], t[2]

    for epoch in range(cfg["epochs"]):
        net.train()
        order = rng.permutation(train_idx)
        total = 0.0
        for s in range(steps_per_epoch):
            idx = order[s * cfg["batch"] : (s + 1) * cfg["batch"]]
            flips = rng.random((len(idx), 2)) < 0.5
            bx, bd, bi, bl = tensors(idx, flips)
            loss = loss_fn(torch, net(bx, bd)[:, 0], bi, bl, cfg["mass_weight"])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach())
        history.append(round(total / steps_per_epoch, 5))
        line = f"epoch {epoch + 1}/{cfg['epochs']}: loss {history[-1]:.4f}"
        if len(val_idx):
            val_history.append(round(_val_mass(torch, net, tensors, val_idx), 4))
            line += f", held-out mass inside {val_history[-1]:.3f}"
        print(line, flush=True)
        metrics = {
            "loss": history,
            "val_mass_inside": val_history,
            "epochs_done": epoch + 1,
            "train_seconds": round(time.perf_counter() - t0, 1),
            "scenes": int(len(train_idx)),
            "held_out": int(len(val_idx)),
        }
        save(
            out,
            "occupancy",
            {
                "width": cfg["width"],
                "descriptor": DESCRIPTOR_SIZE,
                "pool": POOL,
                "evidence": EVIDENCE,
            },
            net.state_dict(),
            {
                "command": ds.command_line(),
                "data": _data_record(metas),
                "settings": cfg,
                "metrics": metrics,
                "environment": environment(),
            },
        )
    return metrics


def _data_record(metas: list[dict]) -> dict:
    """The checkpoint's record of its data sets: one set's count, seed, split, command and
    scenes drawn, or with several, ``sets`` of those and the total ``count``."""
    keys = ("count", "seed", "split", "command", "drawn")
    rows = [{k: m[k] for k in keys if k in m} for m in metas]
    stamp = {"object_set": ds.drawn_from(metas[0])}
    if len(rows) == 1:
        return rows[0] | stamp
    count = sum(int(r.get("count", 0)) for r in rows)
    return {"count": count, "split": rows[0].get("split"), "sets": rows} | stamp


def _val_mass(torch, net, tensors, idx) -> float:
    """Mean predicted mass inside the label over held-out scenes ``idx`` (eval mode)."""
    from primitives.learned.occupancy import masked_log_softmax

    net.eval()
    masses = []
    with torch.no_grad():
        for s in range(0, len(idx), 8):
            bx, bd, bi, bl = tensors(idx[s : s + 8])
            p = masked_log_softmax(torch, net(bx, bd)[:, 0], bi).exp()
            masses += (p * bl).flatten(1).sum(1).tolist()
    net.train()
    return float(np.mean(masses))


# ---- evaluation -------------------------------------------------------------------------


def region_iou(distribution: np.ndarray, truth: np.ndarray, mass: float = 0.5) -> float:
    """IoU of the most probable pixels holding ``mass`` of ``distribution`` with ``truth``."""
    from primitives.learned.occupancy import mass_region

    region = mass_region(distribution, mass)
    union = int((region | truth).sum())
    return float((region & truth).sum()) / union if union else 0.0


def _top_occludes(masks: list, scores: dict, amodal: np.ndarray) -> bool:
    """Whether the visible object ranked first by ``scores`` covers part of the target."""
    if not masks:
        return False
    best = max(masks, key=lambda m: (scores[m.id], m.area, -m.id))
    return bool((best.mask & amodal).any())


def _scene_metrics(model, obs, source: str, truth_masks: list, amodal: np.ndarray) -> dict:
    from bt_search.leaves.ranking import occupancy_scores
    from primitives.learned import occupancy as occ
    from primitives.segmentation import foreground, height_image

    t0 = time.perf_counter()
    if source == "views":
        d = occ.descriptor_from_views(obs.target_views, obs.K, obs.T_world_camera, obs.bin)
    else:
        m = obs.ground_truth.by_id(obs.ground_truth.target_id).mesh
        d = occ.descriptor_from_mesh(
            m.vertices, m.faces, obs.K, obs.T_world_camera, obs.bin, obs.depth.shape
        )
    t1 = time.perf_counter()
    ev = occ.observation_evidence(obs, source) if model.net.evidence else None
    dist = model.predict(obs.depth, obs.K, obs.T_world_camera, obs.bin, d, ev)
    t2 = time.perf_counter()
    fg = foreground(height_image(obs.depth, obs.K, obs.T_world_camera, obs.bin))
    base = fg / max(int(fg.sum()), 1)
    occ_scores = occupancy_scores(truth_masks, dist)
    area = {m.id: float(m.area) for m in truth_masks}
    return {
        "mass": float(dist[amodal].sum()),
        "baseline": float(base[amodal].sum()),
        "iou": region_iou(dist, amodal),
        "top": _top_occludes(truth_masks, occ_scores, amodal),
        "largest": _top_occludes(truth_masks, area, amodal),
        "seconds": t2 - t1,
        "descriptor_seconds": t1 - t0,
    }


def _summary(rows: list[dict], visible: np.ndarray) -> dict:
    hidden = visible <= HIDDEN

    def mean(key: str, sel: np.ndarray | None = None) -> float | None:
        keep = sel if sel is not None else np.ones(len(rows), bool)
        vals = [r[key] for r, s in zip(rows, keep, strict=True) if s]
        return round(float(np.mean(vals)), 4) if vals else None

    return {
        "mass_inside": mean("mass"),
        "mass_inside_hidden": mean("mass", hidden),
        "iou_mass50": mean("iou"),
        "iou_mass50_hidden": mean("iou", hidden),
        "top_object_on_target": mean("top"),
        "largest_object_on_target": mean("largest"),
        "baseline_mass_inside": mean("baseline"),
        "baseline_mass_inside_hidden": mean("baseline", hidden),
        "seconds_per_prediction": round(float(np.median([r["seconds"] for r in rows])), 4),
        "seconds_per_descriptor": round(
            float(np.median([r["descriptor_seconds"] for r in rows])), 4
        ),
    }


def _heap_scenes(dataset, count: int | None, objects: str):
    """(index, backend reset to the heap, observation with truth) for the first ``count``
    heaps (all if None) of a loaded heap file, as :func:`~bt_search.learning.data.scenes`
    gives drawn ones: each heap's settled start, through the sensor model."""
    b = ds.scene_backend(dataset.meta.get("split", "test"), object_set=objects)
    try:
        for i, heap in enumerate(dataset.heaps[:count]):
            b.reset(heap)
            yield i, b, b.observe_with_truth()
    finally:
        b.close()


def evaluate(
    kind: str,
    count: int | None,
    seed: int,
    checkpoint: Path | None,
    objects: str | None = None,
    heaps=None,
) -> dict:
    """The occupancy network on ``count`` fresh test-split heaps of ``objects`` (default:
    the set the checkpoint was trained on), or on the heaps of a loaded and checked heap
    file ``heaps`` (a ``bt_search.study.datasets.HeapDataset``: its ``path``, ``heaps``
    and header ``meta``; the first ``count``, all by default: the heaps a bench ran), each seen as
    image-only runs and as ground-truth runs see it (see the module docstring). The
    top-level numbers are the image-only ones; ``ground_truth`` holds the same for exact
    images and mesh descriptors."""
    import torch

    from primitives.learned.checkpoint import default_path
    from primitives.learned.occupancy import load_occupancy
    from primitives.types import ObjectMask

    torch.set_num_threads(1)
    model = load_occupancy(checkpoint or default_path("occupancy"))
    objects = objects or ds.trained_on(model.meta)
    if heaps is not None:
        source = _heap_scenes(heaps, count, objects)
        where = {"heaps": str(heaps.path), "split": heaps.meta.get("split", "test")}
    else:
        count = count or 100
        source = ds.scenes(count, seed, "test", objects=objects)
        where = {"seed": seed, "split": "test"}
    image, truth, visible = [], [], []
    for _, b, obs in source:
        gt = obs.ground_truth
        target = gt.by_id(gt.target_id)
        amodal = np.asarray(target.amodal, bool)
        visible.append(target.visible_fraction)
        masks = [
            m
            for m in (ObjectMask.from_mask(o.id, o.modal) for o in gt.objects)
            if m.area >= MIN_AREA and m.id != gt.target_id
        ]
        image.append(_scene_metrics(model, obs, "views", masks, amodal))
        exact = b.observe_with_truth(noisy=False)
        truth.append(_scene_metrics(model, exact, "mesh", masks, amodal))
    vis = np.asarray(visible)
    return {
        **_summary(image, vis),
        "ground_truth": _summary(truth, vis),
        "scenes": len(image),
        "hidden_scenes": int((vis <= HIDDEN).sum()),
        "hidden": HIDDEN,
        **where,
        "objects": objects,
    }
