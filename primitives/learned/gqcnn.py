"""Grasp-quality CNNs (GQ-CNN, after Dex-Net 2.0/3.0) and the cross-entropy-method
policies that plan with them on a depth image, inside one object's mask.

A grasp candidate is seen by the network as a ``CROP x CROP`` depth crop centred on the
grasp and rotated so that its x axis is the grasp axis (parallel jaw) or the horizontal
direction of the approach (suction), plus a few scalars (the gripper depth below the
local top, the jaw opening, the approach tilt). Depth values are taken relative to the
gripper's depth and scaled by ``DEPTH_SCALE``; pixels without a return (depth 0) are
filled from their farthest valid neighbours first (a dropout is usually the far side of
an edge), so a hole reads as the lower surface.

Candidates come from the image alone:

- parallel jaw: antipodal pairs of mask-boundary (depth-edge) pixels: a boundary pixel,
  a closing direction within the friction cone about its inward normal, the opposite
  boundary along it, whose inward normal must face back within the cone; the grasp
  centre is the pair's midpoint, its depth a sampled offset below the highest surface
  on the segment (never so low that the fingertips would stop on the floor);
- suction: pixels of the eroded mask, with the surface normal from the smoothed depth
  (cross product of the deprojected neighbours), approach = -normal, tilt <= 45 deg.

Cheap collision checks read the same crop: jaws whose fingers would land on a surface
higher than their tips (or a palm that meets the top of the gap) and suction tools whose
cylinder meets the surface are dropped before scoring. The policy samples, scores,
keeps the elite fraction and resamples around it (a kernel mixture on the elites,
shrinking), a few rounds, and returns the best grasp with quality = the network's
probability (mapped through the checkpoint's Platt calibration against real rollouts,
where it has one). Everything is deterministic given the seed.

World coordinates come from ``K`` and ``T_world_camera`` (a camera looking down on
the bin: the grasps approach along the optical axis or the surface normal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import cv2
import numpy as np

from primitives.grasp_parallel_jaw import ParallelJawSpec
from primitives.types import ParallelJawGrasp, SuctionGrasp, SuctionSpec, vec3

CROP = 32
DEPTH_SCALE = 0.03  # metres of depth per unit of the normalised crop
KINDS = ("gqcnn-pj", "gqcnn-suction")
CROP_METRES = {"gqcnn-pj": 0.08, "gqcnn-suction": 0.06}
N_SCALARS = {"gqcnn-pj": 2, "gqcnn-suction": 1}
MAX_TILT = math.radians(45.0)
MIN_CENTRE_ABOVE_FLOOR = 0.0065  # lowest jaw centre (the floor rule of plan_parallel_jaw)
OFFSET_RANGE = (0.004, 0.03)  # jaw centre below the top of the grasped segment (m)


# --------------------------------------------------------------------------------------
# The network
# --------------------------------------------------------------------------------------


def make_network(kind: str = "gqcnn-pj", width: int = 16, hidden: int = 128):
    """The GQ-CNN: three strided conv layers on the crop (5x5, 3x3, 3x3, each halving the
    resolution: about 0.55 M multiply-adds a crop, for the CPU), a small MLP on the
    scalars, a joint head of two logits (bad, good). Input ``(crops (B,1,CROP,CROP),
    scalars (B,S))``."""
    import torch
    from torch import nn

    n_scalars = N_SCALARS[kind]

    class GQCNN(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            w = int(width)
            self.conv = nn.Sequential(
                nn.Conv2d(1, w, 5, stride=2, padding=2),
                nn.ReLU(),  # 16x16
                nn.Conv2d(w, 2 * w, 3, stride=2, padding=1),
                nn.ReLU(),  # 8x8
                nn.Conv2d(2 * w, 2 * w, 3, stride=2, padding=1),
                nn.ReLU(),  # 4x4
            )
            self.scalar = nn.Sequential(nn.Linear(n_scalars, 16), nn.ReLU())
            self.head = nn.Sequential(
                nn.Linear(2 * w * 16 + 16, int(hidden)),
                nn.ReLU(),
                nn.Dropout(0.2),
                nn.Linear(int(hidden), 2),
            )

        def forward(self, crops: torch.Tensor, scalars: torch.Tensor) -> torch.Tensor:
            f = self.conv(crops).flatten(1)
            return self.head(torch.cat([f, self.scalar(scalars)], dim=1))

    return GQCNN()


def network_factory(kind: str):
    """``factory(**config)`` for :func:`primitives.learned.checkpoint.build`."""

    def factory(**config):
        return make_network(kind, **config)

    return factory


# --------------------------------------------------------------------------------------
# Depth images: fill, crops, geometry
# --------------------------------------------------------------------------------------


def fill_depth(depth: np.ndarray, iterations: int = 4) -> np.ndarray:
    """``depth`` (H,W) with 0 / non-finite pixels filled by the farthest valid neighbour
    (repeated 3x3 grey dilations), the rest by the farthest depth in the image; float32."""
    d = np.asarray(depth, dtype=np.float32).copy()
    d[~np.isfinite(d)] = 0.0
    hole = d <= 0
    if not hole.any():
        return d
    if hole.all():
        return np.ones_like(d)
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(iterations):
        grown = cv2.dilate(d, kernel)
        d[hole] = grown[hole]
        hole = d <= 0
        if not hole.any():
            return d
    d[hole] = float(d.max())
    return d


@dataclass
class DepthImage:
    """One observation's depth prepared for planning: filled and lightly smoothed depth,
    the camera, the floor's world height."""

    depth: np.ndarray  # (H,W) float32, filled
    K: np.ndarray
    T: np.ndarray  # T_world_camera
    floor_z: float = 0.0

    @staticmethod
    def of(depth: np.ndarray, K: np.ndarray, T: np.ndarray, floor_z: float = 0.0) -> DepthImage:
        filled = fill_depth(depth)
        return DepthImage(cv2.GaussianBlur(filled, (3, 3), 0.8), K, T, float(floor_z))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    def sample(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Bilinear depth at fractional pixels (clamped to the image)."""
        H, W = self.depth.shape
        u = np.clip(u, 0, W - 1.001)
        v = np.clip(v, 0, H - 1.001)
        u0 = np.floor(u).astype(np.intp)
        v0 = np.floor(v).astype(np.intp)
        du, dv = u - u0, v - v0
        d = self.depth
        return (
            d[v0, u0] * (1 - du) * (1 - dv)
            + d[v0, u0 + 1] * du * (1 - dv)
            + d[v0 + 1, u0] * (1 - du) * dv
            + d[v0 + 1, u0 + 1] * du * dv
        )

    def ray(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """World ray directions (N,3) (unit camera depth) through fractional pixels."""
        K = np.asarray(self.K, dtype=float)
        xn = (np.asarray(u, dtype=float) - K[0, 2]) / K[0, 0]
        yn = (np.asarray(v, dtype=float) - K[1, 2]) / K[1, 1]
        rc = np.stack([xn, yn, np.ones_like(xn)], axis=-1)
        return rc @ np.asarray(self.T, dtype=float)[:3, :3].T

    def point(self, u: np.ndarray, v: np.ndarray, d: np.ndarray) -> np.ndarray:
        """World points (N,3) at camera depth ``d`` through fractional pixels."""
        return np.asarray(d, dtype=float)[:, None] * self.ray(u, v) + self.T[:3, 3]

    def image_dir_to_world(self, theta: np.ndarray) -> np.ndarray:
        """Horizontal unit world directions (N,3) of image directions at angles ``theta``."""
        R = np.asarray(self.T, dtype=float)[:3, :3]
        v = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=-1) @ R.T
        v[:, 2] = 0.0
        return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)

    def max_depth_for_z(self, u: np.ndarray, v: np.ndarray, z_min: float) -> np.ndarray:
        """Largest camera depth along each pixel ray whose world point is still at least
        ``z_min`` high (the camera looks down: rays have negative z)."""
        r = self.ray(u, v)
        rz = np.minimum(r[:, 2], -1e-6)
        return (z_min - self.T[2, 3]) / rz


def crops_at(
    img: DepthImage,
    u: np.ndarray,
    v: np.ndarray,
    theta: np.ndarray,
    ref_depth: np.ndarray,
    crop_metres: float,
) -> np.ndarray:
    """Aligned crops (N,CROP,CROP) float32: depth sampled on a ``crop_metres`` square
    centred on pixel (u, v), x axis along image angle ``theta``, minus ``ref_depth`` and
    divided by DEPTH_SCALE (positive = farther from the camera, i.e. lower)."""
    n = len(u)
    if n == 0:
        return np.zeros((0, CROP, CROP), np.float32)
    scale = img.fx / np.maximum(ref_depth, 0.1) * crop_metres / CROP  # px per crop pixel
    g = np.arange(CROP, dtype=np.float32) - np.float32((CROP - 1) / 2.0)
    c = (np.cos(theta) * scale).astype(np.float32)[:, None, None]
    s = (np.sin(theta) * scale).astype(np.float32)[:, None, None]
    gx, gy = g[None, None, :], g[None, :, None]  # columns, rows
    mx = (u.astype(np.float32)[:, None, None] + (gx * c - gy * s)).reshape(n * CROP, CROP)
    my = (v.astype(np.float32)[:, None, None] + (gx * s + gy * c)).reshape(n * CROP, CROP)
    d = cv2.remap(img.depth, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    d = d.reshape(n, CROP, CROP)
    d -= ref_depth.astype(np.float32)[:, None, None]
    d *= np.float32(1.0 / DEPTH_SCALE)
    return np.clip(d, -3.0, 3.0, out=d)


def crop_metres_grid(crop_metres: float) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) metres of each crop pixel's centre from the crop centre, each (CROP,CROP)."""
    g = (np.arange(CROP) - (CROP - 1) / 2.0) * crop_metres / CROP
    return np.meshgrid(g, g)


# --------------------------------------------------------------------------------------
# Candidates
# --------------------------------------------------------------------------------------


class _Columns:
    """Candidates as a dataclass of equally long arrays: length, selection, joining."""

    def __len__(self) -> int:
        return len(getattr(self, fields(self)[0].name))

    def take(self, idx: np.ndarray):
        return type(self)(*(getattr(self, f.name)[idx] for f in fields(self)))

    @classmethod
    def concat(cls, parts: list):
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))


