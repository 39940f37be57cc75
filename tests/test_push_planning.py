"""The paper's push policy on synthetic heightmaps of a bin."""

from __future__ import annotations

import math

import numpy as np
import pytest

from primitives.heightmap import Heightmap
from primitives.push import PushSpec, free_space_mask, most_free_point, plan_push
from primitives.types import BinGeometry

BIN = BinGeometry(center=(0.0, 0.0, 0.0), inner_size=(0.40, 0.30), wall_height=0.10)
RES = 0.003


def empty_bin(bin: BinGeometry = BIN) -> Heightmap:
    """Floor at z = 0 inside, walls (wall_thickness wide, wall_height tall) around it,
    and a little ground outside, as the overhead camera sees it."""
    xmin, xmax, ymin, ymax = bin.bounds
    m = bin.wall_thickness + 0.02
    hm = Heightmap.flat((xmin - m, xmax + m, ymin - m, ymax + m), RES, bin.floor_z)
    t, h = bin.wall_thickness, bin.floor_z + bin.wall_height
    cx, cy = bin.center[0], bin.center[1]
    hx, hy = bin.inner_size[0] / 2, bin.inner_size[1] / 2
    for c, half in (
        ((cx - hx - t / 2, cy), (t / 2, hy + t)),
        ((cx + hx + t / 2, cy), (t / 2, hy + t)),
        ((cx, cy - hy - t / 2), (hx + t, t / 2)),
        ((cx, cy + hy + t / 2), (hx + t, t / 2)),
    ):
        hm = hm.with_box(c, half, h)
    return hm


def footprint(center, half) -> np.ndarray:
    """xy points (K,2) on a rectangle (the object's visible pixels, deprojected)."""
    u, v = np.meshgrid(np.linspace(-1, 1, 9), np.linspace(-1, 1, 9))
    return np.stack([center[0] + half[0] * u.ravel(), center[1] + half[1] * v.ravel()], axis=1)


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def test_free_space_mask_counts_walls_and_objects() -> None:
    hm = empty_bin().with_box((0.0, 0.0), (0.02, 0.02), 0.03)
    free = free_space_mask(hm, BIN)
    assert free.shape == hm.shape
    cell = lambda x, y: tuple(hm.cell_of(np.array([[x, y]]))[0])  # noqa: E731
    assert free[cell(0.1, 0.1)]
    assert not free[cell(0.0, 0.0)]  # the object
    assert not free[cell(0.205, 0.0)]  # the wall
    assert not free[cell(0.23, 0.0)]  # outside the bin, although at floor height
    # free cells are exactly the floor inside the bin minus the object
    inside = (0.40 / RES) * (0.30 / RES)
    assert abs(free.sum() - (inside - (0.04 / RES + 1) ** 2)) < 0.03 * inside


def test_most_free_point_of_empty_bin_is_its_centre() -> None:
    p, clearance = most_free_point(empty_bin(), BIN)
    np.testing.assert_allclose(p, [0.0, 0.0], atol=1.5 * RES)
    assert clearance == pytest.approx(0.15, abs=2 * RES)
    # an off-centre bin too
    b = BinGeometry(center=(0.5, -0.2, 0.1), inner_size=(0.30, 0.30))
    p, clearance = most_free_point(empty_bin(b), b)
    np.testing.assert_allclose(p, [0.5, -0.2], atol=1.5 * RES)


def test_most_free_point_avoids_a_heap_in_one_corner() -> None:
    heap = (0.12, 0.08)
    hm = empty_bin().with_box(heap, (0.08, 0.07), 0.06)
    p, clearance = most_free_point(hm, BIN)
    assert p[0] < 0.0 and p[1] < 0.05  # the far side of the bin
    assert np.linalg.norm(p - np.array(heap)) > 0.15
    # it is a free cell and really that clear of the heap and the walls
    assert hm.sample(p[None])[0] == 0.0
    xmin, xmax, ymin, ymax = BIN.bounds
    heap_dx = max(abs(p[0] - heap[0]) - 0.08, 0.0)
    heap_dy = max(abs(p[1] - heap[1]) - 0.07, 0.0)
    to_walls = min(p[0] - xmin, xmax - p[0], p[1] - ymin, ymax - p[1], math.hypot(heap_dx, heap_dy))
    assert clearance == pytest.approx(to_walls, abs=2 * RES)


