"""Approximate convex decomposition of a mesh, and what the rest of the backend needs of it.

A concave model is simulated as the union of at most :data:`MAX_PARTS` convex parts of at
most :data:`MAX_PART_VERTICES` vertices each. The physics collides the parts (a pybullet
compound shape, :meth:`World.add_object`), the renderer draws :func:`solid_mesh` of them,
the grasp planners sample and cast rays on that same mesh, and an amodal mask is the union
of the parts' silhouettes (:func:`backends.pybullet.camera.amodal_mask`): one solid for all.

The decomposition is CoACD's (``coacd.run_coacd`` with a fixed seed: deterministic, and
the same at any thread count); ``benchmarks/decomposition.py`` measured it against
pybullet's built-in V-HACD (``p.vhacd``): on one watertight body CoACD is ~3x faster and
closer to the solid (+3% volume against +12%), on other meshes the two are close (see
docs/objects.md, "Why CoACD"). V-HACD kills the process on the random_urdfs files as
shipped, whose face lines end in a space; rewritten by trimesh they decompose. CoACD
takes seconds a mesh, so its parts are cached on disk
(:func:`decompose`): one file per mesh content, under a tag of this module's source and
the versions of the libraries that compute it (as grasp sets are,
:mod:`primitives.cache`), so a stale decomposition is never read.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from primitives.cache import computation_tag

MAX_PARTS = 12
"""Most convex parts a model is made of."""
MAX_PART_VERTICES = 64
"""Most vertices of one convex part."""
COACD_SEED = 0
COACD_PARAMS: dict[str, object] = {
    "threshold": 0.05,
    "preprocess_mode": "off",
    "resolution": 500,
    "mcts_nodes": 10,
    "mcts_iterations": 30,
    "mcts_max_depth": 2,
    "merge": True,
}
"""CoACD's settings: concavity threshold 0.05 (its default), and a search of about a third of
its default effort (MCTS nodes, iterations and depth), which an earlier session found some
3x faster at about the same parts count and union volume (benchmarks/decomposition.py
measures these settings, not the default's). The mesh is
given watertight, so CoACD's manifold preprocessing (a remeshing that took ~100 s on a
300-face mesh) is off."""
FORMAT_VERSION = 1
_LIBRARIES = ("numpy", "scipy", "trimesh", "coacd")


def farthest_points(points: np.ndarray, k: int) -> np.ndarray:
    """Sorted indices of ``k`` points chosen by farthest-point sampling (deterministic)."""
    centroid = points.mean(axis=0)
    first = int(np.argmax(np.linalg.norm(points - centroid, axis=1)))
    chosen = [first]
    d = np.linalg.norm(points - points[first], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(points - points[i], axis=1))
    return np.array(sorted(chosen))


def convex_part(points: np.ndarray, max_vertices: int = MAX_PART_VERTICES) -> trimesh.Trimesh:
    """The convex hull of ``points`` (N,3) with at most ``max_vertices`` vertices (a
    farthest-point subset of the hull's vertices where it has more)."""
    hull = trimesh.convex.convex_hull(np.asarray(points, dtype=float))
    if len(hull.vertices) > max_vertices:
        keep = farthest_points(np.asarray(hull.vertices), max_vertices)
        hull = trimesh.convex.convex_hull(np.asarray(hull.vertices)[keep])
    return hull


def _digest(
    vertices: np.ndarray, faces: np.ndarray, max_parts: int, max_vertices: int, remesh: bool
) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    h.update(repr((FORMAT_VERSION, sorted(COACD_PARAMS.items()), COACD_SEED)).encode())
    h.update(repr((max_parts, max_vertices, remesh)).encode())
    return h.hexdigest()[:32]


def cache_path(
    root: Path,
    vertices: np.ndarray,
    faces: np.ndarray,
    max_parts: int = MAX_PARTS,
    max_vertices: int = MAX_PART_VERTICES,
    remesh: bool = False,
) -> Path:
    """The file that holds the decomposition of this mesh under cache directory ``root``:
    ``root/decompositions/<code-and-library tag>/<digest of the mesh and settings>.npz``."""
    tag = computation_tag([Path(__file__)], _LIBRARIES)
    name = _digest(vertices, faces, max_parts, max_vertices, remesh)
    return root / "decompositions" / tag / f"{name}.npz"


def _load(path: Path) -> tuple[np.ndarray, ...] | None:
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if int(z["format_version"]) != FORMAT_VERSION:
                return None
            sizes = np.array(z["sizes"], dtype=np.int64)
            vertices = np.array(z["vertices"], dtype=np.float64)
    except Exception:  # corrupt / truncated / foreign file: decompose again
        return None
    if sizes.ndim != 1 or vertices.shape != (int(sizes.sum()), 3) or np.any(sizes < 4):
        return None
    if not np.isfinite(vertices).all():
        return None
    return tuple(np.split(vertices, np.cumsum(sizes)[:-1]))


def _store(path: Path, parts: Sequence[np.ndarray]) -> None:
    """Write atomically (processes may decompose the same mesh at once); an unwritable
    cache is skipped."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        with open(tmp, "wb") as f:
            np.savez(
                f,
                format_version=np.int64(FORMAT_VERSION),
                sizes=np.array([len(v) for v in parts], dtype=np.int64),
                vertices=np.concatenate(parts).astype(np.float64),
            )
        os.replace(tmp, path)
    except OSError:
        pass


REMESH_RESOLUTION = 30
"""CoACD's manifold remeshing resolution for a mesh that is not one watertight body
(CoACD's own default is 50: closer to the mesh at 2-3x the time, benchmarks/decomposition.py)."""


def _coacd(
    vertices: np.ndarray, faces: np.ndarray, max_parts: int, remesh: bool, resolution: int
) -> list:
    import coacd

    from backends.pybullet.quiet import quiet

    coacd.set_log_level("error")
    mesh = coacd.Mesh(
        np.ascontiguousarray(vertices, dtype=np.float64),
        np.ascontiguousarray(faces, dtype=np.int32),
    )
    params = dict(COACD_PARAMS)
    if remesh:
        params.update(preprocess_mode="on", preprocess_resolution=int(resolution))
    with quiet():
        parts = coacd.run_coacd(mesh, max_convex_hull=int(max_parts), seed=COACD_SEED, **params)
    return [np.asarray(v, dtype=np.float64) for v, _ in parts]


def run_coacd(
    vertices: np.ndarray,
    faces: np.ndarray,
    max_parts: int = MAX_PARTS,
    remesh: bool = False,
    resolution: int = REMESH_RESOLUTION,
) -> list[np.ndarray] | None:
    """CoACD's parts of a mesh: a list of (V,3) vertex arrays (uncapped), or None if CoACD
    crashed. The mesh must be watertight unless ``remesh`` (CoACD's manifold preprocessing
    at ``resolution``: ~15 s a mesh at 30).

    CoACD runs in a forked child process: with its manifold preprocessing off it
    segfaults on some watertight meshes (random_urdfs/265, measured), which must not take
    the caller down."""
    if not hasattr(os, "fork"):  # pragma: no cover - not on this project's platforms
        return _coacd(vertices, faces, max_parts, remesh, resolution)
    fd, tmp = tempfile.mkstemp(prefix="bt_search-coacd-", suffix=".npz")
    os.close(fd)
    try:
        pid = os.fork()
        if pid == 0:  # the child: decompose, write, leave without running any cleanup
            code = 1
            try:
                parts = _coacd(vertices, faces, max_parts, remesh, resolution)
                with open(tmp, "wb") as f:
                    np.savez(
                        f,
                        sizes=np.array([len(v) for v in parts], dtype=np.int64),
                        vertices=np.concatenate(parts) if parts else np.zeros((0, 3)),
                    )
                code = 0
            finally:
                os._exit(code)
        _, status = os.waitpid(pid, 0)
        if not os.WIFEXITED(status) or os.WEXITSTATUS(status) != 0:
            return None
        with np.load(tmp, allow_pickle=False) as z:
            sizes = np.array(z["sizes"], dtype=np.int64)
            v = np.array(z["vertices"], dtype=np.float64)
        return list(np.split(v, np.cumsum(sizes)[:-1])) if len(sizes) else []
    finally:
        with contextlib.suppress(OSError):
            os.unlink(tmp)


def convex_bodies(vertices: np.ndarray, faces: np.ndarray) -> list[np.ndarray] | None:
    """The mesh's connected bodies as vertex arrays if every one is convex (its volume
    within 0.1% of its hull's; the random_urdfs meshes are all such unions of convex
    pieces), else None."""
    mesh = trimesh.Trimesh(vertices, faces, process=True)
    bodies = mesh.split(only_watertight=False)
    out = []
    for b in bodies:
        if not b.is_watertight or len(b.vertices) < 4:
            return None
        hull = b.convex_hull
        if hull.volume <= 0.0 or abs(b.volume - hull.volume) > 1e-3 * hull.volume:
            return None
        out.append(np.asarray(hull.vertices, dtype=np.float64))
    return out or None


def merge_parts(parts: Sequence[np.ndarray], max_parts: int) -> list[np.ndarray]:
    """Convex parts merged, a pair at a time, until at most ``max_parts`` are left: each
    time the pair whose joint hull adds the least volume to theirs (ties: lowest indices).
    Deterministic."""
    hulls = [np.asarray(v, dtype=np.float64) for v in parts]
    vols = [float(ConvexHull(v).volume) for v in hulls]
    cost: dict[tuple[int, int], float] = {}

    def pair_cost(i: int, j: int) -> float:
        return float(ConvexHull(np.vstack([hulls[i], hulls[j]])).volume) - vols[i] - vols[j]

    alive = list(range(len(hulls)))
    for a in range(len(alive)):
        for b in range(a + 1, len(alive)):
            cost[(alive[a], alive[b])] = pair_cost(alive[a], alive[b])
    while len(alive) > max_parts:
        i, j = min(cost, key=lambda k: (cost[k], k))
        merged = convex_part(np.vstack([hulls[i], hulls[j]]), 10**9).vertices
        hulls[i] = np.asarray(merged, dtype=np.float64)
        vols[i] = float(ConvexHull(hulls[i]).volume)
        alive.remove(j)
        cost = {k: c for k, c in cost.items() if i not in k and j not in k}
        for k in alive:
            if k != i:
                cost[(min(i, k), max(i, k))] = pair_cost(min(i, k), max(i, k))
    return [hulls[k] for k in alive]


def decompose(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    max_parts: int = MAX_PARTS,
    max_vertices: int = MAX_PART_VERTICES,
    remesh: bool = False,
    cache_dir: Path | str | None = None,
) -> tuple[np.ndarray, ...]:
    """Convex parts of the mesh (``vertices`` (V,3) m, ``faces`` (F,3)): at most
    ``max_parts`` vertex arrays (Vi,3), each the vertices of a convex hull with at most
    ``max_vertices`` of them, in the mesh's frame.

    A mesh that is a union of convex bodies (:func:`convex_bodies`) is decomposed exactly,
    into those bodies (merged by :func:`merge_parts` where there are more than
    ``max_parts``); any other mesh by CoACD (:func:`run_coacd`; ``remesh`` for one that is
    not a single watertight body, and again with ``remesh`` if CoACD crashed).
    Deterministic; with ``cache_dir``, read from and written to :func:`cache_path` there."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    path = (
        cache_path(Path(cache_dir), v, f, max_parts, max_vertices, remesh)
        if cache_dir is not None
        else None
    )
    if path is not None:
        cached = _load(path)
        if cached is not None:
            return cached
    raw_parts = convex_bodies(v, f)
    if raw_parts is not None:  # already a union of convex bodies: those are the parts
        raw_parts = merge_parts(raw_parts, max_parts)
    else:
        raw_parts = run_coacd(v, f, max_parts, remesh)
        if raw_parts is None and not remesh:  # CoACD crashed: again, on its own remeshing
            raw_parts = run_coacd(v, f, max_parts, remesh=True)
    parts = []
    for raw in raw_parts or ():
        if len(raw) < 4:
            continue
        try:
            hull = convex_part(raw, max_vertices)
        except Exception:  # a flat sliver: no volume to collide with
            continue
        if hull.volume > 0.0:
            parts.append(np.ascontiguousarray(hull.vertices, dtype=np.float64))
    if not parts:  # CoACD failed twice or gave nothing usable: the hull is the one part
        parts = [np.ascontiguousarray(convex_part(v, max_vertices).vertices, dtype=np.float64)]
    out = tuple(parts)
    if path is not None:
        _store(path, out)
    return out


# ---- the solid the parts make --------------------------------------------------------------


def part_hulls(parts: Sequence[np.ndarray]) -> list[trimesh.Trimesh]:
    """Each part as its convex hull mesh (outward faces)."""
    return [trimesh.convex.convex_hull(np.asarray(v, dtype=float)) for v in parts]


def _halfspaces(parts: Sequence[np.ndarray]) -> list[np.ndarray]:
    """(F,4) plane equations ``n . x + d <= 0`` inside, one array per part."""
    return [ConvexHull(np.asarray(v, dtype=float)).equations for v in parts]


def inside_parts(points: np.ndarray, parts: Sequence[np.ndarray], tol: float = 0.0) -> np.ndarray:
    """(N,) bool: whether each point lies inside (within ``tol`` m of) some part."""
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    inside = np.zeros(len(P), dtype=bool)
    for v, eq in zip(parts, _halfspaces(parts), strict=True):
        v = np.asarray(v, dtype=float)
        near = np.flatnonzero(
            np.all((v.min(axis=0) - tol <= P) & (v.max(axis=0) + tol >= P), axis=1) & ~inside
        )
        if len(near):
            Q = P[near]
            inside[near] = np.all(Q @ eq[:, :3].T + eq[:, 3] <= tol, axis=1)
    return inside


def solid_mesh(parts: Sequence[np.ndarray], eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """The surface of the parts' union as one triangle mesh ``(vertices (V,3), faces (F,3))``:
    every part's hull faces, less those covered by another part (all three corners inside or
    on it, and the face's centre, moved ``eps`` m outward, inside it: a face buried in an
    overlap or pressed against a neighbour's face). What is left is the union's outer
    surface (faces crossing another part's boundary stay whole: seen from outside, the
    outermost surface along any line is still the union's)."""
    hulls = part_hulls(parts)
    eqs = _halfspaces(parts)
    verts, faces = [], []
    offset = 0
    for i, h in enumerate(hulls):
        tri = np.asarray(h.vertices)[np.asarray(h.faces)]  # (F,3,3)
        keep = np.ones(len(tri), dtype=bool)
        centre = tri.mean(axis=1) + eps * np.asarray(h.face_normals)
        for j, eq in enumerate(eqs):
            if j == i:
                continue
            corners = np.all(tri.reshape(-1, 3) @ eq[:, :3].T + eq[:, 3] <= eps, axis=1)
            corners = corners.reshape(-1, 3).all(axis=1)
            covered = np.all(centre @ eq[:, :3].T + eq[:, 3] <= 0.0, axis=1)
            keep &= ~(corners & covered)
        verts.append(np.asarray(h.vertices))
        faces.append(np.asarray(h.faces)[keep] + offset)
        offset += len(h.vertices)
    v = np.concatenate(verts).astype(np.float64)
    f = np.concatenate(faces).astype(np.int64)
    used = np.unique(f)
    remap = np.full(len(v), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return np.ascontiguousarray(v[used]), np.ascontiguousarray(remap[f])


def _union_cells(parts: Sequence[np.ndarray], resolution: int) -> tuple[np.ndarray, float]:
    """Centres (N,3) of the cells of a regular grid (``resolution`` cells along the longest
    side of the parts' bounding box) that lie inside some part, and the cell size (m)."""
    allv = np.concatenate([np.asarray(v, dtype=float) for v in parts])
    lo, hi = allv.min(axis=0), allv.max(axis=0)
    step = float((hi - lo).max()) / resolution
    axes = [
        lo[k] + step * (np.arange(max(1, int(np.ceil((hi[k] - lo[k]) / step)))) + 0.5)
        for k in range(3)
    ]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    P = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    return P[inside_parts(P, parts)], step


def union_volume(parts: Sequence[np.ndarray], resolution: int = 48) -> float:
    """Volume (m^3) of the parts' union, counted on a regular grid of ``resolution`` cells
    along the longest side of their bounding box (deterministic; ~1-2% at 48)."""
    cells, step = _union_cells(parts, resolution)
    return float(len(cells)) * step**3


def union_mass_properties(
    parts: Sequence[np.ndarray], resolution: int = 48
) -> tuple[float, np.ndarray, np.ndarray]:
    """(volume m^3, centre of mass (3,), inertia tensor (3,3) per unit density about it) of
    the parts' union, which may overlap, from the grid of :func:`union_volume`."""
    cells, step = _union_cells(parts, resolution)
    dv = step**3
    com = cells.mean(axis=0)
    d = cells - com
    # each cell a point mass dv plus its own inertia as a cube (step^2 / 6 per axis)
    sq = np.einsum("ij,ij->i", d, d)
    inertia = (np.eye(3) * sq.sum() - d.T @ d) * dv + np.eye(3) * (len(cells) * dv * step**2 / 6)
    return float(len(cells)) * dv, com, inertia


def disjoint_mass_properties(
    parts: Sequence[np.ndarray],
) -> tuple[float, np.ndarray, np.ndarray]:
    """(volume m^3, centre of mass (3,), inertia tensor (3,3) per unit density about it) of
    parts that do not overlap (the procedural families are built so): the sums over the
    parts' hulls."""
    solid = trimesh.util.concatenate(part_hulls(parts))
    return float(solid.volume), np.asarray(solid.center_mass), np.asarray(solid.moment_inertia)
