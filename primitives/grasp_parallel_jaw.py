"""Parallel-jaw grasps: antipodal sampling on a mesh with a robust force-closure quality
(Dex-Net 1.0 style), and planning against the current heap (the paper's simulated
parallel-jaw policy: the best precomputed grasp that is collision-free now).

A grasp is a line through the object: the jaws close along the unit ``axis`` through
``center`` and touch the object where the line first meets its surface from either side
(``contacts[:, 0]`` on the ``-axis`` side, ``contacts[:, 1]`` on the ``+axis`` side).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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
from primitives.types import Mesh, ParallelJawGrasp, vec3
from primitives.wrench import antipodal_force_closure_batch

MAX_FLOOR_RAISE = 0.008
"""How far (m) a vertically descending gripper may ride up on the bin floor when its
fingertips reach it, the pads still spanning the grasp (:func:`plan_parallel_jaw`'s
default, and the image planner's depth check when it knows the floor)."""


@dataclass(frozen=True)
class ParallelJawSpec:
    """The parallel-jaw gripper (YuMi-like), metres and newtons.

    ``max_width`` largest jaw opening; fingers are boxes ``finger_thickness`` along the
    grasp axis, ``finger_width`` across it (horizontal) and ``finger_length`` tall; the
    fingertips reach ``tip_depth`` below the grasp centre; the jaws open ``clearance``
    (total) wider than the object before closing; ``mu`` friction coefficient;
    ``grip_force`` per jaw.
    """

    max_width: float = 0.05
    finger_thickness: float = 0.008
    finger_width: float = 0.02
    finger_length: float = 0.045
    tip_depth: float = 0.01
    clearance: float = 0.02
    mu: float = 0.5
    grip_force: float = 20.0


@dataclass(frozen=True, eq=False)
class ParallelJawGraspSet:
    """Grasps on one mesh, in its OBJECT frame, sorted by quality (best first).

    ``centers`` (M,3) m, ``axes`` (M,3) unit (contact 0 -> contact 1), ``widths`` (M,)
    object width between the contacts (m), ``contacts`` (M,2,3), ``normals`` (M,2,3)
    outward unit surface normals at the contacts, ``qualities`` (M,) robust force-closure
    probability in [0, 1].
    """

    centers: np.ndarray
    axes: np.ndarray
    widths: np.ndarray
    contacts: np.ndarray
    normals: np.ndarray
    qualities: np.ndarray

    def __len__(self) -> int:
        return len(self.qualities)

    @staticmethod
    def empty() -> ParallelJawGraspSet:
        z3 = np.zeros((0, 3))
        return ParallelJawGraspSet(
            z3, z3, np.zeros(0), np.zeros((0, 2, 3)), np.zeros((0, 2, 3)), np.zeros(0)
        )


def ray_mesh(mesh: Mesh) -> RayMesh:
    """A :class:`RayMesh` of ``mesh`` (object frame)."""
    return RayMesh(mesh.vertices, mesh.faces)


def jaw_contacts(
    rm: RayMesh, centers: np.ndarray, axes: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where closing jaws touch the mesh along each line ``center + t * axis``.

    ``centers`` (M,3), ``axes`` (M,3) unit. Returns ``contacts`` (M,2,3), ``normals``
    (M,2,3) outward face normals there, and ``hit`` (M,) bool (False: the line misses).
    """
    C = np.atleast_2d(np.asarray(centers, dtype=float))
    A = np.atleast_2d(np.asarray(axes, dtype=float))
    t0, f0, t1, f1 = rm.line_extremes(C, A)
    hit = (f0 >= 0) & (f1 >= 0)
    t0 = np.where(hit, t0, 0.0)
    t1 = np.where(hit, t1, 0.0)
    contacts = np.stack([C + t0[:, None] * A, C + t1[:, None] * A], axis=1)
    n0 = rm.normals[np.maximum(f0, 0)]
    n1 = rm.normals[np.maximum(f1, 0)]
    # The outermost crossings enter / leave the object, so on a consistently wound closed
    # mesh n0 faces -axis and n1 +axis already; enforcing it tolerates flipped faces.
    n0 = n0 * np.where(np.einsum("ij,ij->i", n0, A) > 0, -1.0, 1.0)[:, None]
    n1 = n1 * np.where(np.einsum("ij,ij->i", n1, A) < 0, -1.0, 1.0)[:, None]
    return contacts, np.stack([n0, n1], axis=1), hit


def robust_force_closure(
    rm: RayMesh,
    centers: np.ndarray,
    axes: np.ndarray,
    spec: ParallelJawSpec = ParallelJawSpec(),
    n_perturb: int = 25,
    sigma_position: float = 0.002,
    sigma_axis: float = math.radians(3.0),
    sigma_mu_fraction: float = 0.1,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Probability of force closure (M,) in [0, 1] under pose and friction uncertainty.

    For each grasp line (``centers`` (M,3), ``axes`` (M,3)), ``n_perturb`` perturbed
    copies are made: the centre moved by N(0, ``sigma_position``) (m) per axis, the axis
    tilted by N(0, ``sigma_axis``) (rad) per tangent direction, the friction coefficient
    drawn from N(mu, ``sigma_mu_fraction`` * mu). The jaws' contacts are re-found by
    casting along the perturbed line; a copy succeeds if both contacts exist, the object
    width fits the gripper and the contacts are antipodal (in force closure).
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    C = np.atleast_2d(np.asarray(centers, dtype=float))
    A = normalize(np.atleast_2d(np.asarray(axes, dtype=float)))
    M, K = len(C), int(n_perturb)
    if M == 0 or K <= 0:
        return np.zeros(M)
    Cp = np.repeat(C, K, axis=0) + rng.normal(0.0, sigma_position, size=(M * K, 3))
    Ap = perturb_directions(np.repeat(A, K, axis=0), sigma_axis, rng)
    mu = rng.normal(spec.mu, sigma_mu_fraction * spec.mu, size=M * K)
    contacts, normals, hit = jaw_contacts(rm, Cp, Ap)
    width = np.linalg.norm(contacts[:, 1] - contacts[:, 0], axis=1)
    ok = hit & (width <= spec.max_width)
    ok &= antipodal_force_closure_batch(
        contacts[:, 0], normals[:, 0], contacts[:, 1], normals[:, 1], mu
    )
    return ok.reshape(M, K).mean(axis=1)


def parallel_jaw_quality(
    mesh: Mesh,
    centers: np.ndarray,
    axes: np.ndarray,
    spec: ParallelJawSpec = ParallelJawSpec(),
    n_perturb: int = 25,
    seed: int = 0,
) -> np.ndarray:
    """Robust force-closure quality (M,) of given grasp lines on ``mesh`` (object frame);
    see :func:`robust_force_closure`."""
    return robust_force_closure(
        ray_mesh(mesh), centers, axes, spec, n_perturb, rng=np.random.default_rng(seed)
    )


def sample_parallel_jaw_grasps(
    mesh: Mesh,
    spec: ParallelJawSpec = ParallelJawSpec(),
    n_samples: int = 300,
    seed: int = 0,
    n_perturb: int = 25,
    dedupe_radius: float = 0.004,
    dedupe_angle: float = math.radians(10.0),
) -> ParallelJawGraspSet:
    """Antipodal grasps on ``mesh`` (object frame) with robust quality, best first.

    ``n_samples`` surface points are drawn area-uniformly; for each, a closing axis is
    taken along the inward normal (half of the samples) or at a random angle inside the
    friction cone (the other half), and the jaws' contacts are found by casting along that
    line from both sides. Pairs that fit (``width <= max_width``) and are in force closure
    are de-duplicated (centres within ``dedupe_radius`` m and axes within ``dedupe_angle``
    rad are one grasp) and scored by :func:`robust_force_closure` with ``n_perturb``
    perturbations; grasps of quality 0 are dropped. Sorted by quality, ties broken by
    the distance of the centre from the centre of mass (the frame origin), nearest first.
    Deterministic given ``seed``.
    """
    rng = np.random.default_rng(seed)
    rm = ray_mesh(mesh)
    if rm.n_faces == 0 or n_samples <= 0:
        return ParallelJawGraspSet.empty()
    P, fidx = rm.sample_surface(int(n_samples), rng)
    inward = -rm.normals[fidx]
    T1, T2 = orthonormal_basis(inward)
    cone = math.atan(spec.mu)
    theta = cone * np.sqrt(rng.random(len(P))) * (rng.random(len(P)) < 0.5)
    phi = rng.uniform(0.0, 2 * np.pi, len(P))
    A = (
        np.cos(theta)[:, None] * inward
        + (np.sin(theta) * np.cos(phi))[:, None] * T1
        + (np.sin(theta) * np.sin(phi))[:, None] * T2
    )
    contacts, normals, hit = jaw_contacts(rm, P, A)
    width = np.linalg.norm(contacts[:, 1] - contacts[:, 0], axis=1)
    ok = hit & (width <= spec.max_width) & (width > 1e-3)
    ok &= antipodal_force_closure_batch(
        contacts[:, 0], normals[:, 0], contacts[:, 1], normals[:, 1], spec.mu
    )
    if not ok.any():
        return ParallelJawGraspSet.empty()
    contacts, normals, width, A = contacts[ok], normals[ok], width[ok], A[ok]
    centers = contacts.mean(axis=1)
    # prefer the most squarely antipodal pairs when de-duplicating
    square = np.minimum(
        -np.einsum("ij,ij->i", A, normals[:, 0]), np.einsum("ij,ij->i", A, normals[:, 1])
    )
    order = np.argsort(-square, kind="stable")
    keep = order[greedy_dedupe(centers[order], A[order], dedupe_radius, dedupe_angle, True)]
    centers, A, width, contacts, normals = (
        centers[keep],
        A[keep],
        width[keep],
        contacts[keep],
        normals[keep],
    )
    q = robust_force_closure(rm, centers, A, spec, n_perturb, rng=rng)
    good = np.flatnonzero(q > 0)
    # best quality first; among equals, nearest the centre of mass (less gravity torque)
    order = np.lexsort((np.linalg.norm(centers[good], axis=1), -q[good]))
    sel = good[order]
    return ParallelJawGraspSet(
        centers[sel], A[sel], width[sel], contacts[sel], normals[sel], q[sel]
    )


def plan_parallel_jaw(
    grasps: ParallelJawGraspSet,
    T_world_object: np.ndarray,
    heightmap: Heightmap,
    object_id: int,
    spec: ParallelJawSpec = ParallelJawSpec(),
    max_axis_tilt: float = math.radians(20.0),
    margin: float = 0.003,
    max_floor_raise: float = MAX_FLOOR_RAISE,
    exclude: np.ndarray | None = None,
    exclude_radius: float = 0.01,
) -> tuple[ParallelJawGrasp | None, str]:
    """The best grasp of ``grasps`` that a vertically descending gripper can reach now.

    ``margin`` (m) is the clearance every collision check keeps, so that a grasp the
    planner accepts is not a millimetre-deep collision when executed with noise. A
    gripper cannot go through the bin floor: where a fingertip would, the gripper stops
    just above it (at most ``max_floor_raise`` higher than planned, the pads still
    reaching below both contacts), which is what lets thin objects lying flat be grasped.

    ``T_world_object`` (4,4) is the object's pose; ``heightmap`` the heap's top surface.
    Grasps whose axis tilts more than ``max_axis_tilt`` (rad) from horizontal are skipped.
    The jaws open to ``min(max_width, width + clearance)``; each finger (a
    ``finger_thickness`` x ``finger_width`` rectangle in xy, centred ``opening/2 +
    thickness/2`` from the centre along the axis) must find the heightmap below its tip
    (``tip_depth`` below the centre, along the approach), and the region between the
    fingers must be below the palm (``finger_length`` above the tips). Cells outside the
    map count as obstacles.

    Grasps centred within ``exclude_radius`` of a world point of ``exclude`` (K,3) are not
    chosen (grasps that failed before).

    Returns the best remaining grasp (world frame; ``width`` = the jaw opening; approach =
    straight down, made perpendicular to the axis) and "", or None and a reason.
    """
    M = len(grasps)
    if M == 0:
        return None, "no grasp sampled on this object"
    T = np.asarray(T_world_object, dtype=float)
    C = transform_points(T, grasps.centers)
    A = normalize(transform_vectors(T, grasps.axes))
    tilt = np.arcsin(np.clip(np.abs(A[:, 2]), 0.0, 1.0))
    flat = tilt <= max_axis_tilt + 1e-9
    n_flat = int(flat.sum())
    deg = math.degrees(max_axis_tilt)
    if n_flat == 0:
        return None, f"all {M} grasps tilt more than {deg:.0f}° from horizontal"
    idx = np.flatnonzero(flat)
    C, A = C[idx], A[idx]
    width = grasps.widths[idx]
    opening = np.minimum(spec.max_width, width + spec.clearance)
    approach = normalize(np.array([0.0, 0.0, -1.0]) + A[:, 2:3] * A)
    yaw = np.arctan2(A[:, 1], A[:, 0])
    sep = (opening / 2 + spec.finger_thickness / 2)[:, None] * A
    fingers = np.concatenate([C - sep, C + sep])  # (2m,3)
    app2 = np.tile(approach, (2, 1))
    tips = fingers + app2 * spec.tip_depth  # (2m,3) fingertip centres
    # the gripper descends vertically and stops on the floor: where a fingertip would reach
    # it the whole gripper rises, by at most max_floor_raise, and both pads must still
    # reach below their contacts (2 mm) to close on the planned grasp line
    m = len(idx)
    floor_tip = heightmap.floor_z + margin + 0.001
    rise = np.maximum(0.0, floor_tip - tips[:, 2].reshape(2, m).min(axis=0))  # (m,)
    tips[:, 2] += np.tile(rise, 2)
    below_contacts = (tips[:, 2] <= fingers[:, 2] - 0.002).reshape(2, m).all(axis=0)
    raise_ok = (rise <= max_floor_raise) & below_contacts
    half_finger = np.array([spec.finger_thickness / 2, spec.finger_width / 2]) + margin
    # a rigid finger descending vertically hits the top surface iff some point of it ends
    # below the heightmap there: check sections from the tip up the (possibly tilted) finger.
    # Each check looks only at the grasps still clear (most fail at the tips already); a
    # grasp's verdict does not depend on the other grasps in the query. At the tips, a
    # coarse look (a lower bound of the highest surface) first culls the grasps certainly
    # blocked.
    finger_ok = raise_ok.copy()
    for frac, coarse in ((0.0, True), (0.0, False), (0.33, False), (0.67, False), (1.0, False)):
        live = np.flatnonzero(finger_ok)
        if len(live) == 0:
            break
        rows = np.concatenate([live, live + m])  # both fingers of each live grasp
        pts = tips[rows] - app2[rows] * (frac * spec.finger_length)
        top = heightmap.max_in_boxes(pts[:, :2], half_finger, np.tile(yaw[live], 2), coarse=coarse)
        finger_ok[live] = (top + margin < pts[:, 2]).reshape(2, -1).all(axis=0)
    palm_z = C[:, 2] + approach[:, 2] * (spec.tip_depth - spec.finger_length)
    gap_half = np.stack(
        [np.maximum(opening / 2 * np.cos(tilt[idx]), 1e-4), np.full(m, spec.finger_width / 2)],
        axis=1,
    )
    # the palm only matters where the fingers are clear; the sample grid stays the one
    # sized for all m gaps, as if all were checked
    gap_ok = np.zeros(m, dtype=bool)
    live = np.flatnonzero(finger_ok)
    if len(live):
        gap_top = heightmap.max_in_boxes(
            C[live, :2], gap_half[live], yaw[live], grid_extents=gap_half.max(axis=0)
        )
        gap_ok[live] = gap_top < palm_z[live]
    ok = finger_ok & gap_ok
    if not ok.any():
        n_fing = int((~finger_ok).sum())
        n_palm = int((finger_ok & ~gap_ok).sum())
        msg = (
            f"all {m} grasps within {deg:.0f}° of horizontal collide with the heap or bin "
            f"({n_fing} at the fingers, {n_palm} at the palm)"
        )
        if n_flat < M:
            msg += f"; {M - n_flat} more tilt more than {deg:.0f}°"
        return None, msg
    if exclude is not None and len(exclude):
        near = near_any(C, exclude, exclude_radius)
        if not (ok & ~near).any():
            return None, f"all {int(ok.sum())} collision-free grasps are where a grasp failed"
        ok &= ~near
    k = int(np.flatnonzero(ok)[0])  # grasps are sorted by quality
    g = ParallelJawGrasp(
        object_id=int(object_id),
        center=vec3(C[k]),
        axis=vec3(A[k]),
        approach=vec3(approach[k]),
        width=float(opening[k]),
        quality=float(grasps.qualities[idx[k]]),
    )
    return g, ""
