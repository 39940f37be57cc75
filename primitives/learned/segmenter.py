"""Depth-only instance segmentation: a small fully convolutional network and its decoding.

The network sees the bin as a height image (each pixel's height above the bin floor, from
depth alone, holes filled), whether the sensor returned depth there, and whether the
pixel lies inside the bin. It predicts, per pixel,

- **foreground**: the pixel belongs to an object;
- **boundary**: the pixel lies on its object's visible outline (where the next pixel
  belongs to another object or to the floor);
- **centreness**: the pixel's distance to its object's visible boundary divided by the
  largest such distance on that object (1 at the object's core, 0 at its edge).

Decoding: the cores (centreness above ``seed_threshold`` on foreground, off the boundary)
are the seeds, one per object, and a watershed over the boundary (with the centreness as
the gentle slope between) grows each seed over the foreground until neighbouring objects
meet on their common outline. Touching objects of equal height, which defeat a depth
discontinuity, are split where the network has learnt that surfaces end.

The network is a U-Net in miniature: a stride-2 stem, three down stages, bilinear
upsampling with skips, and a full-resolution head, so that it runs on a CPU in tens of
milliseconds on the 320x240 image.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from primitives.segmentation import foreground, height_image
from primitives.types import BinGeometry

HEIGHT_SCALE = 0.1
"""Heights are divided by this (m) before the network sees them."""
PAD = 16
"""Input sizes are padded to a multiple of this (the network's total stride)."""


def network_input(
    depth: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray, bin: BinGeometry
) -> tuple[np.ndarray, np.ndarray]:
    """(3,H,W) float32 network input (height, valid, inside) and the bin's inside mask."""
    hi = height_image(depth, K, T_world_camera, bin)
    h = np.clip(hi.height / HEIGHT_SCALE, -0.5, 3.0) * hi.inside
    x = np.stack([h, hi.valid.astype(np.float32), hi.inside.astype(np.float32)])
    return x.astype(np.float32), hi.inside & (hi.height > 0.0015)


def boundary(labels: np.ndarray) -> np.ndarray:
    """(H,W) float32 training target: object pixels with a 4-neighbour of another label."""
    L = np.pad(labels, 1, mode="edge")
    c = L[1:-1, 1:-1]
    edge = (c != L[:-2, 1:-1]) | (c != L[2:, 1:-1]) | (c != L[1:-1, :-2]) | (c != L[1:-1, 2:])
    return (edge & (c > 0)).astype(np.float32)


def centreness(labels: np.ndarray) -> np.ndarray:
    """(H,W) float32 training target: per object, the distance to its boundary over the
    object's largest distance (0 off objects)."""
    out = np.zeros(labels.shape, dtype=np.float32)
    for k in np.unique(labels):
        if k <= 0:
            continue
        m = (labels == k).astype(np.uint8)
        d = cv2.distanceTransform(np.pad(m, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
        top = float(d.max())
        if top > 0:
            out[m > 0] = d[m > 0] / top
    return out


def _torch():
    import torch

    return torch


def conv_block(cin: int, cout: int, stride: int = 1):
    """Two 3x3 convolutions with batch norm and ReLU, the first with ``stride``: the stage
    of the segmenter's U-Net (and the occupancy network's)."""
    nn = _torch().nn
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, 1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, 1, 1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


def make_network(width: int = 16):
    """The segmentation network (see the module docstring); ``width`` scales its channels."""
    torch = _torch()
    nn = torch.nn
    F = torch.nn.functional

    class SegmenterNet(nn.Module):
        def __init__(self, width: int) -> None:
            super().__init__()
            w = width
            self.full = nn.Sequential(nn.Conv2d(3, w // 2, 3, 1, 1), nn.ReLU(inplace=True))
            self.stem = conv_block(3, w, 2)  # 1/2
            self.down1 = conv_block(w, 2 * w, 2)  # 1/4
            self.down2 = conv_block(2 * w, 4 * w, 2)  # 1/8
            self.down3 = conv_block(4 * w, 4 * w, 2)  # 1/16
            self.up2 = conv_block(8 * w, 2 * w)
            self.up1 = conv_block(4 * w, w)
            self.up0 = conv_block(2 * w, w)
            self.head = nn.Sequential(
                nn.Conv2d(w + w // 2, w, 3, 1, 1),
                nn.ReLU(inplace=True),
                nn.Conv2d(w, 3, 1),
            )

        def forward(self, x):
            def up(t, like):
                return F.interpolate(t, size=like.shape[-2:], mode="bilinear", align_corners=False)

            f = self.full(x)
            s = self.stem(x)
            d1 = self.down1(s)
            d2 = self.down2(d1)
            d3 = self.down3(d2)
            u2 = self.up2(torch.cat([up(d3, d2), d2], 1))
            u1 = self.up1(torch.cat([up(u2, d1), d1], 1))
            u0 = self.up0(torch.cat([up(u1, s), s], 1))
            # (B, 3, H, W) logits: foreground, boundary, centreness
            return self.head(torch.cat([up(u0, f), f], 1))

    return SegmenterNet(width)


def bin_window(inside: np.ndarray) -> tuple[int, int, int, int]:
    """(v0, v1, u0, u1): the bounding box of the bin's inside, grown to multiples of PAD."""
    vs, us = np.nonzero(inside)
    H, W = inside.shape
    if len(vs) == 0:
        return 0, H, 0, W

    def grow(lo: int, hi: int, size: int) -> tuple[int, int]:
        n = -(-(hi - lo) // PAD) * PAD
        n = min(n, size - size % PAD) if size >= PAD else size
        lo = max(0, min(lo - (n - (hi - lo)) // 2, size - n))
        return lo, lo + n

    v0, v1 = grow(int(vs.min()), int(vs.max()) + 1, H)
    u0, u1 = grow(int(us.min()), int(us.max()) + 1, W)
    return v0, v1, u0, u1


def decode(
    fg_prob: np.ndarray,
    edge: np.ndarray,
    centre: np.ndarray,
    allowed: np.ndarray,
    fg_threshold: float = 0.5,
    seed_threshold: float = 0.5,
    min_seed: int = 6,
    min_area: int = 20,
) -> tuple[np.ndarray, list[float]]:
    """Label image (0 background) and a confidence per label from the network's outputs."""
    fg = (fg_prob > fg_threshold) & allowed
    seeds = (centre > seed_threshold) & fg & (edge < 0.5)
    n, comp, stats, _ = cv2.connectedComponentsWithStats(seeds.astype(np.uint8), connectivity=4)
    big = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= min_seed)
    big = big[big != 0]
    lut = np.zeros(n, dtype=np.int32)  # component -> marker, the seeds large enough
    lut[big] = np.arange(1, len(big) + 1, dtype=np.int32)
    markers = lut[comp]
    k = len(big)
    # a foreground region with no core is an object of its own
    n_fg, fg_comp = cv2.connectedComponents(fg.astype(np.uint8), connectivity=4)
    seeded = np.unique(fg_comp[markers > 0])
    for j in np.setdiff1d(np.arange(1, n_fg), seeded):
        k += 1
        markers[fg_comp == j] = k
    if k == 0:
        return np.zeros(fg.shape, np.int32), []
    # flood from the seeds only: the background is the highest ground and never a marker,
    # so every foreground pixel goes to the core it is best connected to
    relief = np.clip(190 * edge + 64 * (1.0 - centre), 0, 254)
    relief = np.where(fg, relief, 255).astype(np.uint8)
    ws = cv2.watershed(cv2.merge([relief, relief, relief]), markers)
    labels = np.where(fg & (ws > 0), ws, 0).astype(np.int32)
    out = np.zeros_like(labels)
    conf: list[float] = []
    for j in range(1, k + 1):
        m = labels == j
        if int(m.sum()) >= min_area:
            out[m] = len(conf) + 1
            conf.append(float(fg_prob[m].mean() * min(1.0, centre[m].max() / 0.9)))
    return out, conf


@dataclass
class Segmenter:
    """A loaded segmentation network, ready to segment observations (one CPU thread)."""

    net: object
    meta: dict

    def predict(
        self, depth: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray, bin: BinGeometry
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(foreground, boundary, centreness, allowed) images (H,W) for one depth image."""
        torch = _torch()
        x, allowed = network_input(depth, K, T_world_camera, bin)
        v0, v1, u0, u1 = bin_window(x[2] > 0)
        with torch.inference_mode():
            out = self.net(torch.from_numpy(x[None, :, v0:v1, u0:u1].copy()))
            p = torch.sigmoid(out)[0].numpy()
        maps = np.zeros((3, *depth.shape), np.float32)
        maps[:, v0:v1, u0:u1] = p
        return maps[0], maps[1], maps[2], allowed

    def segment_scored(
        self, depth: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray, bin: BinGeometry
    ) -> tuple[np.ndarray, list[float]]:
        """Label image (0 background) and each segment's confidence."""
        return decode(*self.predict(depth, K, T_world_camera, bin))

    def segment(
        self, depth: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray, bin: BinGeometry
    ) -> np.ndarray:
        """Label image (H,W) int32: 0 background, 1..K the objects."""
        return self.segment_scored(depth, K, T_world_camera, bin)[0]


def load_segmenter(path: str | Path) -> Segmenter:
    """The segmenter in checkpoint ``path`` (CheckpointError if missing or corrupt)."""
    from primitives.learned.checkpoint import build

    net, meta = build(path, "segmenter", make_network)
    return Segmenter(net, meta)


__all__ = [
    "Segmenter",
    "boundary",
    "centreness",
    "decode",
    "foreground",
    "load_segmenter",
    "make_network",
    "network_input",
]
