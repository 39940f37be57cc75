"""Heaps built by hand for the episode and bench tests: procedural boxes lying flat at
fixed places, the target chosen, nothing random and nothing settled."""

from __future__ import annotations

import numpy as np

from backends.pybullet.heaps import Heap
from primitives.geometry import matrix_to_quat

A, B, C, D = (f"procedural/box_{i:03d}" for i in (0, 1, 2, 4))
RIM_X = 0.205  # over the middle of the bin's +x wall (inner half-width 0.20, wall 1 cm)
GROUND_Z = -0.05  # top of the ground slab outside the bin


def resting_pose(
    backend,
    key: str,
    xy,
    up: str = "smallest",
    along_x: str = "middle",
    z0: float = 0.0,
) -> np.ndarray:
    """A 7-vector pose resting ``key`` 1 mm above height ``z0`` at ``xy`` with its ``up``
    extent vertical and its ``along_x`` extent along world x."""
    m = backend.object_set.model(key)
    order = np.argsort(m.extents)
    name = {"smallest": order[0], "middle": order[1], "largest": order[2]}
    iz, ix = name[up], name[along_x]
    iy = 3 - iz - ix
    R = np.zeros((3, 3))  # columns: world directions of the body axes
    R[:, ix] = (1, 0, 0)
    R[:, iz] = (0, 0, 1)
    R[:, iy] = (0, 1, 0)
    if np.linalg.det(R) < 0:
        R[:, iy] *= -1
    z = z0 - (m.mesh.vertices @ R.T)[:, 2].min() + 0.001
    return np.array([xy[0], xy[1], z, *matrix_to_quat(R)])


def flat_pose(backend, key: str, xy: tuple[float, float], z0: float = 0.0) -> np.ndarray:
    """Box ``key`` lying on its largest face, its longest side along world x."""
    return resting_pose(backend, key, xy, "smallest", "largest", z0)


def hand_heap(backend, objects: list[tuple], target: int, seed: int = 0) -> Heap:
    """A heap of ``objects`` ((key, xy) or (key, xy, z0)) exactly where they are put."""
    poses = [flat_pose(backend, key, *where) for key, *where in objects]
    keys = tuple(o[0] for o in objects)
    return Heap(
        seed=seed, models=keys, poses=poses, target=target, visible_fraction=(1.0,) * len(keys)
    )


def two_boxes(backend, seed: int = 0) -> Heap:
    """The target (0) right of the bin's centre, another box (1) near a corner."""
    return hand_heap(backend, [(A, (0.05, 0.0)), (B, (-0.15, 0.1))], target=0, seed=seed)


def lone_box(backend, seed: int = 0) -> Heap:
    """The target alone at the bin's centre."""
    return hand_heap(backend, [(A, (0.0, 0.0))], target=0, seed=seed)
