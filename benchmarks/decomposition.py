"""Which convex decomposition: CoACD or pybullet's built-in V-HACD, measured.

    .venv/bin/python benchmarks/decomposition.py [--urdfs 20] [--seed 0] [--json FILE]

A fixed sample of meshes (``--urdfs`` random_urdfs meshes drawn with ``--seed``, and
pybullet_data's duck, bunny, mug and teddy), each scaled so its largest extent is 10 cm and
centred, is decomposed twice by each method:

- ``coacd``: CoACD (``coacd.run_coacd``, the settings of backends/pybullet/decomposition.py,
  its manifold remeshing for a mesh that is not one watertight body);
- ``vhacd``: pybullet's built-in V-HACD (``p.vhacd``), in a child process per call (it
  crashes the process);
- ``bodies``: the mesh's own connected bodies where each is convex (the random_urdfs meshes
  are unions of convex bodies), greedily merged to at most 12.

Per method it prints seconds a mesh, parts, the volume of the parts' union against the
solid's (a single watertight body: its volume; a union of convex bodies: their union's,
counted on a grid; else n/a), the union's volume against the convex hull's (1.0: the
concavity is lost), and whether the two runs gave identical parts. About 10 minutes on a
busy 2-core machine, most of it CoACD's remeshing of the four pybullet_data meshes.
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
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import primitives  # noqa: E402,F401  first: pins the CPU kernels before numpy loads

# isort: split

import numpy as np  # noqa: E402
import trimesh  # noqa: E402

from backends.pybullet.decomposition import (  # noqa: E402
    MAX_PART_VERTICES,
    MAX_PARTS,
    convex_bodies,
    convex_part,
    merge_parts,
    run_coacd,
    union_volume,
)

_VHACD_CHILD = f"""
import sys, pybullet as p
c = p.connect(p.DIRECT)
p.vhacd(sys.argv[1], sys.argv[2], sys.argv[3], resolution=100000,
        maxNumVerticesPerCH={MAX_PART_VERTICES}, physicsClientId=c)
"""


def sample_paths(n_urdfs: int, seed: int) -> list[tuple[str, Path]]:
    import pybullet_data

    root = Path(pybullet_data.getDataPath())
    rng = np.random.default_rng(seed)
    ids = sorted(int(i) for i in rng.choice(1000, size=n_urdfs, replace=False) if i != 168)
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


def sample_meshes(n_urdfs: int, seed: int) -> list[tuple[str, trimesh.Trimesh]]:
    out = []
    for name, path in sample_paths(n_urdfs, seed):
        m = trimesh.load(os.fspath(path), force="mesh")
        m.merge_vertices()
        m.apply_translation(-m.bounds.mean(axis=0))
        m.apply_scale(0.10 / float(m.extents.max()))
        out.append((name, m))
    return out


def _digest(parts: list[np.ndarray]) -> int:
    crc = 0
    for v in parts:
        crc = zlib.crc32(np.ascontiguousarray(v, dtype=np.float64).tobytes(), crc)
    return crc


def _one_body(m: trimesh.Trimesh) -> bool:
    return bool(m.is_watertight and m.body_count == 1)


def coacd_parts(m: trimesh.Trimesh) -> list[np.ndarray] | None:
    """CoACD in a child process (None if it crashed), on its own remeshing for a mesh
    that is not one watertight body."""
    raw = run_coacd(np.asarray(m.vertices), np.asarray(m.faces), MAX_PARTS, not _one_body(m))
    if raw is None:
        return None
    return [np.asarray(convex_part(v).vertices) for v in raw if len(v) >= 4]


def body_parts(m: trimesh.Trimesh) -> list[np.ndarray] | None:
    """The mesh's convex bodies merged to at most MAX_PARTS, or None if one is not convex."""
    bodies = convex_bodies(np.asarray(m.vertices), np.asarray(m.faces))
    if bodies is None:
        return None
    return [np.asarray(convex_part(v).vertices) for v in merge_parts(bodies, MAX_PARTS)]


def solid_volume(m: trimesh.Trimesh) -> float | None:
    """The solid's true volume: one watertight body's, a union of convex bodies' (grid),
    else None."""
    if _one_body(m):
        return float(m.volume)
    bodies = convex_bodies(np.asarray(m.vertices), np.asarray(m.faces))
    return union_volume(bodies, resolution=96) if bodies is not None else None


def _obj_objects(path: str) -> list[np.ndarray]:
    """The vertices of each ``o`` object of an OBJ file (V-HACD writes a hull per object)."""
    parts: list[list[list[float]]] = []
    with open(path) as f:
        for line in f:
            if line.startswith("o ") or not parts and line.startswith("v "):
                parts.append([])
            if line.startswith("v "):
                parts[-1].append([float(x) for x in line.split()[1:4]])
    return [np.asarray(v) for v in parts if v]


