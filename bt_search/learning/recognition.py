"""Data, training and evaluation of the Siamese target recognizer.

The network itself is :mod:`primitives.learned.recognizer`.

**Data** (``bt-search data recognition``), all from one split of the object set, seeded:

- *heap crops*: ``count`` heaps from :func:`bt_search.learning.data.scenes` (4-20
  objects, observed through the sensor model); every object's modal mask of at least
  ``MIN_AREA`` pixels becomes a colour mask crop, with its model, its heap and its visible
  fraction (modal / amodal area). These are real occlusions, real neighbours and the real
  heap height (apparent size), positives for that model's reference views;
- *the heap's reference views*: the k views of each heap's target the backend renders;
- *a view bank*: ``VIEWS_PER_MODEL`` reference views of every model that appears in the
  heaps, rendered as the backend renders a target's (alone in the empty bin, random pose,
  sensor noise; :func:`backends.pybullet.views.render_target_views`), from a seed of the
  data set's seed and the model's key alone;
- each model's colour, for hard negatives.

**Training** (``bt-search train recognizer``). A batch is ``GROUP`` models drawn at
random, each with a partner among its ``HARD_NEIGHBOURS`` nearest models in colour (hard
negatives: every model in a batch meets one of a similar colour). The view bank is the
data set's bank plus the training heaps' target views. Each model gives two *anchors*
(views, randomly rotated and scaled) and two *queries*: a real heap crop of it (half of
the time, where it has one) or another view, randomly rotated and scaled and, with
probability ``OCCLUDE_P`` (a third of that for heap crops, already occluded), with
20-80% of its pixels hidden by a synthetic occluder (the paper's appendix recipe; here
the occluder is a half-plane or a disc whose edge is placed so that it covers exactly
the drawn fraction). Every anchor is scored against every query of the batch (the
encoder runs once per crop, the head on all pairs); the loss is binary cross-entropy,
averaged over the positive and the negative pairs separately, plus the mean over each
query's ``HARD_PER_QUERY`` hardest negatives. Heaps whose index is a multiple of
``VAL_EVERY`` are held out and scored at the end as :func:`evaluate` scores (a
validation on the training split), under each rule of combining the k views and each
logit bias of ``BIASES``; the checkpoint keeps the rule and bias with the fewest errors
(false targets plus targets not found; the paper's ``max`` on a tie): a calibration of
where t_r = 0.9 falls, since the loss puts it nowhere in particular.

**Evaluation** (``bt-search eval recognizer``): fresh heaps of the *test* split (objects
never seen in training), scored on their ground-truth modal masks (segmentation is
measured separately) against the backend's k reference views of the target:

- ``auc``: ROC AUC of the mask scores, target masks against the others, over all heaps;
- ``found_rate``: in heaps where the target is at least half visible (modal / amodal
  area >= 0.5), the fraction whose best-scoring mask is the target with score >= t_r;
- ``false_target_rate``: the fraction of all heaps whose best-scoring mask is another
  object with score >= t_r (a wrong object called the target).
"""

from __future__ import annotations

import math
import sys
import time
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bt_search.errors import UsageError
from bt_search.learning.data import (
    drawn_from,
    read_meta,
    read_shards,
    scene_backend,
    scenes,
    torch_setup,
    trained_on,
    write_meta,
    write_shard,
)
from primitives.learned.recognizer import SIZE, crop, network_input

KIND = "recognition"
MIN_AREA = 30
"""Smallest modal area (pixels) of a heap object that becomes a crop (segment's default)."""
VIEWS_PER_MODEL = 4
VIEW_STREAM = 0x51A3
SHARD_SCENES = 250
THRESHOLD = 0.9
"""t_r: the least score that counts as the target (the paper's)."""
HALF_VISIBLE = 0.5
EVAL_COUNT = 200
EVAL_STREAM = 0xE7A1

# training
GROUP = 16
HARD_NEIGHBOURS = 6
OCCLUDE_P = 0.6
HEAP_P = 0.5
HARD_PER_QUERY = 2
VAL_EVERY = 10
BIASES = tuple(np.round(np.arange(-4.0, 6.01, 0.25), 2))
"""Logit biases tried on the held-out heaps (see :func:`calibrate`)."""
DEFAULT_EPOCHS = 16
STEPS_PER_EPOCH = 200
LR = 2e-3
CONFIG = {"width": 16, "embed": 64, "hidden": 128}


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _u8(x: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(np.asarray(x) * 255.0), 0, 255).astype(np.uint8)


