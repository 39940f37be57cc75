"""Grasp quality on simple shapes: force closure, robust quality, suction seal and wrench
resistance, collision-aware planning against heightmaps, and the grasp database cache."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from primitives.geometry import RayMesh, pose_matrix
from primitives.grasp_database import GraspDatabase
from primitives.grasp_parallel_jaw import (
    ParallelJawGraspSet,
    ParallelJawSpec,
    parallel_jaw_quality,
    plan_parallel_jaw,
    sample_parallel_jaw_grasps,
)
from primitives.grasp_suction import (
    SuctionGraspSet,
    SuctionSpec,
    plan_suction,
    sample_suction_grasps,
    seal_ok,
    suction_quality,
    suction_seal,
)
from primitives.heightmap import Heightmap
from primitives.types import Mesh
from primitives.wrench import (
    antipodal_force_closure,
    antipodal_force_closure_batch,
    parallel_jaw_resists_gravity,
    suction_resists_gravity,
)

G = 9.81
BOX = (0.03, 0.03, 0.08)


def as_mesh(key: str, tm: trimesh.Trimesh) -> Mesh:
    tm = tm.copy()
    tm.apply_translation(-tm.center_mass)
    return Mesh(key, np.asarray(tm.vertices, dtype=float), np.asarray(tm.faces, dtype=np.int64))


@pytest.fixture(scope="module")
def box() -> Mesh:
    return as_mesh("box_3x3x8", trimesh.creation.box(extents=BOX))


@pytest.fixture(scope="module")
def box_grasps(box: Mesh) -> ParallelJawGraspSet:
    return sample_parallel_jaw_grasps(box, seed=0)


@pytest.fixture(scope="module")
def box_suction(box: Mesh) -> SuctionGraspSet:
    return sample_suction_grasps(box, seed=0)


def lying_box_pose() -> np.ndarray:
    """The 3x3x8 box lying on the floor (z = 0) with its long axis along world x."""
    s = math.sin(math.pi / 4)
    return pose_matrix([0.0, 0.0, 0.015], [0.0, s, 0.0, s])


def bin_floor() -> Heightmap:
    return Heightmap.flat((-0.2, 0.2, -0.15, 0.15), resolution=0.003, z=0.0)


def with_lying_box(hm: Heightmap) -> Heightmap:
    return hm.with_box((0.0, 0.0), (0.04, 0.015), 0.03)


# -- force closure and parallel-jaw quality ---------------------------------------------


def test_opposing_faces_are_force_closure_with_high_quality(box: Mesh) -> None:
    p1, n1 = np.array([-0.015, 0, 0]), np.array([-1.0, 0, 0])
    p2, n2 = np.array([0.015, 0, 0]), np.array([1.0, 0, 0])
    assert antipodal_force_closure(p1, n1, p2, n2, mu=0.5)
    assert antipodal_force_closure(p2, n2, p1, n1, mu=0.5)  # order does not matter
    q = parallel_jaw_quality(box, np.zeros((2, 3)), np.array([[1.0, 0, 0], [0, 1.0, 0]]))
    assert (q > 0.8).all()
    # near an edge the line slips off the face under perturbation: low quality
    q_edge = parallel_jaw_quality(box, np.array([[0.0, 0.0148, 0.0]]), np.array([[1.0, 0, 0]]))
    assert q_edge[0] < 0.7 and q_edge[0] < q.min() - 0.25
    # across the 8 cm length it does not fit the 5 cm gripper at all
    assert parallel_jaw_quality(box, np.zeros((1, 3)), np.array([[0, 0, 1.0]]))[0] == 0.0


def test_adjacent_faces_are_not_force_closure() -> None:
    p1, n1 = np.array([0.015, 0, 0.01]), np.array([1.0, 0, 0])
    p2, n2 = np.array([0, 0.015, 0.01]), np.array([0, 1.0, 0])
    assert not antipodal_force_closure(p1, n1, p2, n2, mu=0.5)
    # a pair tilted beyond the friction cone (atan 0.5 = 26.6 deg) is not closure either
    tilt = math.radians(35)
    p2b = np.array([0.015, 0.03 * math.tan(tilt), 0])
    assert not antipodal_force_closure(np.array([-0.015, 0, 0]), -n1, p2b, n1, mu=0.5)
    assert antipodal_force_closure(np.array([-0.015, 0, 0]), -n1, p2b, n1, mu=1.0)
    fc = antipodal_force_closure_batch(
        np.array([[-0.015, 0, 0], [0.015, 0, 0.01]]),
        np.array([[-1.0, 0, 0], [1.0, 0, 0]]),
        np.array([[0.015, 0, 0], [0, 0.015, 0.01]]),
        np.array([[1.0, 0, 0], [0, 1.0, 0]]),
        0.5,
    )
    assert fc.tolist() == [True, False]


def test_best_sampled_grasp_on_box(box: Mesh, box_grasps: ParallelJawGraspSet) -> None:
    g = box_grasps
    assert len(g) > 20
    assert g.qualities[0] > 0.8
    assert (
        (np.diff(g.qualities) <= 0).all() and (g.qualities > 0).all() and (g.qualities <= 1).all()
    )
    assert (g.widths <= ParallelJawSpec().max_width).all()
    np.testing.assert_allclose(np.linalg.norm(g.axes, axis=1), 1.0)
    np.testing.assert_allclose(g.centers, g.contacts.mean(axis=1), atol=1e-9)
    # contacts lie on the box surface, normals point outward along the axis
    half = np.array(BOX) / 2
    on_surface = np.abs(np.abs(g.contacts) - half).min(axis=2) < 1e-6
    assert on_surface.all()
    assert (np.einsum("ij,ij->i", g.normals[:, 1], g.axes) > 0.85).all()
    # the best ones close across the 3 cm faces, squarely
    assert abs(g.widths[0] - 0.03) < 0.004
    again = sample_parallel_jaw_grasps(box, seed=0)
    np.testing.assert_array_equal(again.centers, g.centers)  # deterministic


def test_sampling_curved_shapes() -> None:
    cyl = as_mesh("cyl", trimesh.creation.cylinder(radius=0.015, height=0.06, sections=24))
    g = sample_parallel_jaw_grasps(cyl, seed=1)
    assert len(g) > 10 and g.qualities[0] > 0.8
    sph = as_mesh("sph", trimesh.creation.icosphere(subdivisions=2, radius=0.02))
    assert len(sample_parallel_jaw_grasps(sph, seed=1)) > 10
    # the rim of the 1 cm bellows cup sits 2.7 mm below the contact plane on a 2 cm
    # sphere (within its 5 mm stroke): it seals; on a 1.1 cm sphere (6.5 mm) it does not
    s = sample_suction_grasps(sph, seed=1)
    assert len(s) > 10 and (s.planarity > 0.002).all()
    small = as_mesh("small", trimesh.creation.icosphere(subdivisions=3, radius=0.011))
    assert len(sample_suction_grasps(small, seed=1)) == 0
    big = as_mesh("big_sphere", trimesh.creation.icosphere(subdivisions=3, radius=0.04))
    s = sample_suction_grasps(big, seed=1)
    assert len(s) > 10 and (s.planarity <= SuctionSpec().seal_tolerance).all()
    assert len(sample_parallel_jaw_grasps(big, seed=1)) == 0  # 8 cm wide: never fits


# -- gravity wrench resistance ------------------------------------------------------------


def test_parallel_jaw_gravity_resistance() -> None:
    p1, n1 = np.array([0.0, -0.015, 0.0]), np.array([0.0, -1.0, 0.0])
    p2, n2 = np.array([0.0, 0.015, 0.0]), np.array([0.0, 1.0, 0.0])
    light = np.array([0.0, 0.0, -0.1 * G])
    assert parallel_jaw_resists_gravity(p1, n1, p2, n2, np.zeros(3), light, 0.5, 20.0)
    # the same grasp 10 cm from the COM of a 1 kg bar: gravity twists it out of the jaws
    heavy = np.array([0.0, 0.0, -1.0 * G])
    com = np.array([0.10, 0.0, 0.0])
    assert not parallel_jaw_resists_gravity(p1, n1, p2, n2, com, heavy, 0.5, 20.0)
    assert parallel_jaw_resists_gravity(p1, n1, p2, n2, np.zeros(3), heavy, 0.5, 20.0)
    # a weak grip cannot carry the weight by friction
    assert not parallel_jaw_resists_gravity(
        p1, n1, p2, n2, np.zeros(3), np.array([0, 0, -0.2 * G]), 0.5, 0.5
    )
    # COM offset along the grasp axis is carried by a couple of the two contacts
    assert parallel_jaw_resists_gravity(p1, n1, p2, n2, np.array([0, 0.01, 0]), light, 0.5, 20.0)
    # not force closure -> false whatever the load
    q1, m1 = np.array([0.015, 0, 0]), np.array([1.0, 0, 0])
    assert not parallel_jaw_resists_gravity(q1, m1, p2, n2, np.zeros(3), light * 0, 0.5, 20.0)


def test_suction_gravity_resistance() -> None:
    spec = SuctionSpec()
    top, up = np.array([0.0, 0.0, 0.015]), np.array([0.0, 0.0, 1.0])
    w = lambda m: np.array([0.0, 0.0, -m * G])  # noqa: E731
    assert suction_resists_gravity(top, up, np.zeros(3), w(0.1), spec)
    assert not suction_resists_gravity(top, up, np.zeros(3), w(1.2), spec)  # beyond vacuum
    far = np.array([0.10, 0.0, 0.015])  # 10 cm from the COM of a 0.4 kg bar
    assert not suction_resists_gravity(far, up, np.zeros(3), w(0.4), spec)
    assert suction_resists_gravity(np.array([0.005, 0, 0.015]), up, np.zeros(3), w(0.4), spec)
    # from the side: the weight is carried by rim friction, up to mu * V
    side, out = np.array([0.015, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    assert suction_resists_gravity(side, out, np.zeros(3), w(0.3), spec)
    assert not suction_resists_gravity(side, out, np.zeros(3), w(0.6), spec)


# -- suction seal and quality ---------------------------------------------------------------


def test_seal_ok_on_rim_points() -> None:
    spec = SuctionSpec()
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    rim = np.stack([0.01 * np.cos(ang), 0.01 * np.sin(ang), np.zeros(12)], axis=1)
    n = np.array([0, 0, 1.0])
    assert seal_ok(rim, np.zeros(3), n, spec)
    curved = rim.copy()
    curved[:, 2] = -0.004  # a bowl-shaped surface within the 5 mm stroke seals
    assert seal_ok(curved, np.zeros(3), n, spec)
    deep = rim.copy()
    deep[:, 2] = -0.006  # beyond the stroke
    assert not seal_ok(deep, np.zeros(3), n, spec)
    step = rim.copy()
    step[3, 2] = 0.003  # a 3 mm step under one rim point stretches the rim by 16%
    assert not seal_ok(step, np.zeros(3), n, spec)
    missing = rim.copy()
    missing[5] = np.nan
    assert not seal_ok(missing, np.zeros(3), n, spec)
    assert not seal_ok(np.zeros((0, 3)), np.zeros(3), n, spec)


def test_suction_seals_on_flat_face_not_on_edge(box: Mesh, box_suction: SuctionGraspSet) -> None:
    rm = RayMesh(box.vertices, box.faces)
    s2 = math.sqrt(0.5)
    pts = np.array([[0, 0, 0.04], [0, 0.015, 0.0], [0.015, 0, 0.04], [0.015, 0.0, 0.04]])
    nrm = np.array([[0, 0, 1.0], [0, 1.0, 0], [s2, 0, s2], [0, 0, 1.0]])
    ok, planarity = suction_seal(rm, pts, nrm)
    assert ok.tolist() == [True, True, False, False]
    assert planarity[0] < 1e-6
    # sampled grasps stay a cup radius away from the edges of the faces they sit on
    s = box_suction
    assert len(s) > 10 and (s.planarity <= SuctionSpec().seal_tolerance).all()
    half = np.array(BOX) / 2
    axis = np.abs(s.normals).argmax(axis=1)
    for p, a in zip(s.points, axis, strict=True):
        others = [k for k in range(3) if k != a]
        assert (np.abs(p[others]) <= half[others] - 0.0099).all()


def test_suction_quality_light_centre_vs_heavy_off_centre() -> None:
    top = lambda xs, h: SuctionGraspSet(  # noqa: E731
        np.array([[x, 0.0, h] for x in xs]),
        np.tile([0.0, 0.0, 1.0], (len(xs), 1)),
        np.zeros(len(xs)),
    )
    # light 3x3x8 box standing: suction on its top centre holds robustly
    q_light = suction_quality(top([0.0], 0.04), np.eye(4), mass=0.1)
    assert q_light[0] > 0.9
    # a long heavy bar (25 cm, 0.4 kg) lying flat: fine at the centre, hopeless 10 cm off
    q_bar = suction_quality(top([0.0, 0.10], 0.015), np.eye(4), mass=0.4, seed=3)
    assert q_bar[0] > 0.8
    assert q_bar[1] < 0.2 and q_bar[1] < q_bar[0]
    np.testing.assert_array_equal(
        q_bar, suction_quality(top([0.0, 0.1], 0.015), np.eye(4), 0.4, seed=3)
    )
    # the pose matters: a 0.4 kg box held on its top centre is fine, but turned on its
    # side the same contact must carry the weight by friction and bending: it is not
    q_up = suction_quality(top([0.0], 0.04), np.eye(4), mass=0.4)
    side = pose_matrix([0, 0, 0.1], [math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4)])
    q_side = suction_quality(top([0.0], 0.04), side, mass=0.4)
    assert q_up[0] > 0.9 and q_side[0] < 0.1


# -- planning against the heap --------------------------------------------------------------


def test_plan_parallel_jaw_collisions(box_grasps: ParallelJawGraspSet) -> None:
    T = lying_box_pose()
    alone = with_lying_box(bin_floor())
    g, reason = plan_parallel_jaw(box_grasps, T, alone, object_id=7)
    assert g is not None and reason == ""
    assert g.object_id == 7 and g.quality > 0.8
    assert abs(g.axis[1]) > 0.9  # closes across the 3 cm faces (y)
    spec = ParallelJawSpec()
    opening = min(spec.max_width, 0.03 + spec.clearance)  # object width + clearance
    assert g.width == pytest.approx(opening, abs=0.004)
    assert g.center[2] == pytest.approx(0.015, abs=0.008)
    assert g.approach == pytest.approx((0.0, 0.0, -1.0), abs=0.35)
    # a tall neighbour alongside (where one finger must go) blocks every grasp
    crowded = alone.with_box((0.0, 0.035), (0.1, 0.012), 0.10)
    g2, reason2 = plan_parallel_jaw(box_grasps, T, crowded, object_id=7)
    assert g2 is None and "collide" in reason2 and "fingers" in reason2
    # removed again: graspable
    g3, _ = plan_parallel_jaw(box_grasps, T, alone, object_id=7)
    assert g3 == g
    # a low neighbour is fine; one just beyond the finger's outer face too
    low = alone.with_box((0.0, 0.035), (0.1, 0.012), 0.002)
    assert plan_parallel_jaw(box_grasps, T, low, object_id=7)[0] is not None
    # a lid over the object blocks the palm
    lid = alone.with_box((0.0, 0.0), (0.1, 0.01), 0.07)
    g4, reason4 = plan_parallel_jaw(box_grasps, T, lid, object_id=7)
    assert g4 is None and "palm" in reason4
    # tilt filter and empty sets have readable reasons
    up = pose_matrix([0.0, 0.0, 0.015], [0.0, 0.0, 0.0, 1.0])  # box standing on its end
    g5, _ = plan_parallel_jaw(box_grasps, up, bin_floor().with_box((0, 0), (0.015, 0.015), 0.08), 1)
    assert g5 is not None and abs(g5.axis[2]) < math.sin(math.radians(20)) + 1e-9
    none, why = plan_parallel_jaw(ParallelJawGraspSet.empty(), T, alone, 1)
    assert none is None and "no grasp" in why
    tilted = pose_matrix([0, 0, 0.04], [0.3, 0.3, 0.0, 0.9])  # no axis exactly horizontal
    g6, why6 = plan_parallel_jaw(box_grasps, tilted, alone, 1, max_axis_tilt=0.0)
    assert g6 is None and "tilt" in why6


def test_plan_suction_rejects_covered_point(box_suction: SuctionGraspSet) -> None:
    T = lying_box_pose()
    alone = with_lying_box(bin_floor())
    g, reason = plan_suction(box_suction, T, 0.1, alone, object_id=4)
    assert g is not None and reason == ""
    assert g.point[2] == pytest.approx(0.03, abs=1e-6)  # on the top face
    assert g.approach == pytest.approx((0.0, 0.0, -1.0), abs=1e-6)
    assert g.quality > 0.9 and g.object_id == 4
    # another object lying across the whole box: every approach is blocked
    covered = alone.with_box((0.0, 0.0), (0.06, 0.03), 0.05)
    g2, reason2 = plan_suction(box_suction, T, 0.1, covered, object_id=4)
    assert g2 is None and "blocked" in reason2
    # covering the left half only: the plan moves to the free half, clear by the tool radius
    half = alone.with_box((-0.03, 0.0), (0.03, 0.03), 0.05)
    g3, _ = plan_suction(box_suction, T, 0.1, half, object_id=4)
    assert g3 is not None and g3.point[0] > 0.012
    none, why = plan_suction(SuctionGraspSet.empty(), T, 0.1, alone, 4)
    assert none is None and why


def test_planners_avoid_grasps_that_failed(
    box_grasps: ParallelJawGraspSet, box_suction: SuctionGraspSet
) -> None:
    T = lying_box_pose()
    alone = with_lying_box(bin_floor())
    g, _ = plan_parallel_jaw(box_grasps, T, alone, object_id=7)
    failed = np.array([g.center])
    g2, _ = plan_parallel_jaw(box_grasps, T, alone, object_id=7, exclude=failed)
    assert g2 is not None and np.linalg.norm(np.subtract(g2.center, g.center)) > 0.01
    assert g2.quality <= g.quality
    # excluding everywhere leaves nothing, with a reason that says so
    everywhere = np.array([[x, 0.0, 0.015] for x in np.linspace(-0.05, 0.05, 21)])
    none, why = plan_parallel_jaw(box_grasps, T, alone, 7, exclude=everywhere, exclude_radius=0.03)
    assert none is None and "failed" in why
    s, _ = plan_suction(box_suction, T, 0.1, alone, object_id=4)
    s2, _ = plan_suction(box_suction, T, 0.1, alone, object_id=4, exclude=np.array([s.point]))
    assert s2 is not None and np.linalg.norm(np.subtract(s2.point, s.point)) > 0.01
    none, why = plan_suction(box_suction, T, 0.1, alone, 4, exclude=everywhere, exclude_radius=0.05)
    assert none is None and "failed" in why
    # nothing excluded: the same plan as without the argument
    assert plan_suction(box_suction, T, 0.1, alone, 4, exclude=np.zeros((0, 3)))[0] == s


# -- the grasp database ----------------------------------------------------------------------


def test_grasp_database_disk_cache_round_trip(tmp_path, box: Mesh) -> None:
    small = as_mesh("models/small box", trimesh.creation.box(extents=(0.02, 0.03, 0.04)))
    db = GraspDatabase(cache_dir=tmp_path, n_samples=150)
    pj, su = db.parallel_jaw(small), db.suction(small)
    assert db.parallel_jaw(small) is pj and db.computed == 2  # memoised
    files = sorted(tmp_path.glob("*.npz"))
    assert len(files) == 2 and all("small_box" in f.name for f in files)
    db2 = GraspDatabase(cache_dir=tmp_path, n_samples=150)
    pj2, su2 = db2.parallel_jaw(small), db2.suction(small)
    assert db2.loaded == 2 and db2.computed == 0
    for name in ("centers", "axes", "widths", "contacts", "normals", "qualities"):
        np.testing.assert_array_equal(getattr(pj2, name), getattr(pj, name))
    np.testing.assert_array_equal(su2.points, su.points)
    # a different spec does not reuse the file
    db3 = GraspDatabase(cache_dir=tmp_path, parallel_jaw=ParallelJawSpec(mu=0.4), n_samples=150)
    db3.parallel_jaw(small)
    assert db3.computed == 1 and len(list(tmp_path.glob("*.npz"))) == 3
    # corrupt files are recomputed (same result: the seed comes from the key) and replaced
    for f in files:
        f.write_bytes(b"not a zip file at all")
    db4 = GraspDatabase(cache_dir=tmp_path, n_samples=150)
    np.testing.assert_array_equal(db4.parallel_jaw(small).centers, pj.centers)
    np.testing.assert_array_equal(db4.suction(small).planarity, su.planarity)
    assert db4.computed == 2
    db5 = GraspDatabase(cache_dir=tmp_path, n_samples=150)
    db5.parallel_jaw(small), db5.suction(small)
    assert db5.loaded == 2
    # memory-only database
    assert len(GraspDatabase(n_samples=150).parallel_jaw(box)) > 0
