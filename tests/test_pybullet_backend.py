"""The pybullet backend, tested by running it: heaps, camera, masks and the three rollouts."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hand_heaps import resting_pose

from backends import get_backend
from backends.base import Backend
from backends.pybullet import Heap, PybulletBackend, rollouts
from primitives.geometry import project_points
from primitives.types import ParallelJawGrasp, Push, SuctionGrasp


@pytest.fixture(scope="module")
def pb() -> PybulletBackend:
    """The bin on the convex set: the models, poses and outcomes below are its (a convex
    model's mesh is its hull; random_urdfs/042 is a key of that set)."""
    b = PybulletBackend(object_set="convex")
    yield b
    b.close()


def _box(pb: PybulletBackend, pred) -> str:
    """The first procedural box whose sorted extents (m) satisfy ``pred``."""
    for i in range(100):
        key = f"procedural/box_{i:03d}"
        if pred(np.sort(pb.object_set.model(key).extents)):
            return key
    raise AssertionError("no box in the object set fits")


def _pose(pb: PybulletBackend, key: str, xy, up: str = "smallest", along_x: str = "middle"):
    """A 7-vector pose resting ``key`` on the floor at ``xy`` with its ``up`` extent vertical
    and its ``along_x`` extent along world x."""
    return resting_pose(pb, key, xy, up, along_x)


def _lone(pb: PybulletBackend, key: str, **kw) -> Heap:
    return pb.make_heap([key], _pose(pb, key, kw.pop("xy", (0.0, 0.0)), **kw)[None], seed=1)


def _top_world(pb: PybulletBackend, object_id: int) -> np.ndarray:
    return pb.world.vertices_world(object_id)


# ---- registry and protocol ------------------------------------------------------------


def test_registry_finds_pybullet_and_suggests_names() -> None:
    known = r"\(known: pybullet, yumi\)"
    with pytest.raises(ValueError, match=r"unknown backend 'pybulet' " + known) as e:
        get_backend("pybulet")
    assert "did you mean 'pybullet'" in str(e.value)
    b = get_backend("pybullet", width=160, height=120)
    try:
        assert isinstance(b, Backend) and b.name == "pybullet"
        assert b.camera.width == 160
    finally:
        b.close()


def test_heap_size_errors(pb: PybulletBackend) -> None:
    assert pb.max_heap_size == 40
    with pytest.raises(ValueError, match=r"heap size 100 is larger than the bin holds \(max 40\)"):
        pb.generate_heap(100, 0)
    with pytest.raises(ValueError, match="at least 1"):
        pb.generate_heap(0, 0)


# ---- heaps ------------------------------------------------------------------------------


def test_heap_generation_is_deterministic(pb: PybulletBackend) -> None:
    a = pb.generate_heap(5, seed=11)
    other = PybulletBackend(object_set="convex")  # a second world in the same process
    try:
        b = other.generate_heap(5, seed=11)
        c = other.generate_heap(5, seed=12)
    finally:
        other.close()
    assert a == b
    assert a.poses.tobytes() == b.poses.tobytes()
    assert a != c and a.models != c.models
    assert len(a) == 5 and a.poses.shape == (5, 7)
    assert all(pb.bin.contains(p[:3]) for p in a.poses)
    assert a.visible_fraction[a.target] == min(a.visible_fraction)
    d = json.loads(json.dumps(a.to_dict()))
    assert Heap.from_dict(d) == a


def test_reset_then_same_actions_give_identical_results(pb: PybulletBackend) -> None:
    heap = pb.generate_heap(6, seed=5)
    x0, x1, y0, y1 = pb.bin.bounds
    actions = [
        Push(0, (x0 + 0.02, 0.0, 0.015), (x1 - 0.05, 0.0, 0.015)),
        ParallelJawGrasp(heap.target, tuple(heap.poses[heap.target, :3]), (1.0, 0.0, 0.0)),
    ]
    pb.reset(heap)
    top = max(pb.object_ids_in_bin(), key=lambda i: pb.world.vertices_world(i)[:, 2].max())
    V = pb.world.vertices_world(top)
    xy = V[:, :2].mean(axis=0)
    actions.insert(0, SuctionGrasp(top, (xy[0], xy[1], V[:, 2].max()), (0.0, 0.0, -1.0)))
    runs = []
    for _ in range(2):
        pb.reset(heap, seed=3)
        results = []
        for a in actions:
            pb.start(a)
            r = pb.poll()
            results.append((r.outcome, r.removed, r.lifted, r.message, r.duration_s))
        poses = np.array([np.concatenate(pb.world.pose(i)) for i in pb.object_ids_in_bin()])
        runs.append((results, poses.tobytes(), pb.observe().depth.tobytes()))
    assert runs[0] == runs[1]
    assert "moved" in [r[0] for r in runs[0][0]]


def test_covered_object_is_the_target(pb: PybulletBackend) -> None:
    flat = _box(pb, lambda e: e[0] <= 0.022 and 0.04 <= e[1] <= 0.07)
    big = _box(pb, lambda e: e[1] >= 0.07 and e[0] >= 0.02)
    p_flat = _pose(pb, flat, (0.0, 0.0))
    p_big = _pose(pb, big, (0.0, 0.0), along_x="largest")
    top_of_flat = p_flat[2] + np.sort(pb.object_set.model(flat).extents)[0] / 2
    p_big[2] += top_of_flat + 0.002
    heap = pb.make_heap([big, flat], np.stack([p_big, p_flat]), seed=0)
    assert heap.target == 1
    assert heap.visible_fraction[1] < 0.5 < heap.visible_fraction[0]
    gt = pb.observe().ground_truth
    assert gt.target_id == 1
    for o in gt.objects:
        assert (o.modal & ~o.amodal).sum() == 0
        assert o.modal.sum() <= o.amodal.sum()


# ---- camera -----------------------------------------------------------------------------


def test_composited_rendering_is_the_full_rendering(pb: PybulletBackend) -> None:
    # World.render draws only the objects and composites them over a cached rendering of
    # the empty bin; it must give the renderer's own full image, pixel for pixel
    pb.generate_heap(12, 7)
    w, cam = pb.world, pb.camera
    for _ in range(2):  # the first call fills the background cache, the second reads it
        rgb, depth, seg = w.render(cam)
        full_rgb, full_depth, full_seg = cam.render(w.client)
        assert rgb.dtype == np.uint8 and rgb.shape == (240, 320, 3) and rgb.flags.c_contiguous
        assert np.array_equal(rgb, full_rgb)
        assert np.array_equal(depth, full_depth) and depth.dtype == np.float32
        assert np.array_equal(seg, full_seg) and seg.dtype == np.int32
        # both layers are in the picture: objects and the bin around them
        assert np.isin(seg, list(w.bodies.values())).mean() > 0.05
        assert np.isin(seg, w.static_visuals).mean() > 0.3


def test_projection_matches_rendering(pb: PybulletBackend) -> None:
    keys = [
        "procedural/box_003",
        "procedural/cylinder_010",
        "random_urdfs/042",
        "procedural/pen_007",
    ]
    xy = [(-0.12, -0.08), (0.11, 0.08), (0.0, 0.0), (0.12, -0.09)]
    poses = np.stack([_pose(pb, k, p) for k, p in zip(keys, xy, strict=True)])
    pb.make_heap(keys, poses, seed=0)
    obs = pb.observe()
    H, W = obs.depth.shape
    assert obs.rgb.shape == (H, W, 3) and obs.rgb.dtype == np.uint8
    assert obs.depth.dtype == np.float32 and (H, W) == (240, 320)
    bin_corners = np.array([[x, y, 0.1] for x in pb.bin.bounds[:2] for y in pb.bin.bounds[2:]])
    uv, _ = project_points(obs.K, obs.T_world_camera, bin_corners)
    assert np.all((uv > 0) & (uv < [W - 1, H - 1]))  # the whole bin is in view
    for o in obs.ground_truth.objects:
        uv, z = project_points(obs.K, obs.T_world_camera, o.pose[:3, 3])
        u, v = np.round(uv[0]).astype(int)
        assert o.modal[v, u], o.model
        assert (o.modal ^ o.amodal).sum() == 0  # unoccluded: identical pixel for pixel
        # the depth image agrees with the mesh: nearest vertex depth vs nearest pixel depth
        Vw = o.pose[:3, :3] @ o.mesh.vertices.T + o.pose[:3, 3:4]
        _, zv = project_points(obs.K, obs.T_world_camera, Vw.T)
        assert abs(obs.depth[o.modal].min() - zv.min()) < 0.003
    floor_uv, floor_z = project_points(obs.K, obs.T_world_camera, np.array([0.19, 0.14, 0.0]))
    u, v = np.round(floor_uv[0]).astype(int)
    assert abs(obs.depth[v, u] - floor_z[0]) < 1e-3


def test_centres_of_visible_objects_in_a_heap_land_in_their_masks(pb: PybulletBackend) -> None:
    pb.generate_heap(6, seed=21)
    obs = pb.observe()
    checked = 0
    for o in obs.ground_truth.objects:
        if o.modal.sum() == o.amodal.sum() and o.amodal.sum() > 0:
            uv, _ = project_points(obs.K, obs.T_world_camera, o.pose[:3, 3])
            u, v = np.round(uv[0]).astype(int)
            assert o.modal[v, u]
            checked += 1
    assert checked >= 1


# ---- grasps -----------------------------------------------------------------------------


def _pj_box(pb: PybulletBackend) -> str:
    return _box(pb, lambda e: e[0] >= 0.024 and e[1] <= 0.036 and e[2] <= 0.08)


def test_parallel_jaw_grasp_across_a_lone_box_lifts_it(pb: PybulletBackend) -> None:
    key = _pj_box(pb)
    heap = _lone(pb, key)
    assert pb.status().objects_in_bin == 1
    c = pb.world.pose(0)[0]
    width = np.sort(pb.object_set.model(key).extents)[1] + 0.01
    pb.start(ParallelJawGrasp(0, tuple(c), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0), width))
    r = pb.poll()
    assert pb.poll() is None
    assert r.outcome == "lifted", r.message
    assert r.lifted == 0 and r.removed == (0,)
    s = pb.status()
    assert s.objects_in_bin == 0 and s.target_extracted and s.target_in_bin is False
    assert pb.observe().ground_truth.target_id is None
    assert heap.target == 0


