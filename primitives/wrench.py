"""Contact mechanics for grasps: force closure and resistance to the gravity wrench.

Used by the grasp samplers (robust quality) and by the physics backend (can this grasp
really lift the object?). Points in metres, forces in newtons, torques in N m. Surface
normals are OUTWARD unit normals of the grasped object at the contact.

Models
------
Parallel jaw (two soft-finger contacts). Antipodal force closure (Nguyen): the line
between the contacts lies inside both friction cones (half-angle ``atan(mu)`` about the
inward normals). For the gravity test each jaw presses with the grip force ``F`` along
the grasp axis ``a``; axial loads are carried by the (position-held) jaws. The
tangential contact forces ``t1, t2`` (perpendicular to ``a``) must balance the gravity
force's perpendicular part and the gravity torque about axes perpendicular to ``a``
(a couple of arm ``width``), which fixes them uniquely:
``t1 + t2 = -w_perp`` and ``(width/2) a x (t2 - t1) = -tau_perp``. Each soft contact has
the elliptic limit surface ``(|t_i| / (mu F))^2 + (tau_i / (mu F r))^2 <= 1`` (``r`` the
torsion radius of the contact patch); the torsion about the axis ``tau_a`` may be split
freely between the contacts, so the grasp holds iff ``|t_i| <= mu F`` for both and
``|tau_a| <= sum_i mu F r sqrt(1 - (|t_i| / (mu F))^2)``.

Suction cup (in the spirit of Dex-Net 3.0's compliant ring contact). The vacuum pulls
the object onto the cup with force ``V`` along the outward normal ``n``. The wrench the
cup must supply (opposing gravity ``w`` at the centre of mass ``c``) is ``f = -w`` and
``tau = -(c - p) x w`` about the contact ``p``. With ``pull = f . n`` (the load trying
to tear the cup off) the normal force left pressing the rim on the surface is
``N = V - pull`` (``V + compression`` when the load pushes the object into the cup).
The cup holds iff ``N >= 0`` (no pull-off), ``|f_t| <= mu N`` (rim friction),
``|tau . n| <= mu N R`` (torsional friction of a ring of radius ``R``) and
``|tau_t| <= k R N`` (bending: the ring's normal pressure redistributes to resist a
moment, ``k`` = ``torque_factor``).
"""

from __future__ import annotations

import numpy as np

from primitives.types import SuctionSpec

GRAVITY = 9.81  # m / s^2


