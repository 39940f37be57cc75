"""The human supervisor: a person chooses the object and the primitive (paper, Sec. V)."""

from __future__ import annotations

import time

import py_trees

from bt_search.language.args import Arg
from bt_search.language.leaf import Leaf
from bt_search.leaves.grasping import POLICIES_ARG
from bt_search.leaves.pushing import CENTER_ARG
from bt_search.leaves.words import named
from bt_search.run.supervisor import Choice, Question

Status = py_trees.common.Status


class HumanSelect(Leaf, leaf_name="human_select"):
    """Ask the ``supervisor`` service for an object id and grasp or push, then plan it.

    RUNNING while the person has not answered (the leaf only polls). A grasp is the
    better of the grasp policies on that object with quality at least ``threshold``; a
    push is the paper's push. SUCCESS: ``action`` holds the planned action for
    ``execute``. FAILURE (failure mode ``no_action``): the object is not visible or the
    primitive has no valid action on it (the message says why; under ``retry`` the person
    chooses again next tick), the person gave up, no answer came within ``timeout``
    seconds, or no supervisor was passed to ``setup``.
    """

    ARGS = (
        POLICIES_ARG,
        Arg("threshold", float, 0.0, "least grasp quality accepted", minimum=0.0),
        CENTER_ARG,
        Arg("timeout", float, 600.0, "seconds to wait for an answer, then give up", minimum=0.0),
    )
    READS = ("episode", "observation", "masks", "target_id")
    WRITES = ("action",)
    FAILURE_MODE = "no_action"

    def initialise(self) -> None:
        self._asked: float | None = None

    def update(self) -> Status:
        sup = self.services.get("supervisor")
        if sup is None:
            self.feedback_message = "no supervisor service (bt-search run --supervisor ...)"
            return Status.FAILURE
        masks = {m.id: m for m in self.bb.masks}
        if sup.gave_up:
            self.bb.action = None
            self.feedback_message = f"{sup.name} gave up"
            return Status.FAILURE
        if self._asked is None:
            sup.ask(self._question(masks))
            self._asked = time.monotonic()
        choice = sup.poll()
        if choice is None:
            if time.monotonic() - self._asked > self.args["timeout"]:
                self.bb.action = None
                sup.gave_up = True
                self.feedback_message = f"no answer within {self.args['timeout']:g} s: gave up"
                return Status.FAILURE
            self.feedback_message = f"waiting for {sup.name} (visible: {sorted(masks)})"
            return Status.RUNNING
        self._asked = None
        action, why = self._plan(choice, masks)
        self.bb.action = action
        if action is None:
            sup.gave_up = choice.primitive == "give_up"
            sup.rejected = (choice, why)  # shown with the next question
            self.feedback_message = why
            return Status.FAILURE
        sup.rejected = None
        drawn = f" (largest overlap with region {list(choice.region)})" if choice.region else ""
        on = named(self.bb.observation, choice.object)
        self.feedback_message = (
            f"{sup.name}: {choice.primitive} {on}{drawn} -> "
            f"{action.primitive} quality {action.quality:.2f}"
        )
        return Status.SUCCESS

    def _question(self, masks: dict) -> Question:
        steps = self.bb.episode.steps
        last = steps[-1] if steps else None
        sup = self.services["supervisor"]
        rejected, sup.rejected = sup.rejected, None
        return Question(
            visible={i: int(m.area) for i, m in masks.items()},
            target_id=self.bb.target_id,
            last_step=(last.chosen, last.primitive, last.outcome) if last else None,
            rejected=rejected,
            step=len(steps),
            masks={i: m.mask for i, m in masks.items()},  # a drawn region -> an object
        )

    def _plan(self, choice: Choice, masks: dict):
        """The action for the choice, or None and why not."""
        if choice.primitive == "give_up":
            return None, "the supervisor gave up"
        oid = choice.object
        obs = self.bb.observation
        on = named(obs, oid)
        if oid not in masks:
            return None, f"{on} is not visible (visible: {sorted(masks)})"
        planner = self.services["planner"]
        if choice.primitive == "push":
            push, reason = planner.push(obs, masks[oid], self.args["center"])
            return push, "" if push is not None else f"no valid push on {on}: {reason}"
        grasp, reason = planner.best_grasp(obs, oid, tuple(self.args["policies"]))
        if grasp is None:
            return None, f"no collision-free grasp on {on}: {reason}"
        if grasp.quality < self.args["threshold"]:
            t = self.args["threshold"]
            return None, f"best grasp on {on} has quality {grasp.quality:.2f} < {t:.2f}"
        return grasp, ""
