"""Suction grasps: seal-tested contact points sampled on a mesh, a robust gravity-wrench
quality, and planning against the current heap (the paper's simulated suction policy).

A suction grasp is a surface point with its outward normal; the cup approaches along
``-normal``. The seal test looks at the actual surface under the cup's rim: cast rays
along the approach from above the rim circle; the compliant (bellows) cup seals if
every rim point exists, lies within the cup's stroke ``seal_tolerance`` of the contact
plane, and the rim draped over the surface is nowhere stretched by more than
``max_rim_stretch`` (a simplification of Dex-Net 3.0's spring model of a compliant cup:
it seals on gently curved surfaces, not across edges, corners or steps).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cache

import numpy as np

from primitives.geometry import (
    RayMesh,
    greedy_dedupe,
    near_any,
    normalize,
    orthonormal_basis,
    perturb_directions,
    transform_points,
    transform_vectors,
)
from primitives.heightmap import Heightmap
from primitives.types import Mesh, SuctionGrasp, SuctionSpec, vec3
from primitives.wrench import GRAVITY, suction_resists_gravity_batch


@dataclass(frozen=True, eq=False)
class SuctionGraspSet:
    """Sealing suction grasps on one mesh, OBJECT frame, most planar first.

    ``points`` (M,3) contacts (m), ``normals`` (M,3) outward unit normals (approach is
    ``-normal``), ``planarity`` (M,) largest rim deviation from the contact plane (m).
    """

    points: np.ndarray
    normals: np.ndarray
    planarity: np.ndarray

    def __len__(self) -> int:
        return len(self.planarity)

    @staticmethod
    def empty() -> SuctionGraspSet:
        return SuctionGraspSet(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))


def seal_measure(
    rim_points: np.ndarray, points: np.ndarray, normals: np.ndarray, spec: SuctionSpec
) -> tuple[np.ndarray, np.ndarray]:
    """Seal test of M contacts from the surface points under their rims:
    ``(ok (M,) bool, planarity (M,) m)``.

    ``rim_points`` (M,R,3) in rim order (NaN rows = no surface there), ``points`` (M,3),
    outward ``normals`` (M,3). Planarity is the largest distance of a rim point from the
    contact plane (``inf`` if one is missing). A contact seals if its planarity is within
    ``spec.seal_tolerance`` and no rim segment is stretched by more than
    ``spec.max_rim_stretch`` of its length on the undeformed rim circle.
    """
    rim = np.asarray(rim_points, dtype=float)
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    N = normalize(np.asarray(normals, dtype=float).reshape(-1, 3))
    M, R = rim.shape[0], rim.shape[1]
    if M == 0:
        return np.zeros(0, dtype=bool), np.zeros(0)
    if R == 0:
        return np.zeros(M, dtype=bool), np.full(M, np.inf)
    found = np.isfinite(rim).all(axis=(1, 2))
    dev = np.einsum("mrj,mj->mr", rim - P[:, None, :], N)
    planarity = np.where(found, np.abs(np.nan_to_num(dev, nan=np.inf)).max(axis=1), np.inf)
    seg = np.linalg.norm(np.roll(rim, -1, axis=1) - rim, axis=2)
    rest = 2.0 * spec.cup_radius * math.sin(math.pi / R)
    stretch = np.where(found, np.nan_to_num(seg, nan=np.inf).max(axis=1) / rest - 1.0, np.inf)
    ok = (planarity <= spec.seal_tolerance) & (stretch <= spec.max_rim_stretch)
    return ok, planarity


def seal_ok(
    rim_points: np.ndarray, point: np.ndarray, normal: np.ndarray, spec: SuctionSpec
) -> bool:
    """Whether a cup at ``point`` (3,) with outward ``normal`` (3,) seals on the surface
    points under its rim, ``rim_points`` (R,3) in rim order (NaN rows = no surface found
    there); see :func:`seal_measure`."""
    rim = np.asarray(rim_points, dtype=float).reshape(1, -1, 3)
    ok, _ = seal_measure(rim, point, normal, spec)
    return bool(ok[0])


def rim_offsets(normals: np.ndarray, radius: float, n_rim: int = 12) -> np.ndarray:
    """Offsets (M,R,3) from each contact to ``n_rim`` points on the rim circle of
    ``radius`` (m) in the plane perpendicular to each unit normal (M,3)."""
    T1, T2 = orthonormal_basis(np.atleast_2d(normals))
    c, s = _rim_angles(n_rim)
    return radius * (c[None, :, None] * T1[:, None, :] + s[None, :, None] * T2[:, None, :])


@cache
def _rim_angles(n_rim: int) -> tuple[np.ndarray, np.ndarray]:
    """Cosines and sines (n_rim,) of ``n_rim`` angles evenly spaced around the circle
    (cached, read-only: the same few rim sizes recur in every plan)."""
    ang = np.linspace(0.0, 2 * np.pi, n_rim, endpoint=False)
    c, s = np.cos(ang), np.sin(ang)
    c.flags.writeable = s.flags.writeable = False
    return c, s


@cache
def _disc_grid(r: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Offsets ``(gx, gy)`` of a square grid of spacing ``step`` clipped to the disc of
    radius ``r`` (cached, read-only: it depends on the tool and the map resolution only)."""
    g = np.arange(-r, r + 1e-12, step)
    gx, gy = np.meshgrid(g, g)
    inside = gx**2 + gy**2 <= r * r
    gx, gy = gx[inside], gy[inside]
    gx.flags.writeable = gy.flags.writeable = False
    return gx, gy


