"""Heaps: N objects dropped one by one into the bin, at rest, with the most occluded as target.

As in the paper's appendix (Simulated Heap Generation): sample N models, a heap centre
near the bin centre and planar offsets around it; drop the objects one at a time from a
fixed height, letting everything come to rest after each; render modal and amodal masks
and choose as target the object with the smallest modal/amodal area ratio.

All random choices come from ``np.random.default_rng(seed)``, so a seed gives the same heap
bit for bit (pybullet is deterministic for the same sequence of calls).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet as p

from backends.pybullet.camera import Camera, render_frame
from backends.pybullet.objects import ObjectSet, SplitQuery
from backends.pybullet.world import PhysicsConfig, World

HEAP_FORMAT = "bt_search.heap/1"
SAME_POSITION_TOLERANCE = 0.001
"""Centres of mass closer than this (m) are one position: two objects cannot rest there.

No generated heap comes near it (the closest centres in the 3000 heaps of
``results/paper_study`` are 16 mm apart, and the thinnest model of the default set is
15 mm thick), so a heap with such a pair was written by hand or by a bug, and its
objects would be thrown apart by the physics at the first step."""


CONVEX_KEYS = ("random_urdfs/", "procedural/")
"""Key prefixes of convex models (the convex set's, and the convex families of the concave
set): two of them cannot share a centre of mass without overlapping."""


def coincident_objects(
    poses: np.ndarray,
    tolerance: float = SAME_POSITION_TOLERANCE,
    may_share: Callable[[int, int], bool] | None = None,
) -> tuple[int, int, float] | None:
    """The first pair (i, j, distance m), i < j, of objects whose positions ((N,7) or
    (N,3) rows) are within ``tolerance`` of each other and that ``may_share(i, j)`` does
    not allow to (default: no pair may), or None."""
    xyz = np.asarray(poses, dtype=np.float64).reshape(len(poses), -1)[:, :3]
    if len(xyz) < 2:
        return None
    d = np.sqrt(np.sum((xyz[:, None, :] - xyz[None, :, :]) ** 2, axis=2))
    for i, j in zip(*np.nonzero(np.triu(d <= tolerance, k=1)), strict=True):
        if may_share is None or not may_share(int(i), int(j)):
            return int(i), int(j), float(d[i, j])
    return None


def check_positions_apart(
    models: Sequence[str],
    poses: np.ndarray,
    contains: Callable[[int, np.ndarray], bool] | None = None,
) -> None:
    """Raise ValueError naming the two objects if two of them are at the same position
    (within :data:`SAME_POSITION_TOLERANCE`) where they cannot both be.

    A concave object's centre of mass may lie outside its solid (a ring's lies in its
    hole), and another object may rest there. So a pair is refused where the point between
    their centres lies inside both solids (``contains(i, point)``: whether the world
    ``point`` lies in object ``i``), or, without ``contains`` (a :class:`Heap` knows its
    models only by key), where both are convex models (:data:`CONVEX_KEYS`), whose
    centres lie inside them."""
    xyz = np.asarray(poses, dtype=np.float64).reshape(len(poses), -1)[:, :3]
    if contains is not None:

        def may_share(i: int, j: int) -> bool:
            mid = (xyz[i] + xyz[j]) / 2
            return not (contains(i, mid) and contains(j, mid))

    else:

        def may_share(i: int, j: int) -> bool:
            return not (models[i].startswith(CONVEX_KEYS) and models[j].startswith(CONVEX_KEYS))

    pair = coincident_objects(poses, may_share=may_share)
    if pair is None:
        return
    i, j, dist = pair
    x, y, z = (float(v) for v in np.asarray(poses)[i, :3])
    raise ValueError(
        f"objects {i} ({models[i]}) and {j} ({models[j]}) are at the same position "
        f"({x:.3f}, {y:.3f}, {z:.3f}) m ({dist * 1000:.2f} mm apart, at most "
        f"{SAME_POSITION_TOLERANCE * 1000:g} mm): two objects cannot rest in one place"
    )


@dataclass(frozen=True, eq=False)
class Heap:
    """A heap at rest: which models, where, and which one is the target.

    ``poses`` (N,7): position (m) and quaternion (x, y, z, w) of each object's centre of
    mass frame in the world; ``target`` index into ``models``; ``visible_fraction`` the
    modal/amodal area ratio of each object at rest (empty if unknown). Equality compares
    poses bit for bit. Raises ValueError for an impossible heap: counts that disagree, a
    target that is not one of its objects, two objects at the same position
    (:func:`check_positions_apart`).
    """

    seed: int
    models: tuple[str, ...]
    poses: np.ndarray = field(repr=False)
    target: int
    visible_fraction: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        poses = np.array(self.poses, dtype=np.float64).reshape(-1, 7)
        poses.setflags(write=False)
        object.__setattr__(self, "poses", poses)
        object.__setattr__(self, "models", tuple(self.models))
        object.__setattr__(self, "visible_fraction", tuple(map(float, self.visible_fraction)))
        if len(poses) != len(self.models):
            raise ValueError(f"heap has {len(self.models)} models but {len(poses)} poses")
        if not 0 <= self.target < len(self.models):
            raise ValueError(f"heap target {self.target} is not an object of the heap")
        if self.visible_fraction and len(self.visible_fraction) != len(self.models):
            raise ValueError("heap visible_fraction must have one value per object")
        check_positions_apart(self.models, poses)

    def __len__(self) -> int:
        return len(self.models)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Heap):
            return NotImplemented
        return (
            self.seed == other.seed
            and self.models == other.models
            and self.target == other.target
            and self.visible_fraction == other.visible_fraction
            and self.poses.shape == other.poses.shape
            and bool(np.all(self.poses.view(np.uint64) == other.poses.view(np.uint64)))
        )

    __hash__ = None  # type: ignore[assignment]

    @property
    def target_visible_fraction(self) -> float | None:
        return self.visible_fraction[self.target] if self.visible_fraction else None

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly dict (floats round-trip exactly through json)."""
        return {
            "format": HEAP_FORMAT,
            "seed": int(self.seed),
            "models": list(self.models),
            "poses": [[float(x) for x in row] for row in self.poses],
            "target": int(self.target),
            "visible_fraction": list(self.visible_fraction),
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Heap:
        """Inverse of :meth:`to_dict`. A ValueError for an impossible heap starts
        ``heap I:`` where ``d`` has an ``index`` (as the lines of a heap file do)."""
        fmt = d.get("format", HEAP_FORMAT)
        if fmt != HEAP_FORMAT:
            raise ValueError(f"unknown heap format {fmt!r} (expected {HEAP_FORMAT!r})")
        try:
            return Heap(
                seed=int(d["seed"]),
                models=tuple(d["models"]),
                poses=np.asarray(d["poses"], dtype=np.float64),
                target=int(d["target"]),
                visible_fraction=tuple(d.get("visible_fraction", ())),
            )
        except ValueError as e:
            if "index" not in d:
                raise
            raise ValueError(f"heap {d['index']}: {e}") from None


@dataclass(frozen=True)
class HeapConfig:
    """Heap generation parameters (metres, seconds).

    ``center_sigma``: std of the heap centre about the bin centre; ``offset_sigma``: std of
    each object's planar offset from the heap centre; both clipped so the object starts
    inside the bin. ``drop_height``: height of the dropped object's centre above the floor
    (raised when the heap has grown taller than that); the contact-free part of the fall is
    not stepped but computed (see ``_drop``). The objects are poured one by one: the next
    is dropped ``drop_max_steps`` steps (0.1 s) after the last, or sooner once all objects
    are slower than ``drop_rest_speed``; after the last one, everything is stepped until
    it is at the world's rest speed (at most ``final_max_steps``). Waiting for rest after
    every drop (~115 steps a drop) made heaps of the same height, spread and target
    visibility at 3.3x the steps (measured on 100 heaps of 15; see the README).
    Objects that end outside the bin are dropped again up to ``max_redrops`` times; after
    that the heap is resampled (up to ``max_attempts`` times).
    """

    center_sigma: float = 0.02
    offset_sigma: float = 0.035
    drop_height: float = 0.25
    drop_clearance: float = 0.01
    drop_rest_speed: float = 0.05
    drop_max_steps: int = 24
    final_max_steps: int = 720
    max_redrops: int = 3
    max_attempts: int = 5


def max_heap_size(bin_inner_size: Sequence[float]) -> int:
    """Largest heap a bin of this floor area (m^2) takes: 40 for the default 0.40 x 0.30 bin."""
    area = float(bin_inner_size[0]) * float(bin_inner_size[1])
    return max(1, int(area / 0.003))


def check_heap_size(n: int, limit: int) -> None:
    """Raise ValueError unless 1 <= n <= limit."""
    if not isinstance(n, int | np.integer) or isinstance(n, bool):
        raise ValueError(f"heap size must be an integer, got {n!r}")
    if n < 1:
        raise ValueError(f"heap size must be at least 1, got {n}")
    if n > limit:
        raise ValueError(f"heap size {n} is larger than the bin holds (max {limit})")


def random_quaternion(rng: np.random.Generator) -> np.ndarray:
    """Uniformly random unit quaternion (x, y, z, w)."""
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _heap_top(world: World) -> float:
    """Highest point of any object (m), or the floor if the bin is empty."""
    top = world.bin.floor_z
    for body in world.bodies.values():
        top = max(top, p.getAABB(body, physicsClientId=world.client)[1][2])
    return top


def _drop(
    world: World,
    object_set: ObjectSet,
    object_id: int,
    key: str,
    center_xy: np.ndarray,
    rng: np.random.Generator,
    cfg: HeapConfig,
    new: bool,
) -> None:
    """Place object ``object_id`` above the heap at a random offset and orientation."""
    model = object_set.model(key)
    radius = 0.5 * float(np.max(model.extents))
    xmin, xmax, ymin, ymax = world.bin.bounds
    margin = min(radius + 0.005, 0.5 * min(xmax - xmin, ymax - ymin) - 1e-3)
    xy = center_xy + rng.normal(0.0, cfg.offset_sigma, size=2)
    xy = np.clip(xy, [xmin + margin, ymin + margin], [xmax - margin, ymax - margin])
    quat = random_quaternion(rng)
    if not new:
        world.remove_object(object_id)
    low = _heap_top(world) + radius + cfg.drop_clearance
    z = max(world.bin.floor_z + cfg.drop_height, low)
    # The fall from z down to ``low`` passes through empty space (above everything in the
    # bin, inside the walls): start the object at the last step of it still above ``low``,
    # with the speed the simulation would have given it there. This saves the ~40 steps of
    # free fall of every drop and changes nothing else.
    z, vz = _free_fall(z, low, world.physics)
    body = world.add_object(object_id, model, (xy[0], xy[1], z), quat)
    if vz:
        p.resetBaseVelocity(body, (0.0, 0.0, vz), (0.0, 0.0, 0.0), physicsClientId=world.client)


def _free_fall(z: float, low: float, physics: PhysicsConfig) -> tuple[float, float]:
    """(height m, vertical speed m/s) of a body let go at rest at ``z`` after the most whole
    timesteps of free fall that keep it at or above ``low``.

    This is pybullet's own integration of a falling multibody, step by step (checked to
    agree with it to 1e-15): semi-implicit Euler under gravity and Bullet's multibody
    damping, whose force is ``-m v (c + c |v|)`` for linear damping ``c``.
    """
    dt, g, c = physics.timestep, physics.gravity, physics.linear_damping
    v = 0.0
    if g >= 0.0 or z <= low:
        return z, v
    while True:
        v_next = v + dt * (g - c * v * (1.0 + abs(v)))
        z_next = z + dt * v_next
        if z_next < low:
            return z, v
        z, v = z_next, v_next


def _objects_out(world: World) -> list[int]:
    return [oid for oid in sorted(world.bodies) if not world.in_bin(oid)]


def choose_target(fractions: Sequence[float], amodal_areas: Sequence[int]) -> int:
    """Index of the most occluded object: smallest modal/amodal ratio, ties -> larger amodal."""
    order = sorted(range(len(fractions)), key=lambda i: (fractions[i], -amodal_areas[i], i))
    return order[0]


def finish_heap(
    world: World,
    camera: Camera,
    seed: int,
    keys: Sequence[str],
    timers: dict[str, float] | None = None,
) -> Heap:
    """Read the poses of the resting objects 0..N-1, render masks, choose the target.

    Rendering time is added to ``timers["rendering"]`` if given.
    """
    ids = list(range(len(keys)))
    poses = np.zeros((len(keys), 7))
    for oid in ids:
        pos, orn = world.pose(oid)
        poses[oid, :3] = pos
        poses[oid, 3:] = orn
    frame = render_frame(
        camera,
        world.client,
        {oid: world.bodies[oid] for oid in ids},
        {
            oid: world.parts_world(oid) if world.models[oid].parts else world.vertices_world(oid)
            for oid in ids
        },
        timers,
        render=world.render,
    )
    amodal = [int(frame.amodal[oid].sum()) for oid in ids]
    modal = [int(frame.modal[oid].sum()) for oid in ids]
    fractions = [m / a if a else 0.0 for m, a in zip(modal, amodal, strict=True)]
    target = choose_target(fractions, amodal)
    return Heap(
        seed=seed, models=tuple(keys), poses=poses, target=target, visible_fraction=fractions
    )


def generate_heap(
    n: int,
    seed: int,
    object_set: ObjectSet | None = None,
    *,
    split: SplitQuery = "all",
    config: HeapConfig | None = None,
    world: World | None = None,
    camera: Camera | None = None,
    timers: dict[str, float] | None = None,
) -> Heap:
    """Drop ``n`` objects sampled from ``object_set`` (default: the full set) into a bin;
    the heap at rest.

    ``world`` is the simulation to use (left holding the heap, objects 0..n-1, as it came
    to rest); without one a temporary world with the default bin is made and closed.
    ``camera`` renders the masks (default: the overhead camera of that bin). The size is
    not checked here (see :func:`check_heap_size`).
    """
    if world is None:
        tmp = World()
        try:
            return generate_heap(
                n,
                seed,
                object_set,
                split=split,
                config=config,
                world=tmp,
                camera=camera,
                timers=timers,
            )
        finally:
            tmp.close()
    object_set = object_set if object_set is not None else ObjectSet.default()
    camera = camera if camera is not None else Camera.overhead(world.bin)
    cfg = config if config is not None else HeapConfig()
    rng = np.random.default_rng(seed)
    b = world.bin
    hx, hy = b.inner_size[0] / 2, b.inner_size[1] / 2
    for _attempt in range(cfg.max_attempts):
        keys = object_set.sample(n, rng, split)
        world.clear()
        offset = np.clip(
            rng.normal(0.0, cfg.center_sigma, size=2), [-hx / 2, -hy / 2], [hx / 2, hy / 2]
        )
        center_xy = np.asarray(b.center[:2]) + offset
        for oid, key in enumerate(keys):
            _drop(world, object_set, oid, key, center_xy, rng, cfg, new=True)
            world.settle(max_steps=cfg.drop_max_steps, rest_speed=cfg.drop_rest_speed)
        world.settle(max_steps=cfg.final_max_steps)
        out = _objects_out(world)
        for _ in range(cfg.max_redrops):
            if not out:
                break
            for oid in out:
                _drop(world, object_set, oid, keys[oid], center_xy, rng, cfg, new=False)
                world.settle(max_steps=cfg.drop_max_steps, rest_speed=cfg.drop_rest_speed)
            world.settle(max_steps=cfg.final_max_steps)
            out = _objects_out(world)
        if out:
            continue  # resample the whole heap from the same rng stream
        return finish_heap(world, camera, seed, keys, timers)
    raise RuntimeError(
        f"could not generate a heap of {n} objects inside the bin in {cfg.max_attempts} attempts"
    )
