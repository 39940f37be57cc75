"""The simulated bin: one pybullet client, a static bin and ground, the heap's bodies.

Every call passes ``physicsClientId`` so that several worlds live in one process. The
world is rebuilt from nothing (``resetSimulation``) in a fixed order, which together with
pybullet's deterministic pair ordering makes a replay from the same state bit-identical.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pybullet as p
from scipy.spatial import ConvexHull

from backends.pybullet.camera import Camera
from backends.pybullet.objects import ObjectModel
from primitives.types import BinGeometry

BIN_COLOR = (0.12, 0.12, 0.14, 1.0)
GROUND_COLOR = (0.45, 0.45, 0.42, 1.0)
_OUT_OF_VIEW = (1.0e4, 1.0e4, 0.0)
"""Where the static visuals go while the objects are rendered alone (far to the side)."""
_SLAB_DEPTH = 0.05
"""Depth (m) of the ground slab's top below the bin floor's top (the ground is drawn at the
floor's underside)."""
_BACKGROUNDS: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
"""(bin, camera key) -> raw rendering (rgba as 32-bit words, z-buffer, seg) of the empty bin;
see render."""


def parts_file(parts: tuple[np.ndarray, ...]) -> Path:
    """An OBJ file holding ``parts`` (convex vertex arrays) as one object each, which
    pybullet loads as a compound of their convex hulls (its ``createCollisionShapeArray``
    takes no vertex lists). Named after the parts' bytes, in a per-user temporary folder,
    written once (atomically) and reused; coordinates are written exactly (``repr``)."""
    h = hashlib.sha256()
    for v in parts:
        h.update(np.ascontiguousarray(v, dtype=np.float64).tobytes())
        h.update(b"|")
    folder = Path(tempfile.gettempdir()) / f"bt_search-parts-{os.getuid()}"
    path = folder / f"{h.hexdigest()[:32]}.obj"
    if path.is_file():
        return path
    lines = []
    n = 0
    for i, v in enumerate(parts):
        v = np.asarray(v, dtype=float)
        lines.append(f"o part{i}")
        lines.extend(f"v {x!r} {y!r} {z!r}" for x, y, z in v.tolist())
        # every vertex on a face: pybullet builds each hull from the faces' vertices
        lines.extend(f"f {a} {b} {c}" for a, b, c in (ConvexHull(v).simplices + n + 1).tolist())
        n += len(v)
    folder.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)
    return path


class PlacedParts(Sequence[np.ndarray]):
    """Convex parts (object frame) placed by rotation ``R`` (3,3) and translation ``t``
    (3,): part i is ``parts[i] @ R.T + t`` (world frame, metres), all of them computed on
    first access and kept (the same arithmetic as computing them at once: the same bits)."""

    def __init__(self, parts: Sequence[np.ndarray], R: np.ndarray, t: np.ndarray) -> None:
        self._parts = parts
        self._R = R
        self._t = t
        self._placed: list[np.ndarray] | None = None

    def _all(self) -> list[np.ndarray]:
        if self._placed is None:
            R, t = self._R, self._t
            self._placed = [np.asarray(v) @ R.T + t for v in self._parts]
        return self._placed

    def __len__(self) -> int:
        return len(self._parts)

    def __getitem__(self, i: int) -> np.ndarray:  # type: ignore[override]  # ints, no slices
        return self._all()[i]

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter(self._all())


def _rgba_words(rgba: np.ndarray) -> np.ndarray:
    """(H,W) uint32 view of a C-contiguous (H,W,4) uint8 image: one word per pixel."""
    return rgba.view(np.uint32)[..., 0]


