"""A concave object's centre of mass may lie outside its solid (a ring's lies in its hole),
and another object may rest there: such heaps are drawn (issue 20's study met one at
N = 20) and must load; two solids that would overlap at one position are still refused."""

from __future__ import annotations

import numpy as np
import pytest

from backends import get_backend
from backends.pybullet.heaps import Heap


@pytest.fixture(scope="module")
def concave_backend():
    b = get_backend("pybullet", object_set="concave")
    yield b
    b.close()


def _pose(z: float) -> list[float]:
    return [0.0, 0.0, z, 0.0, 0.0, 0.0, 1.0]


def test_a_small_box_in_a_rings_hole_is_a_heap(concave_backend):
    b = concave_backend
    ring = b.object_set.model("concave/ring_000")
    box = "procedural/box_000"
    assert not ring.mesh.vertices.min(axis=0)[2] > 0  # the ring's frame is at its centre
    z = b.bin.floor_z + 0.03
    poses = np.array([_pose(z), _pose(z)])
    heap = b.make_heap(["concave/ring_000", box], poses, settle=False)
    assert len(heap) == 2
    # a heap file's Heap knows its models by key only: a concave model may share a centre
    Heap(seed=0, models=("concave/ring_000", box), poses=poses, target=0)


def test_two_solids_at_one_position_are_still_refused(concave_backend):
    b = concave_backend
    z = b.bin.floor_z + 0.03
    poses = np.array([_pose(z), _pose(z)])
    with pytest.raises(ValueError, match="same position"):
        b.make_heap(["procedural/cylinder_000", "procedural/box_000"], poses, settle=False)
    with pytest.raises(ValueError, match="same position"):
        Heap(seed=0, models=("procedural/box_000", "random_urdfs/042"), poses=poses, target=0)