def _view_arrays(views) -> tuple[np.ndarray, np.ndarray]:
    col = np.zeros((len(views), 3, SIZE, SIZE), np.uint8)
    cov = np.zeros((len(views), SIZE, SIZE), np.uint8)
    for i, v in enumerate(views):
        c, m = crop(v.rgb, v.mask)
        col[i], cov[i] = _u8(c), _u8(m)
    return col, cov


# ---- data -------------------------------------------------------------------------------


def make_data(out: Path, count: int, seed: int, split: str, objects=None) -> dict:
    """Write a recognition data set of ``count`` heaps of the object set ``objects`` (an
    ``ObjectSet``; default: concave) to ``out`` (see the module doc)."""
    from backends.pybullet.views import render_target_views
    from backends.pybullet.world import World

    out = Path(out)
    t0 = time.perf_counter()
    backend = scene_backend(split, object_set=objects)
    models: dict[str, int] = {}
    crops_ = {k: [] for k in ("col", "cov", "model", "scene", "visible", "target")}
    tviews = {k: [] for k in ("col", "cov", "scene", "model")}
    shard = 0
    n_crops = 0

    def flush() -> None:
        nonlocal shard
        if not crops_["col"]:
            return
        arrays = {
            "crop_col": np.stack(crops_["col"]),
            "crop_cov": np.stack(crops_["cov"]),
            "crop_model": np.array(crops_["model"], np.int32),
            "crop_scene": np.array(crops_["scene"], np.int32),
            "crop_visible": np.array(crops_["visible"], np.float32),
            "crop_target": np.array(crops_["target"], bool),
            "tview_col": np.concatenate(tviews["col"]),
            "tview_cov": np.concatenate(tviews["cov"]),
            "tview_scene": np.array(tviews["scene"], np.int32),
            "tview_model": np.array(tviews["model"], np.int32),
        }
        write_shard(out, shard, arrays)
        shard += 1
        for d in (crops_, tviews):
            for v in d.values():
                v.clear()

    out.mkdir(parents=True, exist_ok=True)
    try:
        for i, _, obs in scenes(count, seed, split, backend=backend):
            gt = obs.ground_truth
            for o in gt.objects:
                area = int(o.modal.sum())
                if area < MIN_AREA:
                    continue
                c, m = crop(obs.rgb, o.modal)
                crops_["col"].append(_u8(c))
                crops_["cov"].append(_u8(m))
                crops_["model"].append(models.setdefault(o.model, len(models)))
                crops_["scene"].append(i)
                crops_["visible"].append(o.visible_fraction)
                crops_["target"].append(o.id == gt.target_id)
                n_crops += 1
            if gt.target_id is not None:
                target = models.setdefault(gt.by_id(gt.target_id).model, len(models))
                c, m = _view_arrays(obs.target_views)
                tviews["col"].append(c)
                tviews["cov"].append(m)
                tviews["scene"].extend([i] * len(c))
                tviews["model"].extend([target] * len(c))
            if (i + 1) % SHARD_SCENES == 0:
                flush()
                _log(f"recognition data: {i + 1}/{count} heaps ({time.perf_counter() - t0:.0f} s)")
        flush()
        # the view bank: VIEWS_PER_MODEL views of every model seen, from (seed, key) alone
        keys = sorted(models, key=models.get)
        world = World(backend.bin)
        try:
            bank_col, bank_cov, bank_model = [], [], []
            for j, key in enumerate(keys):
                rng = np.random.default_rng([int(seed), zlib.crc32(key.encode()), VIEW_STREAM])
                views = render_target_views(
                    backend.object_set.model(key),
                    VIEWS_PER_MODEL,
                    rng,
                    backend.bin,
                    backend.camera,
                    backend.sensor,
                    world=world,
                )
                c, m = _view_arrays(views)
                bank_col.append(c)
                bank_cov.append(m)
                bank_model.extend([j] * len(c))
                if (j + 1) % 200 == 0:
                    _log(f"recognition data: views of {j + 1}/{len(keys)} models")
        finally:
            world.close()
        write_shard(
            out,
            shard,
            {
                "bank_col": np.concatenate(bank_col),
                "bank_cov": np.concatenate(bank_cov),
                "bank_model": np.array(bank_model, np.int32),
            },
        )
        colors = [list(backend.object_set.model(k).color[:3]) for k in keys]
    finally:
        backend.close()
    summary = {
        "kind": KIND,
        "heaps": int(count),
        "crops": n_crops,
        "models": len(keys),
        "bank_views": len(keys) * VIEWS_PER_MODEL,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    write_meta(
        out,
        KIND,
        count,
        seed,
        split,
        objects,
        models=keys,
        colors=colors,
        views_per_model=VIEWS_PER_MODEL,
        min_area=MIN_AREA,
        summary=summary,
    )
    return summary


def load_data(data: Path) -> dict:
    """A recognition data set in memory: its arrays and meta (UsageError if it is not one).

    A data set still being written (no view bank yet) loads too: its heaps' target views
    then stand in for the bank.
    """
    meta = read_meta(data, KIND)
    arrays = read_shards(data)
    for key in ("crop_col", "tview_col"):
        if key not in arrays:
            raise UsageError(f"{data}: a recognition data set without {key} (regenerate it)")
    if "tview_model" not in arrays:  # the target's model, from its heap crop where it has one
        model_of = {
            int(s): int(m)
            for s, m, t in zip(
                arrays["crop_scene"], arrays["crop_model"], arrays["crop_target"], strict=True
            )
            if t
        }
        arrays["tview_model"] = np.array(
            [model_of.get(int(s), -1) for s in arrays["tview_scene"]], np.int32
        )
    if "bank_col" not in arrays:
        for k in ("col", "cov"):
            arrays[f"bank_{k}"] = np.zeros((0, *arrays[f"tview_{k}"].shape[1:]), np.uint8)
        arrays["bank_model"] = np.zeros(0, np.int32)
    if "colors" not in meta:
        raise UsageError(f"{data}: an unfinished recognition data set (no model colours yet)")
    return {"meta": meta, **arrays}


def training_bank(d: dict, scenes_used: np.ndarray) -> dict:
    """``d`` with its training scenes' target views added to the view bank (those of heaps
    whose target shows at least ``MIN_AREA`` pixels, i.e. has a heap crop)."""
    shown = d["crop_scene"][d["crop_target"]]
    keep = np.isin(d["tview_scene"], np.intersect1d(scenes_used, shown)) & (d["tview_model"] >= 0)
    out = dict(d)
    for k in ("col", "cov", "model"):
        out[f"bank_{k}"] = np.concatenate([d[f"bank_{k}"], d[f"tview_{k}"][keep]])
    return out


# ---- augmentation (torch) ---------------------------------------------------------------


def _to_input(col_u8, cov_u8, device):
    x = network_input(col_u8.astype(np.float32) / 255.0, cov_u8.astype(np.float32) / 255.0)
    return x.to(device)


def augment(x, gen, occlude, rotate: bool = True):
    """Random rotation (any angle), scale (0.9-1.15), shift (2 px) and colour gain (5%) of
    network inputs ``x`` (N,4,S,S); items where ``occlude`` (N,) bool lose 20-80% of their
    pixels to a synthetic occluder. ``gen``: the torch generator (on x's device)."""
    import torch
    from torch.nn import functional

    n, dev = x.shape[0], x.device

    def rand(*shape):
        return torch.rand(*shape, generator=gen, device=dev)

    if rotate:
        th = rand(n) * (2 * math.pi)
        s = 1.0 / (0.9 + 0.25 * rand(n))
        t = (rand(n, 2) - 0.5) * (4.0 / SIZE)
        A = torch.zeros(n, 2, 3, device=dev)
        A[:, 0, 0] = s * torch.cos(th)
        A[:, 0, 1] = -s * torch.sin(th)
        A[:, 1, 0] = s * torch.sin(th)
        A[:, 1, 1] = s * torch.cos(th)
        A[:, :, 2] = t
        grid = functional.affine_grid(A, list(x.shape), align_corners=False)
        x = functional.grid_sample(
            x, grid, mode="bilinear", padding_mode="zeros", align_corners=False
        )
    cov = x[:, 3:4]
    gain = 1.0 + 0.05 * (2 * rand(n, 3, 1, 1) - 1)
    col = ((x[:, :3] + 0.5 * cov) * gain).clamp(min=0.0)
    col = torch.minimum(col, cov)
    x = torch.cat([col - 0.5 * cov, cov], dim=1)
    occ = torch.as_tensor(occlude, device=dev)
    if occ.any():
        x = x.clone()
        idx = torch.nonzero(occ)[:, 0]
        x[idx] = x[idx] * _occluder_keep(x[idx, 3], gen)[:, None]
    return x


def _occluder_keep(cov, gen):
    """(M,S,S) float keep-masks hiding a fraction in [0.2, 0.8] of each coverage ``cov``:
    the pixels nearest a random line (a half-plane) or a random point (a disc)."""
    import torch

    m, S, dev = cov.shape[0], cov.shape[-1], cov.device
    ys, xs = torch.meshgrid(
        torch.arange(S, device=dev, dtype=torch.float32),
        torch.arange(S, device=dev, dtype=torch.float32),
        indexing="ij",
    )
    w = cov.reshape(m, -1)
    tot = w.sum(1).clamp_min(1e-6)
    cy = (w * ys.reshape(1, -1)).sum(1) / tot
    cx = (w * xs.reshape(1, -1)).sum(1) / tot
    ang = torch.rand(m, generator=gen, device=dev) * (2 * math.pi)
    dx, dy = torch.cos(ang), torch.sin(ang)
    # half-plane: distance along a direction; disc: distance from a point off the centroid
    proj = xs.reshape(1, -1) * dx[:, None] + ys.reshape(1, -1) * dy[:, None]
    r = torch.sqrt(tot) * (0.3 + 0.9 * torch.rand(m, generator=gen, device=dev))
    px, py = cx + r * dx, cy + r * dy
    dist = torch.sqrt(
        (xs.reshape(1, -1) - px[:, None]) ** 2 + (ys.reshape(1, -1) - py[:, None]) ** 2
    )
    disc = torch.rand(m, generator=gen, device=dev) < 0.5
    key = torch.where(disc[:, None], dist, proj)
    frac = 0.2 + 0.6 * torch.rand(m, generator=gen, device=dev)
    order = torch.argsort(key, dim=1)
    cum = torch.cumsum(torch.gather(w, 1, order), dim=1) / tot[:, None]
    hide_sorted = cum <= frac[:, None]
    hide = torch.zeros_like(hide_sorted)
    hide.scatter_(1, order, hide_sorted)
    return (~hide).float().reshape(m, S, S)


# ---- training ---------------------------------------------------------------------------


class _Sampler:
    """Batches of anchors and queries (see the module doc), from a numpy generator."""

    def __init__(self, d: dict, scenes_used: np.ndarray, rng: np.random.Generator) -> None:
        self.d, self.rng = d, rng
        bank_model = d["bank_model"]
        self.bank_of: dict[int, np.ndarray] = {}
        order = np.argsort(bank_model, kind="stable")
        bm = bank_model[order]
        for j in np.unique(bm):
            self.bank_of[int(j)] = order[np.searchsorted(bm, j) : np.searchsorted(bm, j, "right")]
        use = np.isin(d["crop_scene"], scenes_used)
        self.crop_of: dict[int, np.ndarray] = {}
        idx = np.flatnonzero(use)
        cm = d["crop_model"][idx]
        order = np.argsort(cm, kind="stable")
        for j in np.unique(cm):
            sel = idx[order[np.searchsorted(cm[order], j) : np.searchsorted(cm[order], j, "right")]]
            self.crop_of[int(j)] = sel
        self.models = np.array(sorted(self.bank_of))
        colors = np.asarray(d["meta"]["colors"], dtype=float)[self.models]
        dist = ((colors[:, None, :] - colors[None, :, :]) ** 2).sum(-1)
        np.fill_diagonal(dist, np.inf)
        self.neighbours = np.argsort(dist, axis=1)[:, : max(1, min(HARD_NEIGHBOURS, len(dist) - 1))]

    def batch(self, group: int):
        rng = self.rng
        group = min(group, len(self.models))
        picks = rng.choice(len(self.models), size=group, replace=False)
        near = self.neighbours.shape[1]
        partners = self.neighbours[picks, rng.integers(0, near, size=group)]
        chosen = list(dict.fromkeys([*picks.tolist(), *partners.tolist()]))
        models = self.models[chosen]
        a_col, a_cov, a_lab = [], [], []
        q_col, q_cov, q_lab, q_occ = [], [], [], []
        for lab, j in enumerate(models):
            bank = self.bank_of[int(j)]
            two = rng.choice(len(bank), size=2, replace=len(bank) < 2)
            for b in bank[two]:
                a_col.append(self.d["bank_col"][b])
                a_cov.append(self.d["bank_cov"][b])
                a_lab.append(lab)
            heap = self.crop_of.get(int(j))
            for _ in range(2):
                if heap is not None and len(heap) and rng.random() < HEAP_P:
                    c = heap[rng.integers(len(heap))]
                    q_col.append(self.d["crop_col"][c])
                    q_cov.append(self.d["crop_cov"][c])
                    q_occ.append(rng.random() < OCCLUDE_P / 3)
                else:
                    b = bank[rng.integers(len(bank))]
                    q_col.append(self.d["bank_col"][b])
                    q_cov.append(self.d["bank_cov"][b])
                    q_occ.append(rng.random() < OCCLUDE_P)
                q_lab.append(lab)
        return (
            np.stack(a_col),
            np.stack(a_cov),
            np.array(a_lab),
            np.stack(q_col),
            np.stack(q_cov),
            np.array(q_lab),
            np.array(q_occ, bool),
        )


def _loss(net, batch, gen, device):
    import torch
    from torch.nn import functional

    a_col, a_cov, a_lab, q_col, q_cov, q_lab, q_occ = batch
    xa = augment(_to_input(a_col, a_cov, device), gen, np.zeros(len(a_lab), bool))
    xq = augment(_to_input(q_col, q_cov, device), gen, q_occ)
    e = net.embed(torch.cat([xa, xq]))
    ea, eq = e[: len(xa)], e[len(xa) :]
    logits = net.pair_logits(ea, eq)
    same = torch.as_tensor(a_lab[:, None] == q_lab[None, :], device=device)
    bce = functional.binary_cross_entropy_with_logits(logits, same.float(), reduction="none")
    pos = bce[same].mean()
    neg = bce[~same].mean()
    # the hardest negatives of each query: a mask's score is its best view's, and a heap's
    # call its best mask's, so the tail of the negative scores is what makes false targets
    hard = bce.masked_fill(same, 0.0).topk(HARD_PER_QUERY, dim=0).values.mean()
    return pos + neg + hard, logits.detach(), same


def fit(
    net,
    sampler: _Sampler,
    gen,
    device,
    steps: int,
    lr: float = LR,
    group: int = GROUP,
    on_step: Callable[[int, float], None] | None = None,
) -> list[float]:
    """Train ``net`` for ``steps`` batches of ``group`` models drawn by ``sampler``, with
    augmentation from torch generator ``gen`` (AdamW, weight decay 1e-4, a one-cycle
    schedule peaking at ``lr``); returns every step's loss. ``on_step(step, loss)`` is
    called after each step. What ``bt-search train recognizer`` runs, in tests too."""
    import torch

    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.1)
    losses: list[float] = []
    net.train()
    for step in range(steps):
        loss, _, _ = _loss(net, sampler.batch(group), gen, device)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        if on_step is not None:
            on_step(step, losses[-1])
    return losses


