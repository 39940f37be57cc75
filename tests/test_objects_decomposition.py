"""Convex decomposition: deterministic, capped, faithful to the solid, and cached by content."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from backends.pybullet import decomposition as dec
from backends.pybullet.objects import random_urdfs_dir

ROOT = Path(__file__).resolve().parent.parent


def _tube() -> trimesh.Trimesh:
    """A watertight single-body concave mesh (a short tube): CoACD's case."""
    return trimesh.creation.annulus(r_min=0.02, r_max=0.03, height=0.03, sections=10)


def _urdf_mesh(i: int) -> trimesh.Trimesh:
    d = random_urdfs_dir()
    if d is None:  # pragma: no cover - pybullet_data ships with pybullet
        pytest.skip("pybullet_data's random_urdfs are not installed")
    return trimesh.load(str(d / f"{i:03d}" / f"{i:03d}.obj"), force="mesh", process=True)


def _same(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> bool:
    return len(a) == len(b) and all(
        x.shape == y.shape and x.tobytes() == y.tobytes() for x, y in zip(a, b, strict=True)
    )


def test_coacd_parts_are_deterministic_capped_and_keep_the_concavity():
    m = _tube()
    assert dec.convex_bodies(m.vertices, m.faces) is None  # one concave body: CoACD decides
    a = dec.decompose(m.vertices, m.faces)
    b = dec.decompose(m.vertices, m.faces)
    assert _same(a, b)
    assert 2 <= len(a) <= dec.MAX_PARTS
    assert all(len(v) <= dec.MAX_PART_VERTICES for v in a)
    vol = dec.union_volume(a)
    assert abs(vol / m.volume - 1.0) < 0.15
    assert vol < 0.85 * m.convex_hull.volume  # the tube's hole is not filled
    assert not dec.inside_parts(np.zeros((1, 3)), a)[0]  # nor its axis


_TUBE_DIGEST = """
import sys, zlib
sys.path.insert(0, sys.argv[1])
import primitives  # noqa: F401
import numpy as np, trimesh
from backends.pybullet import decomposition as dec
m = trimesh.creation.annulus(r_min=0.02, r_max=0.03, height=0.03, sections=10)
parts = dec.decompose(m.vertices, m.faces)
print(len(parts), zlib.crc32(b"".join(np.ascontiguousarray(v).tobytes() for v in parts)))
"""


def test_coacd_parts_are_the_same_at_any_thread_count():
    """CoACD runs OpenMP threads (the pin asks for one, but only where OMP_NUM_THREADS is
    unset): a user's thread count must not change a model's parts."""
    out = {}
    for n in ("1", "4"):
        env = {**os.environ, "OMP_NUM_THREADS": n}
        r = subprocess.run(
            [sys.executable, "-c", _TUBE_DIGEST, str(ROOT)],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 0, r.stderr[-2000:]
        out[n] = r.stdout.split()
    m = _tube()
    here = dec.decompose(m.vertices, m.faces)
    assert int(out["1"][0]) == len(here) >= 2
    assert out["1"] == out["4"]


def test_a_union_of_convex_bodies_is_decomposed_into_those_bodies():
    m = _urdf_mesh(173)
    bodies = m.split(only_watertight=False)
    parts = dec.decompose(m.vertices, m.faces)
    assert len(parts) == len(bodies) <= dec.MAX_PARTS
    # every vertex of the mesh is on (inside, to rounding) one of the parts
    assert dec.inside_parts(m.vertices, parts, tol=1e-9 * np.ptp(m.vertices)).all()
    # more bodies than allowed are merged, still covering the whole mesh
    merged = dec.merge_parts([np.asarray(b.convex_hull.vertices) for b in bodies], 3)
    assert len(merged) == 3
    assert dec.inside_parts(m.vertices, merged, tol=1e-9 * np.ptp(m.vertices)).all()


def test_decompositions_are_cached_by_content_and_a_bad_cache_file_is_recomputed(tmp_path):
    m = _urdf_mesh(173)
    first = dec.decompose(m.vertices, m.faces, cache_dir=tmp_path)
    path = dec.cache_path(tmp_path, m.vertices, m.faces)
    assert path.is_file() and path.parent.parent == Path(tmp_path) / "decompositions"
    assert _same(dec.decompose(m.vertices, m.faces), first)
    # what is read is the file: a planted decomposition comes back as it is
    planted = tuple(2.0 * v for v in first)
    np.savez(
        path,
        format_version=np.int64(dec.FORMAT_VERSION),
        sizes=np.array([len(v) for v in planted]),
        vertices=np.concatenate(planted),
    )
    assert _same(dec.decompose(m.vertices, m.faces, cache_dir=tmp_path), planted)
    # a corrupt file is decomposed again and replaced
    path.write_bytes(b"not an npz")
    assert _same(dec.decompose(m.vertices, m.faces, cache_dir=tmp_path), first)
    with np.load(path) as z:
        assert int(z["sizes"].sum()) == sum(len(v) for v in first)
    # another mesh, or other settings, is another file
    moved = m.vertices + [0.001, 0.0, 0.0]
    assert dec.cache_path(tmp_path, moved, m.faces) != path
    assert dec.cache_path(tmp_path, m.vertices, m.faces, max_parts=4) != path


def test_the_solid_mesh_drops_the_faces_two_parts_press_together():
    left = trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]]).vertices
    right = trimesh.creation.box(bounds=[[1, 0, 0], [2, 1, 1]]).vertices
    v, f = dec.solid_mesh([left, right])
    centres = v[f].mean(axis=1)
    assert len(f) == 20  # 2 x 12 triangles less the two of each touching face
    assert not np.any(np.isclose(centres[:, 0], 1.0))
    vol, com, _ = dec.disjoint_mass_properties([left, right])
    assert vol == pytest.approx(2.0) and com == pytest.approx([1.0, 0.5, 0.5])
