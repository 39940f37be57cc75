"""The concave object set in the simulated bin: real pybullet, real rendering, real grasps.

A cup turned over a small box hides it from the camera while its amodal mask stays the
box's own outline; a ring keeps its hole in its amodal mask; a grasp planned on a mug's
handle touches the decomposed solid and lifts the mug in the physics; heaps of the concave
set are drawn, simulated and searched like the convex set's.
"""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
import trimesh

from backends.pybullet import PybulletBackend
from backends.pybullet.camera import amodal_mask
from backends.pybullet.decomposition import inside_parts
from backends.pybullet.objects import (
    CONCAVE_THRESHOLD,
    DEFAULT_OBJECT_SET,
    UNSTAMPED_OBJECT_SET,
    ConcaveObjectSet,
    ObjectSet,
    default_object_set,
    object_set,
)
from primitives.geometry import RayMesh, quat_to_matrix
from primitives.grasp_parallel_jaw import (
    ParallelJawGraspSet,
    jaw_contacts,
    plan_parallel_jaw,
    sample_parallel_jaw_grasps,
)

FLIP_X = (1.0, 0.0, 0.0, 0.0)  # 180 degrees about x: upside down
QUARTER_X = (0.7071067811865476, 0.0, 0.0, 0.7071067811865476)


@pytest.fixture(scope="module")
def objects(tmp_path_factory) -> ConcaveObjectSet:
    """A small concave set (no random_urdfs; a few models of each family), cached in tmp."""
    return ConcaveObjectSet(
        n_random_urdfs=0,
        per_family=4,
        convex_per_family=8,
        cache_dir=tmp_path_factory.mktemp("objects"),
    )


@pytest.fixture(scope="module")
def bin_backend(objects):
    b = PybulletBackend(object_set=objects)
    yield b
    b.close()


def _resting_height(model, quat) -> float:
    """Height of the centre of mass above the floor for the solid's lowest point to touch."""
    R = quat_to_matrix(quat)
    return -float((np.asarray(model.mesh.vertices) @ R.T)[:, 2].min())


def test_the_concave_set_is_the_default_and_the_convex_one_is_there_by_name():
    assert object_set() is default_object_set() is ConcaveObjectSet.default()
    assert object_set().name == DEFAULT_OBJECT_SET == "concave"
    assert object_set("convex") is ObjectSet.default() and ObjectSet.default().name == "convex"
    assert UNSTAMPED_OBJECT_SET == "convex"  # a heap file or record that names no set
    with pytest.raises(ValueError, match=r"unknown object set 'concav'.*did you mean 'concave'"):
        object_set("concav")


def test_a_cup_over_a_small_box_hides_it_and_its_amodal_mask_is_its_outline(objects, bin_backend):
    b = bin_backend
    z0 = b.bin.floor_z
    box, cup = objects.model("procedural/box_006"), objects.model("concave/cup_000")
    assert np.all(box.extents[:2] < 0.045) and box.extents[2] < 0.03  # fits under the cup
    poses = np.array(
        [
            [0.0, 0.0, z0 + _resting_height(box, (0, 0, 0, 1)) + 5e-4, 0, 0, 0, 1],
            [0.0, 0.0, z0 + _resting_height(cup, FLIP_X) + 1e-3, *FLIP_X],
        ]
    )
    heap = b.make_heap(["procedural/box_006", "concave/cup_000"], poses)
    # the box is entirely hidden (the most occluded object: the target); the cup entirely seen
    assert heap.visible_fraction == (0.0, 1.0)
    assert heap.target == 0
    obs = b.observe()
    gt = {o.id: o for o in obs.ground_truth.objects}
    assert not gt[0].modal.any()
    uv, _ = b.camera.project(heap.poses[:1, :3])
    u, v = np.round(uv[0]).astype(int)
    cam_z = b.camera.T_world_camera[2, 3]
    box_top = heap.poses[0, 2] + box.extents[2] / 2
    assert obs.depth[v, u] < cam_z - box_top - 0.003  # the camera sees the cup's bottom there
    # the hidden box's amodal mask is what the camera sees of it once the cup is gone
    hidden = gt[0].silhouette()
    alone = PybulletBackend(object_set=objects)
    try:
        alone.make_heap(["procedural/box_006"], heap.poses[:1], settle=False)
        seen = alone.observe().ground_truth.objects[0].modal
    finally:
        alone.close()
    assert seen.sum() > 300
    assert np.array_equal(hidden, seen)


