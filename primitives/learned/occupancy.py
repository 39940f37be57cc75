"""Occupancy prediction: where in the image the hidden target's whole silhouette lies.

X-Ray (Danielczuk et al., IROS 2020) searches a heap for an occluded target by predicting
a distribution over the pixels its *amodal* silhouette (hidden parts included) may cover,
and removing the objects that cover most of it. This module is our network for it.

**Input.** The depth image as the segmenter sees it (:func:`network_input`: height above
the bin floor with holes filled, the valid-depth mask, the bin's inside), cropped to the
bin (:func:`~primitives.learned.segmenter.bin_window`), and a **target descriptor**: what a
known target's shape says about the room it takes, without its pose or any mask of it in
the heap. The descriptor (:func:`silhouette_descriptor`) is made of silhouettes of the
target alone seen by the same overhead camera under random orientations: the square roots
of their mean and largest areas and their mean major and minor lengths, in units of
``LENGTH_UNIT`` metres (camera independent: pixels are scaled by the floor's metres per
pixel). Two sources give the same numbers:

- :func:`descriptor_from_views`: the target's reference views (``Observation.target_views``,
  the paper's target specification: ``--perception image`` in simulation, a robot's
  ``--target-images``); their masks are silhouettes of this kind;
- :func:`descriptor_from_mesh`: the target's known mesh (ground-truth runs, where no views
  are rendered), rasterised under ``MESH_VIEWS`` fixed random orientations at the bin's
  centre through the observation's camera.

**Target evidence.** Where the target itself shows decides most of where its whole
silhouette lies, when any of it shows: one more input plane, in [0, 1], of the pixels that
look like the target. Image-only runs (:func:`colour_evidence`) back-project the colour
histogram (hue and saturation) of the target's reference views into the image, as a ratio
histogram (Swain and Ballard, 1991): a colour bin's evidence is the views' pixel count in it
(scaled to one view's area) over the image's, at most 1, so a colour the target shares with
much of the heap counts little. Ground-truth runs give the target's visible (modal) mask,
what their segmentation and recognition know; never its amodal mask or pose.

**Network.** A U-Net in miniature like the segmenter's (a stride-2 stem, three down
stages, bilinear upsampling with skips, a head at its input's resolution) on the bin
window average-pooled by ``POOL``, its logits upsampled back; given the evidence as a
fourth plane and the descriptor as constant input planes and, at the bottleneck, with a
global context: the bottleneck's mean feature and the descriptor through a small MLP,
added back as a per-channel bias (where the target can hide depends on the whole heap,
not a 16-pixel neighbourhood). One logit per pixel; the distribution is the softmax over
the bin's inside pixels, so it is zero outside the bin and sums to 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from primitives.geometry import quat_to_matrix
from primitives.learned.segmenter import bin_window, network_input
from primitives.types import BinGeometry, TargetView

DESCRIPTOR_SIZE = 4
"""sqrt(mean area), sqrt(largest area), mean major length, mean minor length."""
LENGTH_UNIT = 0.1
"""The descriptor's lengths (and square roots of areas) are in units of this (m)."""
POOL = 2
"""The network sees the bin window average-pooled by this and its logits are upsampled
back (bilinear): a distribution needs no fine edges, and it runs in a quarter of the
segmenter's time (0.07 s against 0.26 s on one loaded core of this AMD)."""
EVIDENCE_BINS = (30, 16)
"""Hue and saturation bins of :func:`colour_evidence`'s histograms (OpenCV's HSV: hue in
[0, 180), saturation in [0, 256)); value is left out, so shading does not split a colour."""
MESH_VIEWS = 8
"""Orientations a mesh is rasterised under for :func:`descriptor_from_mesh`."""
MESH_VIEWS_SEED = 0x0CC
"""Seed of those orientations: fixed, so a mesh always gives the same descriptor and no
episode's random stream is touched."""


def metres_per_pixel(K: np.ndarray, T_world_camera: np.ndarray, bin: BinGeometry) -> float:
    """The length (m) one pixel spans on the bin's floor at its centre."""
    T_cw = np.linalg.inv(np.asarray(T_world_camera, float))
    z = float((T_cw[:3, :3] @ np.asarray(bin.center, float) + T_cw[:3, 3])[2])
    f = 0.5 * (float(K[0, 0]) + float(K[1, 1]))
    return z / f