@dataclass(frozen=True)
class PhysicsConfig:
    """Simulation parameters (SI units).

    ``timestep`` 1/240 s is pybullet's default, at which its contact parameters are tuned.
    The solver runs at most 10 iterations (default 50) and stops early once its residual is
    below 1e-3 (m/s); measured on N=15 heaps this costs ~0.6 ms a step instead of ~1.4 ms,
    and a heap reset from its resting poses drifts by 1-2 mm over a second (the same as at
    50 iterations). Rolling and spinning friction of 1 mm (Bullet's torque-per-normal-force
    lengths) stand for the rolling resistance of real household objects, without which
    cylinders and capsules roll for seconds. Friction is Bullet's pyramid (two orthogonal
    directions, each limited to mu N; up to sqrt(2) mu N along their diagonal) unless
    ``cone_friction``: the cone costs ~12% more a step (measured on heaps of 15).
    A body is at rest when its linear speed is below ``rest_speed`` (m/s) and its angular
    speed below ``rest_angular_speed`` (rad/s): both ~1 cm/s at the surface of a typical
    8 cm object (0.1 rad/s, 4 mm/s there, kept rocking heaps settling for 26% more steps an
    action, measured on 40 heaps of 20); speeds are read every ``rest_check_every``
    steps: reading 15 speeds costs ~0.05 ms against ~0.4 ms a step, so every 4 steps
    (rather than 8) stops a settle ~2 steps sooner on average for ~1% more time.

    The concave set (pybullet compounds of at most 12 convex parts; 6.0 parts an object in
    its heaps of 15) costs 1.65x the convex set's time a timestep in a heap at rest (0.41
    against 0.25 ms) and ~1.7x in heap generation, and its episodes take 10.0 actions
    against 6.9 (largest-first with pushing and random, 20 heaps of 15;
    ``benchmarks/concave_speed.py``): they lift 6.5 other objects before the target
    against 2.7. Tried on its episodes, on the same heaps, and left off, for none pays
    without changing what an episode does: enabling Bullet's sleeping
    (``activationState``) put none of 16 bodies resting apart on the floor to sleep in
    4 s; forcing every body asleep before each action saved 10% a timestep but left the
    heap frozen around the grasped object (4 of 12 episodes succeeded instead of 10, in
    21 actions instead of 9); merging parts (``decomposition.merge_parts``) to at most 6
    or 4 an object changed the outcomes (at most 4: 2 of 10 successes instead of 8) for
    no saving a shared machine could measure; checking only the bodies the action moved
    for rest would save 3 of 48 timesteps an action (6%); rigid bodies
    (``useMaximalCoordinates``) cost 15% less a timestep, but pybullet cannot hold one by
    a constraint to the world, as the gripper and the pusher hold theirs
    (``rollouts._hold``). A timestep of 1/120 s (the rollouts' lifts and pushes scale
    with it) made heap generation 31% faster but the episodes no faster (200 test heaps of
    15, largest-first with pushing and random, 400 episodes on 2 workers: 84 s against 83
    s; their physics 72 s against 83 s, for as long a settle in simulated time with more
    work a step; success and actions within the noise).

    Sharing episodes' prefixes was measured and cannot be made exact here: in the
    committed concave study 52% of the five paper trees' actions lie in a prefix of
    actions another tree already took on the same heap from the same seed (Largest-First
    97% in Largest-First + Pushing's, Preempted Random 93%, Random 76%), so the study
    could skip about half its physics by restoring the world where another tree left it.
    But pybullet's ``saveState``/``restoreState`` (in memory or through ``saveBullet``)
    restores poses and velocities bit for bit and not what the next step does (the
    contact cache the solver warm-starts from is not restored as it was): the step after a
    restore differs from the step after the save, in place or in a rebuilt world. Making
    every action start from a rebuilt world instead (so that its outcome depends on poses
    and velocities alone) costs a rebuild, ~19 ms for 15 concave objects, about as much as
    an action's whole time.
    """

    timestep: float = 1.0 / 240.0
    solver_iterations: int = 10
    solver_residual: float = 1e-3
    gravity: float = -9.81
    object_friction: float = 0.5
    bin_friction: float = 0.5
    rolling_friction: float = 1e-3
    spinning_friction: float = 0.0
    cone_friction: bool = False
    linear_damping: float = 0.04
    angular_damping: float = 0.04
    rest_speed: float = 0.01
    rest_angular_speed: float = 0.25
    rest_check_every: int = 4