def suction_seal(
    rm: RayMesh,
    points: np.ndarray,
    normals: np.ndarray,
    spec: SuctionSpec = SuctionSpec(),
    n_rim: int = 12,
) -> tuple[np.ndarray, np.ndarray]:
    """Seal test of M candidate contacts on a mesh: ``(ok (M,) bool, planarity (M,) m)``.

    For each contact (``points`` (M,3), outward ``normals`` (M,3)) rays are cast along
    ``-normal`` from high above the contact and from above ``n_rim`` rim points; the
    first surface each meets is where the descending cup touches. The rim points are
    judged by :func:`seal_measure` (stroke and stretch of the compliant cup); the centre
    ray catches contacts hidden under other parts of the object (``inf`` planarity).
    """
    P = np.atleast_2d(np.asarray(points, dtype=float))
    N = normalize(np.atleast_2d(np.asarray(normals, dtype=float)))
    M = len(P)
    if M == 0:
        return np.zeros(0, dtype=bool), np.zeros(0)
    off = np.concatenate([np.zeros((M, 1, 3)), rim_offsets(N, spec.cup_radius, n_rim)], axis=1)
    R = off.shape[1]
    height = 2.0 * rm.radius + np.linalg.norm(P, axis=1).max() + 0.01
    starts = P[:, None, :] + off + height * N[:, None, :]
    dirs = np.repeat(-N, R, axis=0)
    t, f = rm.first_hit(starts.reshape(-1, 3), dirs)
    hits = starts.reshape(-1, 3) + np.where(np.isfinite(t), t, np.nan)[:, None] * dirs
    hits = hits.reshape(M, R, 3)
    # the centre ray must land on the contact itself (not on a part of the object above it)
    centre_dev = np.abs(np.einsum("mj,mj->m", hits[:, 0] - P, N))
    ok, planarity = seal_measure(hits[:, 1:], P, N, spec)
    hidden = ~(centre_dev <= spec.seal_tolerance)
    planarity = np.where(hidden, np.inf, planarity)
    return ok & ~hidden, planarity


def sample_suction_grasps(
    mesh: Mesh,
    spec: SuctionSpec = SuctionSpec(),
    n_samples: int = 300,
    seed: int = 0,
    n_rim: int = 12,
    dedupe_radius: float = 0.004,
    dedupe_angle: float = math.radians(10.0),
) -> SuctionGraspSet:
    """Sealing suction contacts on ``mesh`` (object frame), most planar first.

    ``n_samples`` area-uniform surface points with their face normals are seal-tested
    (:func:`suction_seal` with ``n_rim`` rim rays); sealing ones are de-duplicated
    (within ``dedupe_radius`` m and ``dedupe_angle`` rad of a flatter one). A flat box face
    seals; an edge or a corner does not. Deterministic given ``seed``.
    """
    rng = np.random.default_rng(seed)
    rm = RayMesh(mesh.vertices, mesh.faces)
    if rm.n_faces == 0 or n_samples <= 0:
        return SuctionGraspSet.empty()
    P, fidx = rm.sample_surface(int(n_samples), rng)
    N = rm.normals[fidx]
    ok, planarity = suction_seal(rm, P, N, spec, n_rim)
    P, N, planarity = P[ok], N[ok], planarity[ok]
    order = np.argsort(planarity, kind="stable")
    keep = order[greedy_dedupe(P[order], N[order], dedupe_radius, dedupe_angle)]
    return SuctionGraspSet(P[keep], N[keep], planarity[keep])