def test_parallel_jaw_grasp_through_the_wall_collides(pb: PybulletBackend) -> None:
    key = _pj_box(pb)
    mid = np.sort(pb.object_set.model(key).extents)[1]
    x_max = pb.bin.bounds[1]
    _lone(pb, key, xy=(x_max - mid / 2 - 0.002, 0.0))
    c = pb.world.pose(0)[0]
    before = pb.world.pose(0)[0]
    pb.start(ParallelJawGrasp(0, tuple(c), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0), mid + 0.01))
    r = pb.poll()
    assert r.outcome == "collision", r.message
    assert "bin" in r.message
    assert np.array_equal(pb.world.pose(0)[0], before)  # the world is unchanged
    assert pb.status().objects_in_bin == 1


def test_parallel_jaw_grasp_too_narrow_collides_with_the_object(pb: PybulletBackend) -> None:
    key = _pj_box(pb)
    _lone(pb, key)
    c = pb.world.pose(0)[0]
    pb.start(ParallelJawGrasp(0, tuple(c), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0), 0.01))
    assert pb.poll().outcome == "collision"


def test_fingertips_stop_on_the_floor(pb: PybulletBackend) -> None:
    key = _pj_box(pb)
    _lone(pb, key)
    c = pb.world.pose(0)[0].copy()
    c[2] -= 0.006  # commanded tips ~5 mm into the floor: the guarded descent stops on it
    width = np.sort(pb.object_set.model(key).extents)[1] + 0.01
    pb.start(ParallelJawGrasp(0, tuple(c), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0), width))
    r = pb.poll()
    assert r.outcome == "lifted" and "stopped on the bin floor" in r.message, r.message


