"""Which convex decomposition for a concave model: CoACD, pybullet's V-HACD or the mesh's
own convex bodies, measured on the same meshes.

    .venv/bin/python benchmarks/decomposition.py [--urdfs 16] [--seed 0]
        [--methods coacd,vhacd,bodies[,coacd50]] [--out FILE]

The sample: ``--urdfs`` random_urdfs meshes drawn with ``--seed`` (168, whose vertices are
NaN, left out), pybullet_data's duck, bunny, mug and teddy (loaded by trimesh, vertices
merged), and a tube and a torus made by trimesh (single watertight bodies, as the bunny is:
CoACD's best case, no remeshing), each centred and scaled so that its largest extent is
10 cm. Each method decomposes each mesh twice, into at most 12 convex parts of at most 64
vertices (the project's MAX_PARTS and MAX_PART_VERTICES):

- ``coacd``: what ``backends/pybullet/decomposition.py`` does with a mesh that is not a
  union of convex bodies: CoACD 1.0.14 at ``COACD_PARAMS`` and seed 0, capped by its own
  ``max_convex_hull``, in a forked child; with its manifold remeshing (resolution 30) for a
  mesh that is not one watertight body, and again with it where the child crashed.
- ``vhacd``: pybullet's built-in V-HACD 2.2 (``p.vhacd``) at pybullet's defaults (10^6
  voxels, concavity 0.001) and 64 vertices a hull, in a child process (a crash is counted,
  not fatal), given the mesh written by trimesh. pybullet's V-HACD has no setting for the
  number of hulls, so its hulls are merged to 12 by the project's ``merge_parts`` (the
  pair whose joint hull adds the least volume first); its own count is reported too.
  Before that, ``p.vhacd`` is run once on each file as pybullet_data ships it (it kills
  the process on every random_urdfs file: their face lines end in a space, ``f 1 2 3 ``,
  which its OBJ reader does not survive; the same file without those spaces decomposes).
- ``bodies``: the mesh's connected bodies, where every one is convex (the random_urdfs
  meshes, and the teddy, itself a V-HACD output, are such unions), merged to 12 the same
  way. Not applicable (n/a) to any other mesh.
- ``coacd50`` (only when asked for): ``coacd`` with the remeshing at CoACD's own default
  resolution, 50, instead of the project's 30.

Per method and mesh: seconds (the decomposition call alone; for V-HACD timed inside its
child, without the interpreter's start), parts (and the method's own count before the
cap), the union's volume (a 96-cell grid) over the solid's true volume (one watertight
body: its volume; a union of convex bodies: their union's, on the same grid; else n/a),
the union's volume over the mesh's convex hull's (the solid's own ratio beside it: a
method that fills the concavities reads near 1.0), how far the union's surface lies from
the mesh's (mean distance, mm, of 1000 points sampled on the mesh's surface to the union
-- material lost -- and of 1000 points sampled on the union's boundary to the mesh's
surface -- material added or the shape blurred -- exact point-to-triangle distances,
seeded), whether the two runs gave identical parts, and crashes. Prints a line per method
and group of meshes (by source, and by whether the mesh is one watertight body) and writes
everything to ``--out`` as JSON. Not a test; about 9 minutes on a busy 2-core machine,
most of it CoACD on the pybullet_data meshes and V-HACD everywhere.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import zlib
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import primitives  # noqa: E402,F401  first: pins the CPU kernels before numpy loads

# isort: split

import numpy as np  # noqa: E402
import trimesh  # noqa: E402
from scipy.spatial import ConvexHull  # noqa: E402

from backends.pybullet.decomposition import (  # noqa: E402
    COACD_PARAMS,
    COACD_SEED,
    MAX_PART_VERTICES,
    MAX_PARTS,
    REMESH_RESOLUTION,
    convex_bodies,
    convex_part,
    inside_parts,
    merge_parts,
    run_coacd,
    union_volume,
)
from backends.pybullet.objects import BROKEN_RANDOM_URDFS  # noqa: E402

EXTENT = 0.10
"""Every mesh is scaled so that its largest extent is this (m)."""
GRID = 96
"""Cells along the longest side of the grid that counts a union's volume."""
SURFACE_SAMPLES = 1000
SEAM = 1e-4
"""Two parts closer than this (m) along a face's normal are pressed together there: the
face is a seam inside the union, not its surface."""
VHACD_PARAMS = {"resolution": 1_000_000, "concavity": 0.001, "maxNumVerticesPerCH": 64}
"""pybullet's own defaults for ``p.vhacd`` (V-HACD 2.2), made explicit, with V-HACD's
64 vertices a hull (the project's MAX_PART_VERTICES)."""
_VHACD_CHILD = """
import json, sys, time
import pybullet as p
c = p.connect(p.DIRECT)
t = time.perf_counter()
p.vhacd(sys.argv[1], sys.argv[2], sys.argv[3], physicsClientId=c, **json.loads(sys.argv[4]))
print("VHACD_SECONDS", time.perf_counter() - t)
"""


