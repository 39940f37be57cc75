"""Reference images of a target object alone: the paper's target specification.

The paper gives the target as k colour images of it. Here each view is the object placed
alone in the empty bin under a random orientation and a random position near the centre,
rendered by the same overhead camera as the heap and with the same sensor model's colour
noise, then cropped to the object with a margin. A lab photographs its target the same way
(``--target-images DIR`` on a robot).
"""

from __future__ import annotations

import numpy as np

from backends.pybullet.camera import Camera
from backends.pybullet.heaps import random_quaternion
from backends.pybullet.objects import ObjectModel
from backends.pybullet.sensor import SensorNoise
from backends.pybullet.world import World
from primitives.geometry import quat_to_matrix
from primitives.types import BinGeometry, TargetView

CROP_MARGIN = 4
"""Pixels of background kept around the object in a view."""


def render_target_views(
    model: ObjectModel,
    k: int,
    rng: np.random.Generator,
    bin: BinGeometry,
    camera: Camera,
    noise: SensorNoise | None = None,
    world: World | None = None,
) -> tuple[TargetView, ...]:
    """``k`` views of ``model`` alone in the bin (see the module docstring).

    ``world``: an empty world of ``bin`` to render in (made and closed here if None; a
    caller's world is left empty again). Each view places the object, renders and removes
    it: the bin is built once.
    """
    own = world is None
    w = world if world is not None else World(bin)
    views = []
    try:
        verts = np.asarray(model.mesh.vertices)
        for _ in range(k):
            q = random_quaternion(rng)
            R = quat_to_matrix(q)
            lowest = float((verts @ R.T)[:, 2].min())
            off = rng.uniform(-0.05, 0.05, size=2)
            pos = (bin.center[0] + off[0], bin.center[1] + off[1], bin.floor_z - lowest + 1e-4)
            w.add_object(0, model, pos, q)
            try:
                rgb, depth, seg = w.render(camera)
                mask = seg == w.bodies[0]
            finally:
                w.remove_object(0)
            if noise is not None:
                rgb, _ = noise.apply(rgb, depth, camera.K, rng)
            views.append(crop_view(rgb, mask))
    finally:
        if own:
            w.close()
    return tuple(views)


def crop_view(rgb: np.ndarray, mask: np.ndarray, margin: int = CROP_MARGIN) -> TargetView:
    """The object's bounding box in ``rgb`` grown by ``margin`` pixels (clipped)."""
    vs, us = np.nonzero(mask)
    if len(vs) == 0:
        return TargetView(rgb[:1, :1].copy(), np.zeros((1, 1), bool))
    H, W = mask.shape
    v0, v1 = max(vs.min() - margin, 0), min(vs.max() + margin + 1, H)
    u0, u1 = max(us.min() - margin, 0), min(us.max() + margin + 1, W)
    return TargetView(rgb[v0:v1, u0:u1].copy(), mask[v0:v1, u0:u1].copy())