def test_another_object_between_the_jaws(pb: PybulletBackend) -> None:
    pen = "procedural/pen_000"
    d = np.sort(pb.object_set.model(pen).extents)[0]
    poses = [_pose(pb, pen, (x, 0.0), up="smallest", along_x="middle") for x in (-0.6 * d, 0.6 * d)]
    pb.make_heap([pen, "procedural/pen_001"], np.stack(poses))
    c = (pb.world.pose(0)[0] + pb.world.pose(1)[0]) / 2
    pb.start(ParallelJawGrasp(0, tuple(c), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0), 0.05))
    r = pb.poll()
    assert r.outcome == "nothing" and "object 1 is between the jaws" in r.message, r.message


def test_suction_on_top_centre_lifts_and_on_a_corner_does_not_seal(pb: PybulletBackend) -> None:
    key = _pj_box(pb)
    heap = _lone(pb, key)
    V = _top_world(pb, 0)
    c = pb.world.pose(0)[0]
    pb.start(SuctionGrasp(0, (c[0], c[1], V[:, 2].max()), (0.0, 0.0, -1.0)))
    r = pb.poll()
    assert r.outcome == "lifted", r.message
    assert pb.status().objects_in_bin == 0
    pb.reset(heap)
    corner = V[np.argmax(V @ np.array([1.0, 1.0, 1.0]))]
    pb.start(SuctionGrasp(0, tuple(corner), (0.0, 0.0, -1.0)))
    r = pb.poll()
    assert r.outcome == "nothing" and "seal" in r.message
    pb.reset(heap)
    edge = np.array([V[:, 0].max(), c[1], V[:, 2].max()])
    pb.start(SuctionGrasp(0, tuple(edge), (0.0, 0.0, -1.0)))
    assert pb.poll().outcome == "nothing"
    assert pb.status().objects_in_bin == 1


