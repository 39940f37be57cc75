"""Geometry ground floor: transforms, projection, ray casting and heightmaps."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from primitives.geometry import (
    RayMesh,
    deproject_depth,
    greedy_dedupe,
    invert_transform,
    matrix_to_pose,
    pose_matrix,
    project_points,
    quat_to_matrix,
    transform_points,
    transform_vectors,
)
from primitives.heightmap import Heightmap, heightmap_from_depth

W, H, FOCAL = 320, 240, 300.0
K = np.array([[FOCAL, 0.0, (W - 1) / 2], [0.0, FOCAL, (H - 1) / 2], [0.0, 0.0, 1.0]])


def overhead_camera(height: float = 0.7) -> np.ndarray:
    """Camera looking straight down: optical axis = world -z, image x = world +x."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [0.0, 0.0, height]
    return T


def render_depth(scene: trimesh.Trimesh, T_world_camera: np.ndarray) -> np.ndarray:
    """Depth image (H,W) of a mesh scene by ray casting (0 where nothing is hit)."""
    rm = RayMesh(scene.vertices, scene.faces)
    v, u = np.mgrid[0:H, 0:W]
    d_cam = np.stack(
        [(u - K[0, 2]) / FOCAL, (v - K[1, 2]) / FOCAL, np.ones((H, W))], axis=-1
    ).reshape(-1, 3)
    d_world = d_cam @ T_world_camera[:3, :3].T  # camera-frame z = 1, so t is the depth
    origins = np.broadcast_to(T_world_camera[:3, 3], d_world.shape)
    t, _ = rm.first_hit(origins, d_world)
    return np.where(np.isfinite(t), t, 0.0).reshape(H, W).astype(np.float32)


def box_on_floor(extents=(0.06, 0.04, 0.05), xy=(0.05, 0.02)) -> trimesh.Trimesh:
    floor = trimesh.Trimesh(
        [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], [[0, 1, 2], [0, 2, 3]], process=False
    )
    box = trimesh.creation.box(extents=extents)
    box.apply_translation([xy[0], xy[1], extents[2] / 2])
    return trimesh.util.concatenate([floor, box])


