"""The action selector's priority list (paper, Sec. IV)."""

from __future__ import annotations

import cv2
import numpy as np
import py_trees

from bt_search.language.args import Arg
from bt_search.language.leaf import Leaf

Status = py_trees.common.Status

ORDERS = (
    "random",
    "largest_first",
    "smallest_first",
    "highest_first",
    "occluders_first",
    "occupancy",
)


def occupancy_scores(masks: list, distribution: np.ndarray) -> dict[int, float]:
    """The predicted target mass each mask covers: {object id: sum of ``distribution``
    ((H,W), the occupancy network's) over the mask's pixels}."""
    return {m.id: float(distribution[m.mask].sum()) for m in masks}


def occluder_scores(
    masks: list, target_mask: np.ndarray, depth: np.ndarray, ring_px: int = 6, above: float = 0.005
) -> dict[int, int]:
    """How much each object lies on top of the target, from what a camera sees.

    The pixels of a ``ring_px`` ring around the target's visible mask that belong to
    another object and are at least ``above`` metres nearer the camera than the
    target's median depth: an object resting on the target borders its visible part from
    above. Returns {object id: pixel count} for objects with a count > 0.
    """
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ring_px + 1, 2 * ring_px + 1))
    ring = cv2.dilate(target_mask.astype(np.uint8), kernel).astype(bool) & ~target_mask
    target_depth = float(np.median(depth[target_mask]))
    higher = ring & (depth < target_depth - above)
    scores = {}
    for m in masks:
        n = int(np.count_nonzero(higher & m.mask))
        if n:
            scores[m.id] = n
    return scores


class RankObjects(Leaf, leaf_name="rank_objects"):
    """Order the visible objects into the priority list the planners walk.

    ``random`` shuffles with the episode's seeded generator; ``largest_first`` sorts by
    visible area, largest first; ``smallest_first`` the reverse; ``highest_first`` by the
    height of the object's top (nearest to the camera first); ``occluders_first`` puts the
    objects seen lying on the visible target first (most contact first), then the rest
    largest first (all largest first while the target is hidden); ``occupancy`` by the
    predicted target mass each object's visible mask covers (``predict_occupancy``'s
    distribution, most first, ties by area: X-Ray's removal order), predicting it here
    if no ``predict_occupancy`` ran on this look. ``target_first`` puts the recognised
    target at the head (Preempted Random, Largest-First).
    SUCCESS: ``priority`` holds the ids. FAILURE: no object is visible.
    """

    ARGS = (
        Arg(
            "order", str, "largest_first", "how the non-target objects are ordered", choices=ORDERS
        ),
        Arg("target_first", bool, True, "put the recognised target first"),
    )
    READS = ("episode", "observation", "masks", "target_id", "occupancy")
    WRITES = ("priority",)
    FAILURE_MODE = "no_action"

    def checkpoints(self) -> dict[str, str | None]:
        return {"occupancy": None} if self.args["order"] == "occupancy" else {}

    def update(self) -> Status:
        masks = list(self.bb.masks)
        if not masks:
            self.bb.priority = ()
            self.feedback_message = "no visible objects to rank"
            return Status.FAILURE
        order = self.args["order"]
        if order == "random":
            perm = self.bb.episode.rng.permutation(len(masks))
            masks = [masks[i] for i in perm]
        elif order == "largest_first":
            masks.sort(key=lambda m: (-m.area, m.id))
        elif order == "smallest_first":
            masks.sort(key=lambda m: (m.area, m.id))
        elif order == "highest_first":  # nearest depth on the mask
            depth = self.bb.observation.depth
            masks.sort(key=lambda m: (float(np.min(depth[m.mask])), m.id))
        elif order == "occupancy":
            mass = occupancy_scores(masks, self._occupancy().distribution)
            masks.sort(key=lambda m: (-mass[m.id], -m.area, m.id))
        else:  # occluders_first
            target_mask = next((m.mask for m in masks if m.id == self.bb.target_id), None)
            scores = {}
            if target_mask is not None:
                scores = occluder_scores(masks, target_mask, self.bb.observation.depth)
            masks.sort(key=lambda m: (-scores.get(m.id, 0), -m.area, m.id))
        ids = [m.id for m in masks]
        target = self.bb.target_id
        if self.args["target_first"] and target in ids:
            ids.remove(target)
            ids.insert(0, target)
        self.bb.priority = tuple(ids)
        self.feedback_message = "priority " + " ".join(
            f"[{i}]" if i == target else str(i) for i in ids
        )
        return Status.SUCCESS

    def _occupancy(self):
        """This look's occupancy estimate: ``predict_occupancy``'s, or made here."""
        obs = self.bb.observation
        if self.bb.exists("occupancy"):
            est = self.bb.occupancy
            if est is not None and est.observation is obs:
                return est
        service = self.services.get("perception")
        if service is None:
            from bt_search.run.perception import Perception

            service = self.services["perception"] = Perception()
        with self.bb.episode.timed("perception"):
            return service.occupancy(obs)
