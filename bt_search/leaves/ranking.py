"""The action selector's priority list (paper, Sec. IV)."""

from __future__ import annotations

import numpy as np
import py_trees

from bt_search.leaf import Arg, Leaf

Status = py_trees.common.Status

ORDERS = ("random", "largest_first", "smallest_first", "highest_first")


class RankObjects(Leaf, leaf_name="rank_objects"):
    """Order the visible objects into the priority list the planners walk.

    ``random`` shuffles with the episode's seeded generator; ``largest_first`` sorts by
    visible area, largest first; ``smallest_first`` the reverse; ``highest_first`` by the
    height of the object's top (nearest to the camera first). ``target_first`` puts the
    recognised target at the head (Preempted Random, Largest-First).
    SUCCESS: ``priority`` holds the ids. FAILURE: no object is visible.
    """

    ARGS = (
        Arg(
            "order", str, "largest_first", "how the non-target objects are ordered", choices=ORDERS
        ),
        Arg("target_first", bool, True, "put the recognised target first"),
    )
    READS = ("episode", "observation", "masks", "target_id")
    WRITES = ("priority",)
    FAILURE_MODE = "no_action"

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
        else:  # highest_first: nearest depth on the mask
            depth = self.bb.observation.depth
            masks.sort(key=lambda m: (float(np.min(depth[m.mask])), m.id))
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
