"""A test-only target recognizer for the YuMi end-to-end tests (tests/test_yumi_episode.py).

It scores each mask by how close its mean colour is to the target's reference views' (no
learned model: the Siamese recognizer's checkpoint is not part of this build). Only for
tests of the robot plumbing; it says nothing about recognition.
"""

from __future__ import annotations

import numpy as np
import py_trees

from bt_search import Arg, Leaf
from primitives.types import ObjectMask

Status = py_trees.common.Status


class YumiTestRecognize(Leaf, leaf_name="yumi_test_recognize"):
    """Mark the mask whose mean colour is nearest the target views' as the target."""

    ARGS = (
        Arg("threshold", float, 0.6, "least score that counts as the target", minimum=0.0),
        Arg("scale", float, 25.0, "colour distance (0-255 units) at which the score is 1/e"),
    )
    READS = ("observation", "masks")
    WRITES = ("masks", "target_id")

    def update(self) -> Status:
        obs = self.bb.observation
        refs = [np.asarray(v.rgb, float)[np.asarray(v.mask)].mean(axis=0) for v in obs.target_views]
        masks = []
        for m in self.bb.masks:
            colour = np.asarray(obs.rgb, float)[m.mask].mean(axis=0)
            d = min((float(np.linalg.norm(colour - r)) for r in refs), default=np.inf)
            score = float(np.exp(-d / self.args["scale"]))
            masks.append(ObjectMask(m.id, m.mask, m.area, m.centroid, score))
        best = max(masks, key=lambda m: m.score, default=None)
        found = best is not None and best.score >= self.args["threshold"]
        self.bb.masks = tuple(masks)
        self.bb.target_id = best.id if found else None
        self.feedback_message = f"target is mask {best.id}" if found else "target not visible"
        return Status.SUCCESS
