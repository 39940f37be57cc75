"""The perception service the leaves share: segmentation and target recognition.

``Perception`` is handed to every leaf by ``tree.setup(perception=...)`` (the episode
runner makes one if none is given). It runs the image-only methods on an observation and
memoises per observation; the learned models are loaded on first use, from the shipped
checkpoints (``models/``) unless told otherwise. A missing or corrupt checkpoint is a
:class:`~bt_search.errors.SearchError` naming the file. The method ``given`` takes the
simulator's visible masks and target id that an ablation run puts in
``Observation.given`` in place of the learned models (docs/perception.md, Ablation stages).
"""

from __future__ import annotations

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
