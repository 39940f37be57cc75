"""Shared value types: observations, object masks and the paper's three actions.

Everything is in SI units and world coordinates (metres, radians) unless a name says
otherwise. Vectors are stored as tuples of floats so that the frozen dataclasses stay
hashable, comparable and JSON-friendly; use ``np.asarray`` to compute with them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import ClassVar, Literal

import numpy as np

Vec3 = tuple[float, float, float]
Primitive = Literal["parallel_jaw", "suction", "push"]
PRIMITIVES: tuple[Primitive, ...] = ("suction", "parallel_jaw", "push")


def vec3(v: object) -> Vec3:
    """A 3-vector as a tuple of Python floats (for the frozen action types)."""
    a = np.asarray(v, dtype=float).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh in its object frame (origin at the centre of mass), metres.

    ``vertices`` (V,3) float64, ``faces`` (F,3) int64. ``key`` names the model in the
    object set and is what per-model caches (grasp databases) are keyed by.
    """

    key: str
    vertices: np.ndarray = field(repr=False, compare=False)
    faces: np.ndarray = field(repr=False, compare=False)


@dataclass(frozen=True)
class BinGeometry:
    """The bin the heap lies in: an open box, axis-aligned in the world frame.

    ``center`` is the centre of the inner floor surface; ``inner_size`` the inner
    (x, y) extent; ``wall_height`` the height of the rim above the floor.
    """

    center: Vec3 = (0.0, 0.0, 0.0)
    inner_size: tuple[float, float] = (0.40, 0.30)
    wall_height: float = 0.10
    wall_thickness: float = 0.01

    @property
    def floor_z(self) -> float:
        return self.center[2]

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """Inner (xmin, xmax, ymin, ymax) of the bin."""
        cx, cy, _ = self.center
        hx, hy = self.inner_size[0] / 2, self.inner_size[1] / 2
        return (cx - hx, cx + hx, cy - hy, cy + hy)

    def contains(self, p: object, margin: float = 0.0) -> bool:
        """Whether world point ``p`` is inside the bin's inner volume (xy), above its floor.

        A centre below the floor's top is an object that sank through it: not in the bin.
        """
        x, y, z = np.asarray(p, dtype=float).reshape(3)
        xmin, xmax, ymin, ymax = self.bounds
        return (
            xmin - margin <= x <= xmax + margin
            and ymin - margin <= y <= ymax + margin
            and z >= self.floor_z - margin
        )


@dataclass(frozen=True)
class ObjectState:
    """Ground truth for one object in simulation: what a robot would not know.

    ``silhouette`` makes the amodal mask; it runs when :attr:`amodal` is first read (no
    search leaf reads it, so most observations never pay for projecting the hulls).
    """

    id: int
    model: str
    pose: np.ndarray = field(repr=False, compare=False)  # (4,4) T_world_object
    modal: np.ndarray = field(repr=False, compare=False)  # (H,W) bool, visible pixels
    silhouette: Callable[[], np.ndarray] = field(repr=False, compare=False)
    mesh: Mesh = field(repr=False, compare=False)
    mass: float = 0.1

    @cached_property
    def amodal(self) -> np.ndarray:
        """(H,W) bool: the whole silhouette, hidden parts included (modal <= amodal)."""
        return self.silhouette()

    @property
    def visible_fraction(self) -> float:
        a = int(self.amodal.sum())
        return float(self.modal.sum()) / a if a else 0.0


@dataclass(frozen=True)
class GroundTruth:
    """Full state of the simulated bin at the moment of an observation."""

    objects: tuple[ObjectState, ...]
    target_id: int | None

    def by_id(self, object_id: int) -> ObjectState:
        for o in self.objects:
            if o.id == object_id:
                return o
        raise KeyError(object_id)


@dataclass(frozen=True)
class TargetView:
    """One reference image of the target object alone (the paper's target specification).

    ``rgb`` (h,w,3) uint8 colour image; ``mask`` (h,w) bool, the target's pixels in it.
    """

    rgb: np.ndarray = field(repr=False, compare=False)
    mask: np.ndarray = field(repr=False, compare=False)


@dataclass(frozen=True)
class GivenSegmentation:
    """The ablation's oracle segmentation: what a perfect segmenter and recognizer would
    say of one observation, and nothing more (no poses, meshes or amodal masks).

    ``masks`` the simulator's visible (modal) mask of every object in the bin, with its
    true object id (``ObjectMask.score`` 0); ``target_id`` the target's id (None once it
    has left the bin). Set only by the simulated bin's ablation stage ``masks="true"``
    (image-only perception), so the cost of learned segmentation and recognition can be
    measured apart from the image grasp planner's; never set on a robot.
    """

    masks: tuple[ObjectMask, ...] = field(repr=False)
    target_id: int | None