def train(kind: str, data: Path, out: Path, epochs: int | None, device: str, seed: int) -> dict:
    """Train the recognizer on data set ``data`` and write its checkpoint to ``out``."""
    import torch

    from primitives.learned.checkpoint import save
    from primitives.learned.recognizer import Recognizer, make_network

    if kind != "recognizer":
        raise UsageError(f"recognition data trains the recognizer, not {kind!r}")
    t0 = time.perf_counter()
    # one thread: on the shared 2-core machine two OpenMP threads ran a step 8x slower
    dev = torch_setup(seed, device, threads=1 if device == "cpu" else None)
    d = load_data(data)
    all_scenes = np.unique(d["crop_scene"])
    val_scenes = all_scenes[all_scenes % VAL_EVERY == 0]
    train_scenes = all_scenes[all_scenes % VAL_EVERY != 0]
    rng = np.random.default_rng([int(seed), 0x7EA1])
    sampler = _Sampler(training_bank(d, train_scenes), train_scenes, rng)
    net = make_network(**CONFIG).to(dev)
    epochs = int(epochs or DEFAULT_EPOCHS)
    steps = epochs * STEPS_PER_EPOCH
    gen = torch.Generator(device=dev)
    gen.manual_seed(int(seed))
    history = []
    run_loss = None

    def on_step(step: int, value: float) -> None:
        nonlocal run_loss
        run_loss = value if run_loss is None else 0.95 * run_loss + 0.05 * value
        if (step + 1) % STEPS_PER_EPOCH == 0:
            history.append(round(run_loss, 4))
            _log(
                f"recognizer: epoch {len(history)}/{epochs} loss {run_loss:.4f} "
                f"({time.perf_counter() - t0:.0f} s)"
            )

    fit(net, sampler, gen, dev, steps, on_step=on_step)
    net.eval().cpu()
    train_seconds = time.perf_counter() - t0
    rule, bias, by_rule = calibrate(validate(Recognizer(net), d, val_scenes))
    metrics = {
        "loss": history[-1] if history else None,
        "loss_history": history,
        "train_seconds": round(train_seconds, 1),
        "combine": rule,
        "logit_bias": bias,
        "validation": {k: v for k, v in by_rule[rule].items() if k != "at_bias_0"},
        "validation_by_rule": by_rule,
    }
    meta = {
        "command": " ".join(["bt-search", *sys.argv[1:]]) if sys.argv else "",
        "data": {
            "path": str(data),
            **{k: d["meta"].get(k) for k in ("count", "seed", "split")},
            "object_set": drawn_from(d["meta"]),
        },
        "epochs": epochs,
        "steps": steps,
        "device": device,
        "seed": int(seed),
        "combine": rule,
        "logit_bias": bias,
        "metrics": metrics,
        "environment": d["meta"].get("environment"),
    }
    save(out, "recognizer", CONFIG, net.state_dict(), meta)
    return metrics


