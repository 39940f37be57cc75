"""Occupancy prediction leaf: where the hidden target lies (X-Ray, Danielczuk et al. 2020)."""

from __future__ import annotations

import numpy as np
import py_trees

from bt_search.leaves.perception import _Perceiving
from primitives.learned.occupancy import mass_region

Status = py_trees.common.Status


class PredictOccupancy(_Perceiving, leaf_name="predict_occupancy"):
    """Predict where the target's whole silhouette (hidden parts included) lies in this look.

    The occupancy network (``models/occupancy.pt``) sees the depth image, a descriptor
    of the target's shape and where the target shows: its reference views' silhouettes
    and colours where the observation has them (``--perception image``, a robot), else
    its mesh and visible mask from the ground truth (the paper's simulation). It never
    reads the target's pose or its amodal mask, so it predicts from what a camera sees
    in ground-truth runs too. Computed once per look.
    SUCCESS: ``occupancy`` holds the distribution (an ``OccupancyEstimate``: an (H,W)
    map summing to 1 over the bin), which ``rank_objects: {order: occupancy}`` ranks by.
    """

    READS = ("episode", "observation")
    WRITES = ("occupancy",)

    def checkpoints(self) -> dict[str, str | None]:
        return {"occupancy": None}

    def update(self) -> Status:
        obs = self.bb.observation
        with self.bb.episode.timed("perception"):
            est = self.perception.occupancy(obs)
        self.bb.occupancy = est
        dist = est.distribution
        v, u = np.unravel_index(int(np.argmax(dist)), dist.shape)
        half = int(mass_region(dist, 0.5).sum())
        self.feedback_message = (
            f"target predicted around pixel ({u}, {v}): half its mass in {half} pixels"
            f" (shape from its {est.source})"
        )
        return Status.SUCCESS
