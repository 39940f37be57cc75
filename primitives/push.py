"""The paper's push policy (after Danielczuk et al. 2018, linear pushing).

The end point ``p'`` is the most free point of the bin: the maximum of the distance
transform of the free-space mask (floor cells inside the bin; walls and objects are
occupied). The push is a straight line of the closed gripper through the object's centre
of mass, in the direction closest to ``com -> p'`` whose start (just behind the object)
is collision-free for the gripper lowered there. Quality is 1 for a valid push, else 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from primitives.heightmap import Heightmap
from primitives.types import BinGeometry, Push, vec3


def _inside_bin(heightmap: Heightmap, bin: BinGeometry) -> np.ndarray:
    xy = heightmap.cell_centers()
    xmin, xmax, ymin, ymax = bin.bounds
    return (xy[..., 0] >= xmin) & (xy[..., 0] <= xmax) & (xy[..., 1] >= ymin) & (xy[..., 1] <= ymax)


def free_space_mask(heightmap: Heightmap, bin: BinGeometry, height_eps: float = 0.01) -> np.ndarray:
    """Free floor (H,W) bool: cells whose centre is inside the bin's inner bounds and whose
    height is within ``height_eps`` (m) of the bin floor. Everything outside the bin's
    inner bounds (the walls and beyond) is occupied."""
    return _inside_bin(heightmap, bin) & (heightmap.heights <= bin.floor_z + height_eps)


def distance_to_occupied(free: np.ndarray, resolution: float) -> np.ndarray:
    """Distance (H,W) in metres from each free cell's centre to the nearest occupied cell's
    edge (0 on occupied cells); the map's border counts as occupied."""
    padded = np.pad(free.astype(np.uint8), 1, constant_values=0)
    d = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    return np.maximum(d - 0.5, 0.0) * resolution * (free > 0)


def most_free_point(
    heightmap: Heightmap, bin: BinGeometry, height_eps: float = 0.01
) -> tuple[np.ndarray, float]:
    """The paper's ``p'``: world xy (2,) of the free cell farthest from any obstacle or
    wall, and that clearance (m; 0 if the bin has no free floor). Ties (within a tenth of
    a cell) go to the cell nearest the bin centre, so an empty bin gives its centre."""
    free = free_space_mask(heightmap, bin, height_eps)
    d = distance_to_occupied(free, heightmap.resolution)
    best = float(d.max()) if d.size else 0.0
    cx, cy = bin.center[0], bin.center[1]
    if best <= 0.0:
        return np.array([cx, cy], dtype=float), 0.0
    cand = np.argwhere(d >= best - 0.1 * heightmap.resolution)
    xy = heightmap.xy_of(cand)
    k = int(np.argmin((xy[:, 0] - cx) ** 2 + (xy[:, 1] - cy) ** 2))
    return xy[k], float(d[tuple(cand[k])])


@dataclass(frozen=True)
class PushSpec:
    """The closed parallel-jaw gripper used as a pusher, metres and radians.

    ``tool_half_extents`` the tool's footprint half sizes (along the push, across it);
    ``push_height`` the tool tip's height above the floor during the push (lowered if the
    object's centre of mass is lower than that, so thin objects are hit); ``clearance``
    the gap left between the tool and the object at the start; pushes are tried at
    ``angle_step`` increments up to ``max_angle_deviation`` from the direction
    ``com -> p'``; ``overshoot`` extends the push beyond ``|p' - com|``.
    """

    tool_half_extents: tuple[float, float] = (0.01, 0.015)
    push_height: float = 0.015
    clearance: float = 0.01
    max_angle_deviation: float = math.radians(60.0)
    angle_step: float = math.radians(10.0)
    overshoot: float = 0.0


def _corners(centers: np.ndarray, d: np.ndarray, half: tuple[float, float]) -> np.ndarray:
    """Corners (M,4,2) of tool rectangles centred at ``centers`` (M,2), long side ``d``."""
    perp = np.stack([-d[:, 1], d[:, 0]], axis=1)
    hu, hv = half
    sgn = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float)
    return (
        centers[:, None, :]
        + sgn[None, :, :1] * hu * d[:, None, :]
        + sgn[None, :, 1:] * hv * perp[:, None, :]
    )


