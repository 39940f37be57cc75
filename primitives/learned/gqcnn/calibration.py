"""Platt calibration of a GQ-CNN's probabilities against real rollouts.

A checkpoint may carry ``meta["calibration"] = (a, b)``, fitted by
``bt_search.learning.grasps.fit_calibration`` on executed grasps; the policy maps the
network's probability through it so that a plan's quality is a success rate. Separate
from the network because it is fitted after training, on rollouts rather than labels,
and is monotone: it changes the reported quality, never which grasp the CEM chooses.
"""

from __future__ import annotations

import numpy as np


def calibrated(p: np.ndarray, calibration: tuple[float, float] | None) -> np.ndarray:
    """``sigmoid(a * logit(p) + b)`` with ``calibration = (a, b)`` (Platt scaling fitted to
    rollouts), or ``p`` itself without one."""
    if calibration is None:
        return p
    a, b = calibration
    q = np.clip(p, 1e-6, 1 - 1e-6)
    return 1.0 / (1.0 + np.exp(-(a * np.log(q / (1 - q)) + b)))
