"""Perception leaves: look at the bin, segment it, find the target."""

from __future__ import annotations

import py_trees

from bt_search.errors import SearchError
from bt_search.language.args import Arg
from bt_search.language.leaf import Leaf
from primitives.types import ObjectMask

Status = py_trees.common.Status

SEGMENT_METHODS = ("auto", "ground_truth")
RECOGNIZE_METHODS = ("auto", "ground_truth")


class Observe(Leaf, leaf_name="observe"):
    """Take an RGB-D image of the bin (and ground truth, where the backend has it).

    SUCCESS: ``observation`` holds the new image. Never fails on a working backend.
    """

    READS = ("episode",)
    WRITES = ("observation", "masks", "target_id", "priority", "action")

    def update(self) -> Status:
        episode = self.bb.episode
        obs = self.backend.observe()
        self.bb.observation = obs
        # a new look invalidates everything derived from the previous one
        self.bb.masks = ()
        self.bb.target_id = None
        self.bb.priority = ()
        self.bb.action = None
        n = len(obs.ground_truth.objects) if obs.ground_truth is not None else "?"
        self.feedback_message = f"step {episode.n_actions}: {n} objects in the bin"
        return Status.SUCCESS


def _resolve(method: str, obs, what: str) -> str:
    if method == "auto":
        if obs.ground_truth is not None:
            return "ground_truth"
        raise SearchError(
            f"{what} method 'auto' on a backend without ground truth needs the learned "
            "perception pipeline, which is not part of this build"
        )
    return method


class Segment(Leaf, leaf_name="segment"):
    """Split the image into object masks, one per visible object.

    ``ground_truth`` uses the simulator's modal masks (the paper's simulation skips
    perception); ``auto`` picks ground truth where the backend has it.
    SUCCESS: ``masks`` holds the visible objects (possibly none).
    """

    ARGS = (
        Arg("method", str, "auto", "where masks come from", choices=SEGMENT_METHODS),
        Arg(
            "min_area",
            int,
            30,
            "smallest visible area (pixels) that counts as an object",
            minimum=1,
        ),
    )
    READS = ("episode", "observation")
    WRITES = ("masks",)

    def update(self) -> Status:
        obs = self.bb.observation
        _resolve(self.args["method"], obs, "segment")
        with self.bb.episode.timed("perception"):
            masks = tuple(
                m
                for m in (ObjectMask.from_mask(o.id, o.modal) for o in obs.ground_truth.objects)
                if m.area >= self.args["min_area"]
            )
        self.bb.masks = masks
        self.feedback_message = f"{len(masks)} visible objects"
        return Status.SUCCESS


class RecognizeTarget(Leaf, leaf_name="recognize_target"):
    """Score every mask against the target and mark the best one if it clears ``threshold``.

    SUCCESS always (a search goes on when the target is hidden): ``target_id`` is the id
    of the recognised mask or None, and each mask carries its score.
    """

    ARGS = (
        Arg("method", str, "auto", "how masks are scored", choices=RECOGNIZE_METHODS),
        Arg("threshold", float, 0.9, "t_r: the least score that counts as the target", minimum=0.0),
    )
    READS = ("observation", "masks")
    WRITES = ("masks", "target_id")

    def update(self) -> Status:
        obs = self.bb.observation
        _resolve(self.args["method"], obs, "recognize_target")
        target = obs.ground_truth.target_id
        masks = tuple(
            ObjectMask(m.id, m.mask, m.area, m.centroid, 1.0 if m.id == target else 0.0)
            for m in self.bb.masks
        )
        best = max(masks, key=lambda m: m.score, default=None)
        found = best is not None and best.score >= self.args["threshold"]
        self.bb.masks = masks
        self.bb.target_id = best.id if found else None
        self.feedback_message = f"target is object {best.id}" if found else "target not visible"
        return Status.SUCCESS