def _unit(V: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(V, axis=-1, keepdims=True)
    return V / np.maximum(n, 1e-12)


def antipodal_force_closure_batch(
    P1: np.ndarray, N1: np.ndarray, P2: np.ndarray, N2: np.ndarray, mu: float | np.ndarray
) -> np.ndarray:
    """Force closure of M two-contact grasps; (M,) bool.

    ``P1, P2`` (M,3) contact points (m), ``N1, N2`` (M,3) outward normals, ``mu`` friction
    coefficient, scalar or (M,). True iff the line ``P1 -> P2`` lies within the friction
    cone (half-angle ``atan(mu)``) about each inward normal and the contacts are distinct.
    """
    P1, P2 = np.atleast_2d(P1).astype(float), np.atleast_2d(P2).astype(float)
    N1, N2 = _unit(np.atleast_2d(N1).astype(float)), _unit(np.atleast_2d(N2).astype(float))
    v = P2 - P1
    length = np.linalg.norm(v, axis=1)
    v = v / np.maximum(length, 1e-12)[:, None]
    mu = np.maximum(np.asarray(mu, dtype=float), 0.0)
    cos_cone = 1.0 / np.sqrt(1.0 + mu * mu)
    c1 = -np.einsum("ij,ij->i", v, N1)  # finger 1 pushes along +v, into the surface at P1
    c2 = np.einsum("ij,ij->i", v, N2)  # finger 2 pushes along -v, into the surface at P2
    return (length > 1e-6) & (c1 >= cos_cone) & (c2 >= cos_cone)


def antipodal_force_closure(
    p1: np.ndarray, n1: np.ndarray, p2: np.ndarray, n2: np.ndarray, mu: float
) -> bool:
    """Force closure of one two-contact grasp (see :func:`antipodal_force_closure_batch`).

    ``p1, p2`` (3,) contact points (m); ``n1, n2`` (3,) OUTWARD surface normals.
    """
    return bool(antipodal_force_closure_batch(p1, n1, p2, n2, mu)[0])


def parallel_jaw_resists_gravity_batch(
    P1: np.ndarray,
    N1: np.ndarray,
    P2: np.ndarray,
    N2: np.ndarray,
    com: np.ndarray,
    weight: np.ndarray,
    mu: float | np.ndarray,
    grip_force: float | np.ndarray,
    torsion_radius: float = 0.005,
) -> np.ndarray:
    """Vectorised :func:`parallel_jaw_resists_gravity`: every argument (M,3) / (M,) or
    broadcastable (``com`` and ``weight`` may be (3,)). Returns (M,) bool."""
    P1, P2 = np.atleast_2d(P1).astype(float), np.atleast_2d(P2).astype(float)
    M = len(P1)
    com = np.broadcast_to(np.asarray(com, dtype=float), (M, 3))
    w = np.broadcast_to(np.asarray(weight, dtype=float), (M, 3))
    fc = antipodal_force_closure_batch(P1, N1, P2, N2, mu)
    a = P2 - P1
    h = np.linalg.norm(a, axis=1) / 2.0
    a = a / np.maximum(2 * h, 1e-12)[:, None]
    mid = (P1 + P2) / 2.0
    tau = np.cross(com - mid, w)  # gravity torque about the contact midpoint
    tau_a = np.einsum("ij,ij->i", tau, a)
    tau_perp = tau - tau_a[:, None] * a
    w_perp = w - np.einsum("ij,ij->i", w, a)[:, None] * a
    D = np.cross(-tau_perp / np.maximum(h, 1e-9)[:, None], a)  # t2 - t1
    t1 = (-w_perp - D) / 2.0
    t2 = (-w_perp + D) / 2.0
    cap = np.maximum(np.asarray(mu, dtype=float), 0.0) * np.asarray(grip_force, dtype=float)
    cap = np.broadcast_to(cap, (M,))
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = np.linalg.norm(t1, axis=1) / cap
        r2 = np.linalg.norm(t2, axis=1) / cap
    torsion_cap = (
        cap
        * torsion_radius
        * (np.sqrt(np.clip(1.0 - r1 * r1, 0.0, 1.0)) + np.sqrt(np.clip(1.0 - r2 * r2, 0.0, 1.0)))
    )
    ok = (cap > 0) & (r1 <= 1.0) & (r2 <= 1.0) & (np.abs(tau_a) <= torsion_cap)
    return fc & ok & (h > 1e-6)


def parallel_jaw_resists_gravity(
    p1: np.ndarray,
    n1: np.ndarray,
    p2: np.ndarray,
    n2: np.ndarray,
    com: np.ndarray,
    weight: np.ndarray,
    mu: float,
    grip_force: float,
    torsion_radius: float = 0.005,
) -> bool:
    """Whether a two-finger grasp can hold the object against gravity (model in the module
    docstring).

    ``p1, p2`` (3,) contacts (m); ``n1, n2`` (3,) outward normals; ``com`` (3,) centre of
    mass (m); ``weight`` (3,) gravity force on the object (N), e.g. ``(0, 0, -m g)``;
    ``mu`` friction coefficient; ``grip_force`` (N) per jaw; ``torsion_radius`` (m) of the
    soft contact patch. False if the grasp is not in force closure.
    """
    return bool(
        parallel_jaw_resists_gravity_batch(
            p1, n1, p2, n2, com, weight, mu, grip_force, torsion_radius
        )[0]
    )


def suction_resists_gravity_batch(
    points: np.ndarray,
    normals: np.ndarray,
    coms: np.ndarray,
    weights: np.ndarray,
    cup_radius: float,
    vacuum_force: float,
    mu: float,
    torque_factor: float = 1.0,
) -> np.ndarray:
    """Vectorised suction contact model (module docstring): (M,) bool.

    ``points`` (M,3) contacts (m); ``normals`` (M,3) outward surface normals (the cup's
    approach is ``-normal``); ``coms`` (M,3) or (3,) centres of mass (m); ``weights``
    (M,3) or (3,) gravity forces (N). Scalars: cup radius (m), vacuum force (N), friction
    coefficient, bending factor ``k``.
    """
    P = np.atleast_2d(np.asarray(points, dtype=float))
    M = len(P)
    n = _unit(np.atleast_2d(np.asarray(normals, dtype=float)))
    C = np.broadcast_to(np.asarray(coms, dtype=float), (M, 3))
    w = np.broadcast_to(np.asarray(weights, dtype=float), (M, 3))
    f = -w  # force the cup must exert on the object
    tau = -np.cross(C - P, w)  # torque the cup must exert about the contact
    pull = np.einsum("ij,ij->i", f, n)  # > 0: the load tries to tear the object off
    N = vacuum_force - pull
    f_t = np.linalg.norm(f - pull[:, None] * n, axis=1)
    tau_n = np.einsum("ij,ij->i", tau, n)
    tau_t = np.linalg.norm(tau - tau_n[:, None] * n, axis=1)
    return (
        (N >= 0.0)
        & (f_t <= mu * N)
        & (np.abs(tau_n) <= mu * N * cup_radius)
        & (tau_t <= torque_factor * cup_radius * N)
    )


def suction_resists_gravity(
    point: np.ndarray,
    normal: np.ndarray,
    com: np.ndarray,
    weight: np.ndarray,
    spec: SuctionSpec,
) -> bool:
    """Whether a sealed suction cup at ``point`` (3,) with outward surface ``normal`` (3,)
    holds the object (centre of mass ``com`` (3,), gravity force ``weight`` (3,) in N)
    against gravity; cup radius, vacuum force, friction and bending factor from ``spec``.
    Model in the module docstring. All vectors in one (world) frame."""
    return bool(
        suction_resists_gravity_batch(
            point,
            normal,
            com,
            weight,
            spec.cup_radius,
            spec.vacuum_force,
            spec.mu,
            spec.torque_factor,
        )[0]
    )