def silhouette_descriptor(silhouettes: Sequence[np.ndarray], m_per_px: float) -> np.ndarray:
    """(DESCRIPTOR_SIZE,) float32 of boolean silhouettes (see the module docstring).

    The major and minor lengths are those of a uniform rectangle with the silhouette's
    second moments (``sqrt(12 * eigenvalue)``), so a box seen face-on gives its sides.
    Empty silhouettes are skipped; none at all gives zeros.
    """
    areas, major, minor = [], [], []
    for s in silhouettes:
        vs, us = np.nonzero(np.asarray(s, bool))
        if len(vs) == 0:
            continue
        areas.append(float(len(vs)))
        if len(vs) < 2:
            major.append(1.0)
            minor.append(1.0)
            continue
        cov = np.cov(np.stack([us, vs]).astype(np.float64))
        lo, hi = np.linalg.eigvalsh(cov)
        major.append(float(np.sqrt(12.0 * max(hi, 0.0))) + 1.0)
        minor.append(float(np.sqrt(12.0 * max(lo, 0.0))) + 1.0)
    if not areas:
        return np.zeros(DESCRIPTOR_SIZE, np.float32)
    a = np.asarray(areas)
    scale = m_per_px / LENGTH_UNIT
    return np.array(
        [
            np.sqrt(a.mean()) * scale,
            np.sqrt(a.max()) * scale,
            float(np.mean(major)) * scale,
            float(np.mean(minor)) * scale,
        ],
        np.float32,
    )


def descriptor_from_views(
    views: Sequence[TargetView], K: np.ndarray, T_world_camera: np.ndarray, bin: BinGeometry
) -> np.ndarray:
    """The target descriptor from its reference views' masks (taken by this camera)."""
    return silhouette_descriptor([v.mask for v in views], metres_per_pixel(K, T_world_camera, bin))


def mesh_silhouettes(
    vertices: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    T_world_camera: np.ndarray,
    bin: BinGeometry,
    shape: tuple[int, int],
    k: int = MESH_VIEWS,
) -> list[np.ndarray]:
    """``k`` (H,W) bool silhouettes of a mesh (object frame, m) resting on the floor at the
    bin's centre under ``k`` fixed random orientations, projected by the camera."""
    rng = np.random.default_rng(MESH_VIEWS_SEED)
    V = np.asarray(vertices, float)
    F = np.asarray(faces, np.int64)
    T_cw = np.linalg.inv(np.asarray(T_world_camera, float))
    out = []
    for _ in range(k):
        q = rng.normal(size=4)  # uniform on the unit sphere of quaternions: a uniform rotation
        R = quat_to_matrix(q)
        P = V @ R.T
        P = P + np.array([bin.center[0], bin.center[1], bin.floor_z - P[:, 2].min()])
        C = P @ T_cw[:3, :3].T + T_cw[:3, 3]
        uv = C[:, :2] / C[:, 2:3] * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])
        out.append(_rasterise(uv, F, shape))
    return out


SUPERSAMPLE = 4
"""Triangles are drawn at this many times the image's resolution and a pixel counts where
its centre region is mostly covered: the renderer's pixel-centre rule within 1/8 pixel
(cv2 colours every pixel an outline touches, half a pixel too wide at full resolution)."""