def vhacd_crashes_on_shipped_files(paths: list[tuple[str, Path]]) -> list[str]:
    """The meshes on whose files, as pybullet_data ships them, ``p.vhacd`` crashes."""
    crashed = []
    with tempfile.TemporaryDirectory() as d:
        for name, path in paths:
            dst, log = os.path.join(d, "out.obj"), os.path.join(d, "log.txt")
            r = subprocess.run(
                [sys.executable, "-c", _VHACD_CHILD, os.fspath(path), dst, log],
                capture_output=True,
                timeout=600,
            )
            if r.returncode != 0:
                crashed.append(name)
    return crashed


def vhacd_parts(m: trimesh.Trimesh) -> list[np.ndarray] | None:
    """V-HACD's parts, or None if it crashed or wrote nothing."""
    with tempfile.TemporaryDirectory() as d:
        src, dst, log = (os.path.join(d, n) for n in ("in.obj", "out.obj", "log.txt"))
        m.export(src)
        r = subprocess.run(
            [sys.executable, "-c", _VHACD_CHILD, src, dst, log],
            capture_output=True,
            timeout=600,
        )
        if r.returncode != 0 or not os.path.isfile(dst):
            return None
        return [np.asarray(convex_part(v).vertices) for v in _obj_objects(dst) if len(v) >= 4]


def measure(name: str, fn, meshes) -> dict:
    rows = []
    crashes = 0
    for key, m in meshes:
        t0 = time.perf_counter()
        a = fn(m)
        dt = time.perf_counter() - t0
        b = fn(m)
        if a is None or b is None or not a:
            crashes += 1
            print(f"  {name:7s} {key:18s} crashed or does not apply", flush=True)
            continue
        hull_v = float(trimesh.convex.convex_hull(np.concatenate(a)).volume)
        vol = union_volume(a, resolution=96)
        mesh_v = solid_volume(m)
        row = {
            "mesh": key,
            "seconds": dt,
            "parts": len(a),
            "union_over_mesh": vol / mesh_v if mesh_v else None,
            "union_over_hull": vol / hull_v,
            "mesh_over_hull": mesh_v / float(m.convex_hull.volume) if mesh_v else None,
            "identical": _digest(a) == _digest(b),
        }
        rows.append(row)
        u = row["union_over_mesh"]
        print(
            f"  {name:7s} {key:18s} {dt:6.2f} s  {len(a):2d} parts  union/mesh "
            f"{'  n/a' if u is None else f'{u:5.2f}'}  union/hull {row['union_over_hull']:4.2f}"
            f"  identical {row['identical']}",
            flush=True,
        )
    return {"method": name, "rows": rows, "crashed": crashes}


def summary(res: dict, n: int) -> str:
    rows = res["rows"]
    if not rows:
        return f"{res['method']:7s} crashed on (or does not apply to) all {n} meshes"
    um = [r["union_over_mesh"] for r in rows if r["union_over_mesh"] is not None]
    return (
        f"{res['method']:7s} {statistics.mean(r['seconds'] for r in rows):6.2f} s/mesh  "
        f"parts median {statistics.median(r['parts'] for r in rows):4.1f} "
        f"(max {max(r['parts'] for r in rows)})  union/mesh median "
        f"{statistics.median(um) if um else float('nan'):4.2f} "
        f"[{min(um) if um else float('nan'):4.2f}, {max(um) if um else float('nan'):4.2f}]  "
        f"union/hull median {statistics.median(r['union_over_hull'] for r in rows):4.2f}  "
        f"identical {sum(r['identical'] for r in rows)}/{len(rows)}  "
        f"crashed/n.a. {res['crashed']}/{n}"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--urdfs", type=int, default=8, help="random_urdfs meshes in the sample")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random_urdfs sample")
    ap.add_argument(
        "--methods", default="vhacd,bodies,coacd", help="comma-separated: vhacd, bodies, coacd"
    )
    ap.add_argument("--json", type=Path, help="also write the rows here")
    args = ap.parse_args(argv)
    meshes = sample_meshes(args.urdfs, args.seed)
    vols = [(solid_volume(m), float(m.convex_hull.volume)) for _, m in meshes]
    ratios = [v / h for v, h in vols if v]
    print(
        f"{len(meshes)} meshes; solid/hull volume where known ({len(ratios)}): median "
        f"{statistics.median(ratios):.2f}, {sum(r <= 0.85 for r in ratios)}/{len(ratios)} "
        "at most 0.85",
        flush=True,
    )
    methods = {"coacd": coacd_parts, "vhacd": vhacd_parts, "bodies": body_parts}
    if "vhacd" in args.methods.split(","):
        paths = sample_paths(args.urdfs, args.seed)
        crashed = vhacd_crashes_on_shipped_files(paths)
        print(
            f"p.vhacd crashed on {len(crashed)} of {len(paths)} files as shipped "
            f"({', '.join(crashed) or 'none'}); below it is given each mesh re-exported by trimesh",
            flush=True,
        )
    results = []
    for name in args.methods.split(","):
        print(f"{name}:", flush=True)
        results.append(measure(name, methods[name], meshes))
    print()
    for res in results:
        print(summary(res, len(meshes)))
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