# ---- the sample ----------------------------------------------------------------------------


def sample_paths(n_urdfs: int, seed: int) -> list[tuple[str, Path]]:
    """(name, file) of the sample's files: ``n_urdfs`` random_urdfs meshes, then the four
    other pybullet_data meshes."""
    import pybullet_data

    root = Path(pybullet_data.getDataPath())
    pool = [i for i in range(1000) if i not in BROKEN_RANDOM_URDFS]
    rng = np.random.default_rng(seed)
    ids = sorted(int(pool[int(k)]) for k in rng.choice(len(pool), size=n_urdfs, replace=False))
    named = [
        (f"random_urdfs/{i:03d}", root / "random_urdfs" / f"{i:03d}" / f"{i:03d}.obj") for i in ids
    ]
    named += [
        ("duck", root / "duck.obj"),
        ("bunny", root / "bunny.obj"),
        ("mug", root / "objects" / "mug.obj"),
        ("teddy", root / "teddy2_VHACD_CHs.obj"),
    ]
    return named


def _scaled(m: trimesh.Trimesh) -> trimesh.Trimesh:
    m.apply_translation(-m.bounds.mean(axis=0))
    m.apply_scale(EXTENT / float(m.extents.max()))
    return m


def sample_meshes(n_urdfs: int, seed: int) -> list[tuple[str, str, trimesh.Trimesh]]:
    """(name, group, mesh) of the whole sample, each centred and scaled to EXTENT: the
    files of :func:`sample_paths` (vertices merged), then two single watertight bodies made
    by trimesh (a tube and a torus: what CoACD takes without remeshing)."""
    out = []
    for name, path in sample_paths(n_urdfs, seed):
        m = trimesh.load(os.fspath(path), force="mesh")
        m.merge_vertices()
        group = "random_urdfs" if name.startswith("random_urdfs/") else "pybullet_data"
        out.append((name, group, _scaled(m)))
    tube = trimesh.creation.annulus(r_min=0.03, r_max=0.05, height=0.04, sections=32)
    torus = trimesh.creation.torus(
        major_radius=0.035, minor_radius=0.015, major_sections=32, minor_sections=16
    )
    out += [("tube", "trimesh", _scaled(tube)), ("torus", "trimesh", _scaled(torus))]
    return out


def _one_body(m: trimesh.Trimesh) -> bool:
    return bool(m.is_watertight and m.body_count == 1)


def solid_volume(m: trimesh.Trimesh) -> float | None:
    """The solid's true volume (m^3): one watertight body's, a union of convex bodies'
    (counted on the grid), else None (not known)."""
    if _one_body(m):
        return float(m.volume)
    bodies = convex_bodies(np.asarray(m.vertices), np.asarray(m.faces))
    return union_volume(bodies, resolution=GRID) if bodies is not None else None


# ---- the methods: each (mesh) -> (parts capped, own count, seconds, crashes) ----------------


Outcome = tuple[list[np.ndarray] | None, int, float, int]


def _capped(raw: list[np.ndarray]) -> list[np.ndarray]:
    """Parts as the project keeps them: at most MAX_PARTS hulls of at most
    MAX_PART_VERTICES vertices (a flat sliver dropped)."""
    raw = [np.asarray(v, dtype=np.float64) for v in raw if len(v) >= 4]
    if len(raw) > MAX_PARTS:
        raw = merge_parts(raw, MAX_PARTS)
    out = []
    for v in raw:
        try:
            hull = convex_part(v, MAX_PART_VERTICES)
        except Exception:  # a flat sliver: no volume
            continue
        if hull.volume > 0.0:
            out.append(np.ascontiguousarray(hull.vertices, dtype=np.float64))
    return out


