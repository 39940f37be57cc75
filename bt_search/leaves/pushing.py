"""Pushing: the paper's push policy and its streak guard."""

from __future__ import annotations

import py_trees

from bt_search.language.args import Arg
from bt_search.language.leaf import Leaf
from bt_search.leaves.grasping import OBJECT_FILTERS, select_objects
from bt_search.leaves.words import counted, named

Status = py_trees.common.Status

# where the push line runs through (plan_push, human_select)
CENTER_ARG = Arg(
    "center",
    str,
    "auto",
    "push line through: ground_truth centre of mass (sim), visible surface centroid",
    choices=("auto", "ground_truth", "visible"),
)


class PlanPush(Leaf, leaf_name="plan_push"):
    """Walk the priority list and take the first valid push (quality 1).

    A push runs from a collision-free start through the object's centre of mass towards
    the most free point of the bin. SUCCESS: ``action`` holds the push. FAILURE: no
    object on the list can be pushed (failure mode ``no_action``).
    """

    ARGS = (
        Arg(
            "objects",
            str,
            "all",
            "which entries of the priority list to consider",
            choices=OBJECT_FILTERS,
        ),
        CENTER_ARG,
    )
    READS = ("observation", "priority", "masks", "target_id")
    WRITES = ("action",)
    FAILURE_MODE = "no_action"

    def update(self) -> Status:
        obs = self.bb.observation
        planner = self.services["planner"]
        masks = {m.id: m for m in self.bb.masks}
        reasons = []
        for object_id in select_objects(self.bb.priority, self.bb.target_id, self.args["objects"]):
            push, reason = planner.push(obs, masks[object_id], self.args["center"])
            if push is not None:
                self.bb.action = push
                self.feedback_message = f"push {named(obs, object_id)}"
                return Status.SUCCESS
            reasons.append(f"{object_id}: {reason}")
        self.bb.action = None
        self.feedback_message = "no valid push" + (f" ({reasons[0]})" if reasons else "")
        return Status.FAILURE


class PushStreakBelow(Leaf, leaf_name="push_streak_below"):
    """Guard: SUCCESS while fewer than ``max`` pushes were made in a row, else FAILURE.

    With the paper's max 3, a 4th consecutive push fails the search (``push_streak``).
    """

    ARGS = (Arg("max", int, 3, "most consecutive pushes", minimum=0),)
    READS = ("episode",)
    FAILURE_MODE = "push_streak"

    def update(self) -> Status:
        streak = self.bb.episode.push_streak
        ok = streak < self.args["max"]
        self.feedback_message = f"{counted(streak, 'push', 'pushes')} in a row" + (
            "" if ok else " (limit)"
        )
        return Status.SUCCESS if ok else Status.FAILURE