@dataclass(frozen=True)
class Observation:
    """One look at the bin from the overhead camera.

    rgb (H,W,3) uint8; depth (H,W) float32 metres along the optical axis, 0 where the
    sensor returned nothing; K (3,3) intrinsics in pixels; T_world_camera (4,4) camera
    pose (OpenCV convention: x right, y down, z forward). ``bin`` is the known workspace.
    ``ground_truth`` only in sim (and not with image-only perception); ``target_views``
    the k reference images of the target the recognizer compares masks with; ``given``
    the ablation's oracle masks and target (:class:`GivenSegmentation`), only from a
    simulated bin asked for them, never on a robot.
    """

    rgb: np.ndarray = field(repr=False)
    depth: np.ndarray = field(repr=False)
    K: np.ndarray = field(repr=False)
    T_world_camera: np.ndarray = field(repr=False)
    bin: BinGeometry = BinGeometry()
    ground_truth: GroundTruth | None = field(default=None, repr=False)
    target_views: tuple[TargetView, ...] = field(default=(), repr=False)
    given: GivenSegmentation | None = field(default=None, repr=False)


@dataclass(frozen=True)
class ObjectMask:
    """One segmented object: a boolean image mask and what the ranking needs of it.

    ``centroid`` is (u, v) in pixels; ``area`` the visible area in pixels; ``score``
    the target recognition confidence in [0, 1].
    """

    id: int
    mask: np.ndarray = field(repr=False, compare=False)
    area: int = 0
    centroid: tuple[float, float] = (0.0, 0.0)
    score: float = 0.0

    @staticmethod
    def from_mask(object_id: int, mask: np.ndarray, score: float = 0.0) -> ObjectMask:
        # the centroid is the exact mean of the pixel coordinates: integer sums over the
        # mask's pixels, found once (the cost grows with the object, not the image)
        m = np.asarray(mask, dtype=bool)
        idx = np.flatnonzero(m)
        n = len(idx)
        if n == 0:
            return ObjectMask(object_id, mask, 0, (0.0, 0.0), float(score))
        v, u = np.divmod(idx, m.shape[1])
        return ObjectMask(object_id, mask, n, (int(u.sum()) / n, int(v.sum()) / n), float(score))


@dataclass(frozen=True)
class ParallelJawGrasp:
    """A parallel-jaw grasp: jaw centre, closing axis (unit), approach (unit), opening width."""

    primitive: ClassVar[Primitive] = "parallel_jaw"
    object_id: int
    center: Vec3
    axis: Vec3
    approach: Vec3 = (0.0, 0.0, -1.0)
    width: float = 0.05
    quality: float = 0.0

    @property
    def phi(self) -> float:
        """Angle of the grasp axis in the table plane (radians)."""
        return math.atan2(self.axis[1], self.axis[0])


@dataclass(frozen=True)
class SuctionGrasp:
    """A suction grasp: contact point and approach direction (unit, pointing into the surface)."""

    primitive: ClassVar[Primitive] = "suction"
    object_id: int
    point: Vec3
    approach: Vec3 = (0.0, 0.0, -1.0)
    quality: float = 0.0

    @property
    def phi(self) -> float:
        return math.atan2(self.approach[1], self.approach[0])

    @property
    def theta(self) -> float:
        """Angle between the approach axis and straight down (radians)."""
        return math.acos(max(-1.0, min(1.0, -self.approach[2])))


@dataclass(frozen=True)
class Push:
    """A linear push of the closed gripper from ``start`` to ``end`` (world, metres)."""

    primitive: ClassVar[Primitive] = "push"
    object_id: int
    start: Vec3
    end: Vec3
    quality: float = 0.0


Action = ParallelJawGrasp | SuctionGrasp | Push


@dataclass(frozen=True)
class SuctionSpec:
    """The suction tool, metres and newtons.

    ``cup_radius`` rim radius; ``seal_tolerance`` the compliant cup's stroke: the largest
    distance of a rim point from the contact plane (along the normal) the cup still
    conforms to (5 mm: a bellows cup seals on a sphere of radius >= 1.25 cm, a rigid one
    with 2 mm needed >= 2.6 cm); ``max_rim_stretch`` the largest relative elongation of a
    rim segment draped on the surface (a rim over an edge or step stretches and leaks);
    ``vacuum_force`` pull of the sealed cup; ``mu`` rim friction coefficient;
    ``torque_factor`` bending capacity factor (see primitives.wrench); the tool is a
    cylinder of ``tool_radius`` and ``tool_length`` behind the cup.
    """

    cup_radius: float = 0.01
    seal_tolerance: float = 0.005
    max_rim_stretch: float = 0.15
    vacuum_force: float = 10.0
    mu: float = 0.5
    torque_factor: float = 1.0
    tool_radius: float = 0.012
    tool_length: float = 0.15