def suction_quality(
    grasps: SuctionGraspSet,
    T_world_object: np.ndarray,
    mass: float,
    spec: SuctionSpec = SuctionSpec(),
    n_perturb: int = 20,
    seed: int = 0,
    sigma_position: float = 0.002,
    sigma_approach: float = math.radians(4.0),
    mass_spread: float = 0.2,
) -> np.ndarray:
    """Robust gravity-wrench resistance (M,) in [0, 1] of each grasp at the object's pose.

    The object-frame origin is the centre of mass; gravity is ``(0, 0, -9.81 m)`` N in the
    world. For each grasp, ``n_perturb`` perturbed copies move the contact in its tangent
    plane by N(0, ``sigma_position``) m per direction, tilt the approach by
    N(0, ``sigma_approach``) rad per direction and scale the mass uniformly within
    ``±mass_spread``. A copy succeeds if the tilted cup still seals (the stored planarity
    plus the rim's tilt ``cup_radius * tan(tilt)`` within ``seal_tolerance``) and
    :func:`primitives.wrench.suction_resists_gravity_batch` holds. Deterministic in ``seed``.
    """
    M, K = len(grasps), int(n_perturb)
    if M == 0 or K <= 0:
        return np.zeros(M)
    rng = np.random.default_rng(seed)
    T = np.asarray(T_world_object, dtype=float)
    P = transform_points(T, grasps.points)
    N = normalize(transform_vectors(T, grasps.normals))
    T1, T2 = orthonormal_basis(N)
    d = rng.normal(0.0, sigma_position, size=(M, K, 2))
    Pp = P[:, None, :] + d[..., :1] * T1[:, None, :] + d[..., 1:] * T2[:, None, :]
    Nrep = np.repeat(N, K, axis=0)
    Np = perturb_directions(Nrep, sigma_approach, rng)
    cos_tilt = np.clip(np.einsum("ij,ij->i", Np, Nrep), -1.0, 1.0)
    tan_tilt = np.sqrt(np.maximum(1.0 - cos_tilt**2, 0.0)) / np.maximum(cos_tilt, 1e-9)
    sealed = np.repeat(grasps.planarity, K) + spec.cup_radius * tan_tilt <= spec.seal_tolerance
    m = float(mass) * rng.uniform(1.0 - mass_spread, 1.0 + mass_spread, size=M * K)
    weights = np.zeros((M * K, 3))
    weights[:, 2] = -GRAVITY * m
    held = suction_resists_gravity_batch(
        Pp.reshape(-1, 3),
        Np,
        T[:3, 3],
        weights,
        spec.cup_radius,
        spec.vacuum_force,
        spec.mu,
        spec.torque_factor,
    )
    return (sealed & held).reshape(M, K).mean(axis=1)


def _tool_clear(
    P: np.ndarray, N: np.ndarray, heightmap: Heightmap, spec: SuctionSpec, offset: float
) -> np.ndarray:
    """Whether the tool cylinder above each contact is clear of the heap: (m,) bool.

    ``P`` (m,3) contacts, ``N`` (m,3) unit outward normals (the tool axis). The cylinder
    runs from ``offset`` to ``tool_length`` along the normal. Sampled: its bottom disc
    (filled) and rings of its side, at most ``1.4 * resolution`` apart in xy, each point
    checked against the 3x3-dilated heightmap (conservative to one cell). Points inside
    the map and above its highest cell are clear (see :func:`_points_clear`).
    """
    m = len(P)
    if m == 0:
        return np.zeros(0, dtype=bool)
    step = 1.4 * heightmap.resolution
    r, L = spec.tool_radius, spec.tool_length
    # The points are built one coordinate at a time, (m, points) arrays with the points
    # contiguous rather than (m, points, 3) ones (numpy is slow on a trailing axis of 3);
    # each coordinate is the same sum of the same products as in the 3-vector form.
    # bottom disc: a square grid clipped to the radius, plus the rim ring below
    gx, gy = _disc_grid(r, step)
    T1, T2 = orthonormal_basis(N)
    n_ring = max(8, int(np.ceil(2 * np.pi * r / step)))
    rc, rs = _rim_angles(n_ring)
    sin_tilt = float(np.sqrt(np.clip(1.0 - N[:, 2] ** 2, 0.0, 1.0)).max())
    n_s = max(2, int(np.ceil((L - offset) * sin_tilt / step)) + 1)
    s = np.linspace(offset, L, n_s)
    disc, side = [], []
    for k in range(3):
        Pk, Nk, T1k, T2k = P[:, k : k + 1], N[:, k : k + 1], T1[:, k : k + 1], T2[:, k : k + 1]
        disc.append((Pk + offset * Nk) + gx[None, :] * T1k + gy[None, :] * T2k)  # (m,D)
        ring = r * (rc[None, :] * T1k + rs[None, :] * T2k)  # (m,n_ring): rim_offsets
        side.append(((Pk + s[None, :] * Nk)[:, :, None] + ring[:, None, :]).reshape(m, -1))
    top = float(heightmap.heights.max())  # inf if any cell is unknown
    return _points_clear(heightmap, top, *disc) & _points_clear(heightmap, top, *side)