def _rasterise(uv: np.ndarray, faces: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H,W) bool: the pixels covered by the triangles ``faces`` of projected points ``uv``
    (each triangle drawn on its own: overlapping triangles do not cancel, as they would in
    one even-odd ``cv2.fillPoly``)."""
    H, W = shape
    S = SUPERSAMPLE
    mask = np.zeros(shape, bool)
    u0 = max(int(np.floor(uv[:, 0].min())), 0)
    u1 = min(int(np.ceil(uv[:, 0].max())) + 1, W)
    v0 = max(int(np.floor(uv[:, 1].min())), 0)
    v1 = min(int(np.ceil(uv[:, 1].max())) + 1, H)
    if u0 >= u1 or v0 >= v1:
        return mask
    fine = np.zeros(((v1 - v0) * S, (u1 - u0) * S), np.uint8)
    shift = 3  # vertex positions in 1/8 of a fine pixel
    # fine pixel (i, j) covers [j/S, (j+1)/S) of a coarse pixel: its centre is at (j+0.5)/S;
    # the coarse pixel centre convention (integer u at the pixel's centre) shifts by 0.5
    pts = (uv - np.array([u0, v0]) + 0.5) * S - 0.5
    tris = np.round(pts[faces] * (1 << shift)).astype(np.int32)
    for t in tris:
        cv2.fillConvexPoly(fine, t, 1, lineType=cv2.LINE_8, shift=shift)
    cover = fine.reshape(v1 - v0, S, u1 - u0, S).mean(axis=(1, 3))
    mask[v0:v1, u0:u1] = cover >= 0.5
    return mask


def descriptor_from_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    T_world_camera: np.ndarray,
    bin: BinGeometry,
    shape: tuple[int, int],
) -> np.ndarray:
    """The target descriptor from its mesh (see :func:`mesh_silhouettes`)."""
    sil = mesh_silhouettes(vertices, faces, K, T_world_camera, bin, shape)
    return silhouette_descriptor(sil, metres_per_pixel(K, T_world_camera, bin))


def colour_evidence(rgb: np.ndarray, inside: np.ndarray, views: Sequence[TargetView]) -> np.ndarray:
    """(H,W) float32 in [0, 1]: how much each pixel of the bin's inside (``inside``, bool)
    of the colour image ``rgb`` looks like the target of reference ``views``, by ratio
    histogram back-projection (see the module docstring); zero outside the bin."""
    ranges = [0, 180, 0, 256]
    model = np.zeros(EVIDENCE_BINS, np.float32)
    areas = []
    for v in views:
        m = np.asarray(v.mask, np.uint8)
        if not m.any():
            continue
        hsv = cv2.cvtColor(np.ascontiguousarray(v.rgb), cv2.COLOR_RGB2HSV)
        model += cv2.calcHist([hsv], [0, 1], m, list(EVIDENCE_BINS), ranges)
        areas.append(int(m.sum()))
    out = np.zeros(inside.shape, np.float32)
    if not areas or not inside.any():
        return out
    model *= float(np.mean(areas)) / float(model.sum())
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV)
    image = cv2.calcHist([hsv], [0, 1], inside.astype(np.uint8), list(EVIDENCE_BINS), ranges)
    ratio = np.minimum(model / np.maximum(image, 1.0), 1.0).astype(np.float32)
    h = hsv[..., 0].astype(np.intp) * EVIDENCE_BINS[0] // 180
    s = hsv[..., 1].astype(np.intp) * EVIDENCE_BINS[1] // 256
    out[inside] = ratio[h[inside], s[inside]]
    return out


def observation_evidence(obs, source: str) -> np.ndarray:
    """(H,W) float32 evidence plane of an :class:`~primitives.types.Observation` for the
    descriptor ``source``: ``views``, :func:`colour_evidence` of its colour image and
    reference views over the bin's inside; ``mesh`` (ground-truth runs), the target's
    visible mask in its ground truth (zeros once the target has left)."""
    if source == "views":
        from primitives.segmentation import height_image

        inside = height_image(obs.depth, obs.K, obs.T_world_camera, obs.bin).inside
        return colour_evidence(obs.rgb, inside, obs.target_views)
    gt = obs.ground_truth
    if gt is None or gt.target_id is None:
        return np.zeros(obs.depth.shape, np.float32)
    return np.asarray(gt.by_id(gt.target_id).modal, np.float32)


def mass_region(distribution: np.ndarray, mass: float) -> np.ndarray:
    """(H,W) bool: the most probable pixels that together hold at least ``mass`` of the
    distribution (ties broken by pixel order)."""
    flat = distribution.ravel()
    order = np.argsort(-flat, kind="stable")
    k = int(np.searchsorted(np.cumsum(flat[order]), mass * float(flat.sum()))) + 1
    region = np.zeros(flat.shape, bool)
    region[order[: min(k, len(order))]] = True
    return region.reshape(distribution.shape)


def _torch():
    import torch

    return torch


def make_network(
    width: int = 16, descriptor: int = DESCRIPTOR_SIZE, pool: int = POOL, evidence: int = 1
):
    """The occupancy network (see the module docstring); ``width`` scales its channels,
    ``descriptor`` is the target descriptor's length, ``pool`` the input's downsampling,
    ``evidence`` the number of target-evidence planes (0: depth and descriptor alone, the
    first networks)."""
    torch = _torch()
    nn = torch.nn
    F = torch.nn.functional

    from primitives.learned.segmenter import conv_block

    class OccupancyNet(nn.Module):
        def __init__(self, width: int, descriptor: int, pool: int, evidence: int) -> None:
            super().__init__()
            w, cin = width, 3 + evidence + descriptor
            self.descriptor, self.pool, self.evidence = descriptor, pool, evidence
            self.full = nn.Sequential(nn.Conv2d(cin, w // 2, 3, 1, 1), nn.ReLU(inplace=True))
            self.stem = conv_block(cin, w, 2)  # 1/2
            self.down1 = conv_block(w, 2 * w, 2)  # 1/4
            self.down2 = conv_block(2 * w, 4 * w, 2)  # 1/8
            self.down3 = conv_block(4 * w, 4 * w, 2)  # 1/16
            self.context = nn.Sequential(
                nn.Linear(4 * w + descriptor, 4 * w), nn.ReLU(inplace=True), nn.Linear(4 * w, 4 * w)
            )
            self.up2 = conv_block(8 * w, 2 * w)
            self.up1 = conv_block(4 * w, w)
            self.up0 = conv_block(2 * w, w)
            self.head = nn.Sequential(
                nn.Conv2d(w + w // 2, w, 3, 1, 1), nn.ReLU(inplace=True), nn.Conv2d(w, 1, 1)
            )

        def forward(self, x, d):
            """(B,1,H,W) logits of the (B,3+E,H,W) input (depth planes, then the E
            evidence planes) and the (B,D) descriptors."""

            def up(t, like):
                return F.interpolate(t, size=like.shape[-2:], mode="bilinear", align_corners=False)

            size = x.shape[-2:]
            if self.pool > 1:
                x = F.avg_pool2d(x, self.pool, ceil_mode=True)
            planes = d[:, :, None, None].expand(-1, -1, *x.shape[-2:])
            x = torch.cat([x, planes], 1)
            f = self.full(x)
            s = self.stem(x)
            d1 = self.down1(s)
            d2 = self.down2(d1)
            d3 = self.down3(d2)
            g = self.context(torch.cat([d3.mean((2, 3)), d], 1))
            d3 = d3 + g[:, :, None, None]
            u2 = self.up2(torch.cat([up(d3, d2), d2], 1))
            u1 = self.up1(torch.cat([up(u2, d1), d1], 1))
            u0 = self.up0(torch.cat([up(u1, s), s], 1))
            logits = self.head(torch.cat([up(u0, f), f], 1))
            if self.pool > 1:
                logits = F.interpolate(logits, size=size, mode="bilinear", align_corners=False)
            return logits

    return OccupancyNet(width, descriptor, pool, evidence)


def masked_log_softmax(torch, logits, inside):
    """(B,H,W) log-probabilities: the softmax of (B,H,W) ``logits`` over each image's
    ``inside`` pixels (bool), -inf elsewhere."""
    z = logits.masked_fill(~inside, float("-inf"))
    flat = z.flatten(1)
    return (flat - torch.logsumexp(flat, 1, keepdim=True)).view_as(logits)


@dataclass
class OccupancyModel:
    """A loaded occupancy network, ready to predict (one CPU thread, eval mode)."""

    net: object
    meta: dict

    def predict(
        self,
        depth: np.ndarray,
        K: np.ndarray,
        T_world_camera: np.ndarray,
        bin: BinGeometry,
        descriptor: np.ndarray,
        evidence: np.ndarray | None = None,
    ) -> np.ndarray:
        """(H,W) float64 distribution over the image (sums to 1, zero outside the bin) of
        where the target's amodal silhouette lies, for one depth image (m), the target's
        descriptor (:func:`descriptor_from_views` or :func:`descriptor_from_mesh`) and its
        (H,W) evidence plane (:func:`colour_evidence` or its visible mask; a network
        without one ignores it, one with it needs it)."""
        torch = _torch()
        x, _ = network_input(depth, K, T_world_camera, bin)
        if self.net.evidence:
            if evidence is None:
                raise ValueError("this occupancy network needs the target evidence plane")
            x = np.concatenate([x, np.asarray(evidence, np.float32)[None]], 0)
        inside = x[2] > 0
        out = np.zeros(depth.shape, np.float64)
        if not inside.any():
            return out + 1.0 / out.size
        v0, v1, u0, u1 = bin_window(inside)
        d = np.asarray(descriptor, np.float32).reshape(1, -1)
        xs = torch.from_numpy(x[None, :, v0:v1, u0:u1].copy())
        inside_t = torch.from_numpy(inside[None, v0:v1, u0:u1].copy())
        with torch.inference_mode():
            logits = self.net(xs, torch.from_numpy(d))
            logp = masked_log_softmax(torch, logits[:, 0], inside_t)
        p = np.exp(logp[0].numpy().astype(np.float64))
        out[v0:v1, u0:u1] = p
        return out / out.sum()


def load_occupancy(path: str | Path) -> OccupancyModel:
    """The occupancy model in checkpoint ``path`` (CheckpointError if missing or corrupt)."""
    from primitives.learned.checkpoint import build

    net, meta = build(path, "occupancy", make_network)
    return OccupancyModel(net, meta)


__all__ = [
    "DESCRIPTOR_SIZE",
    "OccupancyModel",
    "colour_evidence",
    "descriptor_from_mesh",
    "descriptor_from_views",
    "load_occupancy",
    "make_network",
    "mass_region",
    "masked_log_softmax",
    "mesh_silhouettes",
    "observation_evidence",
    "metres_per_pixel",
    "network_input",
    "silhouette_descriptor",
]