def coacd_parts(m: trimesh.Trimesh, resolution: int = REMESH_RESOLUTION) -> Outcome:
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    remesh = not _one_body(m)
    crashes = 0
    t0 = time.perf_counter()
    raw = run_coacd(v, f, MAX_PARTS, remesh, resolution)
    if raw is None:
        crashes += 1
        if not remesh:  # as decompose() does: again, on CoACD's own remeshing
            raw = run_coacd(v, f, MAX_PARTS, remesh=True, resolution=resolution)
            crashes += raw is None
    dt = time.perf_counter() - t0
    if raw is None:
        return None, 0, dt, crashes
    return _capped(raw), len(raw), dt, crashes


def coacd50_parts(m: trimesh.Trimesh) -> Outcome:
    """``coacd`` with the remeshing at CoACD's default resolution, 50 (not in the default
    ``--methods``: what the project's coarser 30 costs in fidelity, and saves in time)."""
    return coacd_parts(m, resolution=50)


def _obj_objects(path: str) -> list[np.ndarray]:
    """The vertices of each ``o`` object of an OBJ file (V-HACD writes one hull each)."""
    parts: list[list[list[float]]] = []
    with open(path) as f:
        for line in f:
            if line.startswith("o ") or (not parts and line.startswith("v ")):
                parts.append([])
            if line.startswith("v "):
                parts[-1].append([float(x) for x in line.split()[1:4]])
    return [np.asarray(v) for v in parts if v]


