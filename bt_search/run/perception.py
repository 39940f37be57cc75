"""The perception service the leaves share: segmentation, target recognition, occupancy.

``Perception`` is handed to every leaf by ``tree.setup(perception=...)`` (the episode
runner makes one if none is given). It runs the image-only methods on an observation and
memoises per observation; the learned models are loaded on first use, from the shipped
checkpoints (``models/``) unless told otherwise. A missing or corrupt checkpoint is a
:class:`~bt_search.errors.SearchError` naming the file. The method ``given`` takes the
simulator's visible masks and target id that an ablation run puts in
``Observation.given`` in place of the learned models (docs/perception.md, Ablation stages).

Occupancy (:meth:`Perception.occupancy`, docs/perception.md, Occupancy) predicts where
the target's whole silhouette lies from the depth image and a descriptor of the target's
shape: from its reference views where the observation has them (image-only perception, a
robot), else from the target's mesh in the ground truth (the paper's simulation), and from
where the target shows: its colour in the image, or its visible mask in the ground truth.
It never reads the target's pose or its amodal mask, so ground-truth runs predict from
what a camera sees, as image-only runs do.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bt_search.errors import SearchError
from primitives.types import ObjectMask, Observation

SEGMENT_METHODS = ("auto", "ground_truth", "given", "learned", "classical")
RECOGNIZE_METHODS = ("auto", "ground_truth", "given", "siamese")

_GIVEN_NEEDS = "the ablation's true masks (the simulated bin's --perception image --masks true)"


def resolve_segment(method: str, obs: Observation) -> str:
    """``auto`` -> ground truth where the backend gives it, else the given (oracle) masks
    where the ablation gives them (``obs.given``), else the learned segmenter."""
    if method == "auto":
        if obs.given is not None and obs.ground_truth is None:  # ground truth wins
            return "given"
        return "ground_truth" if obs.ground_truth is not None else "learned"
    if method == "ground_truth" and obs.ground_truth is None:
        raise SearchError("segment method 'ground_truth' needs a simulated bin with ground truth")
    if method == "given" and obs.given is None:
        raise SearchError(f"segment method 'given' needs {_GIVEN_NEEDS}")
    return method


def resolve_recognize(method: str, obs: Observation) -> str:
    """``auto`` -> ground truth where the backend gives it, else the given target id where
    the ablation gives it (``obs.given``), else the Siamese recognizer."""
    if method == "auto":
        if obs.given is not None and obs.ground_truth is None:  # ground truth wins
            return "given"
        return "ground_truth" if obs.ground_truth is not None else "siamese"
    if method == "ground_truth" and obs.ground_truth is None:
        raise SearchError(
            "recognize_target method 'ground_truth' needs a simulated bin with ground truth"
        )
    if method == "given" and obs.given is None:
        raise SearchError(f"recognize_target method 'given' needs {_GIVEN_NEEDS}")
    return method


_NO_TARGET_SHAPE = (
    "occupancy needs the target's shape: its reference images (the simulated bin makes them "
    "with --perception image; on a robot give --target-images DIR) or the simulator's ground "
    "truth naming the target"
)


@dataclass(frozen=True)
class OccupancyEstimate:
    """Where the target's amodal silhouette lies, predicted for one look: the blackboard
    key ``occupancy`` (written by ``predict_occupancy``).

    ``distribution`` (H,W) float64, sums to 1 (zero outside the bin); ``descriptor`` the
    target descriptor it was predicted with and ``source`` where that came from
    (``views`` or ``mesh``); ``observation`` the look it belongs to (a later look makes it
    stale: compare with ``is``)."""

    observation: Observation = field(repr=False, compare=False)
    distribution: np.ndarray = field(repr=False, compare=False)
    descriptor: np.ndarray = field(repr=False, compare=False)
    source: str = "views"


_LOADED: dict[tuple[str, str], object] = {}
"""(kind, checkpoint path) -> loaded model: a process loads each checkpoint once."""


class Perception:
    """Segmentation and recognition for one episode's observations (see the module doc).

    ``checkpoints``: model kind -> checkpoint path, overriding the shipped ones.
    """

    def __init__(self, checkpoints: dict[str, Path] | None = None) -> None:
        self.checkpoints = dict(checkpoints or {})
        self._obs: Observation | None = None
        self._masks: dict[tuple, tuple[ObjectMask, ...]] = {}
        self._occupancy: OccupancyEstimate | None = None
        self._descriptor: tuple[object, np.ndarray, str] | None = None  # (its key, it, source)

    def _model(self, kind: str, loader):
        from primitives.learned.checkpoint import CheckpointError, default_path

        key = (kind, str(self.checkpoints.get(kind) or default_path(kind)))
        if key not in _LOADED:
            try:
                _LOADED[key] = loader(Path(key[1]))
            except CheckpointError as e:
                raise SearchError(str(e)) from None
        return _LOADED[key]

    def segment(self, obs: Observation, method: str, min_area: int) -> tuple[ObjectMask, ...]:
        """The visible objects as masks: ids are the heap's with ground truth and with the
        given (oracle) masks, else 0..K-1. ``ground_truth`` and ``given`` keep the same
        masks, those of at least ``min_area`` pixels."""
        method = resolve_segment(method, obs)
        if obs is not self._obs:
            self._obs, self._masks = obs, {}
        key = (method, min_area)
        if key in self._masks:
            return self._masks[key]
        if method == "ground_truth":
            masks = tuple(
                m
                for m in (ObjectMask.from_mask(o.id, o.modal) for o in obs.ground_truth.objects)
                if m.area >= min_area
            )
        elif method == "given":
            masks = tuple(m for m in obs.given.masks if m.area >= min_area)
        else:
            labels = self.labels(obs, method)
            area = np.bincount(labels.ravel())
            kept = [k for k in range(1, len(area)) if area[k] >= min_area]
            # ids 0..K-1 in label order: the segments large enough to count
            masks = tuple(ObjectMask.from_mask(i, labels == k) for i, k in enumerate(kept))
        self._masks[key] = masks
        return masks

    def labels(self, obs: Observation, method: str) -> np.ndarray:
        """Label image (H,W) int32 of an image-only segmenter (0: background)."""
        if method == "classical":
            from primitives.segmentation import segment_classical

            return segment_classical(obs.depth, obs.K, obs.T_world_camera, obs.bin)
        if method == "learned":
            from primitives.learned.segmenter import load_segmenter

            model = self._model("segmenter", load_segmenter)
            return model.segment(obs.depth, obs.K, obs.T_world_camera, obs.bin)
        raise SearchError(f"unknown segment method {method!r}")

    def scores(self, obs: Observation, masks: tuple[ObjectMask, ...], method: str) -> list[float]:
        """Each mask's target score in [0, 1]."""
        method = resolve_recognize(method, obs)
        if method in ("ground_truth", "given"):
            truth = obs.ground_truth if method == "ground_truth" else obs.given
            return [1.0 if m.id == truth.target_id else 0.0 for m in masks]
        if method == "siamese":
            if not obs.target_views:
                raise SearchError(
                    "recognize_target method 'siamese' needs reference images of the target "
                    "(the simulated bin makes them with --perception image; on a robot give "
                    "--target-images DIR)"
                )
            from primitives.learned.recognizer import load_recognizer

            model = self._model("recognizer", load_recognizer)
            return [
                float(s) for s in model.scores(obs.rgb, [m.mask for m in masks], obs.target_views)
            ]
        raise SearchError(f"unknown recognize_target method {method!r}")

    def target_descriptor(self, obs: Observation) -> tuple[np.ndarray, str]:
        """The occupancy network's target descriptor and its source (``views``: the
        reference views' masks; ``mesh``: the ground truth's mesh of the target, which
        is shape, not pose), computed once per set of views or target mesh; SearchError
        if the observation has neither."""
        from primitives.learned import occupancy as occ

        if obs.target_views:
            key: object = ("views", obs.target_views)
        elif obs.ground_truth is not None and obs.ground_truth.target_id is not None:
            mesh = obs.ground_truth.by_id(obs.ground_truth.target_id).mesh
            key = ("mesh", mesh.key, obs.K.tobytes(), obs.T_world_camera.tobytes())
        else:
            raise SearchError(_NO_TARGET_SHAPE)
        cached = self._descriptor
        if cached is not None and _same_key(cached[0], key):
            return cached[1], cached[2]
        if key[0] == "views":
            d = occ.descriptor_from_views(obs.target_views, obs.K, obs.T_world_camera, obs.bin)
        else:
            d = occ.descriptor_from_mesh(
                mesh.vertices, mesh.faces, obs.K, obs.T_world_camera, obs.bin, obs.depth.shape
            )
        self._descriptor = (key, d, key[0])
        return d, key[0]

    def occupancy(self, obs: Observation) -> OccupancyEstimate:
        """Where the target's amodal silhouette lies in this look (memoised per
        observation): the occupancy network (``models/occupancy.pt``) on the depth image,
        :meth:`target_descriptor` and the target's evidence plane (its colour in the image
        where there are reference views, else its visible mask in the ground truth)."""
        est = self._occupancy
        if est is not None and est.observation is obs:
            return est
        from primitives.learned.occupancy import load_occupancy, observation_evidence

        descriptor, source = self.target_descriptor(obs)
        model = self._model("occupancy", load_occupancy)
        evidence = observation_evidence(obs, source) if model.net.evidence else None
        dist = model.predict(obs.depth, obs.K, obs.T_world_camera, obs.bin, descriptor, evidence)
        self._occupancy = OccupancyEstimate(obs, dist, descriptor, source)
        return self._occupancy


def _same_key(a: tuple, b: tuple) -> bool:
    """Whether two descriptor keys name the same target: the same views (by identity: an
    episode shows the same tuple at every look) or the same mesh seen by the same camera."""
    if a[0] != b[0]:
        return False
    if a[0] == "views":
        return a[1] is b[1]
    return a == b