def test_a_rings_amodal_mask_keeps_its_hole(objects, bin_backend):
    b = bin_backend
    ring = objects.model("concave/ring_000")
    assert len(ring.parts) >= 10
    # the ring's axis (its largest principal moment) is the object's z: lying flat as is
    pose = [0.0, 0.0, b.bin.floor_z + _resting_height(ring, (0, 0, 0, 1)) + 1e-3, 0, 0, 0, 1]
    heap = b.make_heap(["concave/ring_000"], np.array([pose]))
    assert heap.visible_fraction == (1.0,)  # amodal == modal: the hole is not in the mask
    w = b.world
    frame_modal = b.observe().ground_truth.objects[0].modal
    amodal = amodal_mask(b.camera, w.parts_world(0), frame_modal)
    centre = w.pose(0)[0]
    uv, _ = b.camera.project(centre[None])
    u, v = np.round(uv[0]).astype(int)
    assert not amodal[v, u] and not frame_modal[v, u]
    # the convex hull's silhouette would fill the hole
    hull = amodal_mask(b.camera, w.vertices_world(0), frame_modal)
    assert hull[v, u] and hull.sum() > amodal.sum() * 1.2


def test_the_observations_amodal_mask_of_a_ring_keeps_its_hole(objects, bin_backend):
    b = bin_backend
    ring = objects.model("concave/ring_000")
    pose = [0.0, 0.0, b.bin.floor_z + _resting_height(ring, (0, 0, 0, 1)) + 1e-3, 0, 0, 0, 1]
    b.make_heap(["concave/ring_000"], np.array([pose]))
    o = b.observe().ground_truth.objects[0]
    uv, _ = b.camera.project(b.world.pose(0)[0][None])
    u, v = np.round(uv[0]).astype(int)
    assert not o.silhouette()[v, u]
    assert np.array_equal(o.silhouette(), o.modal)


def test_a_grasp_planned_on_a_mugs_handle_touches_the_decomposed_solid_and_lifts_it(
    objects, bin_backend
):
    key = "concave/mug_001"
    mug = objects.model(key)
    handle = mug.parts[-3:]  # a mug's last three parts are its handle's bars
    grasps = sample_parallel_jaw_grasps(mug.mesh, n_samples=300, seed=0)
    on = inside_parts(grasps.contacts[:, 0], handle, 1e-6) & inside_parts(
        grasps.contacts[:, 1], handle, 1e-6
    )
    assert on.sum() >= 3
    idx = np.flatnonzero(on)
    fields = ("centers", "axes", "widths", "contacts", "normals", "qualities")
    sub = ParallelJawGraspSet(*(getattr(grasps, f)[idx] for f in fields))
    # the contacts lie on the solid's surface: inside it, and outside 1 mm further out
    for k in (0, 1):
        assert inside_parts(sub.contacts[:, k], mug.parts, 1e-6).all()
        assert not inside_parts(sub.contacts[:, k] + 1e-3 * sub.normals[:, k], mug.parts).any()
    # on the convex hull (today's convex models) most of the same lines meet other surface,
    # where the hull fills the handle's hole
    hull = trimesh.convex.convex_hull(np.asarray(mug.mesh.vertices))
    contacts, _, hit = jaw_contacts(RayMesh(hull.vertices, hull.faces), sub.centers, sub.axes)
    hull_width = np.linalg.norm(contacts[:, 1] - contacts[:, 0], axis=1)
    assert hit.all() and (hull_width > sub.widths + 2e-3).sum() >= len(sub) / 2
    # in the bin, standing on its side, the planner picks a handle grasp that the physics
    # finds where the planner did (a ray along the jaw line meets the body at the contact)
    b = bin_backend
    pose = [0.0, 0.0, b.bin.floor_z + _resting_height(mug, QUARTER_X) + 1e-3, *QUARTER_X]
    b.make_heap([key], np.array([pose]))
    obs = b.observe()
    o = obs.ground_truth.objects[0]
    from bt_search.run.planning import GraspPlanner

    g, why = plan_parallel_jaw(sub, o.pose, GraspPlanner().heightmap(obs), 0)
    assert g is not None, why
    T = o.pose
    k = int(np.argmin(np.linalg.norm((sub.centers @ T[:3, :3].T + T[:3, 3]) - g.center, axis=1)))
    c0 = sub.contacts[k, 0] @ T[:3, :3].T + T[:3, 3]
    axis = np.asarray(g.axis)
    hit = p.rayTest(
        (c0 - 0.03 * axis).tolist(), (c0 + 0.001 * axis).tolist(), physicsClientId=b.world.client
    )[0]
    assert hit[0] == b.world.bodies[0]
    # (within Bullet's 1 mm collision margin, which every convex shape of the bin carries)
    assert np.linalg.norm(np.asarray(hit[3]) - c0) < 1.5e-3
    b.start(g)
    result = b.poll()
    assert result.outcome == "lifted", result.message


