"""Rigid transforms, pinhole projection, and the small amount of mesh geometry the
grasp samplers need (area-weighted surface sampling and a vectorised ray caster).

Conventions: SI units (metres, radians). Quaternions are ``(x, y, z, w)`` (scalar last,
the pybullet / scipy order). Poses are 4x4 homogeneous matrices ``T_a_b`` that map
coordinates in frame ``b`` to frame ``a`` (so ``T_world_camera`` is the camera's pose in
the world). Cameras follow OpenCV: x right, y down, z forward (along the optical axis),
pixel ``(u, v)`` = (column, row) with integer values at pixel centres.
"""

from __future__ import annotations

import numpy as np

# --------------------------------------------------------------------------------------
# Rotations and rigid transforms
# --------------------------------------------------------------------------------------


def quat_to_matrix(q_xyzw: object) -> np.ndarray:
    """Rotation matrix (3,3) of a quaternion ``(x, y, z, w)``; normalised first."""
    x, y, z, w = np.asarray(q_xyzw, dtype=float).reshape(4)
    n = x * x + y * y + z * z + w * w
    if n < 1e-300:
        raise ValueError("zero quaternion")
    s = 2.0 / n
    return np.array(
        [
            [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
            [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
            [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Quaternion ``(x, y, z, w)`` (4,) of a rotation matrix (3,3), with ``w >= 0``."""
    R = np.asarray(R, dtype=float)[:3, :3]
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    # Shepperd: divide by the largest of the four candidate components for stability.
    cand = np.array([tr, R[0, 0], R[1, 1], R[2, 2]])
    k = int(np.argmax(cand))
    if k == 0:
        s = 2.0 * np.sqrt(max(1.0 + tr, 1e-300))
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4]
    elif k == 1:
        s = 2.0 * np.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 1e-300))
        q = [s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(max(1.0 + R[1, 1] - R[0, 0] - R[2, 2], 1e-300))
        q = [(R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(max(1.0 + R[2, 2] - R[0, 0] - R[1, 1], 1e-300))
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4, (R[1, 0] - R[0, 1]) / s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def pose_matrix(position: object, quat_xyzw: object = (0.0, 0.0, 0.0, 1.0)) -> np.ndarray:
    """Homogeneous transform (4,4) from a position (3,) in metres and a quaternion (4,)."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(quat_xyzw)
    T[:3, 3] = np.asarray(position, dtype=float).reshape(3)
    return T


def matrix_to_pose(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(position (3,), quat_xyzw (4,))`` of a homogeneous transform (4,4)."""
    T = np.asarray(T, dtype=float)
    return T[:3, 3].copy(), matrix_to_quat(T[:3, :3])


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse (4,4) of a rigid transform (4,4)."""
    T = np.asarray(T, dtype=float)
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


def transform_points(T: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Apply the rigid transform ``T`` (4,4) to points ``P`` (N,3) (or (3,)); same shape back."""
    T = np.asarray(T, dtype=float)
    P = np.asarray(P, dtype=float)
    return P @ T[:3, :3].T + T[:3, 3]


def transform_vectors(T: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Rotate direction vectors ``V`` (N,3) (or (3,)) by ``T`` (4,4) (no translation)."""
    T = np.asarray(T, dtype=float)
    return np.asarray(V, dtype=float) @ T[:3, :3].T


def rotation_about_axis(axis: object, angle: float) -> np.ndarray:
    """Rotation matrix (3,3) of ``angle`` radians about the unit-normalised ``axis`` (3,)."""
    k = np.asarray(axis, dtype=float).reshape(3)
    k = k / np.linalg.norm(k)
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * (Kx @ Kx)


def normalize(V: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Rows of ``V`` (..., 3) scaled to unit length (zero rows stay zero)."""
    V = np.asarray(V, dtype=float)
    if V.shape[-1:] == (3,):
        # what np.linalg.norm computes (the squares summed in order), without its overhead
        x, y, z = V[..., 0], V[..., 1], V[..., 2]
        n = np.sqrt(x * x + y * y + z * z)[..., None]
    else:
        n = np.linalg.norm(V, axis=-1, keepdims=True)
    return V / np.maximum(n, eps)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross(a, b)`` of 3-vectors (..., 3), the same products and differences, at a
    fraction of its overhead on small arrays."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def orthonormal_basis(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``(T1, T2)``, each (N,3), with ``(T1, T2, V)`` right-handed and
    orthonormal, for unit vectors ``V`` (N,3)."""
    V = np.atleast_2d(np.asarray(V, dtype=float))
    helper = np.zeros_like(V)
    use_x = np.abs(V[:, 0]) < 0.9
    helper[use_x, 0] = 1.0
    helper[~use_x, 1] = 1.0
    T1 = normalize(cross(helper, V))
    T2 = cross(V, T1)
    return T1, T2


def perturb_directions(V: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Unit vectors (N,3) tilted from ``V`` (N,3) by a random small rotation: the tilt's
    two tangent components are independent N(0, sigma) angles (radians)."""
    V = normalize(np.atleast_2d(V))
    T1, T2 = orthonormal_basis(V)
    a = rng.normal(0.0, sigma, size=(len(V), 2))
    return normalize(V + np.tan(a[:, :1]) * T1 + np.tan(a[:, 1:]) * T2)


# --------------------------------------------------------------------------------------
# Pinhole camera
# --------------------------------------------------------------------------------------


def project_points(
    K: np.ndarray, T_world_camera: np.ndarray, P_world: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Project world points (N,3) into the image.

    Returns ``uv`` (N,2) float pixel coordinates (u = column, v = row) and ``z`` (N,) the
    depth along the optical axis in metres (points with ``z <= 0`` lie behind the camera;
    their ``uv`` is meaningless).
    """
    P = np.atleast_2d(np.asarray(P_world, dtype=float))
    Pc = transform_points(invert_transform(T_world_camera), P)
    z = Pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = Pc[:, 0] / z
        y = Pc[:, 1] / z
    K = np.asarray(K, dtype=float)
    u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
    v = K[1, 1] * y + K[1, 2]
    return np.stack([u, v], axis=1), z


def deproject_depth(depth: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray) -> np.ndarray:
    """World points (H,W,3) of a depth image (H,W) in metres along the optical axis.

    Pixels whose depth is 0, negative or not finite give NaN.
    """
    depth = np.asarray(depth, dtype=float)
    z = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)
    T = np.asarray(T_world_camera, dtype=float)
    points = z[..., None] * _pixel_rays(depth.shape, np.asarray(K, dtype=float), T[:3, :3])
    points += T[:3, 3]
    return points


_RAYS: dict[tuple, np.ndarray] = {}
"""(image shape, K, R) -> pixel rays; a camera's rays are the same for every image."""


def _pixel_rays(shape: tuple[int, int], K: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(H,W,3) world direction of each pixel's ray, scaled to unit depth (camera z = 1):
    a pixel at depth z lies at ``z * ray`` from the camera centre."""
    key = (shape, K.tobytes(), R.tobytes())
    rays = _RAYS.get(key)
    if rays is None:
        H, W = shape
        fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
        yn = (np.arange(H, dtype=float)[:, None] - cy) / fy
        xn = (np.arange(W, dtype=float)[None, :] - cx - skew * yn) / fx
        rc = np.empty((H, W, 3))
        rc[..., 0] = xn
        rc[..., 1] = yn
        rc[..., 2] = 1.0
        rays = rc @ R.T
        rays.setflags(write=False)
        if len(_RAYS) >= 8:
            _RAYS.clear()
        _RAYS[key] = rays
    return rays


# --------------------------------------------------------------------------------------
# Meshes: normals, surface samples, ray casting
# --------------------------------------------------------------------------------------


def face_normals_and_areas(
    vertices: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals (F,3) (right-hand rule on the winding) and areas (F,) in m^2."""
    tri = np.asarray(vertices, dtype=float)[np.asarray(faces)]
    c = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(c, axis=1)
    return c / np.maximum(norm, 1e-300)[:, None], 0.5 * norm


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume (m^3) of a closed triangle mesh: positive when normals point outward."""
    tri = np.asarray(vertices, dtype=float)[np.asarray(faces)]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


class RayMesh:
    """A triangle mesh prepared for fast batched ray casting (pure numpy).

    Each ray-triangle test is a Pluecker side test, so a batch of R rays against F faces
    is a few (R,6)x(6,F) matrix products plus elementwise work, chunked to bound memory.
    Faces are re-oriented so that their normals point outward when the mesh's signed
    volume is negative (inside-out winding).

    Attributes: ``vertices`` (V,3), ``faces`` (F,3), ``normals`` (F,3) unit outward,
    ``areas`` (F,), ``radius`` the largest vertex distance from the frame origin (m).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, chunk_pairs: int = 400_000):
        v = np.asarray(vertices, dtype=float).reshape(-1, 3)
        f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        if len(f) and signed_volume(v, f) < 0:
            f = f[:, ::-1].copy()
        self.vertices, self.faces = v, f
        self.normals, self.areas = face_normals_and_areas(v, f)
        self.radius = float(np.linalg.norm(v, axis=1).max()) if len(v) else 0.0
        self.chunk_pairs = int(chunk_pairs)
        A, B, C = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        # Pluecker coordinates (direction u, moment m = p x q) of the three directed edges.
        U = np.concatenate([B - A, C - B, A - C])  # (3F,3)
        M = np.concatenate([np.cross(A, B), np.cross(B, C), np.cross(C, A)])
        # side(ray, edge) = d . m_e + (o x d) . u_e  ->  [d, o x d] @ E
        self._E = np.ascontiguousarray(np.concatenate([M, U], axis=1).T, dtype=np.float32)
        n_raw = np.cross(B - A, C - A)
        self._n64 = n_raw
        self._N = np.ascontiguousarray(n_raw.T, dtype=np.float32)  # (3,F) plane normals
        self._nA = np.einsum("ij,ij->i", n_raw, A).astype(np.float32)  # (F,)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def sample_surface(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` area-uniform random surface points (n,3) and the face index (n,) of each."""
        if n <= 0 or self.n_faces == 0:
            return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
        cdf = np.cumsum(self.areas)
        fidx = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right")
        fidx = np.minimum(fidx, self.n_faces - 1)
        r = rng.random((n, 2))
        flip = r.sum(axis=1) > 1.0
        r[flip] = 1.0 - r[flip]
        tri = self.vertices[self.faces[fidx]]
        P = tri[:, 0] + r[:, :1] * (tri[:, 1] - tri[:, 0]) + r[:, 1:] * (tri[:, 2] - tri[:, 0])
        return P, fidx

    def first_hit(
        self,
        origins: np.ndarray,
        directions: np.ndarray,
        t_min: float = 1e-9,
        t_max: float = np.inf,
    ) -> tuple[np.ndarray, np.ndarray]:
        """First intersection of each ray with the mesh.

        ``origins`` (R,3) and ``directions`` (R,3) (need not be unit; ``t`` is in units of
        the direction's length). Returns ``t`` (R,) (``inf`` where the ray misses within
        ``(t_min, t_max)``) and ``face`` (R,) the hit face index (-1 on a miss). Front and
        back faces both count.
        """
        t, f, _, _ = self._cast(origins, directions, t_min, t_max, last=False)
        return t, f

    def line_extremes(
        self, origins: np.ndarray, directions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The two outermost intersections of each line ``o + t d`` (t any real) with the mesh.

        Returns ``(t_first (R,), face_first (R,), t_last (R,), face_last (R,))``: the smallest
        and largest ``t`` at which the line crosses the surface (``inf`` / ``-inf`` and face
        -1 where the line misses). For a parallel-jaw grasp these are where the two jaws,
        closing along the line from outside, first touch the object.
        """
        return self._cast(origins, directions, -np.inf, np.inf, last=True)

    def _cast(
        self, origins: np.ndarray, directions: np.ndarray, t_min: float, t_max: float, last: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        O = np.atleast_2d(np.asarray(origins, dtype=float))
        D = np.atleast_2d(np.asarray(directions, dtype=float))
        R = len(O)
        t_first = np.full(R, np.inf)
        f_first = np.full(R, -1, dtype=np.int64)
        t_last = np.full(R, -np.inf)
        f_last = np.full(R, -1, dtype=np.int64)
        F = self.n_faces
        if R == 0 or F == 0:
            return t_first, f_first, t_last, f_last
        # float32 halves the memory traffic; coordinates are object-frame (|x| ~ 0.1 m) so
        # the side tests and t keep ~1e-8 m precision, far below any tolerance used here.
        G = np.concatenate([D, np.cross(O, D)], axis=1).astype(np.float32)  # (R,6)
        O32, D32 = O.astype(np.float32), D.astype(np.float32)
        step = max(1, self.chunk_pairs // F)
        big = np.float32(np.inf)
        for s in range(0, R, step):
            e = min(R, s + step)
            # einsum rather than `@`: these skinny products are slow under threaded BLAS
            S = np.einsum("ij,jk->ik", G[s:e], self._E)
            S0, S1, S2 = S[:, :F], S[:, F : 2 * F], S[:, 2 * F :]
            lo = np.minimum(np.minimum(S0, S1), S2)
            hi = np.maximum(np.maximum(S0, S1), S2)
            inside = (lo >= 0.0) | (hi <= 0.0)
            denom = np.einsum("ij,jk->ik", D32[s:e], self._N)
            inside &= np.abs(denom) > 1e-20
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                t = (self._nA[None, :] - np.einsum("ij,jk->ik", O32[s:e], self._N)) / denom
            if np.isfinite(t_min) or np.isfinite(t_max):
                inside &= (t > t_min) & (t < t_max)
            rows = np.arange(e - s)
            tf = np.where(inside, t, big)
            k = np.argmin(tf, axis=1)
            tk = tf[rows, k].astype(float)
            t_first[s:e] = tk
            f_first[s:e] = np.where(np.isfinite(tk), k, -1)
            if last:
                tl = np.where(inside, t, -big)
                k = np.argmax(tl, axis=1)
                tk = tl[rows, k].astype(float)
                t_last[s:e] = tk
                f_last[s:e] = np.where(np.isfinite(tk), k, -1)
        # refine the chosen hits in float64 (the float32 pass only picks the faces)
        for t_arr, f_arr in ((t_first, f_first), (t_last, f_last)):
            h = f_arr >= 0
            if h.any():
                n = self._n64[f_arr[h]]
                a = self.vertices[self.faces[f_arr[h], 0]]
                t_arr[h] = np.einsum("ij,ij->i", n, a - O[h]) / np.einsum("ij,ij->i", n, D[h])
        return t_first, f_first, t_last, f_last


def near_any(P: np.ndarray, Q: np.ndarray, radius: float) -> np.ndarray:
    """(N,) bool: whether each point of ``P`` (N,3) lies within ``radius`` of a point of
    ``Q`` (K,3)."""
    P = np.asarray(P, dtype=float).reshape(-1, 3)
    Q = np.asarray(Q, dtype=float).reshape(-1, 3)
    if len(P) == 0 or len(Q) == 0:
        return np.zeros(len(P), dtype=bool)
    d2 = ((P[:, None, :] - Q[None, :, :]) ** 2).sum(axis=2)
    return (d2 <= radius * radius).any(axis=1)


def greedy_dedupe(
    positions: np.ndarray,
    directions: np.ndarray,
    radius: float,
    max_angle: float,
    symmetric: bool = False,
) -> np.ndarray:
    """Indices of a subset with no two members closer than ``radius`` (m) *and* within
    ``max_angle`` (rad) in direction; earlier rows win (order rows best first).

    ``positions`` (N,3), ``directions`` (N,3) unit. With ``symmetric`` a direction and
    its opposite count as the same (grasp axes). Returns sorted-by-priority indices (K,).
    """
    from scipy.spatial import cKDTree

    P = np.asarray(positions, dtype=float)
    Dn = np.asarray(directions, dtype=float)
    n = len(P)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    cos_max = np.cos(max_angle)
    pairs = cKDTree(P).query_pairs(radius, output_type="ndarray")
    if len(pairs):
        dots = np.einsum("ij,ij->i", Dn[pairs[:, 0]], Dn[pairs[:, 1]])
        if symmetric:
            dots = np.abs(dots)
        pairs = pairs[dots >= cos_max]
    if len(pairs) == 0:
        return np.arange(n)
    # neighbour lists in CSR form
    both = np.concatenate([pairs, pairs[:, ::-1]])
    both = both[np.argsort(both[:, 0], kind="stable")]
    starts = np.searchsorted(both[:, 0], np.arange(n + 1))
    removed = np.zeros(n, dtype=bool)
    keep = []
    for i in range(n):
        if removed[i]:
            continue
        keep.append(i)
        removed[both[starts[i] : starts[i + 1], 1]] = True
    return np.asarray(keep, dtype=np.int64)
