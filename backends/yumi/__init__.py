"""The ABB YuMi backend: a controller client, motion plans with safety checks, RGB-D
sensors, and a virtual controller (a test and rehearsal tool) that serves the same
protocol over loopback sockets and moves simulated grippers in pybullet.

The names below are loaded on first use, so that importing ``backends.yumi.errors`` (the
command line does, to report robot faults) loads neither the camera nor the planner;
nothing here loads pybullet except ``backends.yumi.virtual``. ``docs/yumi.md`` says how a
lab sets up its controller.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "YumiBackend": "backends.yumi.backend",
    "RobotHeap": "backends.yumi.backend",
    "RobotError": "backends.yumi.errors",
    "UnsafeMotionError": "backends.yumi.errors",
    "ControllerError": "backends.yumi.errors",
    "CameraError": "backends.yumi.errors",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'backends.yumi' has no attribute {name!r}")


__all__ = sorted(_LAZY)