def validate(model, d: dict, val_scenes: np.ndarray) -> list:
    """Per held-out heap of a data set: (pair logits of its crops against its target views
    (M,k), is-target (M,), the target's visible fraction)."""
    heaps = []
    for s in val_scenes:
        sel = np.flatnonzero(d["crop_scene"] == s)
        vsel = np.flatnonzero(d["tview_scene"] == s)
        if not len(sel) or not len(vsel):
            continue
        col = d["crop_col"][sel].astype(np.float32) / 255.0
        cov = d["crop_cov"][sel].astype(np.float32) / 255.0
        vcol = d["tview_col"][vsel].astype(np.float32) / 255.0
        vcov = d["tview_cov"][vsel].astype(np.float32) / 255.0
        target = d["crop_target"][sel]
        visible = float(d["crop_visible"][sel][target][0]) if target.any() else 0.0
        heaps.append((_pair_logits(model, col, cov, vcol, vcov), target, visible))
    return heaps


def calibrate(heaps: list) -> tuple[str, float, dict]:
    """The view rule and logit bias with the fewest errors on ``heaps`` (from
    :func:`validate`): false targets plus targets not found. Ties go to ``max`` (the
    paper's rule), then to the middle of the tied biases. Returns (rule, bias, {rule:
    metrics at its best bias and at bias 0})."""
    from primitives.learned.recognizer import COMBINE, combine_views

    def metrics(rule: str, bias: float) -> dict:
        return heap_metrics(
            [(combine_views(1 / (1 + np.exp(-(p + bias))), rule), t, v) for p, t, v in heaps]
        )

    def errors(m: dict) -> float:
        found = m["found_rate"] if m["found_rate"] == m["found_rate"] else 1.0  # nan: none
        false = m["false_target_rate"] if m["false_target_rate"] == m["false_target_rate"] else 0
        return round(false + (1.0 - found), 6)

    report, best = {}, None
    for rule in COMBINE:
        table = [(b, metrics(rule, b)) for b in BIASES]
        least = min(errors(m) for _, m in table)
        tied = [b for b, m in table if errors(m) == least]
        b = float(tied[len(tied) // 2])
        report[rule] = {"logit_bias": b, **metrics(rule, b), "at_bias_0": metrics(rule, 0.0)}
        key = (least, rule != "max")
        if best is None or key < best[0]:
            best = (key, rule, b)
    return best[1], best[2], report


def _pair_logits(model, col, cov, vcol, vcov) -> np.ndarray:
    import torch

    with torch.inference_mode():
        a = model.net.embed(network_input(col, cov))
        b = model.net.embed(network_input(vcol, vcov))
        return model.net.pair_logits(a, b).double().numpy()


# ---- evaluation -------------------------------------------------------------------------


def auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """ROC AUC: the probability that a positive outscores a negative (ties count half)."""
    pos, neg = np.asarray(pos, float), np.asarray(neg, float)
    if not len(pos) or not len(neg):
        return float("nan")
    allv = np.concatenate([pos, neg])
    order = np.argsort(allv, kind="mergesort")
    ranks = np.empty(len(allv))
    sv = allv[order]
    i = 0
    while i < len(sv):  # average ranks over ties
        j = i
        while j + 1 < len(sv) and sv[j + 1] == sv[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2 + 1
        i = j + 1
    r = ranks[: len(pos)].sum()
    return float((r - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def heap_metrics(heaps, threshold: float = THRESHOLD) -> dict:
    """auc, found_rate, false_target_rate from per-heap (scores, is_target, target visible
    fraction) (see the module doc)."""
    pos, neg = [], []
    found = half = false = 0
    for scores, target, visible in heaps:
        scores, target = np.asarray(scores, float), np.asarray(target, bool)
        pos.extend(scores[target])
        neg.extend(scores[~target])
        if not len(scores):
            continue
        best = int(np.argmax(scores))
        called = scores[best] >= threshold
        if called and not target[best]:
            false += 1
        if target.any() and visible >= HALF_VISIBLE:
            half += 1
            found += bool(called and target[best])
    n = len(heaps)
    return {
        "auc": round(auc(np.array(pos), np.array(neg)), 4),
        "found_rate": round(found / half, 4) if half else float("nan"),
        "false_target_rate": round(false / n, 4) if n else float("nan"),
        "heaps": n,
        "half_visible_heaps": half,
    }


def evaluate(
    kind: str, count: int | None, seed: int, checkpoint: Path | None, objects: str | None = None
) -> dict:
    """The recognizer's metrics on ``count`` fresh test-split heaps (see the module doc)
    of the object set ``objects`` (default: the set the checkpoint was trained on,
    :func:`~bt_search.learning.data.trained_on`)."""
    import torch

    from primitives.learned.checkpoint import default_path
    from primitives.learned.recognizer import load_recognizer

    if kind != "recognizer":
        raise UsageError(f"the recognition module evaluates the recognizer, not {kind!r}")
    torch.set_num_threads(1)
    model = load_recognizer(checkpoint or default_path("recognizer"))
    objects = objects or trained_on(model.meta)
    count = int(count or EVAL_COUNT)
    heaps = []
    seconds = []
    for _, _, obs in scenes(count, seed, "test", objects=objects):
        gt = obs.ground_truth
        objs = [o for o in gt.objects if int(o.modal.sum()) >= MIN_AREA]
        t = time.perf_counter()
        scores = model.scores(obs.rgb, [o.modal for o in objs], obs.target_views)
        seconds.append(time.perf_counter() - t)
        target = np.array([o.id == gt.target_id for o in objs], bool)
        visible = gt.by_id(gt.target_id).visible_fraction if gt.target_id is not None else 0.0
        heaps.append((scores, target, visible))
    metrics = heap_metrics(heaps)
    metrics["seconds_per_heap"] = round(float(np.median(seconds)), 4)
    metrics["objects"] = objects
    return metrics


__all__ = ["augment", "auc", "evaluate", "heap_metrics", "load_data", "make_data", "train"]
