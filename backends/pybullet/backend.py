"""PybulletBackend: the paper's simulated bin behind the Backend protocol.

One backend owns one pybullet client (``p.connect(p.DIRECT)``); several backends can live
in one process. ``reset(heap)`` rebuilds the world from nothing in the heap's resting
state, so an episode replayed from the same heap, seed and actions is bit-identical.
Actions complete synchronously inside :meth:`start`; :meth:`poll` hands the result over
once.
"""

from __future__ import annotations

import dataclasses
import difflib
import time
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Literal

import numpy as np
import pybullet as p

from backends.base import ActionResult, BackendStatus
from backends.pybullet import rollouts
from backends.pybullet.camera import Camera, amodal_mask, render_frame
from backends.pybullet.heaps import (
    Heap,
    HeapConfig,
    check_heap_size,
    check_positions_apart,
    finish_heap,
    generate_heap,
    max_heap_size,
)
from backends.pybullet.objects import ObjectSet, SplitQuery, default_object_set
from backends.pybullet.rollouts import RolloutConfig
from backends.pybullet.sensor import SensorNoise
from backends.pybullet.views import render_target_views
from backends.pybullet.world import PhysicsConfig, World
from primitives.geometry import quat_to_matrix
from primitives.types import (
    Action,
    BinGeometry,
    GivenSegmentation,
    GroundTruth,
    Mesh,
    ObjectMask,
    ObjectState,
    Observation,
)

DEFAULT_BIN = BinGeometry()
NOISE_STREAM = 0x5EED
"""Mixed into the reset seed so execution noise is independent of heap generation draws."""
SENSOR_STREAM = 0x5E45
"""Mixed into the reset seed for the sensor noise and the target's reference views."""
PERCEPTIONS = ("ground_truth", "image")
Perception = Literal["ground_truth", "image"]
MASKS = ("learned", "true")
Masks = Literal["learned", "true"]


def check_ablation(perception: str, masks: str, sensor_noise: bool) -> None:
    """ValueError, one line, for ablation stages that are not ones: an unknown ``masks``,
    a ``sensor_noise`` that is no bool, or ``masks="true"`` / ``sensor_noise=False``
    without image-only perception (ground-truth perception already has both)."""
    if masks not in MASKS:
        raise ValueError(f"unknown masks {masks!r} (known: {', '.join(MASKS)})")
    if not isinstance(sensor_noise, bool):
        raise ValueError(f"sensor_noise must be True or False, got {sensor_noise!r}")
    if perception != "image" and (masks != "learned" or not sensor_noise):
        given = "masks='true'" if masks != "learned" else "sensor_noise=False"
        raise ValueError(
            f"{given} is an ablation stage of image-only perception: it needs perception='image'"
        )