def _points_clear(
    heightmap: Heightmap, top: float, x: np.ndarray, y: np.ndarray, z: np.ndarray
) -> np.ndarray:
    """Whether all points ``(x, y, z)`` (each (m,Q)) of each row are above the 3x3-dilated
    heightmap (outside the map: never): (m,) bool.

    A point inside the map (:meth:`Heightmap.in_bounds`) and above its highest cell
    ``top`` is clear (the dilated map is nowhere higher). Every point is looked up, which
    gives that answer too, except where a look-up lands outside the map though
    ``in_bounds`` puts the point inside (rounding at the edge); the few points above ``top``
    found blocked are therefore settled by ``in_bounds``. (Looking every point up is
    cheaper than selecting the ones that need it.)
    """
    clear = z > heightmap.sample_xy(x, y, dilated=True)
    suspect = ~clear & ~(z <= top)
    if suspect.any():
        clear[suspect] = heightmap.in_bounds(np.stack([x[suspect], y[suspect]], axis=-1))
    return clear.all(axis=1)


def plan_suction(
    grasps: SuctionGraspSet,
    T_world_object: np.ndarray,
    mass: float,
    heightmap: Heightmap,
    object_id: int,
    spec: SuctionSpec = SuctionSpec(),
    max_tilt: float = math.radians(45.0),
    seed: int = 0,
    tool_offset: float = 0.005,
    margin: float = 0.003,
    exclude: np.ndarray | None = None,
    exclude_radius: float = 0.01,
) -> tuple[SuctionGrasp | None, str]:
    """The best suction grasp of ``grasps`` reachable now (the paper's suction policy).

    ``margin`` (m) widens the tool for the collision check, so that an accepted grasp
    still clears its neighbours when executed with noise.

    Grasps whose approach (``-normal`` in the world) tilts more than ``max_tilt`` (rad)
    from straight down are skipped. The tool is a cylinder of ``tool_radius`` along the
    outward normal from ``tool_offset`` m above the contact to ``tool_length``; its bottom
    disc and side (sampled densely enough, see ``_tool_clear``) must be above the
    heightmap (cells outside the map are obstacles). Remaining grasps are ranked
    by :func:`suction_quality` (``mass`` kg, ``seed``), ties going to the contact nearest
    the centre of mass. Contacts within ``exclude_radius`` of a world point of
    ``exclude`` (K,3) are not chosen (grasps that failed before). Returns the best one
    (world frame) and "", or None and a reason.
    """
    M = len(grasps)
    if M == 0:
        return None, "no sealing suction grasp sampled on this object"
    T = np.asarray(T_world_object, dtype=float)
    P = transform_points(T, grasps.points)
    N = normalize(transform_vectors(T, grasps.normals))
    up = N[:, 2] >= math.cos(max_tilt) - 1e-9
    deg = math.degrees(max_tilt)
    n_up = int(up.sum())
    if n_up == 0:
        return None, f"all {M} suction grasps approach more than {deg:.0f}° from vertical"
    idx = np.flatnonzero(up)
    P, N = P[idx], N[idx]
    check_spec = dataclasses.replace(spec, tool_radius=spec.tool_radius + margin)
    free = _tool_clear(P, N, heightmap, check_spec, tool_offset)
    if not free.any():
        msg = (
            f"all {n_up} suction grasps within {deg:.0f}° of vertical are blocked by the "
            "heap or bin"
        )
        if n_up < M:
            msg += f"; {M - n_up} more approach more than {deg:.0f}° from vertical"
        return None, msg
    fidx = idx[free]
    sub = SuctionGraspSet(grasps.points[fidx], grasps.normals[fidx], grasps.planarity[fidx])
    q = suction_quality(sub, T, mass, spec, seed=seed)
    Pf = P[free]
    if exclude is not None and len(exclude):
        near = near_any(Pf, exclude, exclude_radius)
        if near.all():
            return None, f"all {len(Pf)} reachable suction grasps are where a grasp failed"
        q = np.where(near, -np.inf, q)
    # best quality; among equals the contact nearest the centre of mass, then most planar
    k = int(np.lexsort((np.linalg.norm(Pf - T[:3, 3], axis=1), -q))[0])
    n_world = N[free][k]
    g = SuctionGrasp(
        object_id=int(object_id),
        point=vec3(Pf[k]),
        approach=vec3(-n_world),
        quality=float(q[k]),
    )
    return g, ""