@dataclass
class JawCandidates(_Columns):
    """Parallel-jaw candidates in the image: centre pixel, image axis angle, jaw centre
    camera depth, depth of the top of the grasped segment, opening (m)."""

    u: np.ndarray
    v: np.ndarray
    theta: np.ndarray
    depth: np.ndarray
    top: np.ndarray
    opening: np.ndarray


@dataclass
class SuctionCandidates(_Columns):
    """Suction candidates: pixel, contact camera depth, world point and unit approach."""

    u: np.ndarray
    v: np.ndarray
    depth: np.ndarray
    points: np.ndarray
    approach: np.ndarray


class MaskGeometry:
    """An object's mask prepared for sampling: boundary pixels with inward normals."""

    def __init__(self, mask: np.ndarray) -> None:
        m = np.asarray(mask, dtype=bool)
        self.mask = m
        H, W = m.shape
        self.shape = (H, W)
        mu8 = m.astype(np.uint8)
        eroded = cv2.erode(mu8, np.ones((3, 3), np.uint8), borderValue=0).astype(bool)
        bv, bu = np.nonzero(m & ~eroded)
        soft = cv2.GaussianBlur(m.astype(np.float32), (7, 7), 1.5)
        gx = cv2.Sobel(soft, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(soft, cv2.CV_32F, 0, 1, ksize=3)
        self.gx, self.gy = gx, gy
        n = np.stack([gx[bv, bu], gy[bv, bu]], axis=1).astype(float)
        norm = np.linalg.norm(n, axis=1)
        ok = norm > 1e-6
        self.bu, self.bv = bu[ok].astype(float), bv[ok].astype(float)
        self.bn = n[ok] / norm[ok, None]  # inward (towards increasing mask)
        inner = cv2.erode(mu8, np.ones((5, 5), np.uint8), borderValue=0).astype(bool)
        if inner.sum() < 10:
            inner = m
        self.iv, self.iu = np.nonzero(inner)

    def inside(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        H, W = self.shape
        ui = np.rint(u).astype(np.intp)
        vi = np.rint(v).astype(np.intp)
        ok = (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
        out = np.zeros(np.shape(u), dtype=bool)
        out[ok] = self.mask[vi[ok], ui[ok]]
        return out

    def inward_normal(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        H, W = self.shape
        ui = np.clip(np.rint(u).astype(np.intp), 0, W - 1)
        vi = np.clip(np.rint(v).astype(np.intp), 0, H - 1)
        n = np.stack([self.gx[vi, ui], self.gy[vi, ui]], axis=-1).astype(float)
        return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-9)


def _segment_through(
    geom: MaskGeometry, u: np.ndarray, v: np.ndarray, theta: np.ndarray, reach_px: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The mask run through each pixel along image angle ``theta``: its extents ``t_lo
    <= 0 <= t_hi`` (px) and whether it ends inside ``reach_px`` on both sides (and
    starts inside the mask)."""
    step = 0.5
    n_steps = int(np.ceil(float(np.max(reach_px, initial=1.0)) / step)) + 2
    t = np.arange(1, n_steps + 1) * step  # (S,)
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    ins = geom.inside(u, v)
    t_hi = np.zeros(len(u))
    t_lo = np.zeros(len(u))
    closed = ins.copy()
    for sign, out in ((1.0, "hi"), (-1.0, "lo")):
        uu = u[:, None] + sign * t[None, :] * c
        vv = v[:, None] + sign * t[None, :] * s
        inside = geom.inside(uu, vv)
        # first step outside the mask
        outside = ~inside
        first = np.where(outside.any(axis=1), outside.argmax(axis=1), n_steps)
        ext = np.where(first > 0, t[np.maximum(first - 1, 0)], 0.0) + step / 2
        closed &= (first < n_steps) & (ext <= reach_px)
        if out == "hi":
            t_hi = ext
        else:
            t_lo = -ext
    return t_lo, t_hi, closed


def _segment_top(
    img: DepthImage, geom: MaskGeometry, u, v, theta, t_lo, t_hi, n: int = 12
) -> np.ndarray:
    """Smallest depth (highest surface) on each mask segment (sampled at ``n`` points)."""
    f = np.linspace(0.0, 1.0, n)[None, :]
    t = t_lo[:, None] + f * (t_hi - t_lo)[:, None]
    uu = u[:, None] + t * np.cos(theta)[:, None]
    vv = v[:, None] + t * np.sin(theta)[:, None]
    d = img.sample(uu, vv)
    d = np.where(geom.inside(uu, vv), d, np.inf)
    top = d.min(axis=1)
    return np.where(np.isfinite(top), top, img.sample(u, v))


def jaw_from_lines(
    img: DepthImage,
    geom: MaskGeometry,
    u: np.ndarray,
    v: np.ndarray,
    theta: np.ndarray,
    offset: np.ndarray,
    spec: ParallelJawSpec,
) -> JawCandidates:
    """Jaw candidates from centre pixels, axis angles and depth offsets: the mask run
    through the centre along the axis must fit the gripper; the jaw centre is re-centred
    on it, and its depth is ``offset`` below the run's top (clamped above the floor)."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    theta = np.asarray(theta, dtype=float)
    d0 = img.sample(u, v)
    px_per_m = img.fx / np.maximum(d0, 0.1)
    t_lo, t_hi, ok = _segment_through(geom, u, v, theta, spec.max_width * px_per_m)
    width_m = (t_hi - t_lo) / px_per_m
    ok &= width_m + 0.002 <= spec.max_width
    mid = (t_lo + t_hi) / 2
    uc = u + mid * np.cos(theta)
    vc = v + mid * np.sin(theta)
    top = _segment_top(img, geom, u, v, theta, t_lo, t_hi)
    dmax = img.max_depth_for_z(uc, vc, img.floor_z + MIN_CENTRE_ABOVE_FLOOR)
    depth = np.minimum(top + np.asarray(offset, dtype=float), dmax)
    ok &= depth > top  # the object's top is above the lowest allowed centre
    opening = np.minimum(spec.max_width, width_m + spec.clearance)
    idx = np.flatnonzero(ok)
    return JawCandidates(uc[idx], vc[idx], theta[idx] % np.pi, depth[idx], top[idx], opening[idx])


def sample_jaw_candidates(
    img: DepthImage,
    geom: MaskGeometry,
    n: int,
    rng: np.random.Generator,
    spec: ParallelJawSpec | None = None,
) -> JawCandidates:
    """Antipodal pairs on the mask's boundary (see the module docstring)."""
    spec = spec or ParallelJawSpec()
    nb = len(geom.bu)
    if nb == 0 or n <= 0:
        return jaw_from_lines(img, geom, *(np.zeros(0),) * 4, spec)
    k = int(n) * 3
    i = rng.integers(0, nb, size=k)
    cone = math.atan(spec.mu)
    ang = np.arctan2(geom.bn[i, 1], geom.bn[i, 0]) + rng.uniform(-cone, cone, size=k)
    u1, v1 = geom.bu[i], geom.bv[i]
    c, s = np.cos(ang), np.sin(ang)
    d0 = img.sample(u1, v1)
    reach = spec.max_width * img.fx / np.maximum(d0, 0.1)
    # march from the boundary pixel inwards to where the mask ends
    start = 1.0
    t_lo, t_hi, ok = _segment_through(geom, u1 + start * c, v1 + start * s, ang, reach)
    u2 = u1 + (start + t_hi) * c
    v2 = v1 + (start + t_hi) * s
    n2 = geom.inward_normal(u2 - 1.0 * c, v2 - 1.0 * s)
    antipodal = -(n2[:, 0] * c + n2[:, 1] * s) >= math.cos(cone)
    keep = np.flatnonzero(ok & antipodal)
    if len(keep) < n // 4:  # thin or ragged masks: keep the fitting pairs anyway
        keep = np.flatnonzero(ok)
    keep = keep[:n]
    uc = (u1[keep] + u2[keep]) / 2
    vc = (v1[keep] + v2[keep]) / 2
    offset = rng.uniform(*OFFSET_RANGE, size=len(keep))
    return jaw_from_lines(img, geom, uc, vc, ang[keep], offset, spec)


def surface_normals(img: DepthImage, u: np.ndarray, v: np.ndarray, r: float = 2.0) -> np.ndarray:
    """Outward unit surface normals (N,3) from the depth at pixels (central differences of
    the deprojected points ``r`` px apart), facing the camera."""
    pu0 = img.point(u - r, v, img.sample(u - r, v))
    pu1 = img.point(u + r, v, img.sample(u + r, v))
    pv0 = img.point(u, v - r, img.sample(u, v - r))
    pv1 = img.point(u, v + r, img.sample(u, v + r))
    n = np.cross(pu1 - pu0, pv1 - pv0)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    cam = img.T[:3, 3]
    p = img.point(u, v, img.sample(u, v))
    flip = np.einsum("ij,ij->i", n, cam - p) < 0
    n[flip] *= -1
    return n


def suction_at(img: DepthImage, geom: MaskGeometry, u, v) -> SuctionCandidates:
    """Suction candidates at pixels inside the mask whose approach tilts <= MAX_TILT."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    ok = geom.inside(u, v)
    u, v = u[ok], v[ok]
    d = img.sample(u, v)
    n = surface_normals(img, u, v)
    ok = n[:, 2] >= math.cos(MAX_TILT)
    P = img.point(u, v, d)
    return SuctionCandidates(u[ok], v[ok], d[ok], P[ok], -n[ok])


def sample_suction_candidates(
    img: DepthImage, geom: MaskGeometry, n: int, rng: np.random.Generator
) -> SuctionCandidates:
    """Suction points on the eroded mask, jittered within a pixel."""
    if len(geom.iu) == 0 or n <= 0:
        return suction_at(img, geom, np.zeros(0), np.zeros(0))
    i = rng.integers(0, len(geom.iu), size=int(n))
    u = geom.iu[i] + rng.uniform(-0.5, 0.5, size=len(i))
    v = geom.iv[i] + rng.uniform(-0.5, 0.5, size=len(i))
    return suction_at(img, geom, u, v)


# --------------------------------------------------------------------------------------
# Network inputs and cheap collision checks
# --------------------------------------------------------------------------------------


def jaw_inputs(img: DepthImage, c: JawCandidates) -> tuple[np.ndarray, np.ndarray]:
    """(crops (N,CROP,CROP), scalars (N,2)) of jaw candidates: the crop relative to the
    jaw centre's depth; scalars: depth below the segment top / DEPTH_SCALE, opening /
    5 cm."""
    crops = crops_at(img, c.u, c.v, c.theta, c.depth, CROP_METRES["gqcnn-pj"])
    scal = np.stack([(c.depth - c.top) / DEPTH_SCALE, c.opening / 0.05], axis=1)
    return crops, scal.astype(np.float32)


def suction_frame_angle(img: DepthImage, approach: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Image angle of each approach's horizontal direction and its tilt from the optical
    axis (rad)."""
    R = np.asarray(img.T, dtype=float)[:3, :3]
    a_cam = approach @ R  # camera frame
    theta = np.arctan2(a_cam[:, 1], a_cam[:, 0])
    tilt = np.arccos(np.clip(a_cam[:, 2], -1.0, 1.0))
    return theta, tilt


def suction_inputs(img: DepthImage, c: SuctionCandidates) -> tuple[np.ndarray, np.ndarray]:
    """(crops, scalars (N,1)) of suction candidates: the crop relative to the contact
    depth, x along the approach's horizontal direction; scalar: tilt / 45 deg."""
    theta, tilt = suction_frame_angle(img, c.approach)
    crops = crops_at(img, c.u, c.v, theta, c.depth, CROP_METRES["gqcnn-suction"])
    return crops, (tilt / MAX_TILT)[:, None].astype(np.float32)


def jaw_clear(crops: np.ndarray, c: JawCandidates, spec: ParallelJawSpec, margin=0.002):
    """Whether each jaw candidate's fingers reach their tips and its palm clears the gap,
    read from its crop (N,) bool (the crop is relative to the jaw centre's depth)."""
    if len(c) == 0:
        return np.zeros(0, dtype=bool)
    gx, gy = crop_metres_grid(CROP_METRES["gqcnn-pj"])
    depth_m = crops * DEPTH_SCALE  # below the centre: positive
    half = c.opening[:, None, None] / 2
    in_y = np.abs(gy)[None] <= spec.finger_width / 2
    dx = np.abs(gx)[None] - half - spec.finger_thickness / 2
    finger = (np.abs(dx) <= spec.finger_thickness / 2 + margin) & in_y
    tip = spec.tip_depth - margin  # surfaces must lie below the tips
    finger_hit = (finger & (depth_m < tip)).any(axis=(1, 2))
    gap = (np.abs(gx)[None] < half) & in_y
    palm = spec.tip_depth - spec.finger_length + margin
    palm_hit = (gap & (depth_m < palm)).any(axis=(1, 2))
    return ~(finger_hit | palm_hit)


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
) -> np.ndarray:
    """Whether the whole suction tool, beyond the crop, stays in front of the observed
    surface: points on rings of its cylinder (``start`` to ``tool_length`` behind the
    contact) are projected into the image and must not lie behind the depth seen there
    (a 2.5D test: the bin's walls, a tall neighbour). (N,) bool."""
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
    r = spec.tool_radius + margin
    ring = r * (np.cos(ang)[None, :, None] * t1[:, None] + np.sin(ang)[None, :, None] * t2[:, None])
    ring = np.concatenate([np.zeros((n, 1, 3)), ring], axis=1)  # the axis itself too
    pts = points[:, None, None] + s[None, :, None, None] * axis[:, None, None] + ring[:, None]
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


# --------------------------------------------------------------------------------------
# The policies
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CEMSettings:
    """Cross-entropy method: ``initial`` samples, ``iterations`` rounds of ``per_round``
    resamples around the ``elite`` fraction."""

    initial: int = 128
    iterations: int = 2
    per_round: int = 48
    elite: float = 0.2
    jitter_px: float = 2.5
    jitter_angle: float = math.radians(12.0)
    jitter_offset: float = 0.004


class GQCNNPolicy:
    """A loaded GQ-CNN and its CEM policy (:meth:`plan`)."""

    def __init__(self, net, kind: str, meta: dict | None = None) -> None:
        self.net = net
        self.kind = kind
        self.meta = dict(meta or {})
        self.pj_spec = ParallelJawSpec()
        self.suction_spec = SuctionSpec()
        self.cem = CEMSettings()
        self.last: tuple | None = None  # (image, candidates, qualities, object id)
        cal = self.meta.get("calibration")
        self.calibration = (float(cal[0]), float(cal[1])) if cal and len(cal) == 2 else None

    def predict(self, crops: np.ndarray, scalars: np.ndarray) -> np.ndarray:
        """Probability of success (N,) of each input: the network's, mapped through the
        checkpoint's rollout calibration where it has one (see :func:`calibrated`)."""
        import torch

        if len(crops) == 0:
            return np.zeros(0)
        with torch.no_grad():
            x = torch.from_numpy(np.ascontiguousarray(crops[:, None], dtype=np.float32))
            s = torch.from_numpy(np.ascontiguousarray(scalars, dtype=np.float32))
            p = torch.softmax(self.net(x, s), dim=1)[:, 1]
        return calibrated(p.numpy().astype(float), self.calibration)

    def plan(
        self,
        depth: np.ndarray | DepthImage,
        K: np.ndarray,
        T_world_camera: np.ndarray,
        mask: np.ndarray,
        object_id: int,
        floor_z: float = 0.0,
        seed: int = 0,
        exclude: np.ndarray | None = None,
        exclude_radius: float = 0.01,
    ) -> tuple[ParallelJawGrasp | SuctionGrasp | None, str]:
        """The best grasp on the object of ``mask`` (world frame) and "", or None and why."""
        img = (
            depth
            if isinstance(depth, DepthImage)
            else DepthImage.of(depth, K, T_world_camera, floor_z)
        )
        geom = MaskGeometry(mask)
        if int(geom.mask.sum()) < 10:
            return None, "the object's mask is too small to plan a grasp on"
        rng = np.random.default_rng([int(seed), int(object_id), 0x6C])
        ex = (
            None
            if exclude is None or len(exclude) == 0
            else np.asarray(exclude, float).reshape(-1, 3)
        )
        if self.kind == "gqcnn-pj":
            return self._plan_jaw(img, geom, object_id, rng, ex, exclude_radius)
        return self._plan_suction(img, geom, object_id, rng, ex, exclude_radius)

    def _scored(self, crops, scal, ok, points, ex, exr) -> np.ndarray:
        """Network probabilities of the candidates that passed ``ok`` and are not near a
        failed grasp in ``ex``; -1 for the others."""
        if ex is not None and len(points):
            ok &= ~_near(points, ex, exr)
        q = np.full(len(ok), -1.0)
        if ok.any():
            q[ok] = self.predict(crops[ok], scal[ok])
        return q

    def _cem(self, cand, q, perturb, score, rng):
        """Rounds of resampling around the elite fraction (perturbations shrinking)."""
        cem = self.cem
        for it in range(cem.iterations):
            n_el = max(2, int(round(cem.elite * len(cand))))
            el = np.argsort(-q, kind="stable")[:n_el]
            el = el[q[el] >= 0]
            pick = el[rng.integers(0, len(el), size=cem.per_round)]
            new = perturb(cand, pick, 0.6**it)
            if len(new) == 0:
                break
            cand = type(cand).concat([cand, new])
            q = np.concatenate([q, score(new)])
        return cand, q

    # -- parallel jaw ---------------------------------------------------------------
    def _score_jaw(self, img, c: JawCandidates, ex, exr) -> np.ndarray:
        crops, scal = jaw_inputs(img, c)
        ok = jaw_clear(crops, c, self.pj_spec)
        return self._scored(crops, scal, ok, img.point(c.u, c.v, c.depth), ex, exr)

    def _plan_jaw(self, img, geom, object_id, rng, ex, exr):
        spec = self.pj_spec
        cand = sample_jaw_candidates(img, geom, self.cem.initial, rng, spec)
        if len(cand) == 0:
            return None, "no antipodal pair on the object's mask fits the gripper"
        q = self._score_jaw(img, cand, ex, exr)
        if (q < 0).all():
            return None, f"all {len(cand)} sampled jaw grasps collide or were tried before"
        cand, q = self._cem(
            cand,
            q,
            lambda c, pick, f: perturb_jaws(img, geom, c, pick, rng, self.cem, f, spec),
            lambda c: self._score_jaw(img, c, ex, exr),
            rng,
        )
        self.last = (img, cand, q, int(object_id))
        return self.grasp_of(int(np.argmax(q))), ""

    def grasp_of(self, k: int) -> ParallelJawGrasp | SuctionGrasp:
        """Candidate ``k`` of the last plan as a world grasp with its quality (the plan
        returns the best; evaluations execute others too)."""
        img, cand, q, object_id = self.last
        if isinstance(cand, SuctionCandidates):
            return SuctionGrasp(
                object_id=object_id,
                point=vec3(cand.points[k]),
                approach=vec3(cand.approach[k]),
                quality=float(q[k]),
            )
        best = cand.take(np.array([k]))
        centre = img.point(best.u, best.v, best.depth)[0]
        axis = img.image_dir_to_world(best.theta)[0]
        approach = img.T[:3, :3] @ np.array([0.0, 0.0, 1.0])
        approach = approach - (approach @ axis) * axis
        approach /= np.linalg.norm(approach)
        return ParallelJawGrasp(
            object_id=object_id,
            center=vec3(centre),
            axis=vec3(axis),
            approach=vec3(approach),
            width=float(best.opening[0]),
            quality=float(q[k]),
        )

    # -- suction ----------------------------------------------------------------------
    def _score_suction(self, img, c: SuctionCandidates, ex, exr) -> np.ndarray:
        crops, scal = suction_inputs(img, c)
        ok = suction_clear(crops, scal[:, 0] * MAX_TILT, self.suction_spec)
        ok[ok] = tool_axis_clear(img, c.points[ok], c.approach[ok], self.suction_spec)
        return self._scored(crops, scal, ok, c.points, ex, exr)

    def _plan_suction(self, img, geom, object_id, rng, ex, exr):
        cand = sample_suction_candidates(img, geom, self.cem.initial, rng)
        if len(cand) == 0:
            return (
                None,
                "no point of the object's mask faces within "
                f"{math.degrees(MAX_TILT):.0f}° of the camera",
            )
        q = self._score_suction(img, cand, ex, exr)
        if (q < 0).all():
            return None, f"all {len(cand)} sampled suction points are blocked or were tried before"
        cand, q = self._cem(
            cand,
            q,
            lambda c, pick, f: perturb_suction(img, geom, c, pick, rng, self.cem, f),
            lambda c: self._score_suction(img, c, ex, exr),
            rng,
        )
        self.last = (img, cand, q, int(object_id))
        return self.grasp_of(int(np.argmax(q))), ""


def perturb_jaws(
    img: DepthImage,
    geom: MaskGeometry,
    c: JawCandidates,
    pick: np.ndarray,
    rng: np.random.Generator,
    cem: CEMSettings,
    scale: float = 1.0,
    spec: ParallelJawSpec | None = None,
) -> JawCandidates:
    """Jaw candidates resampled around ``c[pick]``: centre, angle and depth offset moved by
    Gaussian noise of the CEM's jitters times ``scale``, then re-fitted to the mask."""
    n = len(pick)
    offset = np.clip(
        c.depth[pick] - c.top[pick] + rng.normal(0, cem.jitter_offset * scale, n), *OFFSET_RANGE
    )
    return jaw_from_lines(
        img,
        geom,
        c.u[pick] + rng.normal(0, cem.jitter_px * scale, n),
        c.v[pick] + rng.normal(0, cem.jitter_px * scale, n),
        c.theta[pick] + rng.normal(0, cem.jitter_angle * scale, n),
        offset,
        spec or ParallelJawSpec(),
    )


def perturb_suction(
    img: DepthImage,
    geom: MaskGeometry,
    c: SuctionCandidates,
    pick: np.ndarray,
    rng: np.random.Generator,
    cem: CEMSettings,
    scale: float = 1.0,
) -> SuctionCandidates:
    """Suction candidates resampled around ``c[pick]`` (pixel moved by the CEM's jitter
    times ``scale``; the normal re-read from the depth)."""
    n = len(pick)
    return suction_at(
        img,
        geom,
        c.u[pick] + rng.normal(0, cem.jitter_px * scale, n),
        c.v[pick] + rng.normal(0, cem.jitter_px * scale, n),
    )


def calibrated(p: np.ndarray, calibration: tuple[float, float] | None) -> np.ndarray:
    """``sigmoid(a * logit(p) + b)`` with ``calibration = (a, b)`` (Platt scaling fitted to
    rollouts), or ``p`` itself without one."""
    if calibration is None:
        return p
    a, b = calibration
    q = np.clip(p, 1e-6, 1 - 1e-6)
    return 1.0 / (1.0 + np.exp(-(a * np.log(q / (1 - q)) + b)))


def _near(P: np.ndarray, Q: np.ndarray, radius: float) -> np.ndarray:
    d2 = ((P[:, None, :] - Q[None, :, :]) ** 2).sum(axis=2)
    return (d2 <= radius * radius).any(axis=1)


def load_gqcnn(path: str | Path, kind: str) -> GQCNNPolicy:
    """The GQ-CNN policy of checkpoint ``path`` (CheckpointError if missing or corrupt)."""
    from primitives.learned.checkpoint import build

    if kind not in KINDS:
        raise ValueError(f"unknown GQ-CNN kind {kind!r} (known: {', '.join(KINDS)})")
    net, meta = build(path, kind, network_factory(kind))
    return GQCNNPolicy(net, kind, meta)