def run_vhacd(src: str, dst: str, log: str) -> tuple[int, float | None]:
    """``p.vhacd`` on file ``src`` in a child process: (return code, seconds of the call;
    None if it did not finish). A negative code is the signal that killed it."""
    r = subprocess.run(
        [sys.executable, "-c", _VHACD_CHILD, src, dst, log, json.dumps(VHACD_PARAMS)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    seconds = None
    for line in r.stdout.splitlines():
        if line.startswith("VHACD_SECONDS "):
            seconds = float(line.split()[1])
    return r.returncode, seconds


def vhacd_parts(m: trimesh.Trimesh) -> Outcome:
    with tempfile.TemporaryDirectory() as d:
        src, dst, log = (os.path.join(d, n) for n in ("in.obj", "out.obj", "log.txt"))
        m.export(src)
        t0 = time.perf_counter()
        code, seconds = run_vhacd(src, dst, log)
        dt = seconds if seconds is not None else time.perf_counter() - t0
        if code != 0 or not os.path.isfile(dst):
            return None, 0, dt, 1
        raw = _obj_objects(dst)
    return _capped(raw), len(raw), dt, 0


def body_parts(m: trimesh.Trimesh) -> Outcome:
    t0 = time.perf_counter()
    bodies = convex_bodies(np.asarray(m.vertices), np.asarray(m.faces))
    if bodies is None:
        return None, 0, time.perf_counter() - t0, 0
    parts = _capped(bodies)
    return parts, len(bodies), time.perf_counter() - t0, 0


METHODS: dict[str, Callable[[trimesh.Trimesh], Outcome]] = {
    "coacd": coacd_parts,
    "vhacd": vhacd_parts,
    "bodies": body_parts,
    "coacd50": coacd50_parts,
}
LABELS = {
    "coacd": "CoACD 1.0.14",
    "coacd50": "CoACD 1.0.14, remeshing at 50",
    "vhacd": "pybullet V-HACD 2.2",
    "bodies": "the mesh's own convex bodies",
}


# ---- how close the union is to the mesh -----------------------------------------------------


def point_triangle_distance(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(N,) distance (m) from each of ``points`` (N,3) to the nearest of ``triangles``
    (M,3,3): the distance to the plane where the foot lies inside the triangle, else to the
    nearest edge (degenerate triangles: their edges)."""
    P = np.asarray(points, dtype=float)
    T = np.asarray(triangles, dtype=float)
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    ab, ac, bc = b - a, c - a, c - b
    n = np.cross(ab, ac)
    area2 = np.linalg.norm(n, axis=1)
    flat = area2 <= 1e-18
    n = n / np.where(flat, 1.0, area2)[:, None]
    d00, d01, d11 = (ab * ab).sum(1), (ab * ac).sum(1), (ac * ac).sum(1)
    den = np.where(flat, 1.0, d00 * d11 - d01 * d01)
    edges = [(a, ab), (a, ac), (b, bc)]
    out = np.empty(len(P))
    step = max(1, 200_000 // max(1, len(T)))
    for s in range(0, len(P), step):
        p = P[s : s + step, None, :]  # (n,1,3)
        ap = p - a  # (n,M,3)
        d20, d21 = (ap * ab).sum(-1), (ap * ac).sum(-1)
        v = (d11 * d20 - d01 * d21) / den
        w = (d00 * d21 - d01 * d20) / den
        inside = ~flat & (v >= 0) & (w >= 0) & (v + w <= 1)
        best = np.where(inside, np.abs((ap * n).sum(-1)), np.inf)
        for o, e in edges:
            ee = (e * e).sum(-1)
            q = p - o
            t = np.clip((q * e).sum(-1) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
            best = np.minimum(best, np.linalg.norm(q - t[..., None] * e, axis=-1))
        out[s : s + step] = best.min(axis=1)
    return out


def _sample_triangles(
    triangles: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points uniform on the triangles' surface, and the index of each one's triangle."""
    area = 0.5 * np.linalg.norm(
        np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=1
    )
    idx = rng.choice(len(triangles), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    t = triangles[idx]
    w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)  # barycentric weights
    return np.einsum("nk,nkj->nj", w, t), idx


def union_boundary_samples(parts: list[np.ndarray], n: int, rng: np.random.Generator) -> np.ndarray:
    """About ``n`` points uniform on the boundary of the parts' union: points on the parts'
    hull faces that, moved :data:`SEAM` outward along their face's normal, are inside no
    other part. That drops faces buried in an overlap and the faces of a cut, which two
    parts press together (CoACD's parts leave 1-4 um between them, which Bullet's 1 mm
    margin closes); where two parts' faces lie in one plane and overlap, only the first
    part's is sampled."""
    tris, normals, owner = [], [], []
    for i, v in enumerate(parts):
        h = ConvexHull(v)
        tris.append(v[h.simplices])
        normals.append(h.equations[:, :3])  # outward unit normal of each simplex
        owner.append(np.full(len(h.simplices), i))
    T, N, O = np.concatenate(tris), np.concatenate(normals), np.concatenate(owner)
    eqs = [ConvexHull(v).equations for v in parts]
    keep: list[np.ndarray] = []
    for _ in range(8):  # a few rounds of rejection are enough for any overlap
        pts, idx = _sample_triangles(T, 4 * n, rng)
        out = pts + SEAM * N[idx]
        buried = np.zeros(len(pts), dtype=bool)
        for j, eq in enumerate(eqs):
            other = O[idx] != j
            buried[other] |= np.all(out[other] @ eq[:, :3].T + eq[:, 3] <= 0.0, axis=1)
            later = O[idx] > j
            buried[later] |= np.all(pts[later] @ eq[:, :3].T + eq[:, 3] <= 1e-9, axis=1)
        keep.append(pts[~buried])
        if sum(len(k) for k in keep) >= n:
            break
    return np.concatenate(keep)[:n]


def surface_distances(m: trimesh.Trimesh, parts: list[np.ndarray]) -> tuple[float, float]:
    """(lost, added), mm: the mean distance of points on the mesh's surface to the union
    (0 inside it), and of points on the union's boundary to the mesh's surface."""
    rng = np.random.default_rng(0)
    mesh_tris = np.asarray(m.triangles)
    on_mesh, _ = _sample_triangles(mesh_tris, SURFACE_SAMPLES, rng)
    lost = np.zeros(len(on_mesh))
    out = ~inside_parts(on_mesh, parts)
    if out.any():
        part_tris = np.concatenate([v[ConvexHull(v).simplices] for v in parts])
        lost[out] = point_triangle_distance(on_mesh[out], part_tris)
    on_union = union_boundary_samples(parts, SURFACE_SAMPLES, rng)
    added = point_triangle_distance(on_union, mesh_tris)
    return 1000.0 * float(lost.mean()), 1000.0 * float(added.mean())


# ---- the measurement ------------------------------------------------------------------------


def _digest(parts: list[np.ndarray] | None) -> int | None:
    if parts is None:
        return None
    crc = 0
    for v in parts:
        crc = zlib.crc32(np.ascontiguousarray(v, dtype=np.float64).tobytes(), crc)
    return crc


def measure(method: str, meshes: list[tuple[str, trimesh.Trimesh, dict]]) -> list[dict]:
    rows = []
    fn = METHODS[method]
    for key, m, facts in meshes:
        a, own, dt, crashes = fn(m)
        b, _, dt2, crashes2 = fn(m)
        row: dict = {
            "mesh": key,
            "group": facts["group"],
            "seconds": [round(dt, 3), round(dt2, 3)],
            "crashes": crashes + crashes2,
        }
        if a is None or b is None or not a:
            row["applies"] = method != "bodies"
            rows.append(row)
            why = "does not apply" if method == "bodies" else "crashed (no parts)"
            print(f"  {method:6s} {key:18s} {why}", flush=True)
            continue
        vol = union_volume(a, resolution=GRID)
        lost, added = surface_distances(m, a)
        solid = facts["solid_volume"]
        row.update(
            applies=True,
            parts=len(a),
            own_parts=own,
            union_over_solid=round(vol / solid, 4) if solid else None,
            union_over_hull=round(vol / facts["hull_volume"], 4),
            solid_over_hull=facts["solid_over_hull"],
            lost_mm=round(lost, 3),
            added_mm=round(added, 3),
            identical=_digest(a) == _digest(b),
        )
        rows.append(row)
        u = row["union_over_solid"]
        print(
            f"  {method:6s} {key:18s} {dt:6.2f} s  {len(a):2d} parts ({own:3d} own)  "
            f"union/solid {'  n/a' if u is None else f'{u:5.2f}'}  union/hull "
            f"{row['union_over_hull']:4.2f} (solid {facts['solid_over_hull'] or float('nan'):4.2f})"
            f"  lost {lost:5.2f} mm  added {added:5.2f} mm  identical {row['identical']}"
            f"  crashes {row['crashes']}",
            flush=True,
        )
    return rows


def _med(xs: list[float]) -> float | None:
    return round(statistics.median(xs), 4) if xs else None


def summarise(rows: list[dict]) -> dict:
    """One method's figures over some meshes."""
    done = [r for r in rows if r.get("parts")]
    applies = [r for r in rows if r["applies"]]
    us = [r["union_over_solid"] for r in done if r["union_over_solid"] is not None]
    return {
        "meshes": len(rows),
        "applies": len(applies),
        "decomposed": len(done),
        "crashes": sum(r["crashes"] for r in rows),
        "meshes_crashed": sum(1 for r in rows if r["crashes"]),
        "seconds_mean": round(statistics.mean(r["seconds"][0] for r in done), 3) if done else None,
        "seconds_median": _med([r["seconds"][0] for r in done]),
        "parts_median": _med([r["parts"] for r in done]),
        "parts_max": max((r["parts"] for r in done), default=None),
        "own_parts_median": _med([r["own_parts"] for r in done]),
        "own_parts_max": max((r["own_parts"] for r in done), default=None),
        "union_over_solid_median": _med(us),
        "union_over_solid_range": [min(us), max(us)] if us else None,
        "union_over_solid_known": len(us),
        "union_over_hull_median": _med([r["union_over_hull"] for r in done]),
        "solid_over_hull_median": _med(
            [r["solid_over_hull"] for r in done if r["solid_over_hull"] is not None]
        ),
        "lost_mm_median": _med([r["lost_mm"] for r in done]),
        "added_mm_median": _med([r["added_mm"] for r in done]),
        "identical": sum(r["identical"] for r in done),
    }


def _fmt(x: float | None, spec: str = "4.2f") -> str:
    return "n/a" if x is None else format(x, spec)


def table_line(method: str, group: str, s: dict) -> str:
    if not s["decomposed"]:
        return f"{method:6s} {group:13s} decomposed 0 of {s['meshes']} (applies to {s['applies']})"
    rng = s["union_over_solid_range"]
    return (
        f"{method:6s} {group:13s} {s['decomposed']:2d}/{s['meshes']:2d}  "
        f"{s['seconds_mean']:6.2f} s/mesh  parts {s['parts_median']:4.1f} (max {s['parts_max']:2d};"
        f" own {s['own_parts_median']:5.1f}, max {s['own_parts_max']:3d})  union/solid "
        f"{_fmt(s['union_over_solid_median'])}"
        f" [{_fmt(rng[0] if rng else None)}, {_fmt(rng[1] if rng else None)}]"
        f" ({s['union_over_solid_known']} known)  union/hull "
        f"{_fmt(s['union_over_hull_median'])} (solid {_fmt(s['solid_over_hull_median'])})  "
        f"lost {_fmt(s['lost_mm_median'])} mm  added {_fmt(s['added_mm_median'])} mm  "
        f"identical {s['identical']}/{s['decomposed']}  crashes {s['crashes']}"
    )


GROUPS: dict[str, Callable[[dict], bool]] = {
    "all": lambda f: True,
    "random_urdfs": lambda f: f["group"] == "random_urdfs",
    "pybullet_data": lambda f: f["group"] == "pybullet_data",
    "trimesh": lambda f: f["group"] == "trimesh",
    "one_body": lambda f: f["watertight_one_body"],
    "not_one_body": lambda f: not f["watertight_one_body"],
}
"""The meshes each summary is over: by source, and by whether the mesh is one watertight
body (CoACD takes it as it is) or not (CoACD remeshes it first)."""


def shipped_file_check(paths: list[tuple[str, Path]]) -> dict[str, int]:
    """``p.vhacd``'s return code on each file exactly as pybullet_data ships it."""
    codes = {}
    with tempfile.TemporaryDirectory() as d:
        for name, path in paths:
            codes[name], _ = run_vhacd(
                os.fspath(path), os.path.join(d, "out.obj"), os.path.join(d, "log.txt")
            )
    return codes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--urdfs", type=int, default=16, help="random_urdfs meshes in the sample")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random_urdfs sample")
    ap.add_argument(
        "--methods",
        default="coacd,vhacd,bodies",
        help="comma-separated: coacd, vhacd, bodies, coacd50",
    )
    ap.add_argument("--out", type=Path, help="write the settings, rows and summaries here (JSON)")
    args = ap.parse_args(argv)
    methods = [s.strip() for s in args.methods.split(",") if s.strip()]
    unknown = [s for s in methods if s not in METHODS]
    if unknown:
        ap.error(f"--methods: unknown {', '.join(unknown)} (known: {', '.join(METHODS)})")
    t_start = time.perf_counter()
    meshes = []
    for name, group, m in sample_meshes(args.urdfs, args.seed):
        solid = solid_volume(m)
        hull = float(m.convex_hull.volume)
        facts = {
            "group": group,
            "faces": len(m.faces),
            "watertight_one_body": _one_body(m),
            "solid_volume": solid,
            "hull_volume": hull,
            "solid_over_hull": round(solid / hull, 4) if solid else None,
        }
        meshes.append((name, m, facts))
    ratios = [f["solid_over_hull"] for _, _, f in meshes if f["solid_over_hull"] is not None]
    print(
        f"{len(meshes)} meshes ({args.urdfs} random_urdfs, seed {args.seed}; duck, bunny, mug, "
        f"teddy; a tube and a torus), each scaled to {EXTENT * 100:.0f} cm; solid/hull volume "
        f"where known ({len(ratios)}): median {statistics.median(ratios):.2f}, "
        f"{sum(r <= 0.85 for r in ratios)} at most 0.85",
        flush=True,
    )
    shipped: dict[str, int] = {}
    if "vhacd" in methods:
        paths = sample_paths(args.urdfs, args.seed)
        shipped = shipped_file_check(paths)
        bad = [n for n, c in shipped.items() if c != 0]
        print(
            f"p.vhacd on the files as shipped: {len(bad)} of {len(paths)} killed the process "
            f"({', '.join(f'{n} ({c})' for n, c in shipped.items() if c) or 'none'}); "
            "below each method is given the mesh as trimesh loads it (V-HACD: as trimesh "
            "writes it)",
            flush=True,
        )
    rows: dict[str, list[dict]] = {}
    for method in methods:
        print(f"{method}: {LABELS[method]}", flush=True)
        rows[method] = measure(method, meshes)
    summaries: dict[str, dict[str, dict]] = {}
    print()
    for method in methods:
        summaries[method] = {}
        for group, pick in GROUPS.items():
            sel = [r for r, (_, _, f) in zip(rows[method], meshes, strict=True) if pick(f)]
            summaries[method][group] = s = summarise(sel)
            print(table_line(method, group, s))
    elapsed = time.perf_counter() - t_start
    print(f"\n{elapsed:.0f} s in all")
    if args.out:
        doc = {
            "settings": {
                "urdfs": args.urdfs,
                "seed": args.seed,
                "extent_m": EXTENT,
                "max_parts": MAX_PARTS,
                "max_part_vertices": MAX_PART_VERTICES,
                "coacd_params": COACD_PARAMS,
                "coacd_seed": COACD_SEED,
                "vhacd_params": VHACD_PARAMS,
                "methods": {m: LABELS[m] for m in methods},
                "grid": GRID,
                "surface_samples": SURFACE_SAMPLES,
            },
            "meshes": [{"mesh": n, **f} for n, _, f in meshes],
            "vhacd_on_shipped_files": shipped,
            "rows": rows,
            "summary": summaries,
            "seconds": round(elapsed, 1),
        }
        args.out.write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