def test_the_lift_ends_once_the_way_up_is_clear(pb: PybulletBackend) -> None:
    key = _pj_box(pb)
    h = np.sort(pb.object_set.model(key).extents)
    a = _pose(pb, key, (0.0, 0.0))
    # box 1 above box 0 (placed, not settled): in the way of a rise longer than the gap
    for gap, rise, clear in [(0.0005, 0.05, False), (0.02, 0.05, False), (0.02, 0.01, True)]:
        b = a.copy()
        b[2] += h[0] + gap
        pb.make_heap([key, key], np.stack([a, b]), settle=False)
        assert rollouts._way_up_clear(pb.world, 0, rise) is clear, (gap, rise)
    # beside it, 3 cm apart: never in the way
    b = a.copy()
    b[0] += h[2] + 0.03
    pb.make_heap([key, key], np.stack([a, b]), settle=False)
    assert rollouts._way_up_clear(pb.world, 0, 0.3)


def test_a_rise_through_empty_space_is_counted_not_stepped(
    pb: PybulletBackend, monkeypatch: pytest.MonkeyPatch
) -> None:
    key = _pj_box(pb)
    _lone(pb, key)
    V = _top_world(pb, 0)
    c = pb.world.pose(0)[0]
    cfg = pb.rollout_config
    rise_s = (pb.bin.floor_z + pb.bin.wall_height + cfg.lift_clearance - V[:, 2].min()) / (
        cfg.lift_speed
    )
    stepped = []
    step = pb.world.step
    monkeypatch.setattr(pb.world, "step", lambda n=1: (stepped.append(n), step(n)))
    pb.start(SuctionGrasp(0, (c[0], c[1], V[:, 2].max()), (0.0, 0.0, -1.0)))
    r = pb.poll()
    assert r.outcome == "lifted", r.message
    assert r.duration_s >= rise_s  # the robot's time includes the whole rise
    assert sum(stepped) * pb.world.physics.timestep < rise_s / 2


# ---- pushes -----------------------------------------------------------------------------


def test_push_moves_a_lone_object_towards_the_end(pb: PybulletBackend) -> None:
    key = _pj_box(pb)
    _lone(pb, key)
    p0 = pb.world.pose(0)[0]
    half = np.sort(pb.object_set.model(key).extents)[2] / 2
    start = (p0[0] - half - 0.03, p0[1], 0.01)
    end = (p0[0] + 0.10, p0[1], 0.01)
    pb.start(Push(0, start, end))
    r = pb.poll()
    assert r.outcome == "moved", r.message
    assert r.removed == () and r.duration_s > 0.3
    d = pb.world.pose(0)[0] - p0
    assert d[0] > 0.05 and abs(d[1]) < 0.02


def test_push_that_hits_nothing_reports_nothing(pb: PybulletBackend) -> None:
    key = _pj_box(pb)
    _lone(pb, key, xy=(0.1, 0.0))
    pb.start(Push(0, (-0.15, 0.1, 0.01), (-0.05, 0.1, 0.01)))
    assert pb.poll().outcome == "nothing"


def test_object_pushed_over_the_wall_is_removed(pb: PybulletBackend) -> None:
    # a small box lying on top of a tall one standing near the wall, above the rim
    tall = _box(pb, lambda e: e[2] >= 0.112 and e[0] >= 0.03)
    small = _pj_box(pb)
    thin = np.sort(pb.object_set.model(tall).extents)[0]
    x_max = pb.bin.bounds[1]
    x = x_max - thin / 2 - 0.02
    p_tall = _pose(pb, tall, (x, 0.0), up="largest", along_x="smallest")
    p_small = _pose(pb, small, (x, 0.0), along_x="largest")
    top = p_tall[2] + np.sort(pb.object_set.model(tall).extents)[2] / 2
    p_small[2] += top + 0.001
    pb.make_heap([tall, small], np.stack([p_tall, p_small]))
    assert pb.world.pose(1)[0][2] > pb.bin.wall_height  # it really rests up there
    half = np.sort(pb.object_set.model(small).extents)[2] / 2
    z = top + 0.005
    pb.start(Push(1, (x - half - 0.02, 0.0, z), (x_max + 0.15, 0.0, z)))
    r = pb.poll()
    assert r.outcome == "moved", r.message
    assert r.removed == (1,) and "left the bin" in r.message
    s = pb.status()
    assert s.objects_in_bin == 1 and 1 not in pb.object_ids_in_bin()


def test_push_starting_inside_an_object_collides(pb: PybulletBackend) -> None:
    key = _pj_box(pb)
    _lone(pb, key)
    p0 = pb.world.pose(0)[0]
    pb.start(Push(0, (p0[0], p0[1], 0.01), (p0[0] + 0.1, p0[1], 0.01)))
    assert pb.poll().outcome == "collision"


def test_timers_accumulate(pb: PybulletBackend) -> None:
    t = dict(pb.timers)
    pb.generate_heap(4, seed=2)
    pb.observe()
    assert pb.timers["physics"] > t["physics"] and pb.timers["rendering"] > t["rendering"]
