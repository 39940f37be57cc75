"""Acting on the world: perform the planned action and record the timestep."""

from __future__ import annotations

import py_trees

from bt_search.language.leaf import Leaf
from bt_search.run.state import StepRecord, acted_ids

Status = py_trees.common.Status


class Execute(Leaf, leaf_name="execute"):
    """Perform ``action`` on the backend and record it as one timestep.

    RUNNING while the backend is still moving (a robot); SUCCESS when the action is done,
    whatever it achieved (a grasp that slips is still a spent timestep; ``result`` and the
    step record say what happened). FAILURE only if nothing was planned.
    """

    READS = ("episode", "observation", "action", "target_id")
    WRITES = ("result", "action")

    def initialise(self) -> None:
        self._pending = None

    def terminate(self, new_status: Status) -> None:
        """Stopped while the backend still moves (a higher-priority branch took over, the
        episode was interrupted): ask the backend to stop the action, where it can."""
        if new_status == Status.INVALID and getattr(self, "_pending", None) is not None:
            cancel = getattr(self.backend, "cancel", None)
            if callable(cancel):
                cancel()
            self._pending = None

    def update(self) -> Status:
        episode = self.bb.episode
        if self._pending is None:
            action = self.bb.action
            if action is None:
                self.feedback_message = "no action planned"
                return Status.FAILURE
            obs = self.bb.observation
            target = self.bb.target_id
            v_t = 0.0
            if target is not None:
                best, _ = self.services["planner"].best_grasp(obs, target)
                v_t = best.quality if best is not None else 0.0
            self._pending = (action, v_t, target, obs)
            self.backend.start(action)
        result = self.backend.poll()
        if result is None:
            self.feedback_message = f"{self._pending[0].primitive} running"
            return Status.RUNNING
        action, v_t, target, obs = self._pending
        self._pending = None
        status = self.backend.status()
        # on the target: by the world's truth where the backend knows it (a simulation),
        # else by the tree's recognition
        touched = getattr(result, "touched", None)
        true_target = getattr(status, "target_id", None)
        if touched is not None and true_target is not None:
            on_target = touched == true_target
        else:
            on_target = action.object_id == target
        # the mask the tree chose and the object acted on (one and the same with ground
        # truth; with image-only perception the object is the one the backend touched)
        mask, acted = acted_ids(obs, action.object_id, touched)
        step = StepRecord(
            primitive=action.primitive,
            object=acted,
            quality=float(action.quality),
            outcome=result.outcome,
            v_t=v_t,
            target=on_target,
            message=result.message,
            action=action,
            removed=tuple(result.removed),
            displacement=getattr(result, "displacement", None),
            mask=mask,
        )
        episode.steps.append(step)
        episode.push_streak = episode.push_streak + 1 if action.primitive == "push" else 0
        # a backend that cannot see the target (a robot: target_in_bin None) has extracted
        # it when a grasp lifted the mask the tree recognised as the target
        lifted_target = result.outcome == "lifted" and action.object_id == target
        episode.target_extracted = bool(status.target_extracted) or (
            status.target_in_bin is None and lifted_target
        )
        episode.target_lost = status.target_in_bin is False and not status.target_extracted
        self.bb.result = result
        self.bb.action = None
        self.feedback_message = f"{action.primitive} on {step.on}: {result.outcome}" + (
            f" ({result.message})" if result.message else ""
        )
        return Status.SUCCESS
