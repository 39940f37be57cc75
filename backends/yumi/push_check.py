"""Did a push move anything? The depth images before and after it say.

A robot cannot see object poses, but its overhead camera sees the surfaces: where an
object was pushed, the depth along the push changes by about the object's height. The
cell file's ``push_check`` section sets what counts: pixels whose surface (before or
after) lies within ``corridor`` m of the push line in the table plane, seen in both
frames (a depth of 0 is a pixel the sensor missed), whose depth changed by more than
``depth_change`` m; the push ``moved`` something when those pixels cover at least
``min_area`` m² of surface, and did ``nothing`` otherwise.
"""

from __future__ import annotations

import numpy as np


def _world_xy(depth: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray) -> np.ndarray:
    """(H, W, 2): the table-plane position of each pixel's surface point (world frame)."""
    H, W = depth.shape
    u = (np.arange(W) - K[0, 2]) / K[0, 0]
    v = (np.arange(H) - K[1, 2]) / K[1, 1]
    z = depth.astype(np.float64)
    pts = np.stack([z * u[None, :], z * v[:, None], z], axis=-1)
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    return (pts @ R.T + t)[..., :2]


def _distance_to_segment(xy: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    n2 = float(d @ d)
    s = np.zeros(xy.shape[:-1]) if n2 < 1e-12 else np.clip(((xy - a) @ d) / n2, 0.0, 1.0)
    return np.linalg.norm(xy - (a + s[..., None] * d), axis=-1)


def changed_area(
    before: np.ndarray,
    after: np.ndarray,
    K: np.ndarray,
    T_world_camera: np.ndarray,
    start: tuple[float, float, float],
    end: tuple[float, float, float],
    corridor: float,
    depth_change: float,
) -> float:
    """Surface (m²) within ``corridor`` of the line ``start`` -> ``end`` (world frame)
    whose depth changed by more than ``depth_change`` from ``before`` to ``after`` (depth
    images in metres, 0 where unseen, with intrinsics ``K``)."""
    before = np.asarray(before, dtype=np.float64)
    after = np.asarray(after, dtype=np.float64)
    if before.shape != after.shape:
        raise ValueError(f"depth images of shapes {before.shape} and {after.shape}")
    K = np.asarray(K, dtype=float)
    T = np.asarray(T_world_camera, dtype=float)
    a = np.asarray(start, dtype=float)[:2]
    b = np.asarray(end, dtype=float)[:2]
    near = (_distance_to_segment(_world_xy(before, K, T), a, b) <= corridor) | (
        _distance_to_segment(_world_xy(after, K, T), a, b) <= corridor
    )
    changed = (before > 0) & (after > 0) & (np.abs(after - before) > depth_change) & near
    z = before[changed]
    return float(np.sum(z * z) / (K[0, 0] * K[1, 1]))


__all__ = ["changed_area"]
