"""The planning service the leaves share: grasp and push policies over one observation.

``GraspPlanner`` is handed to every leaf by ``tree.setup(planner=...)``. It turns an
observation into the inputs of the pure policies in ``primitives`` (a heightmap of the
bin, an object's mesh and pose, its visible pixels) and memoises per observation, so
that ``plan_grasp``, ``plan_push`` and the reward bookkeeping of ``execute`` ask for the
same grasp only once per timestep.

``method="mesh"`` is the paper's simulation planner (precomputed grasps on the object's
mesh, at its ground-truth pose, filtered for collisions against the observed heightmap);
``method="image"`` is the robot's planner: the GQ-CNN policies of
``primitives.learned.gqcnn`` on the depth image, sampling inside the object's mask from
:meth:`GraspPlanner.observe_masks` (the shipped checkpoints, loaded once per process).
"""

from __future__ import annotations

import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from bt_search.errors import PlannerUnavailableError, SearchError
from primitives.geometry import deproject_depth
from primitives.grasp_database import GraspDatabase
from primitives.grasp_parallel_jaw import ParallelJawSpec, plan_parallel_jaw
from primitives.grasp_suction import SuctionSpec, plan_suction
from primitives.heightmap import Heightmap, heightmap_from_points
from primitives.push import PushSpec, plan_push
from primitives.types import Action, ObjectMask, Observation, Push

GRASP_POLICIES = ("suction", "parallel_jaw")
PLANNERS = ("auto", "mesh", "image")
CANDIDATES_K = 5  # how many of an image plan's scored candidates :meth:`candidates` gives


def resolve_planner(planner: str, obs: Observation) -> str:
    """``auto`` -> ``mesh`` where the backend gives ground truth, else ``image``."""
    if planner == "auto":
        return "mesh" if obs.ground_truth is not None else "image"
    return planner


_GQCNN_KINDS = {"parallel_jaw": "gqcnn-pj", "suction": "gqcnn-suction"}
_GQCNN: dict[str, object] = {}


def gqcnn_policy(policy: str):
    """The shipped GQ-CNN of a grasp policy, loaded once per process (SearchError, one
    line with the file's path, if its checkpoint is missing or corrupt)."""
    if policy not in _GQCNN_KINDS:
        raise ValueError(f"unknown grasp policy {policy!r}")
    kind = _GQCNN_KINDS[policy]
    if kind not in _GQCNN:
        from primitives.learned.checkpoint import CheckpointError, default_path
        from primitives.learned.gqcnn import load_gqcnn

        try:
            _GQCNN[kind] = load_gqcnn(default_path(kind), kind)
        except (CheckpointError, ValueError) as e:  # ValueError: a malformed BT_SEARCH_CEM
            raise SearchError(str(e)) from None
    return _GQCNN[kind]


