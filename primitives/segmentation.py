"""Depth images of the bin as inputs of segmentation, and the classical segmenter.

Everything here works from the observation alone (depth, intrinsics, camera pose and the
bin's known geometry), as on a robot:

- :func:`height_image`: each pixel's height above the bin floor (m), holes filled from
  their neighbours, and where the pixel lies inside the bin;
- :func:`segment_classical`: the baseline the learned segmenter is measured against: the
  pixels standing above the floor, cut at depth discontinuities and surface-orientation
  creases, split into connected regions, each region grown back over the cut pixels;
- :func:`labels_to_masks`: a label image as a list of boolean masks.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from primitives.geometry import deproject_depth
from primitives.types import BinGeometry

FLOOR_MARGIN = 0.004
"""Pixels less than this (m) above the bin floor are floor (sensor noise is ~1 mm)."""
WALL_MARGIN = 0.004
"""Pixels closer than this (m) to the bin's inner walls (in x, y) are not objects."""


def nearest_fill(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """``values`` with every pixel outside ``known`` (H,W) bool set to the value of the
    nearest ``known`` pixel (by the distance transform's label map); ``known`` must have
    at least one pixel."""
    _, nearest = cv2.distanceTransformWithLabels(
        (~known).astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    src = np.zeros(nearest.max() + 1, dtype=values.dtype)
    vv, uu = np.nonzero(known)
    src[nearest[vv, uu]] = values[vv, uu]
    return np.where(known, values, src[nearest])


def fill_holes(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(filled depth, valid) with every 0 / non-finite pixel set to the nearest valid one."""
    d = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0)
    if valid.all():
        return d.copy(), valid
    if not valid.any():
        return np.zeros_like(d), valid
    return nearest_fill(d, valid), valid


@dataclass(frozen=True)
class HeightImage:
    """``height`` (H,W) float32 m above the floor (holes filled); ``valid`` (H,W) bool where
    the sensor returned depth; ``inside`` (H,W) bool where the surface point lies over the
    bin's floor, clear of its walls; ``points`` (H,W,3) world points (filled depth)."""

    height: np.ndarray
    valid: np.ndarray
    inside: np.ndarray
    points: np.ndarray


def height_image(
    depth: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray, bin: BinGeometry
) -> HeightImage:
    filled, valid = fill_holes(depth)
    P = deproject_depth(filled, K, T_world_camera)
    xmin, xmax, ymin, ymax = bin.bounds
    m = WALL_MARGIN
    with np.errstate(invalid="ignore"):
        inside = (
            (P[..., 0] > xmin + m)
            & (P[..., 0] < xmax - m)
            & (P[..., 1] > ymin + m)
            & (P[..., 1] < ymax - m)
        )
    h = np.nan_to_num(P[..., 2] - bin.floor_z, nan=0.0).astype(np.float32)
    return HeightImage(h, valid, inside, P)


def foreground(hi: HeightImage, margin: float = FLOOR_MARGIN) -> np.ndarray:
    """Pixels of the bin that stand above its floor: objects (isolated specks of sensor
    noise removed by a 3x3 opening)."""
    fg = (hi.inside & (hi.height > margin)).astype(np.uint8)
    return cv2.morphologyEx(fg, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)


def segment_classical(
    depth: np.ndarray,
    K: np.ndarray,
    T_world_camera: np.ndarray,
    bin: BinGeometry,
    depth_step: float = 0.006,
    crease_deg: float = 35.0,
    min_area: int = 30,
) -> np.ndarray:
    """Label image (H,W) int32: 0 background, 1..K the segments.

    A pixel is cut where its depth differs from a 4-neighbour's by more than
    ``depth_step`` (m) or where the surface normals of neighbouring pixels differ by more
    than ``crease_deg``; the uncut foreground's 4-connected regions of at least
    ``min_area`` pixels are the segments, and every remaining foreground pixel joins the
    nearest segment.
    """
    hi = height_image(depth, K, T_world_camera, bin)
    fg = foreground(hi)
    z = cv2.GaussianBlur(hi.height, (3, 3), 0)
    cut = np.zeros_like(fg)
    dz_u = np.abs(np.diff(z, axis=1)) > depth_step
    dz_v = np.abs(np.diff(z, axis=0)) > depth_step
    cut[:, 1:] |= dz_u
    cut[:, :-1] |= dz_u
    cut[1:] |= dz_v
    cut[:-1] |= dz_v
    n = surface_normals(hi.points)
    cos = np.cos(np.radians(crease_deg))
    cut[:, 1:] |= np.sum(n[:, 1:] * n[:, :-1], axis=-1) < cos
    cut[1:] |= np.sum(n[1:] * n[:-1], axis=-1) < cos
    seeds = fg & ~cut
    return grow_regions(seeds, fg, min_area)


def surface_normals(points: np.ndarray) -> np.ndarray:
    """(H,W,3) unit normals of an organised point cloud (central differences, smoothed)."""
    P = cv2.GaussianBlur(points.astype(np.float32), (5, 5), 0)
    du = np.zeros_like(P)
    dv = np.zeros_like(P)
    du[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dv[1:-1] = P[2:] - P[:-2]
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(norm > 1e-12, n / np.maximum(norm, 1e-12), np.array([0.0, 0.0, 1.0]))
    return np.where(n[..., 2:3] < 0, -n, n).astype(np.float32)


def grow_regions(seeds: np.ndarray, fg: np.ndarray, min_area: int) -> np.ndarray:
    """Label the 4-connected regions of ``seeds`` (at least ``min_area`` pixels) and give
    every other pixel of ``fg`` the label of its nearest region; 0 elsewhere."""
    n, comp, stats, _ = cv2.connectedComponentsWithStats(seeds.astype(np.uint8), connectivity=4)
    keep = np.zeros(n, dtype=np.int32)
    big = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= min_area)
    big = big[big != 0]
    keep[big] = np.arange(1, len(big) + 1, dtype=np.int32)
    labels = keep[comp]
    if len(big) == 0:
        return labels
    if (fg & (labels == 0)).any():
        labels = nearest_fill(labels, labels > 0)
    return np.where(fg, labels, 0).astype(np.int32)


def labels_to_masks(labels: np.ndarray, min_area: int = 1) -> list[np.ndarray]:
    """The label image's segments as boolean masks, in label order (small ones dropped)."""
    out = []
    for k in range(1, int(labels.max(initial=0)) + 1):
        m = labels == k
        if int(m.sum()) >= min_area:
            out.append(m)
    return out
