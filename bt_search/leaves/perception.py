"""Perception leaves: look at the bin, segment it, find the target."""

from __future__ import annotations

import py_trees

from bt_search.language.args import Arg
from bt_search.language.leaf import Leaf
from bt_search.leaves.words import counted, named
from bt_search.run.perception import RECOGNIZE_METHODS, SEGMENT_METHODS
from primitives.types import ObjectMask

Status = py_trees.common.Status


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
        if obs.ground_truth is not None:
            in_bin = counted(len(obs.ground_truth.objects), "object")
        else:
            in_bin = "? objects"
        self.feedback_message = f"step {episode.n_actions}: {in_bin} in the bin"
        return Status.SUCCESS


class _Perceiving(Leaf):
    """A leaf that uses the perception service (made here if setup passed none)."""

    @property
    def perception(self):
        service = self.services.get("perception")
        if service is None:
            from bt_search.run.perception import Perception

            service = self.services["perception"] = Perception()
        return service


class Segment(_Perceiving, leaf_name="segment"):
    """Split the image into object masks, one per visible object.

    ``ground_truth`` uses the simulator's modal masks (the paper's simulation skips
    perception); ``learned`` the depth segmenter trained here (``models/segmenter.pt``);
    ``classical`` the depth-discontinuity and connected-region baseline; ``given`` the
    simulator's visible masks that an ablation run hands over without the rest of the
    ground truth (``--masks true``); ``auto`` picks ground truth where the backend has it,
    else the given masks where there are some, else ``learned``.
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
        with self.bb.episode.timed("perception"):
            masks = self.perception.segment(obs, self.args["method"], self.args["min_area"])
        planner = self.services.get("planner")
        if planner is not None:  # the image grasp planner plans on these masks
            planner.observe_masks(obs, masks)
        self.bb.masks = masks
        self.feedback_message = f"{counted(len(masks), 'visible object')}"
        return Status.SUCCESS


class RecognizeTarget(_Perceiving, leaf_name="recognize_target"):
    """Score every mask against the target and mark the best one if it clears ``threshold``.

    ``siamese`` compares each mask's colour crop with the target's reference images
    (``models/recognizer.pt``); ``given`` takes the target id an ablation run hands over
    (``--masks true``); ``auto`` uses ground truth where the backend has it, else the
    given id where there is one, else ``siamese``.

    SUCCESS always (a search goes on when the target is hidden): ``target_id`` is the id
    of the recognised mask or None, and each mask carries its score.
    """

    ARGS = (
        Arg("method", str, "auto", "how masks are scored", choices=RECOGNIZE_METHODS),
        Arg("threshold", float, 0.9, "t_r: the least score that counts as the target", minimum=0.0),
    )
    READS = ("episode", "observation", "masks")
    WRITES = ("masks", "target_id")

    def update(self) -> Status:
        obs = self.bb.observation
        with self.bb.episode.timed("perception"):
            scores = self.perception.scores(obs, self.bb.masks, self.args["method"])
        masks = tuple(
            ObjectMask(m.id, m.mask, m.area, m.centroid, float(s))
            for m, s in zip(self.bb.masks, scores, strict=True)
        )
        best = max(masks, key=lambda m: m.score, default=None)
        found = best is not None and best.score >= self.args["threshold"]
        self.bb.masks = masks
        self.bb.target_id = best.id if found else None
        self.feedback_message = (
            f"target is {named(obs, best.id)}" if found else "target not visible"
        )
        return Status.SUCCESS