def test_concave_heaps_are_drawn_simulated_and_searched(objects, bin_backend, grasp_cache):
    from conftest import TREES

    from bt_search.language.loader import load_tree
    from bt_search.run.episode import run_episode
    from bt_search.run.planning import GraspPlanner

    b = bin_backend
    heap = b.generate_heap(10, seed=3)
    again = b.generate_heap(10, seed=3)
    assert heap == again  # bit for bit
    assert all(k in objects for k in heap.models)
    assert sum(bool(objects.model(k).parts) for k in heap.models) >= 3
    assert min(heap.visible_fraction) < 0.9  # the objects pile up
    for oid in range(len(heap.models)):
        assert b.bin.contains(heap.poses[oid, :3])
    tree = load_tree(TREES / "largest_first_push.yaml")
    r = run_episode(tree, b, heap, seed=3, planner=GraspPlanner(cache_dir=grasp_cache))
    assert r.n_actions >= 1
    assert r.success or r.failure_mode is not None
    assert {s.outcome for s in r.steps} <= {"lifted", "moved", "nothing", "collision"}
    lifted = [heap.models[s.object] for s in r.steps if s.outcome == "lifted"]
    assert any(objects.model(k).parts for k in lifted)  # concave objects were grasped out


def test_real_random_urdfs_meshes_keep_their_concavity_and_rest_in_the_bin(tmp_path):
    objects = ConcaveObjectSet(
        n_random_urdfs=174, per_family=0, convex_per_family=0, cache_dir=tmp_path
    )
    key = "concave/random_urdfs/173"
    m = objects.model(key)
    assert 2 <= len(m.parts) <= 12 and all(len(v) <= 64 for v in m.parts)
    assert m.volume <= CONCAVE_THRESHOLD * m.hull_volume
    assert m.extents.min() >= 0.015 and m.extents.max() <= 0.12
    b = PybulletBackend(object_set=objects)
    try:
        heap = b.make_heap([key], np.array([[0.0, 0.0, b.bin.floor_z + 0.08, 0, 0, 0, 1]]))
        assert b.bin.contains(heap.poses[0, :3])
        lowest = (np.asarray(m.mesh.vertices) @ quat_to_matrix(heap.poses[0, 3:]).T)[:, 2].min()
        assert abs(heap.poses[0, 2] + lowest - b.bin.floor_z) < 0.003  # resting on the floor
    finally:
        b.close()


def test_a_concave_episode_is_bit_identical_from_the_same_seed(objects, grasp_cache):
    """Two backends, one heap and seed: the same actions (every float), outcomes and
    resting poses; the compound shapes, their parts files and the lazily placed parts
    keep nothing from one episode to the next."""
    from conftest import TREES

    from bt_search.language.loader import load_tree
    from bt_search.run.episode import run_episode
    from bt_search.run.planning import GraspPlanner

    tree = load_tree(TREES / "largest_first_push.yaml")
    runs = []
    for _ in range(2):
        b = PybulletBackend(object_set=objects)
        try:
            heap = b.generate_heap(10, seed=3)
            r = run_episode(tree, b, heap, seed=5, planner=GraspPlanner(cache_dir=grasp_cache))
            w = b.world
            poses = np.array([np.r_[w.pose(o)[0], w.pose(o)[1]] for o in sorted(w.bodies)])
            steps = [(repr(s.action), s.to_json()) for s in r.steps]
            runs.append((heap, r.success, steps, poses))
        finally:
            b.close()
    (h1, ok1, s1, p1), (h2, ok2, s2, p2) = runs
    assert sum(bool(objects.model(k).parts) for k in h1.models) >= 3
    assert len(s1) >= 2
    assert h1 == h2 and ok1 == ok2 and s1 == s2
    assert p1.shape == p2.shape and np.array_equal(p1.view(np.uint64), p2.view(np.uint64))
