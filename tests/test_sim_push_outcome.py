"""A simulated push is judged by the object it was for: ``moved`` with its displacement
(m) when that object moved, ``nothing`` when it did not (a push that misses it, presses it
against the bin wall, or shoves another object instead); the report's push success
(Table II) counts exactly those outcomes. Real pybullet pushes on hand-placed boxes."""

from __future__ import annotations

import numpy as np
import py_trees
import pytest
from conftest import tick
from hand_heaps import resting_pose

from backends.pybullet import PybulletBackend
from backends.pybullet.rollouts import RolloutConfig
from bt_search.language.registry import get_leaf
from bt_search.study.report import summarize
from primitives.types import Push

BOX = "procedural/box_000"  # 31 x 57 x 59 mm
THRESHOLD = RolloutConfig().moved_threshold
Z = 0.01  # the pusher's tip height above the floor


def _place(backend: PybulletBackend, *xys: tuple[float, float]) -> list[np.ndarray]:
    """Boxes lying flat at ``xys`` (object i at xys[i]); their positions at rest."""
    poses = np.stack([resting_pose(backend, BOX, xy) for xy in xys])
    backend.make_heap([BOX] * len(xys), poses, seed=3)
    return [backend.world.pose(i)[0] for i in range(len(xys))]


def _half_x(backend: PybulletBackend) -> float:
    return float(np.sort(backend.object_set.model(BOX).extents)[1] / 2)  # along x


def _push(backend: PybulletBackend, action: Push):
    backend.start(action)
    return backend.poll()


def _through(backend: PybulletBackend, p0: np.ndarray, object_id: int = 0) -> Push:
    """A 13 cm push along +x starting 3 cm behind the box at ``p0``."""
    x0 = p0[0] - _half_x(backend) - 0.03
    return Push(object_id, (x0, p0[1], Z), (p0[0] + 0.10, p0[1], Z))


def _against_wall(backend: PybulletBackend) -> tuple[np.ndarray, Push]:
    """A box resting against the +x wall, and a push driving it into the wall."""
    x_max = backend.bin.bounds[1]
    (p0,) = _place(backend, (x_max - _half_x(backend) - 0.001, 0.0))
    x0 = p0[0] - _half_x(backend) - 0.03
    return p0, Push(0, (x0, p0[1], Z), (x_max + 0.05, p0[1], Z))


def test_a_push_that_moves_its_object_reports_how_far(backend: PybulletBackend) -> None:
    (p0,) = _place(backend, (0.0, 0.0))
    r = _push(backend, _through(backend, p0))
    assert r.outcome == "moved", r.message
    moved = float(np.linalg.norm(backend.world.pose(0)[0] - p0))
    assert r.displacement == pytest.approx(moved, abs=1e-12)
    assert r.displacement > 0.05
    assert f"object 0 moved {moved * 100:.1f} cm" in r.message


def test_a_push_that_misses_its_object_is_nothing(backend: PybulletBackend) -> None:
    (p0,) = _place(backend, (0.1, 0.0))
    r = _push(backend, Push(0, (-0.15, 0.1, Z), (-0.05, 0.1, Z)))
    assert r.outcome == "nothing", r.message
    assert r.displacement is not None and r.displacement < THRESHOLD
    assert f"object 0 moved {r.displacement * 1000:.1f} mm (not more than 2 mm)" in r.message


def test_a_push_against_the_bin_wall_is_nothing(backend: PybulletBackend) -> None:
    p0, action = _against_wall(backend)
    r = _push(backend, action)
    assert r.outcome == "nothing", r.message
    assert "pusher blocked" in r.message
    assert r.displacement is not None and r.displacement <= THRESHOLD
    assert np.linalg.norm(backend.world.pose(0)[0] - p0) <= THRESHOLD


def test_shoving_another_object_is_not_moving_the_pushed_one(backend: PybulletBackend) -> None:
    # the push is for object 0 (far off the line); its line runs through object 1
    p0, p1 = _place(backend, (0.1, 0.09), (-0.05, 0.0))
    r = _push(backend, _through(backend, p1, object_id=0))
    assert np.linalg.norm(backend.world.pose(1)[0] - p1) > 0.05  # object 1 was shoved
    assert r.outcome == "nothing", r.message
    assert r.displacement is not None and r.displacement < THRESHOLD


def test_a_push_that_cannot_start_has_no_displacement(backend: PybulletBackend) -> None:
    (p0,) = _place(backend, (0.0, 0.0))
    r = _push(backend, Push(0, (p0[0], p0[1], Z), (p0[0] + 0.1, p0[1], Z)))
    assert r.outcome == "collision" and r.displacement is None


def test_report_counts_only_pushes_that_moved_their_object(
    backend: PybulletBackend, planner, episode_state
) -> None:
    """Steps recorded by the execute leaf from real pushes, summarised as Table II is."""
    BB = py_trees.blackboard.Blackboard
    execute = get_leaf("execute")()
    execute.setup(backend=backend, planner=planner)
    (p0,) = _place(backend, (0.0, 0.0))
    BB.set("/action", _through(backend, p0))
    assert tick(execute) == py_trees.common.Status.SUCCESS
    BB.set("/action", _against_wall(backend)[1])  # a new heap: the box against the wall
    assert tick(execute) == py_trees.common.Status.SUCCESS
    outcomes = [s.outcome for s in episode_state.steps]
    assert outcomes == ["moved", "nothing"]
    moved, blocked = (s.to_json() for s in episode_state.steps)
    assert moved["displacement"] > 0.05 and blocked["displacement"] < 0.002  # metres
    record = {
        "tree": "pushes",
        "heap_size": 1,
        "success": False,
        "failure_mode": "no_action",
        "n_actions": 2,
        "actions": {"push": 2},
        "steps": [s.to_json() for s in episode_state.steps],
    }
    (row,) = summarize([record])["rows"]
    assert row["grasp_success"]["push"] == 0.5
