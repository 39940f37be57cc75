"""The ABB YuMi backend: a controller client, motion plans with safety checks, RGB-D
sensors, and a virtual controller (a test and rehearsal tool) that serves the same
protocol over loopback sockets and moves simulated grippers in pybullet.

Importing this package loads neither pybullet nor the virtual controller; see
``docs/yumi.md`` for the controller set-up a lab needs.
"""

from backends.yumi.backend import RobotHeap, YumiBackend
from backends.yumi.errors import (
    CameraError,
    ControllerError,
    RobotError,
    UnsafeMotionError,
)

__all__ = [
    "CameraError",
    "ControllerError",
    "RobotError",
    "RobotHeap",
    "UnsafeMotionError",
    "YumiBackend",
]
