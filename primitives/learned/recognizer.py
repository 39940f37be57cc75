"""The Siamese target recognizer: each colour mask crop against the target's k reference views.

**Input.** A mask becomes a fixed-scale crop: the ``WINDOW`` x ``WINDOW`` pixels of the
colour image around the mask's centroid, the object kept and everything else replaced
by neutral grey, average-pooled by ``POOL`` to ``SIZE`` x ``SIZE``, plus the mask's
coverage as a fourth channel (:func:`crop`). The crop is not rescaled to the object's
size: the reference views are taken by the same overhead camera from the same height,
so apparent size is a cue worth keeping (hidden parts of an occluded object are grey
and coverage 0, as in the views' synthetic occlusions the network is trained on).

**Network.** One shared encoder, a small CNN (four 3x3 stages with max pooling between
them, then global average and max pooling), gives an embedding; a few colour statistics
of the crop (mean colour and chromaticity over the mask, their spread, the log area) are
appended to it.
The learned similarity head takes ``|a - b|`` and ``a * b`` of two embeddings (symmetric
in the pair) through a two-layer MLP to one logit; ``sigmoid`` of it is the pair score.

**Views.** A mask's score combines its k pair scores, by the rule the checkpoint names
(``meta["combine"]``, chosen by training on held-out training-split heaps; the
paper's rule, the **maximum**, where a checkpoint names none). ``max``: a view shows
the target in one random pose and the heap in another, so one close view is evidence;
``mean``: a wrong object of the target's colour often matches one view by chance (a
similar silhouette in one pose) but rarely all of them, so the mean calls fewer wrong
objects the target and costs little on the target itself, whose views mostly agree.
A pair score is ``sigmoid(logit + meta["logit_bias"])``: the bias (0 where a checkpoint
names none) is chosen with the rule, so that the threshold t_r = 0.9 falls where the
held-out heaps make the fewest errors. The views' embeddings are computed once per set
of views and kept (an episode shows
the same views at every step).

Inference is deterministic (eval mode, no randomness, one fixed order of operations) and
batched: all masks of a heap go through the encoder at once.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

WINDOW = 96
"""Side (pixels of the camera image) of the square a crop is cut from."""
POOL = 3
"""Average-pooling factor from the window to the network's input."""
SIZE = WINDOW // POOL
"""Side of the network's input (pixels)."""
GREY = 0.5
"""The neutral background a crop's non-object pixels are set to (colour in [0, 1])."""
N_STATS = 13
"""Colour statistics appended to the embedding (see :func:`crop_stats`)."""
COMBINE = ("max", "mean")
"""Rules that make a mask's score of its pair scores over the k views."""


def _torch():
    import torch

    return torch


def crop(rgb: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One mask's crop: (premultiplied colour (3,SIZE,SIZE) float32, coverage (SIZE,SIZE)).

    ``rgb`` (H,W,3) uint8 and ``mask`` (H,W) bool of any size (a whole camera image or a
    reference view). The window is centred on the mask's centroid (the image centre for
    an empty mask) and zero outside the image. ``premult`` is the pooled colour of the
    object's pixels only (each cell: the sum of its object pixels' colour over its pixel
    count), ``cover`` the pooled mask; the network sees ``premult + GREY * (1 - cover)``.
    """
    m = np.asarray(mask, dtype=bool)
    H, W = m.shape
    rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
    if len(rows):
        r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        sub = m[r0:r1, c0:c1]
        n = int(np.count_nonzero(sub))
        cv = r0 + int(np.rint(sub.sum(axis=1) @ np.arange(r1 - r0) / n))
        cu = c0 + int(np.rint(sub.sum(axis=0) @ np.arange(c1 - c0) / n))
    else:
        cv, cu = H // 2, W // 2
    h = WINDOW // 2
    v0, u0 = cv - h, cu - h
    a0, a1 = max(v0, 0), min(v0 + WINDOW, H)
    b0, b1 = max(u0, 0), min(u0 + WINDOW, W)
    col = np.zeros((WINDOW, WINDOW, 3), np.float32)
    cov = np.zeros((WINDOW, WINDOW), np.float32)
    if a1 > a0 and b1 > b0:
        mm = m[a0:a1, b0:b1]
        cov[a0 - v0 : a1 - v0, b0 - u0 : b1 - u0] = mm
        col[a0 - v0 : a1 - v0, b0 - u0 : b1 - u0] = np.asarray(
            rgb[a0:a1, b0:b1], dtype=np.float32
        ) * (mm[..., None] / 255.0)
    col = col.reshape(SIZE, POOL, SIZE, POOL, 3).mean(axis=(1, 3))
    cov = cov.reshape(SIZE, POOL, SIZE, POOL).mean(axis=(1, 3))
    return np.ascontiguousarray(col.transpose(2, 0, 1)), cov


def crops(rgb: np.ndarray, masks: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`crop` of every mask: (N,3,SIZE,SIZE) and (N,SIZE,SIZE) float32."""
    n = len(masks)
    col = np.zeros((n, 3, SIZE, SIZE), np.float32)
    cov = np.zeros((n, SIZE, SIZE), np.float32)
    for i, m in enumerate(masks):
        col[i], cov[i] = crop(rgb, m)
    return col, cov