class _DrawsOnly:
    """A sensor model that draws what ``sensor`` draws and returns the rendering untouched:
    noise-free target views at the poses the noisy ones have (the views' poses and noise
    come from one generator, :func:`~backends.pybullet.views.render_target_views`)."""

    def __init__(self, sensor: SensorNoise) -> None:
        self.sensor = sensor

    def apply(
        self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        self.sensor.apply(rgb, depth, K, rng)
        return rgb, depth


def object_set_stamp(objects: ObjectSet) -> dict[str, str]:
    """``{"name", "digest"}`` of ``objects`` (plus ``path`` for a user's set): what a heap
    file records of the set it was drawn from. ``name`` is what ``--objects`` takes."""
    source = getattr(objects, "source", None)
    stamp = {"name": objects.name if source is None else str(source), "digest": objects.digest()}
    if source is not None:
        stamp["path"] = str(Path(source).resolve())
    return stamp


def given_segmentation(truth: GroundTruth) -> GivenSegmentation:
    """The ablation's oracle (``masks="true"``): every object's visible mask with its true
    id, and the target's id; ``segment`` keeps those of at least ``min_area`` pixels, as
    it does the ground truth's."""
    masks = tuple(ObjectMask.from_mask(o.id, o.modal) for o in truth.objects)
    return GivenSegmentation(masks=masks, target_id=truth.target_id)


class PybulletBackend:
    """A simulated bin with an overhead RGB-D camera (see the package docstring).

    ``object_set``: the set heaps are drawn from, an :class:`ObjectSet` or what
    ``--objects`` takes (a set's name, or a folder, mesh file or manifest of the user's,
    :func:`~backends.pybullet.user_objects.open_object_set`; a bad one is a ValueError
    with one line naming the file); default the ``concave`` set
    (:data:`~backends.pybullet.objects.DEFAULT_OBJECT_SET`).
    :meth:`object_set_stamp` names it, as heap files record it. ``bin`` the bin geometry;
    ``width`` x ``height`` the image size (pixels); ``split`` which models heaps are drawn
    from ("train", "test" or "all"). ``timers`` accumulates wall seconds spent in
    ``"physics"`` (building, stepping and querying the world) and ``"rendering"``.

    ``perception``: ``ground_truth`` (the paper's simulation: exact images, and every
    object's mask and pose in the observation) or ``image`` (what a robot gets: images
    through the sensor model ``sensor``, ``target_views`` reference images of the target,
    and no ground truth; the backend still knows the truth for :meth:`status` and the
    metrics, and :meth:`observe_with_truth` gives both, for making training data).

    Two ablation stages, with ``perception="image"`` only (a ValueError otherwise), let a
    study measure what each stage of the image pipeline costs on the same heaps:
    ``masks="true"`` (default ``"learned"``) puts the simulator's visible masks with their
    true object ids and the target's id in the observation's ``given``
    (:class:`~primitives.types.GivenSegmentation`: no poses, meshes or amodal masks), so
    ``segment`` and ``recognize_target`` with ``method: auto`` take them instead of the
    learned segmenter and recognizer, and the grasps are still planned on the images;
    ``sensor_noise=False`` (default True) gives the exact rendering (nothing drawn, no
    dropout) and noise-free target views (the same poses as the noisy ones).
    """

    name = "pybullet"

    def __init__(
        self,
        object_set: ObjectSet | str | None = None,
        bin: BinGeometry = DEFAULT_BIN,
        width: int = 320,
        height: int = 240,
        split: SplitQuery = "all",
        camera_height: float = 0.75,
        physics: PhysicsConfig | None = None,
        heap_config: HeapConfig | None = None,
        rollout_config: RolloutConfig | None = None,
        perception: Perception = "ground_truth",
        sensor: SensorNoise | None = None,
        target_views: int = 5,
        masks: Masks = "learned",
        sensor_noise: bool = True,
    ) -> None:
        if perception not in PERCEPTIONS:
            raise ValueError(f"unknown perception {perception!r} (known: {', '.join(PERCEPTIONS)})")
        check_ablation(perception, masks, sensor_noise)
        self.perception: Perception = perception
        self.masks: Masks = masks
        self.sensor_noise = sensor_noise
        self.sensor = sensor if sensor is not None else SensorNoise()
        self.n_target_views = int(target_views)
        self._sensor_rng = np.random.default_rng(0)
        self._views: tuple = ()
        self._views_world: World | None = None  # the empty bin the views are rendered in
        if isinstance(object_set, str):
            from backends.pybullet.user_objects import open_object_set

            object_set = open_object_set(object_set, bin=bin)
        if object_set is None:
            object_set = default_object_set()
        self.object_set = object_set
        self.object_set.keys(split)  # validates the split name
        self.bin = bin
        self.split: SplitQuery = split
        self.heap_config = heap_config if heap_config is not None else HeapConfig()
        self.rollout_config = rollout_config if rollout_config is not None else RolloutConfig()
        self.camera = Camera.overhead(bin, width, height, camera_height)
        self.max_heap_size = max_heap_size(bin.inner_size)
        self.timers: dict[str, float] = {"physics": 0.0, "rendering": 0.0}
        self.world = World(bin, physics)
        self.heap: Heap | None = None
        self._rng = np.random.default_rng(0)
        self._pending: ActionResult | None = None
        self._target_extracted = False

    # ---- the object set ----------------------------------------------------------------

    @property
    def notes(self) -> tuple[str, ...]:
        """What loading the object set repaired (a user's mesh that was not watertight),
        one line each, for the command line to show once."""
        return tuple(getattr(self.object_set, "notes", ()))

    @property
    def object_set_spec(self) -> str | None:
        """What ``object_set=`` (and ``--objects``) takes to make this set again in another
        process: a built-in set's name, the absolute path of a user's folder or file; None
        for a set made in Python that no name gives (a reduced ``ObjectSet(...)``)."""
        from backends.pybullet.objects import OBJECT_SETS

        source = getattr(self.object_set, "source", None)
        if source is not None:
            return str(Path(source).resolve())
        named = OBJECT_SETS.get(self.object_set.name)
        return self.object_set.name if named is not None and named() is self.object_set else None

    def object_set_stamp(self) -> dict[str, str]:
        """The stamp a heap file records of the set its heaps were drawn from:
        ``{"name", "digest"}`` (``ObjectSet.digest``), and for a user's set the ``path``
        it was loaded from (absolute; ``name`` is the path as given)."""
        return object_set_stamp(self.object_set)

    # ---- heaps -------------------------------------------------------------------------

    def generate_heap(self, n: int, seed: int, reset: bool = True) -> Heap:
        """A new heap of ``n`` objects from ``seed`` (deterministic); the backend is reset to it
        (unless not ``reset``: when only the heap is wanted, as in a dataset's generation).

        Raises ValueError if ``n`` < 1 or larger than :attr:`max_heap_size`.
        """
        check_heap_size(n, self.max_heap_size)
        t0 = time.perf_counter()
        r0 = self.timers["rendering"]
        heap = generate_heap(
            int(n),
            int(seed),
            self.object_set,
            split=self.split,
            config=self.heap_config,
            world=self.world,
            camera=self.camera,
            timers=self.timers,
        )
        self.timers["physics"] += time.perf_counter() - t0 - (self.timers["rendering"] - r0)
        if reset:
            self.reset(heap)
        else:
            self.heap = None  # the world holds the heap as generated, not as a reset makes it
        return heap

    def make_heap(
        self,
        models: Sequence[str],
        poses: np.ndarray,
        seed: int = 0,
        settle: bool = True,
    ) -> Heap:
        """A heap from explicit models and poses ((N,7): position m, quaternion xyzw).

        The objects are placed as given, optionally left to settle, then masks are rendered
        and the most occluded object becomes the target. The backend is reset to the heap.
        Raises ValueError, before placing anything, for two objects at the same position
        (the physics would throw them apart; see ``heaps.check_positions_apart``).
        """
        poses = np.asarray(poses, dtype=float).reshape(-1, 7)
        if len(poses) != len(models):
            raise ValueError(f"{len(models)} models but {len(poses)} poses")
        check_heap_size(len(models), self.max_heap_size)
        for key in models:
            if key not in self.object_set:
                raise ValueError(f"unknown object model {key!r} in heap")
        check_positions_apart(models, poses, self._solid_contains(models, poses))
        t0 = time.perf_counter()
        r0 = self.timers["rendering"]
        self._build(models, poses)
        if settle:
            self.world.settle(max_steps=self.heap_config.final_max_steps)
        heap = finish_heap(self.world, self.camera, int(seed), tuple(models), self.timers)
        self.timers["physics"] += time.perf_counter() - t0 - (self.timers["rendering"] - r0)
        self.reset(heap)
        return heap

    def _solid_contains(self, models: Sequence[str], poses: np.ndarray):
        """``contains(i, point)``: whether the world ``point`` lies inside object ``i``'s
        solid (its convex parts) at ``poses[i]``."""
        from backends.pybullet.decomposition import inside_parts

        def contains(i: int, point: np.ndarray) -> bool:
            R = quat_to_matrix(poses[i][3:])
            local = (np.asarray(point, dtype=float) - poses[i][:3]) @ R
            parts = self.object_set.model(models[i]).convex_parts
            return bool(inside_parts(local[None, :], parts)[0])

        return contains

    def _build(self, models: Sequence[str], poses: np.ndarray) -> None:
        for key in models:
            if key not in self.object_set:
                raise ValueError(f"unknown object model {key!r} in heap")
        self.world.clear()
        for oid, (key, pose) in enumerate(zip(models, poses, strict=True)):
            self.world.add_object(oid, self.object_set.model(key), pose[:3], pose[3:])

    def check_heap(self, heap: Heap) -> None:
        """Raise ValueError, saying which object and why, if ``heap`` cannot be loaded here:
        a model not in this backend's object set, or a pose that is no resting pose (a
        position more than 1 m from the bin, a quaternion not of unit length). Two objects
        at the same position are refused earlier, when the :class:`Heap` is made."""
        reach = max(self.bin.inner_size) / 2 + 1.0
        xyz = heap.poses[:, :3]
        norms = np.sqrt(np.sum(heap.poses[:, 3:] * heap.poses[:, 3:], axis=1))
        off = (np.abs(xyz[:, :2]).max(axis=1) > reach) | ~((xyz[:, 2] >= -0.1) & (xyz[:, 2] <= 1.0))
        for i, key in enumerate(heap.models):
            if key not in self.object_set:  # the set's own lookup, not a scan of its keys
                msg = f"object {i}: unknown object model {key!r}"
                close = difflib.get_close_matches(key, self.object_set.keys("all"), n=1)
                raise ValueError(msg + (f"; did you mean {close[0]!r}?" if close else ""))
            if off[i]:
                x, y, z = (float(v) for v in xyz[i])
                raise ValueError(
                    f"object {i} ({key}): position ({x:.3f}, {y:.3f}, {z:.3f}) m is not in "
                    "the bin's world"
                )
            if abs(float(norms[i]) - 1.0) > 1e-6:
                raise ValueError(
                    f"object {i} ({key}): orientation quaternion has length {norms[i]:.6g}, not 1"
                )

    # ---- Backend protocol --------------------------------------------------------------

    def reset(self, heap: Heap, seed: int | None = None) -> None:
        """Rebuild the world exactly in ``heap``'s resting state; seed the execution noise.

        The noise rng is seeded from ``seed`` (default ``heap.seed``).
        """
        if not isinstance(heap, Heap):
            raise TypeError(f"PybulletBackend.reset needs a Heap, got {type(heap).__name__}")
        t0 = time.perf_counter()
        self._build(heap.models, heap.poses)
        self.timers["physics"] += time.perf_counter() - t0
        self.heap = heap
        s = heap.seed if seed is None else seed
        self._rng = np.random.default_rng([int(s), NOISE_STREAM])
        self._sensor_rng = np.random.default_rng([int(s), SENSOR_STREAM])
        self._views = ()
        self._pending = None
        self._target_extracted = False

    def _require_heap(self) -> Heap:
        if self.heap is None:
            raise RuntimeError("the backend has no heap: call reset(heap) first")
        return self.heap

    def observe(self) -> Observation:
        """RGB-D image of the bin: with ground truth for every object still in it, or (with
        ``perception="image"``) through the sensor model (exact with ``sensor_noise``
        off), with the target's reference views and no ground truth; with ``masks="true"``
        the true visible masks and target id in ``given``."""
        if self.perception == "ground_truth":
            return self._observe()
        obs = self.observe_with_truth(noisy=self.sensor_noise)
        given = given_segmentation(obs.ground_truth) if self.masks == "true" else None
        return dataclasses.replace(obs, ground_truth=None, given=given)

    def observe_with_truth(self, noisy: bool = True) -> Observation:
        """The observation through the sensor model (``noisy``) and its ground truth, with
        the target's reference views: what training data is made of."""
        obs = self._observe()
        if noisy:
            t0 = time.perf_counter()
            rgb, depth = self.sensor.apply(obs.rgb, obs.depth, obs.K, self._sensor_rng)
            self.timers["rendering"] += time.perf_counter() - t0
            obs = dataclasses.replace(obs, rgb=rgb, depth=depth)
        return dataclasses.replace(obs, target_views=self.target_views())

    def target_views(self) -> tuple:
        """``target_views`` reference images of the heap's target alone (made once a reset,
        from the reset seed; see :mod:`backends.pybullet.views`); with ``sensor_noise``
        off, the same views without the sensor's colour noise."""
        heap = self._require_heap()
        if not self._views and self.n_target_views > 0:
            t0 = time.perf_counter()
            rng = np.random.default_rng([int(heap.seed), SENSOR_STREAM, 1])
            model = self.object_set.model(heap.models[heap.target])
            if self._views_world is None:
                self._views_world = World(self.bin, self.world.physics)
            self._views = render_target_views(
                model,
                self.n_target_views,
                rng,
                self.bin,
                self.camera,
                self.sensor if self.sensor_noise else _DrawsOnly(self.sensor),
                world=self._views_world,
            )
            self.timers["rendering"] += time.perf_counter() - t0
        return self._views

    def _observe(self) -> Observation:
        heap = self._require_heap()
        t0 = time.perf_counter()
        r0 = self.timers["rendering"]
        w = self.world
        ids = sorted(w.bodies)
        poses = {oid: w.pose_matrix(oid) for oid in ids}
        verts = {
            oid: np.asarray(w.models[oid].mesh.vertices) @ T[:3, :3].T + T[:3, 3]
            for oid, T in poses.items()
        }
        frame = render_frame(
            self.camera,
            w.client,
            {oid: w.bodies[oid] for oid in ids},
            verts,
            render=w.render,
            amodal=False,
        )
        objects = tuple(
            ObjectState(
                id=oid,
                model=w.models[oid].key,
                pose=poses[oid],
                modal=frame.modal[oid],
                silhouette=partial(
                    amodal_mask,
                    self.camera,
                    w.parts_world(oid) if w.models[oid].parts else verts[oid],
                    frame.modal[oid],
                ),
                mesh=w.models[oid].mesh,
                mass=w.models[oid].mass,
            )
            for oid in ids
        )
        target = heap.target if heap.target in w.bodies else None
        obs = Observation(
            rgb=frame.rgb,
            depth=frame.depth,
            K=self.camera.K.copy(),
            T_world_camera=self.camera.T_world_camera.copy(),
            bin=self.bin,
            ground_truth=GroundTruth(objects=objects, target_id=target),
        )
        self.timers["rendering"] = r0 + time.perf_counter() - t0
        return obs

    def start(self, action: Action) -> None:
        """Execute ``action`` to completion (this backend never leaves one running)."""
        heap = self._require_heap()
        t0 = time.perf_counter()
        touched = action.object_id if self.perception == "ground_truth" else self.touched(action)
        if touched is None:
            result = ActionResult(
                action, "nothing", message=f"no object under the {action.primitive}"
            )
        else:
            real = dataclasses.replace(action, object_id=touched)
            result = rollouts.execute(self.world, real, self._rng, self.rollout_config)
            result = dataclasses.replace(result, action=action, touched=touched)
        self.timers["physics"] += time.perf_counter() - t0
        if result.lifted is not None and result.lifted == heap.target:
            self._target_extracted = True
        self._pending = result

    def poll(self) -> ActionResult | None:
        """The last action's result, once; None afterwards (and before any action)."""
        r, self._pending = self._pending, None
        return r

    def status(self) -> BackendStatus:
        heap = self._require_heap()
        return BackendStatus(
            target_extracted=self._target_extracted,
            target_in_bin=heap.target in self.world.bodies,
            objects_in_bin=len(self.world.bodies),
            target_id=heap.target,
        )

    def touched(self, action: Action) -> int | None:
        """The object an action physically acts on (an action from image-only perception
        names a mask, not an object): the first object a ray meets along the suction
        approach, down the jaw centre's approach (else across the jaws' closing line), or
        down the push line. None if there is none."""
        w = self.world
        if action.primitive == "push":
            s, e = np.asarray(action.start), np.asarray(action.end)
            pts = s + np.linspace(0.0, 1.0, 16)[:, None] * (e - s)
            starts = pts + [0.0, 0.0, 0.3]
            ends = pts - [0.0, 0.0, 0.05]
        elif action.primitive == "suction":
            pt, app = np.asarray(action.point), np.asarray(action.approach)
            starts, ends = [pt - 0.05 * app], [pt + 0.03 * app]
        else:
            c, app = np.asarray(action.center), np.asarray(action.approach)
            half = np.asarray(action.axis) * action.width / 2
            starts, ends = [c - 0.1 * app, c + half, c - half], [c + 0.03 * app, c - half, c + half]
        hits = p.rayTestBatch(
            np.asarray(starts).tolist(), np.asarray(ends).tolist(), physicsClientId=w.client
        )
        for h in hits:
            oid = w.object_id_of_body(h[0]) if h[0] >= 0 else None
            if oid is not None:
                return oid
        return None

    def close(self) -> None:
        """Disconnect from pybullet (idempotent)."""
        self.world.close()
        if self._views_world is not None:
            self._views_world.close()

    # ---- extras ------------------------------------------------------------------------

    def mesh_of(self, object_id: int) -> Mesh:
        """The convex mesh (object frame) of heap object ``object_id``, in the bin or not."""
        heap = self._require_heap()
        if not 0 <= object_id < len(heap.models):
            raise KeyError(object_id)
        return self.object_set.model(heap.models[object_id]).mesh

    def object_ids_in_bin(self) -> list[int]:
        """Ids (heap indices) of the objects still in the bin, ascending."""
        return sorted(self.world.bodies)

    def __enter__(self) -> PybulletBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