class World:
    """A pybullet client holding the bin, the ground and the heap's objects.

    Objects are addressed by their *object id* (their index in the heap); ``bodies`` maps
    object ids still in the world to pybullet body ids; ``sim_time`` counts simulated
    seconds since the last :meth:`clear`. ``stats`` counts, since the world was made,
    ``steps`` (every timestep), ``settles`` (calls of :meth:`settle`) and ``settle_steps``
    (the timesteps they took): bookkeeping only, for benchmarks.
    """

    def __init__(
        self, bin: BinGeometry | None = None, physics: PhysicsConfig | None = None
    ) -> None:
        self.bin = bin if bin is not None else BinGeometry()
        self.physics = physics if physics is not None else PhysicsConfig()
        self.client = p.connect(p.DIRECT)
        self.bodies: dict[int, int] = {}
        self.models: dict[int, ObjectModel] = {}
        self.collision_shapes: dict[int, int] = {}
        self.static_bodies: list[int] = []
        self.static_visuals: list[int] = []
        self._shapes: dict[int, tuple[ObjectModel, tuple[list, list, list, list]]] = {}
        self.floor_body = -1
        self.sim_time = 0.0
        self.stats: dict[str, int] = {"steps": 0, "settles": 0, "settle_steps": 0}
        self.clear()

    # ---- building -------------------------------------------------------------------------

    def clear(self) -> None:
        """Empty the simulation and rebuild the bin and the ground (no objects)."""
        c = self.client
        cfg = self.physics
        p.resetSimulation(physicsClientId=c)
        p.setPhysicsEngineParameter(
            fixedTimeStep=cfg.timestep,
            numSolverIterations=cfg.solver_iterations,
            solverResidualThreshold=cfg.solver_residual,
            numSubSteps=0,
            deterministicOverlappingPairs=1,
            enableConeFriction=int(cfg.cone_friction),
            physicsClientId=c,
        )
        p.setGravity(0.0, 0.0, cfg.gravity, physicsClientId=c)
        self.bodies = {}
        self.models = {}
        self.collision_shapes = {}
        self.static_bodies = []
        self.static_visuals = []
        self.sim_time = 0.0
        b = self.bin
        cx, cy, z0 = b.center
        hx, hy = b.inner_size[0] / 2, b.inner_size[1] / 2
        t, h = b.wall_thickness, b.wall_height
        # Collision: a large ground slab under the bin, the bin floor (top at z0) and four
        # walls standing on it, all undrawn. The visuals are separate visual-only bodies
        # so that every pixel is rasterised about once (TinyRenderer costs ~0.2 us per
        # covered pixel per triangle and culls nothing): the ground is a frame of quads
        # around the bin, the floor a quad, the walls boxes. Being visual-only, they can be
        # moved out of view for a rendering of the objects alone, which is composited over
        # a cached rendering of this static scene (see :meth:`render`).
        g = z0 - t
        # The ground slab, which only catches objects that leave the bin, lies 5 cm below
        # the floor's top: Bullet pads every bounding box by its 2 cm contact threshold, and
        # a slab level with the floor's underside would be a collision pair of every object
        # on the floor (~4% of a step). The floor's collision box is 5 cm thick down to it,
        # so that objects pressed by a heap cannot tunnel through a thin floor.
        self._static_box((1.5, 1.5, 0.01), (cx, cy, z0 - _SLAB_DEPTH - 0.01))
        self.floor_body = self._static_box(
            (hx + t, hy + t, _SLAB_DEPTH / 2), (cx, cy, z0 - _SLAB_DEPTH / 2)
        )
        walls = [
            ((t / 2, hy + t, h / 2), (cx + hx + t / 2, cy, z0 + h / 2)),
            ((t / 2, hy + t, h / 2), (cx - hx - t / 2, cy, z0 + h / 2)),
            ((hx, t / 2, h / 2), (cx, cy + hy + t / 2, z0 + h / 2)),
            ((hx, t / 2, h / 2), (cx, cy - hy - t / 2, z0 + h / 2)),
        ]
        for half, pos in walls:
            self._static_box(half, pos)
        for half, pos in walls:
            self._visual_box(half, pos, BIN_COLOR)
        self._quad((cx - hx, cx + hx, cy - hy, cy + hy), z0, BIN_COLOR)
        ox, oy, R = hx + t, hy + t, 1.0
        self._quad((cx - R, cx - ox, cy - R, cy + R), g, GROUND_COLOR)
        self._quad((cx + ox, cx + R, cy - R, cy + R), g, GROUND_COLOR)
        self._quad((cx - ox, cx + ox, cy - R, cy - oy), g, GROUND_COLOR)
        self._quad((cx - ox, cx + ox, cy + oy, cy + R), g, GROUND_COLOR)

    def _static_box(self, half: tuple[float, float, float], pos: tuple[float, float, float]) -> int:
        """A static, undrawn collision box."""
        c = self.client
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        # a body without a visual shape is drawn from its collision shape: give it a speck
        # hidden inside it instead
        vis = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=(1e-5, 1e-5, 1e-5),
            rgbaColor=BIN_COLOR,
            specularColor=(0, 0, 0),
            physicsClientId=c,
        )
        body = p.createMultiBody(0.0, col, vis, pos, physicsClientId=c)
        p.changeDynamics(body, -1, lateralFriction=self.physics.bin_friction, physicsClientId=c)
        self.static_bodies.append(body)
        return body

    def _visual_box(
        self,
        half: tuple[float, float, float],
        pos: tuple[float, float, float],
        rgba: tuple[float, float, float, float],
    ) -> int:
        """A visual-only box, its vertices in the world frame (body at the origin)."""
        c = self.client
        vis = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=half,
            rgbaColor=rgba,
            specularColor=(0, 0, 0),
            visualFramePosition=pos,
            physicsClientId=c,
        )
        body = p.createMultiBody(0.0, -1, vis, (0.0, 0.0, 0.0), physicsClientId=c)
        self.static_visuals.append(body)
        return body

    def _quad(
        self, rect: tuple[float, float, float, float], z: float, rgba: tuple[float, ...]
    ) -> int:
        """A visual-only horizontal rectangle (xmin, xmax, ymin, ymax) at height ``z``."""
        c = self.client
        x0, x1, y0, y1 = rect
        vis = p.createVisualShape(
            p.GEOM_MESH,
            vertices=[[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]],
            indices=[0, 1, 2, 0, 2, 3],
            normals=[[0.0, 0.0, 1.0]] * 4,
            rgbaColor=rgba,
            specularColor=(0, 0, 0),
            physicsClientId=c,
        )
        body = p.createMultiBody(0.0, -1, vis, (0.0, 0.0, 0.0), physicsClientId=c)
        self.static_visuals.append(body)
        return body

    def add_object(
        self,
        object_id: int,
        model: ObjectModel,
        position: Iterable[float],
        orientation: Iterable[float],
    ) -> int:
        """Create ``model`` as object ``object_id`` at (position m, quaternion xyzw); body id."""
        c = self.client
        cfg = self.physics
        hull, vis_verts, vis_idx, vis_normals = self._shape_lists(model)
        if model.parts:  # a concave model: the compound of its convex parts
            col = p.createCollisionShape(
                p.GEOM_MESH, fileName=os.fspath(parts_file(model.parts)), physicsClientId=c
            )
        else:
            col = p.createCollisionShape(p.GEOM_MESH, vertices=hull, physicsClientId=c)
        vis = p.createVisualShape(
            p.GEOM_MESH,
            vertices=vis_verts,
            indices=vis_idx,
            normals=vis_normals,
            rgbaColor=model.color,
            specularColor=(0.1, 0.1, 0.1),
            physicsClientId=c,
        )
        body = p.createMultiBody(
            model.mass,
            col,
            vis,
            list(map(float, position)),
            list(map(float, orientation)),
            physicsClientId=c,
        )
        p.changeDynamics(
            body,
            -1,
            lateralFriction=cfg.object_friction if model.friction is None else model.friction,
            rollingFriction=cfg.rolling_friction,
            spinningFriction=cfg.spinning_friction,
            linearDamping=cfg.linear_damping,
            angularDamping=cfg.angular_damping,
            localInertiaDiagonal=list(model.inertia),
            physicsClientId=c,
        )
        self.bodies[object_id] = body
        self.models[object_id] = model
        self.collision_shapes[object_id] = col
        return body

    def _shape_lists(self, model: ObjectModel) -> tuple[list, list, list, list]:
        """pybullet's inputs for ``model`` (hull vertices; visual vertices, indices, normals),
        built once per model and kept: a reset creates every shape anew."""
        entry = self._shapes.get(id(model))
        if entry is not None and entry[0] is model:
            return entry[1]
        verts = np.asarray(model.mesh.vertices, dtype=float)
        # flat shading: one vertex triple per face with the face normal
        faces = np.asarray(model.mesh.faces)
        tri = verts[faces]  # (F,3,3)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
        lists = (
            verts.tolist(),
            tri.reshape(-1, 3).tolist(),
            list(range(3 * len(faces))),
            np.repeat(n, 3, axis=0).tolist(),
        )
        self._shapes[id(model)] = (model, lists)
        return lists

    def remove_object(self, object_id: int) -> None:
        """Take object ``object_id`` out of the simulation."""
        body = self.bodies.pop(object_id)
        self.models.pop(object_id)
        self.collision_shapes.pop(object_id)
        p.removeBody(body, physicsClientId=self.client)

    # ---- state ----------------------------------------------------------------------------

    def pose(self, object_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,) m, quaternion xyzw (4,)) of object ``object_id``."""
        pos, orn = p.getBasePositionAndOrientation(
            self.bodies[object_id], physicsClientId=self.client
        )
        return np.array(pos), np.array(orn)

    def pose_matrix(self, object_id: int) -> np.ndarray:
        """(4,4) T_world_object."""
        pos, orn = self.pose(object_id)
        T = np.eye(4)
        T[:3, :3] = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        T[:3, 3] = pos
        return T

    def set_pose(
        self, object_id: int, position: Iterable[float], orientation: Iterable[float]
    ) -> None:
        """Teleport object ``object_id`` and zero its velocity."""
        c = self.client
        body = self.bodies[object_id]
        p.resetBasePositionAndOrientation(
            body, list(map(float, position)), list(map(float, orientation)), physicsClientId=c
        )
        p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=c)

    def vertices_world(self, object_id: int) -> np.ndarray:
        """(V,3) hull vertices of object ``object_id`` in the world frame (metres)."""
        T = self.pose_matrix(object_id)
        v = np.asarray(self.models[object_id].mesh.vertices)
        return v @ T[:3, :3].T + T[:3, 3]

    def parts_world(self, object_id: int) -> Sequence[np.ndarray]:
        """The convex pieces (each (V,3), world frame, metres) of object ``object_id``'s
        solid at its pose now: its parts, or its hull's vertices for a convex model.

        The pose is read now; the pieces are moved into the world frame when first read
        (:class:`PlacedParts`): an observation hands every object's parts to an amodal mask
        that is rarely drawn, and moving them all at once took 1.2 ms of the 7.1 ms of an
        observation of 15 concave-set objects (5.9 ms now; the convex set's is unchanged)."""
        T = self.pose_matrix(object_id)
        return PlacedParts(self.models[object_id].convex_parts, T[:3, :3], T[:3, 3])

    def in_bin(self, object_id: int) -> bool:
        """Whether the object's centre is inside the bin (BinGeometry.contains)."""
        return self.bin.contains(self.pose(object_id)[0])

    def object_id_of_body(self, body: int) -> int | None:
        for oid, b in self.bodies.items():
            if b == body:
                return oid
        return None

    def max_speed(self, object_ids: Iterable[int] | None = None) -> tuple[float, float]:
        """Largest linear (m/s) and angular (rad/s) speed among the given objects."""
        c = self.client
        ids = self.bodies.keys() if object_ids is None else object_ids
        lin = ang = 0.0
        for oid in ids:
            v, w = p.getBaseVelocity(self.bodies[oid], physicsClientId=c)
            lin = max(lin, v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
            ang = max(ang, w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        return lin**0.5, ang**0.5

    # ---- rendering ------------------------------------------------------------------------

    def render(self, camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What ``camera.render`` gives for this world, at about a third of the cost.

        The static scene (bin and ground, ~70% of TinyRenderer's time) never changes: it
        is rendered once per (bin, camera) in a world of its own and cached; each call
        renders only the objects, with the static visuals moved out of view, and keeps an
        object's pixel where it is nearer than the static scene (the renderer's own depth
        test, on the same z-buffer values). Lighting has no shadows, so a pixel's colour
        depends only on the surface drawn there: the result is the full rendering.
        """
        key = (self.bin, camera.key)
        bg = _BACKGROUNDS.get(key)
        if bg is None:
            empty = World(self.bin, self.physics)
            try:
                bg_rgba, bg_zb, bg_seg = camera.render_rgba(empty.client)
            finally:
                empty.close()
            bg = (_rgba_words(bg_rgba), bg_zb, bg_seg)
            _BACKGROUNDS[key] = bg
        c = self.client
        for body in self.static_visuals:
            p.resetBasePositionAndOrientation(body, _OUT_OF_VIEW, (0, 0, 0, 1), physicsClientId=c)
        try:
            rgba, zb, seg = camera.render_rgba(c)
        finally:
            for body in self.static_visuals:
                p.resetBasePositionAndOrientation(body, (0, 0, 0), (0, 0, 0, 1), physicsClientId=c)
        bg_words, bg_zb, bg_seg = bg
        back = zb >= bg_zb
        back |= seg < 0
        # a pixel's four colour bytes as one 32-bit word: one select per pixel, not three
        words = np.where(back, bg_words, _rgba_words(rgba))
        rgb = cv2.cvtColor(words.view(np.uint8).reshape(rgba.shape), cv2.COLOR_RGBA2RGB)
        zb = np.where(back, bg_zb, zb)
        seg = np.where(back, bg_seg, seg)
        return rgb, camera.depth_from_zbuffer(zb), seg

    # ---- stepping -------------------------------------------------------------------------

    def step(self, n: int = 1) -> None:
        """Advance the simulation ``n`` timesteps."""
        c = self.client
        for _ in range(n):
            p.stepSimulation(physicsClientId=c)
        self.sim_time += n * self.physics.timestep
        self.stats["steps"] += n

    def settle(
        self,
        max_steps: int = 480,
        min_steps: int = 0,
        object_ids: Iterable[int] | None = None,
        rest_speed: float | None = None,
    ) -> int:
        """Step until every object (or ``object_ids``) is at rest, at most ``max_steps``.

        Returns the number of steps taken. Rest is checked every ``rest_check_every`` steps.
        """
        cfg = self.physics
        lin_tol = cfg.rest_speed if rest_speed is None else rest_speed
        ang_tol = cfg.rest_angular_speed * (lin_tol / cfg.rest_speed)
        ids = None if object_ids is None else list(object_ids)
        steps = 0
        while steps < max_steps:
            k = min(cfg.rest_check_every, max_steps - steps)
            self.step(k)
            steps += k
            if steps < min_steps:
                continue
            lin, ang = self.max_speed(ids)
            if lin < lin_tol and ang < ang_tol:
                break
        self.stats["settles"] += 1
        self.stats["settle_steps"] += steps
        return steps

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()

    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        if self.client >= 0:
            with contextlib.suppress(p.error):
                p.disconnect(physicsClientId=self.client)
            self.client = -1
