"""The grasp samplers: candidates proposed from the depth image alone, inside one
object's mask (what proposes, apart from what scores and what chooses).

- parallel jaw (:func:`sample_jaw_candidates`): antipodal pairs of mask-boundary
  (depth-edge) pixels: a boundary pixel, a closing direction within the friction cone
  about its inward normal, the opposite boundary along it, whose inward normal must face
  back within the cone; the grasp centre is the pair's midpoint, its depth a sampled
  offset below the highest surface on the segment (never so low that the fingertips
  would stop on the floor);
- suction (:func:`sample_suction_candidates`): pixels of the eroded mask, with the surface
  normal from the smoothed depth (cross product of the deprojected neighbours),
  approach = -normal, tilt <= ``MAX_TILT`` (45 deg).

Candidates are columns of equal-length arrays (:class:`JawCandidates`,
:class:`SuctionCandidates`) so that the policy scores and resamples them in batches;
:func:`jaw_from_lines` and :func:`suction_at` turn any pixels into candidates (the CEM's
resampling reuses them). Every random choice comes from the caller's generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import cv2
import numpy as np

from primitives.grasp_parallel_jaw import ParallelJawSpec
from primitives.learned.gqcnn.depth import DepthImage

MAX_TILT = math.radians(45.0)
MIN_CENTRE_ABOVE_FLOOR = 0.0065  # lowest jaw centre (the floor rule of plan_parallel_jaw)
OFFSET_RANGE = (0.004, 0.03)  # jaw centre below the top of the grasped segment (m)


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


def run_width(
    img: DepthImage, geom: MaskGeometry, c: JawCandidates, reach: float = 0.1
) -> np.ndarray:
    """(N,) width (m) of the mask run through each jaw candidate's centre along its axis
    (what the jaws' opening is fitted to; at most ``reach``): with the opening, how much
    room each finger has beside the segment."""
    if len(c) == 0:
        return np.zeros(0)
    px_per_m = img.fx / np.maximum(img.sample(c.u, c.v), 0.1)
    t_lo, t_hi, _ = _segment_through(geom, c.u, c.v, c.theta, reach * px_per_m)
    return (t_hi - t_lo) / px_per_m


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