def random_quats(n: int, seed: int = 0) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quaternion_and_pose_round_trip() -> None:
    for q in random_quats(50):
        R = quat_to_matrix(q)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        T = pose_matrix([0.1, -0.2, 0.3], q)
        p, q2 = matrix_to_pose(T)
        np.testing.assert_allclose(p, [0.1, -0.2, 0.3])
        np.testing.assert_allclose(quat_to_matrix(q2), R, atol=1e-12)
        assert abs(abs(float(np.dot(q, q2))) - 1.0) < 1e-9  # same rotation (q ~ -q)
    # quarter turn about z maps x to y
    T = pose_matrix([1, 2, 3], [0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    np.testing.assert_allclose(
        transform_points(T, np.array([[1.0, 0, 0]])), [[1, 3, 3]], atol=1e-12
    )
    np.testing.assert_allclose(transform_vectors(T, np.array([1.0, 0, 0])), [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(invert_transform(T) @ T, np.eye(4), atol=1e-12)


def test_projection_deprojection_round_trip() -> None:
    rng = np.random.default_rng(1)
    T = pose_matrix([0.05, -0.02, 0.6], random_quats(1, 3)[0])
    depth = rng.uniform(0.3, 0.9, size=(H, W)).astype(np.float32)
    depth[10, 20] = 0.0
    depth[30, 40] = np.nan
    P = deproject_depth(depth, K, T)
    assert P.shape == (H, W, 3)
    assert np.isnan(P[10, 20]).all() and np.isnan(P[30, 40]).all()
    ok = np.isfinite(P).all(axis=2)
    assert ok.sum() == H * W - 2
    uv, z = project_points(K, T, P[ok])
    v, u = np.nonzero(ok)
    np.testing.assert_allclose(uv[:, 0], u, atol=1e-6)
    np.testing.assert_allclose(uv[:, 1], v, atol=1e-6)
    np.testing.assert_allclose(z, depth[ok], rtol=1e-6)


def test_projection_convention_overhead_camera() -> None:
    T = overhead_camera(0.7)
    uv, z = project_points(K, T, np.array([[0.0, 0.0, 0.0], [0.07, 0.0, 0.0], [0.0, 0.07, 0.2]]))
    np.testing.assert_allclose(z, [0.7, 0.7, 0.5])
    np.testing.assert_allclose(uv[0], [K[0, 2], K[1, 2]])
    assert uv[1, 0] > K[0, 2]  # world +x is image right
    assert uv[2, 1] < K[1, 2]  # world +y is image up (v decreases)


def test_ray_mesh_matches_analytic_sphere() -> None:
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    rm = RayMesh(sphere.vertices, sphere.faces)
    assert (np.einsum("ij,ij->i", rm.normals, sphere.triangles_center) > 0).all()
    rng = np.random.default_rng(0)
    O = rng.normal(size=(400, 3))
    O = 0.2 * O / np.linalg.norm(O, axis=1, keepdims=True)
    D = -O / 0.2 + rng.normal(scale=0.2, size=O.shape)
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    t, f = rm.first_hit(O, D)
    # analytic: |o + t d| = r  ->  t = -b - sqrt(b^2 - c)
    b = np.einsum("ij,ij->i", O, D)
    disc = b * b - ((O * O).sum(1) - 0.05**2)
    hit, miss = disc > 1e-5, disc < -1e-5  # clear of the silhouette (faceting)
    assert hit.sum() > 100 and miss.sum() > 50
    assert (f[hit] >= 0).all() and (f[miss] == -1).all() and np.isinf(t[miss]).all()
    # hit points lie on the faceted sphere, on the near side
    r = np.linalg.norm(O[hit] + t[hit, None] * D[hit], axis=1)
    assert (r <= 0.05 + 1e-9).all() and (r >= 0.0499).all()
    assert (t[hit] <= -b[hit] + 1e-9).all()
    # lines through the centre meet the sphere at two opposite points
    t0, _, t1, _ = rm.line_extremes(np.zeros((5, 3)), D[:5])
    np.testing.assert_allclose(t0, -t1, atol=2e-4)
    # rays pointing away miss
    t, f = rm.first_hit(O[:5], -D[:5])
    assert np.isinf(t).all() and (f == -1).all()


def test_greedy_dedupe() -> None:
    P = np.array([[0, 0, 0], [0.001, 0, 0], [0.01, 0, 0], [0, 0, 0]], dtype=float)
    Dn = np.array([[1, 0, 0], [-1, 0, 0], [1, 0, 0], [0, 0, 1]], dtype=float)
    assert greedy_dedupe(P, Dn, 0.003, math.radians(10), symmetric=True).tolist() == [0, 2, 3]
    assert greedy_dedupe(P, Dn, 0.003, math.radians(10), symmetric=False).tolist() == [0, 1, 2, 3]


def test_heightmap_grid_conventions() -> None:
    hm = Heightmap.flat((-0.1, 0.1, -0.05, 0.05), resolution=0.01, z=0.0)
    assert hm.shape == (10, 20)  # rows along y, columns along x
    np.testing.assert_allclose(hm.xy_of(np.array([[0, 0]])), [[-0.095, -0.045]])
    np.testing.assert_array_equal(
        hm.cell_of(np.array([[-0.095, -0.045], [0.0951, 0.0]])), [[0, 0], [5, 19]]
    )
    np.testing.assert_array_equal(hm.cell_of(np.array([[5.0, -5.0]])), [[0, 19]])  # clipped
    assert hm.in_bounds(np.array([[0.0, 0.0], [0.2, 0.0]])).tolist() == [True, False]
    hm2 = hm.with_box((0.05, 0.0), (0.02, 0.01), 0.1)
    h = hm2.sample(np.array([[0.05, 0.0], [0.0, 0.0], [0.3, 0.0]]))
    assert h[0] == pytest.approx(0.1) and h[1] == 0.0 and np.isinf(h[2])
    assert hm2.max_in_box((0.02, 0.0), (0.02, 0.005)) == pytest.approx(0.1)
    assert hm2.max_in_box((-0.05, 0.0), (0.02, 0.005)) == 0.0
    assert np.isinf(hm2.max_in_box((0.095, 0.0), (0.02, 0.005)))  # pokes out of the map


def test_heightmap_from_depth_box_on_floor() -> None:
    T = overhead_camera(0.7)
    depth = render_depth(box_on_floor(), T)
    hm = heightmap_from_depth(depth, K, T, (-0.2, 0.2, -0.15, 0.15), resolution=0.003)
    assert hm.shape == (100, 133)
    assert np.isfinite(hm.heights).all() and hm.heights.dtype == np.float32
    # the box top (x in [0.02, 0.08], y in [0, 0.04]) at 5 cm, the floor at 0
    inner = hm.sample(np.array([[0.05, 0.02], [0.025, 0.005], [0.075, 0.035]]))
    np.testing.assert_allclose(inner, 0.05, atol=1e-4)
    floor = hm.sample(np.array([[-0.1, -0.1], [0.15, 0.1], [0.0, 0.0], [0.05, -0.01]]))
    np.testing.assert_allclose(floor, 0.0, atol=1e-4)
    raised = (hm.heights > 0.025).sum() * hm.resolution**2
    assert 0.06 * 0.04 <= raised <= 0.069 * 0.049  # at most one cell of margin around the box
    assert hm.heights.min() >= 0.0
    # nothing lower than floor_z, and an invalid image area is filled from its neighbours
    depth[100:110, 100:110] = 0.0
    hm2 = heightmap_from_depth(depth, K, T, (-0.2, 0.2, -0.15, 0.15), floor_z=0.0)
    assert np.isfinite(hm2.heights).all() and hm2.heights.min() >= 0.0