def test_push_line_passes_through_com_towards_the_free_point() -> None:
    obj_c, obj_half = (0.08, 0.05), (0.02, 0.015)
    hm = empty_bin().with_box(obj_c, obj_half, 0.03)
    com = np.array([obj_c[0], obj_c[1], 0.015])
    p_free, _ = most_free_point(hm, BIN)
    spec = PushSpec()
    push, reason = plan_push(3, com, footprint(obj_c, obj_half), hm, BIN, spec)
    assert push is not None and reason == ""
    assert push.object_id == 3 and push.quality == 1.0
    start, end = np.array(push.start), np.array(push.end)
    assert start[2] == end[2] == pytest.approx(min(spec.push_height, com[2]))
    d = unit(end[:2] - start[:2])
    # collinear with the COM, pointing at p'
    rel = com[:2] - start[:2]
    assert abs(d[0] * rel[1] - d[1] * rel[0]) < 1e-9
    np.testing.assert_allclose(d, unit(p_free - com[:2]), atol=1e-9)
    np.testing.assert_allclose(end[:2], p_free, atol=1e-9)
    # the start sits behind the object by the tool's half length and the clearance
    back = max(-(footprint(obj_c, obj_half) - com[:2]) @ d)
    assert np.dot(start[:2] - com[:2], d) == pytest.approx(
        -(back + spec.tool_half_extents[0] + spec.clearance)
    )
    assert hm.max_in_box(start[:2], spec.tool_half_extents, math.atan2(d[1], d[0])) < start[2]


def test_blocked_start_picks_a_rotated_direction() -> None:
    obj_c, obj_half = (0.08, 0.05), (0.02, 0.015)
    base = empty_bin().with_box(obj_c, obj_half, 0.03)
    com = np.array([obj_c[0], obj_c[1], 0.015])
    p_free, _ = most_free_point(base, BIN)
    d0 = unit(p_free - com[:2])
    # a tall thing right behind the object, on the straight line from p' through the COM
    behind = com[:2] - d0 * 0.05
    hm = base.with_box(behind, (0.012, 0.012), 0.08)
    p_free2, _ = most_free_point(hm, BIN)
    np.testing.assert_allclose(p_free2, p_free, atol=RES)
    push, reason = plan_push(3, com, footprint(obj_c, obj_half), hm, BIN)
    assert push is not None, reason
    start, end = np.array(push.start), np.array(push.end)
    d = unit(end[:2] - start[:2])
    angle = math.degrees(math.acos(np.clip(np.dot(d, unit(p_free2 - com[:2])), -1, 1)))
    assert 9.9 < angle <= 60.0 + 1e-6
    rel = com[:2] - start[:2]
    assert abs(d[0] * rel[1] - d[1] * rel[0]) < 1e-9  # still through the COM
    # the end lies |p' - com| from the COM along the rotated direction
    assert np.linalg.norm(end[:2] - com[:2]) == pytest.approx(np.linalg.norm(p_free2 - com[:2]))


def test_fully_blocked_push_returns_a_reason() -> None:
    obj_c, obj_half = (0.0, 0.0), (0.02, 0.02)
    # a ring of tall objects around the object, too close for the tool to go down
    ring = empty_bin()
    for c, half in (
        ((0.0, 0.04), (0.06, 0.015)),
        ((0.0, -0.04), (0.06, 0.015)),
        ((0.04, 0.0), (0.015, 0.06)),
        ((-0.04, 0.0), (0.015, 0.06)),
    ):
        ring = ring.with_box(c, half, 0.06)
    hm = ring.with_box(obj_c, obj_half, 0.03)
    com = np.array([0.0, 0.0, 0.015])
    push, reason = plan_push(5, com, footprint(obj_c, obj_half), hm, BIN)
    assert push is None and "no collision-free push" in reason and "obstacle" in reason
    # a full bin has no free point at all
    full = empty_bin().with_box((0.0, 0.0), (0.2, 0.15), 0.05)
    push, reason = plan_push(5, com, footprint(obj_c, obj_half), full, BIN)
    assert push is None and "free space" in reason
    # an object in a corner cannot be pushed from behind the walls
    c = (0.18, 0.13)
    corner = empty_bin().with_box(c, (0.015, 0.015), 0.03)
    spec = PushSpec(max_angle_deviation=math.radians(20))
    push, reason = plan_push(
        6, np.array([*c, 0.015]), footprint(c, (0.015, 0.015)), corner, BIN, spec
    )
    assert push is None and "outside the bin" in reason