def crop_stats(x):
    """(N, N_STATS) colour statistics of network inputs ``x`` (N,4,S,S) (torch).

    Over the object's cells (weighted by coverage): the mean colour (3) and its standard
    deviation (3), the mean chromaticity (colour over its channel sum, 3) and its
    deviation (3), and the log of the pooled area; all zero for an empty crop.
    """
    torch = _torch()
    cov = x[:, 3:4]
    col = x[:, :3] + GREY * cov  # premultiplied colour back from the network input
    area = cov.sum(dim=(2, 3))  # (N,1)
    w = area.clamp_min(1e-6)
    rgb = col / cov.clamp_min(1e-6)  # the object's own colour where it covers a cell
    mean = (rgb * cov).sum(dim=(2, 3)) / w
    var = ((rgb - mean[..., None, None]) ** 2 * cov).sum(dim=(2, 3)) / w
    chroma = rgb / rgb.sum(dim=1, keepdim=True).clamp_min(1e-3)
    cmean = (chroma * cov).sum(dim=(2, 3)) / w
    cvar = ((chroma - cmean[..., None, None]) ** 2 * cov).sum(dim=(2, 3)) / w
    stats = torch.cat(
        [
            mean,
            var.clamp_min(0).sqrt(),
            cmean * 3,
            (cvar.clamp_min(0).sqrt()) * 3,
            torch.log1p(area) / 5,
        ],
        dim=1,
    )
    return stats * (area > 0.5).float()


def network_input(premult: np.ndarray, cover: np.ndarray):
    """Network input (N,4,SIZE,SIZE) torch float32 from crops' colour and coverage: the
    object's colour on ``GREY``, centred on zero, and the coverage."""
    torch = _torch()
    col = torch.as_tensor(premult, dtype=torch.float32)
    cov = torch.as_tensor(cover, dtype=torch.float32)
    if cov.dim() == 3:
        cov = cov[:, None]
    return torch.cat([col - GREY * cov, cov], dim=1)


def make_network(width: int = 24, embed: int = 96, hidden: int = 128):
    """The Siamese network: ``embed(x)`` (N,4,S,S) -> (N, embed + N_STATS) and
    ``head(a, b)`` -> pair logits of the embeddings' broadcast pairs."""
    torch = _torch()
    nn = torch.nn

    def stage(cin: int, cout: int) -> list:
        return [nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU()]

    class SiameseNet(nn.Module):
        def __init__(self, width: int, embed: int, hidden: int) -> None:
            super().__init__()
            w = width
            self.encoder = nn.Sequential(
                *stage(4, w),
                nn.MaxPool2d(2),  # 16
                *stage(w, 2 * w),
                nn.MaxPool2d(2),  # 8
                *stage(2 * w, 4 * w),
                nn.MaxPool2d(2),  # 4
                *stage(4 * w, 4 * w),
            )
            self.project = nn.Linear(8 * w, embed)
            d = embed + N_STATS
            self.head = nn.Sequential(
                nn.Linear(2 * d, hidden),
                nn.ReLU(),
                nn.Linear(hidden, hidden),
                nn.ReLU(),
                nn.Linear(hidden, 1),
            )

        def embed(self, x):
            f = self.encoder(x)
            f = torch.cat([f.mean(dim=(2, 3)), f.amax(dim=(2, 3))], dim=1)
            return torch.cat([self.project(f), crop_stats(x)], dim=1)

        def head_logits(self, a, b):
            """Logits of pairs (a[i], b[i]) for (..., D) embeddings that broadcast."""
            a, b = torch.broadcast_tensors(a, b)
            return self.head(torch.cat([(a - b).abs(), a * b], dim=-1))[..., 0]

        def pair_logits(self, a, b):
            """(Na, Nb) logits of every embedding in ``a`` against every one in ``b``."""
            return self.head_logits(a[:, None, :], b[None, :, :])

        def forward(self, x1, x2):
            return self.head_logits(self.embed(x1), self.embed(x2))

    return SiameseNet(width, embed, hidden)


