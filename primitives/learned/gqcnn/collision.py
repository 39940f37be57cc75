"""Cheap, image-only collision checks of grasp candidates, run before scoring.

They read the same crop the network sees (:mod:`primitives.learned.gqcnn.depth`): jaws
whose fingers would land on a surface higher than their tips (or a palm that meets the
top of the gap) and suction tools whose cylinder meets the surface are dropped; beyond
the crop, the suction tool's whole cylinder is projected into the image and must stay in
front of the observed surface (the bin's walls, a tall neighbour). Separate from the
sampler (which proposes) and the network (which scores): a candidate that collides is
never scored, and each check is a pure function of arrays, tested on its own.
"""

from __future__ import annotations

import numpy as np

from primitives.grasp_parallel_jaw import MAX_FLOOR_RAISE, ParallelJawSpec
from primitives.learned.gqcnn.depth import (
    CROP_METRES,
    DEPTH_SCALE,
    DepthImage,
    crop_metres_grid,
)
from primitives.learned.gqcnn.sampler import JawCandidates
from primitives.types import SuctionSpec


def jaw_clear(
    crops: np.ndarray,
    c: JawCandidates,
    spec: ParallelJawSpec,
    margin=0.002,
    floor: np.ndarray | None = None,
    floor_margin: float = 0.003,
):
    """Whether each jaw candidate's fingers reach their tips and its palm clears the gap,
    read from its crop (N,) bool (the crop is relative to the jaw centre's depth).

    ``floor`` (the crops' shape, :func:`~primitives.learned.gqcnn.depth.floor_crops_at`):
    where the bin's floor lies on each crop. With it, fingertips that would reach below
    the floor stop on it instead (the gripper rides up by at most ``MAX_FLOOR_RAISE``),
    and the floor under them is no obstacle: a finger then collides only with surfaces
    more than ``floor_margin`` above the floor (the depth's noise). Without it the floor
    counts as any surface does, and a jaw centred lower than the tips' depth (minus
    ``margin``) above the floor is refused."""
    if len(c) == 0:
        return np.zeros(0, dtype=bool)
    gx, gy = crop_metres_grid(CROP_METRES["gqcnn-pj"])
    depth_m = crops * DEPTH_SCALE  # below the centre: positive
    half = c.opening[:, None, None] / 2
    in_y = np.abs(gy)[None] <= spec.finger_width / 2
    dx = np.abs(gx)[None] - half - spec.finger_thickness / 2
    finger = (np.abs(dx) <= spec.finger_thickness / 2 + margin) & in_y
    tip = np.full(len(c), spec.tip_depth)  # the fingertips' depth below the centre
    limit = tip - margin  # surfaces must lie below this under the fingers
    raised_ok = np.ones(len(c), dtype=bool)
    if floor is not None:
        floor_m = np.where(finger, floor * DEPTH_SCALE, np.inf).min(axis=(1, 2))
        raised = floor_m < tip
        tip = np.where(raised, floor_m, tip)  # the tips rest on the floor
        limit = np.where(raised, floor_m - floor_margin, limit)
        raised_ok = spec.tip_depth - tip <= MAX_FLOOR_RAISE
    finger_hit = (finger & (depth_m < limit[:, None, None])).any(axis=(1, 2))
    gap = (np.abs(gx)[None] < half) & in_y
    palm = tip - spec.finger_length + margin
    palm_hit = (gap & (depth_m < palm[:, None, None])).any(axis=(1, 2))
    return ~(finger_hit | palm_hit) & raised_ok


def suction_clear(
    crops: np.ndarray, tilt: np.ndarray, spec: SuctionSpec, offset=0.005, margin=0.002
) -> np.ndarray:
    """Whether the suction tool (a cylinder of ``tool_radius + margin`` along the outward
    normal, from ``offset`` above the contact) clears every surface point seen in each
    crop: (N,) bool. In the crop frame the normal leans towards -x by ``tilt``."""
    if len(crops) == 0:
        return np.zeros(0, dtype=bool)
    gx, gy = (a.astype(np.float32) for a in crop_metres_grid(CROP_METRES["gqcnn-suction"]))
    hz = crops.astype(np.float32) * np.float32(-DEPTH_SCALE)  # height above the contact
    s = np.sin(tilt).astype(np.float32)[:, None, None]
    c = np.cos(tilt).astype(np.float32)[:, None, None]
    axial = -gx[None] * s + hz * c
    r2 = gx[None] ** 2 + gy[None] ** 2 + hz**2 - axial**2
    r = spec.tool_radius + margin
    hit = (axial > offset - 0.001) & (axial < spec.tool_length) & (r2 < r * r)
    return ~hit.any(axis=(1, 2))


def tool_axis_clear(
    img: DepthImage,
    points: np.ndarray,
    approach: np.ndarray,
    spec: SuctionSpec,
    start: float = 0.02,
    margin: float = 0.002,
    tolerance: float = 0.003,
    tilt_margin: float = 0.0,
) -> np.ndarray:
    """Whether the whole suction tool, beyond the crop, stays in front of the observed
    surface: points on rings of its cylinder (``start`` to ``tool_length`` behind the
    contact) are projected into the image and must not lie behind the depth seen there
    (a 2.5D test: the bin's walls, a tall neighbour). A ring ``s`` behind the contact is
    widened by ``s * tan(tilt_margin)``: where the tool tilts by up to ``tilt_margin``
    (radians) as the robot executes it, its far end still clears. (N,) bool."""
    n = len(points)
    if n == 0:
        return np.zeros(0, dtype=bool)
    axis = -np.asarray(approach, dtype=float)
    helper = np.where(np.abs(axis[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(helper, axis)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(axis, t1)
    s = np.linspace(start, spec.tool_length, 8)
    ang = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
    r = spec.tool_radius + margin + s * np.tan(tilt_margin)  # one radius a ring
    unit = np.cos(ang)[None, :, None] * t1[:, None] + np.sin(ang)[None, :, None] * t2[:, None]
    ring = r[None, :, None, None] * unit[:, None]  # (n, rings, points, 3)
    ring = np.concatenate([np.zeros((n, len(s), 1, 3)), ring], axis=2)  # the axis itself too
    pts = points[:, None, None] + s[None, :, None, None] * axis[:, None, None] + ring
    T = np.asarray(img.T, dtype=float)
    pc = (pts.reshape(-1, 3) - T[:3, 3]) @ T[:3, :3]  # camera frame
    z = pc[:, 2]
    K = np.asarray(img.K, dtype=float)
    u = K[0, 0] * pc[:, 0] / np.maximum(z, 1e-6) + K[0, 2]
    v = K[1, 1] * pc[:, 1] / np.maximum(z, 1e-6) + K[1, 2]
    H, W = img.depth.shape
    seen = (z > 0) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    d = np.full(len(z), np.inf)
    d[seen] = img.sample(u[seen], v[seen])
    behind = z > d + tolerance
    return ~behind.reshape(n, -1).any(axis=1)