class GraspPlanner:
    """Grasp and push planning for one episode's observations, memoised per observation."""

    def __init__(
        self,
        database: GraspDatabase | None = None,
        parallel_jaw: ParallelJawSpec | None = None,
        suction: SuctionSpec | None = None,
        push: PushSpec | None = None,
        heightmap_resolution: float = 0.003,
        cache_dir: Path | None = None,
    ) -> None:
        self.parallel_jaw_spec = parallel_jaw or ParallelJawSpec()
        self.suction_spec = suction or SuctionSpec()
        self.push_spec = push or PushSpec()
        self.database = database or GraspDatabase(
            cache_dir=cache_dir, parallel_jaw=self.parallel_jaw_spec, suction=self.suction_spec
        )
        self.resolution = heightmap_resolution
        self.timers: dict[str, float] = defaultdict(float)
        self._obs: Observation | None = None
        self._heightmap: Heightmap | None = None
        self._points: np.ndarray | None = None  # (H,W,3) world points of the depth image
        self._grasps: dict[tuple[int, str, str], tuple[Action | None, str]] = {}
        self._masks: dict[int, ObjectMask] = {}
        self._depth_image = None  # the image planner's prepared depth (per observation)
        # (mask id, policy) -> (policy object, its ``last``: the plan's scored candidates)
        self._scored: dict[tuple[int, str], tuple[object, tuple]] = {}

    # -- per-observation memo -------------------------------------------------------
    def _for(self, obs: Observation) -> None:
        if obs is not self._obs:
            self._obs = obs
            self._heightmap = None
            self._points = None
            self._grasps = {}
            self._masks = {}
            self._depth_image = None
            self._scored = {}

    def observe_masks(self, obs: Observation, masks: tuple[ObjectMask, ...]) -> None:
        """The segmentation of ``obs``: the image planner plans on these masks by id."""
        self._for(obs)
        self._masks = {m.id: m for m in masks}

    def mask(self, obs: Observation, object_id: int) -> ObjectMask:
        """The mask of ``object_id`` in ``obs`` (KeyError if it was not segmented)."""
        self._for(obs)
        return self._masks[object_id]

    def _world_points(self, obs: Observation) -> np.ndarray:
        """(H,W,3) world points of the depth image, deprojected once per observation (the
        heightmap and every push share them)."""
        self._for(obs)
        if self._points is None:
            self._points = deproject_depth(obs.depth, obs.K, obs.T_world_camera)
        return self._points

    def heightmap(self, obs: Observation) -> Heightmap:
        """The bin as a top-surface heightmap (walls included), built once per observation."""
        self._for(obs)
        if self._heightmap is None:
            t0 = time.perf_counter()
            xmin, xmax, ymin, ymax = obs.bin.bounds
            m = obs.bin.wall_thickness + 0.02
            self._heightmap = heightmap_from_points(
                self._world_points(obs).reshape(-1, 3),
                (xmin - m, xmax + m, ymin - m, ymax + m),
                resolution=self.resolution,
                floor_z=obs.bin.floor_z,
            )
            self.timers["planning"] += time.perf_counter() - t0
        return self._heightmap

    # -- grasps ---------------------------------------------------------------------
    def grasp(
        self,
        obs: Observation,
        object_id: int,
        policy: str,
        planner: str = "auto",
        exclude: tuple[tuple[float, float, float], ...] = (),
    ) -> tuple[Action | None, str]:
        """The best grasp of one policy on one object now, or None and the reason.

        ``exclude``: world points (jaw centres, suction contacts) of grasps that failed;
        grasps within 1 cm of one are not chosen.
        """
        method = resolve_planner(planner, obs)
        self._for(obs)
        key = (object_id, policy, method, exclude)
        if key in self._grasps:
            return self._grasps[key]
        if method == "image":
            result = self._image_grasp(obs, object_id, policy, exclude)
            self._grasps[key] = result
            return result
        gt = obs.ground_truth
        if gt is None:
            raise PlannerUnavailableError(
                "planner 'mesh' needs ground-truth poses (a simulated bin)"
            )
        hm = self.heightmap(obs)
        t0 = time.perf_counter()
        o = gt.by_id(object_id)
        if policy == "parallel_jaw":
            grasps = self.database.parallel_jaw(o.mesh)
            result = plan_parallel_jaw(
                grasps,
                o.pose,
                hm,
                object_id,
                spec=self.parallel_jaw_spec,
                exclude=np.asarray(exclude) if exclude else None,
            )
        elif policy == "suction":
            grasps = self.database.suction(o.mesh)
            result = plan_suction(
                grasps,
                o.pose,
                o.mass,
                hm,
                object_id,
                spec=self.suction_spec,
                seed=object_id,
                exclude=np.asarray(exclude) if exclude else None,
            )
        else:
            raise ValueError(f"unknown grasp policy {policy!r}")
        self.timers["planning"] += time.perf_counter() - t0
        self._grasps[key] = result
        return result

    def _image_grasp(
        self,
        obs: Observation,
        object_id: int,
        policy: str,
        exclude: tuple[tuple[float, float, float], ...],
    ) -> tuple[Action | None, str]:
        """The GQ-CNN policy of ``policy`` on the object's mask in the depth image."""
        try:
            mask = self.mask(obs, object_id)
        except KeyError:
            raise PlannerUnavailableError(
                f"planner 'image' needs the mask of object {object_id}: segment the "
                "observation first"
            ) from None
        net = gqcnn_policy(policy)
        t0 = time.perf_counter()
        if self._depth_image is None:
            from primitives.learned.gqcnn import DepthImage

            self._depth_image = DepthImage.of(obs.depth, obs.K, obs.T_world_camera, obs.bin.floor_z)
        result = net.plan(
            self._depth_image,
            obs.K,
            obs.T_world_camera,
            mask.mask,
            object_id,
            floor_z=obs.bin.floor_z,
            seed=object_id,
            exclude=np.asarray(exclude) if exclude else None,
        )
        self.timers["planning"] += time.perf_counter() - t0
        if result[0] is not None:  # a plan that chose a grasp set net.last (a failed one did not)
            self._scored[(int(object_id), policy)] = (net, net.last)
        return result

    def candidates(
        self, obs: Observation, k: int = CANDIDATES_K
    ) -> dict[tuple[int, str], list[Action]]:
        """The ``k`` best scored candidates of each image plan made on ``obs``, keyed by
        (mask id, policy), best first (the first is the grasp the plan chose), each an
        Action with its quality, as the GQ-CNN policy scored it
        (:meth:`~primitives.learned.gqcnn.GQCNNPolicy.top`); the latest plan of a key
        where one was planned again (other excluded points). Empty for mesh plans, for a
        plan that found no grasp, and for any observation but the one planned last. Only
        reads what the plans kept: no plan's choice, no random draw changes (a trace and
        the pictures show it)."""
        if obs is not self._obs:
            return {}
        return {key: net.top(k, last) for key, (net, last) in self._scored.items()}

    def best_grasp(
        self,
        obs: Observation,
        object_id: int,
        policies: tuple[str, ...] = GRASP_POLICIES,
        planner: str = "auto",
        exclude: dict[str, tuple[tuple[float, float, float], ...]] | None = None,
    ) -> tuple[Action | None, str]:
        """The better of the policies' grasps on one object (the paper's action selector).

        ``exclude``: policy -> points of its grasps that failed (see :meth:`grasp`).
        """
        best: Action | None = None
        reasons = []
        for policy in policies:
            action, reason = self.grasp(
                obs, object_id, policy, planner, (exclude or {}).get(policy, ())
            )
            if action is None:
                reasons.append(f"{policy}: {reason}")
            elif best is None or action.quality > best.quality:
                best = action
        return best, "; ".join(reasons) if best is None else ""

    # -- pushes ---------------------------------------------------------------------
    def push(
        self, obs: Observation, mask: ObjectMask, center: str = "auto"
    ) -> tuple[Push | None, str]:
        """The paper's push on one object: through its centre of mass towards the freest point.

        ``center``: ``ground_truth`` pushes through the simulator's centre of mass (the
        paper's simulation), ``visible`` through the centroid of the object's visible
        surface (what a camera sees), ``auto`` the first where the backend has it.
        """
        hm = self.heightmap(obs)
        t0 = time.perf_counter()
        points = self._world_points(obs)[mask.mask]
        points = points[np.isfinite(points).all(axis=1)]
        if len(points) == 0:
            return None, "no depth on the object's visible pixels"
        if center == "ground_truth" and obs.ground_truth is None:
            raise PlannerUnavailableError("center 'ground_truth' needs a simulated bin")
        if center != "visible" and obs.ground_truth is not None:
            com = obs.ground_truth.by_id(mask.id).pose[:3, 3]
        else:
            com = points.mean(axis=0)
        footprint = points[:: max(1, len(points) // 400), :2]
        result = plan_push(mask.id, com, footprint, hm, obs.bin, spec=self.push_spec)
        self.timers["planning"] += time.perf_counter() - t0
        return result