class Recognizer:
    """A trained Siamese network and its scoring of masks against reference views."""

    def __init__(self, net, meta: dict | None = None, combine: str | None = None) -> None:
        self.net = net.eval()
        self.meta = dict(meta or {})
        self.combine = combine or self.meta.get("combine") or "max"
        self.bias = float(self.meta.get("logit_bias", 0.0))
        if self.combine not in COMBINE:
            raise ValueError(f"unknown view rule {self.combine!r} (known: {', '.join(COMBINE)})")
        self._views_key: tuple | None = None
        self._views_embedding = None

    def _embed(self, premult: np.ndarray, cover: np.ndarray):
        torch = _torch()
        with torch.inference_mode():
            return self.net.embed(network_input(premult, cover))

    def view_embeddings(self, views: Sequence) -> object:
        """Embeddings of the reference views (kept for the same views objects)."""
        key = tuple(id(v.rgb) for v in views)
        if key != self._views_key or self._views_embedding is None:
            col = np.zeros((len(views), 3, SIZE, SIZE), np.float32)
            cov = np.zeros((len(views), SIZE, SIZE), np.float32)
            for i, v in enumerate(views):
                col[i], cov[i] = crop(v.rgb, v.mask)
            self._views_embedding = self._embed(col, cov)
            self._views_key = key
            self._views_ref = tuple(views)  # keeps the ids valid while cached
        return self._views_embedding

    def pair_scores(self, rgb: np.ndarray, masks: Sequence[np.ndarray], views: Sequence):
        """(len(masks), len(views)) float array of pair scores in [0, 1]."""
        torch = _torch()
        if not len(masks):
            return np.zeros((0, len(views)))
        if not len(views):
            return np.zeros((len(masks), 0))
        col, cov = crops(rgb, masks)
        with torch.inference_mode():
            a = self._embed(col, cov)
            logits = self.net.pair_logits(a, self.view_embeddings(views))
            return torch.sigmoid(logits.double() + self.bias).numpy()

    def scores(self, rgb: np.ndarray, masks: Sequence[np.ndarray], views: Sequence) -> list[float]:
        """Each mask's target score in [0, 1]: its pair scores over the views combined by
        :attr:`combine` (0 for an empty mask or without views)."""
        out = combine_views(self.pair_scores(rgb, masks, views), self.combine)
        return [float(x) if np.any(m) else 0.0 for x, m in zip(out, masks, strict=True)]


def combine_views(pair: np.ndarray, rule: str) -> np.ndarray:
    """(M,) mask scores from (M,k) pair scores by ``rule`` (one of COMBINE); 0 without views."""
    pair = np.asarray(pair, dtype=float)
    if not pair.shape[1]:
        return np.zeros(len(pair))
    return pair.max(axis=1) if rule == "max" else pair.mean(axis=1)


def load_recognizer(path: str | Path) -> Recognizer:
    """The recognizer in checkpoint ``path`` (CheckpointError if missing or corrupt, or
    if it names a view rule this build does not know)."""
    from primitives.learned.checkpoint import CheckpointError, build

    net, meta = build(path, "recognizer", make_network)
    try:
        return Recognizer(net, meta)
    except ValueError as e:
        raise CheckpointError(f"{path}: {e}") from None
