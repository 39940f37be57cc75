"""Conditions and guards: the episode's termination criteria (paper, Sec. IV)."""

from __future__ import annotations

import py_trees

from bt_search.language.args import Arg
from bt_search.language.leaf import Leaf
from bt_search.leaves.ranking import occluder_scores
from bt_search.leaves.words import named

Status = py_trees.common.Status


class TargetExtracted(Leaf, leaf_name="target_extracted"):
    """SUCCESS once the target has been grasped out of the bin, else FAILURE."""

    READS = ("episode",)

    def update(self) -> Status:
        done = self.bb.episode.target_extracted or bool(self.backend.status().target_extracted)
        self.feedback_message = "target extracted" if done else "target still in the bin"
        return Status.SUCCESS if done else Status.FAILURE


class TargetInBin(Leaf, leaf_name="target_in_bin"):
    """SUCCESS while the target is in the bin (or the backend cannot tell).

    FAILURE (``target_lost``) once the target left the bin by an action that was not a
    grasp on it.
    """

    READS = ("episode",)
    FAILURE_MODE = "target_lost"

    def update(self) -> Status:
        status = self.backend.status()
        lost = status.target_in_bin is False and not status.target_extracted
        self.feedback_message = "target left the bin" if lost else "target in the bin"
        return Status.FAILURE if lost else Status.SUCCESS


class TargetVisible(Leaf, leaf_name="target_visible"):
    """SUCCESS if a mask was recognised as the target in this look, else FAILURE."""

    READS = ("observation", "target_id")

    def update(self) -> Status:
        target = self.bb.target_id
        found = target is not None
        self.feedback_message = (
            f"target is {named(self.bb.observation, target)}" if found else "hidden"
        )
        return Status.SUCCESS if target is not None else Status.FAILURE


class TargetUncovered(Leaf, leaf_name="target_uncovered"):
    """SUCCESS if the target is seen and no visible object lies on it, else FAILURE.

    "Lies on it" is what ``rank_objects: {order: occluders_first}`` ranks first: another
    object's pixels border the target's visible mask and are nearer the camera there
    (:func:`~bt_search.leaves.ranking.occluder_scores`; masks and depth only).
    """

    READS = ("observation", "masks", "target_id")

    def update(self) -> Status:
        masks = list(self.bb.masks)
        target = next((m for m in masks if m.id == self.bb.target_id), None)
        if target is None:
            self.feedback_message = "the target is not seen"
            return Status.FAILURE
        on_top = occluder_scores(masks, target.mask, self.bb.observation.depth)
        if on_top:
            self.feedback_message = "on the target: " + " ".join(map(str, sorted(on_top)))
            return Status.FAILURE
        self.feedback_message = "nothing lies on the target"
        return Status.SUCCESS


class WithinStepLimit(Leaf, leaf_name="within_step_limit"):
    """Guard: SUCCESS while fewer timesteps than the limit have passed, else FAILURE.

    The limit is ``max`` if given, else ``per_object`` x N (N = objects at the start;
    the paper's 2N). FAILURE is failure mode ``step_limit``.
    """

    ARGS = (
        Arg("per_object", int, 2, "timesteps allowed per object at the start", minimum=1),
        Arg("max", int, None, "a fixed limit instead of per_object x N", minimum=1),
    )
    READS = ("episode",)
    FAILURE_MODE = "step_limit"

    def update(self) -> Status:
        episode = self.bb.episode
        limit = self.args["max"] or self.args["per_object"] * episode.heap_size
        ok = episode.n_actions < limit
        self.feedback_message = f"{episode.n_actions}/{limit} timesteps"
        return Status.SUCCESS if ok else Status.FAILURE