def _in_bin_xy(P: np.ndarray, bin: BinGeometry) -> np.ndarray:
    xmin, xmax, ymin, ymax = bin.bounds
    return (P[..., 0] >= xmin) & (P[..., 0] <= xmax) & (P[..., 1] >= ymin) & (P[..., 1] <= ymax)


def plan_push(
    object_id: int,
    com: np.ndarray,
    object_footprint: np.ndarray,
    heightmap: Heightmap,
    bin: BinGeometry,
    spec: PushSpec = PushSpec(),
) -> tuple[Push | None, str]:
    """The paper's push on one object, or None and a reason.

    ``com`` (3,) world centre of mass (m); ``object_footprint`` (K,2) world xy points of
    the object (visible pixels deprojected, or mesh vertices); ``heightmap`` the heap's
    top surface; ``bin`` the workspace.

    Directions ``d`` are tried in the order 0, +step, -step, +2 step, ... (up to the
    spec's maximum deviation) from ``com -> p'``. For each, the start is
    ``com - d * (back + tool_half_extents[0] + clearance)`` where ``back`` is how far the
    footprint reaches behind the com along ``-d``, and the end is
    ``com + d * (|p' - com| + overshoot)``. A direction is valid if the tool's footprint
    (rotated with ``d``) lies inside the bin at both ends and the heightmap under it at
    the start is below the tool tip. The first valid one is returned as
    ``Push(object_id, start, end, quality=1.0)`` with both z at the tool tip height
    ``floor_z + min(push_height, max(com_z - floor_z, 0.003))``.
    """
    com = np.asarray(com, dtype=float).reshape(3)
    fp = np.asarray(object_footprint, dtype=float).reshape(-1, 2)
    if len(fp) == 0:
        fp = com[None, :2]
    target, clearance = most_free_point(heightmap, bin)
    hx, hy = spec.tool_half_extents
    if clearance <= max(hx, hy):
        return None, f"no free space in the bin for the pushed object (clearance {clearance:.3f} m)"
    to_free = target - com[:2]
    dist = float(np.linalg.norm(to_free))
    if dist < 1e-3:
        return None, "the object is already at the most free point of the bin"
    base = math.atan2(to_free[1], to_free[0])
    n = (
        int(math.floor(spec.max_angle_deviation / spec.angle_step + 1e-9))
        if spec.angle_step > 0
        else 0
    )
    offsets = [0.0]
    for k in range(1, n + 1):
        offsets += [k * spec.angle_step, -k * spec.angle_step]
    ang = base + np.asarray(offsets)
    D = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # (A,2)
    rel = fp - com[:2]
    back = np.maximum(-(rel @ D.T).min(axis=0), 0.0)  # (A,)
    starts = com[:2] - D * (back + hx + spec.clearance)[:, None]
    ends = com[:2] + D * (dist + spec.overshoot)
    tip_z = bin.floor_z + min(spec.push_height, max(com[2] - bin.floor_z, 0.003))
    start_in = _in_bin_xy(_corners(starts, D, (hx, hy)), bin).all(axis=1)
    end_in = _in_bin_xy(_corners(ends, D, (hx, hy)), bin).all(axis=1)
    under = heightmap.max_in_boxes(starts, np.array([hx, hy]), ang)
    start_free = under < tip_z
    valid = start_in & end_in & start_free
    if not valid.any():
        n_dir = len(ang)
        dev = math.degrees(spec.max_angle_deviation)
        return None, (
            f"no collision-free push on object {object_id}: of {n_dir} directions within "
            f"±{dev:.0f}° of the most free point, {int((~start_in | ~end_in).sum())} start or "
            f"end outside the bin and {int((start_in & end_in & ~start_free).sum())} start on "
            "top of an obstacle"
        )
    k = int(np.flatnonzero(valid)[0])
    push = Push(
        object_id=int(object_id),
        start=vec3([starts[k, 0], starts[k, 1], tip_z]),
        end=vec3([ends[k, 0], ends[k, 1], tip_z]),
        quality=1.0,
    )
    return push, ""
