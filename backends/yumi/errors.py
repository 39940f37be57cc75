"""Named errors of the YuMi backend: each one ends an episode with one line saying why.

``UnsafeMotionError`` and its kinds are raised while a plan is checked, before anything is
sent; ``ControllerError`` and its kinds come from the link to the controller, after which
the client sends nothing more; ``CameraError`` from the RGB-D sensor.
"""

from __future__ import annotations


class RobotError(RuntimeError):
    """Base of every YuMi backend error; ``str(e)`` is one line naming the kind."""

    kind = "robot error"

    def __str__(self) -> str:
        return f"{self.kind}: {super().__str__()}"


class ConfigError(RobotError):
    """The cell file (calibration, workspace, arms) is missing or malformed."""

    kind = "cell config"


class UnsafeMotionError(RobotError):
    """A planned motion breaks a safety limit; nothing was sent."""

    kind = "unsafe motion"


class WorkspaceError(UnsafeMotionError):
    kind = "outside the workspace"


class HeightError(UnsafeMotionError):
    kind = "below the least height"


class OrientationError(UnsafeMotionError):
    kind = "orientation limit"


class ReachError(UnsafeMotionError):
    kind = "out of reach"


class SpeedError(UnsafeMotionError):
    kind = "speed cap"


class GripperError(UnsafeMotionError):
    kind = "gripper limit"


class ControllerError(RobotError):
    """The controller link failed; the client sends no further command."""

    kind = "controller fault"


class UnreachableError(ControllerError):
    kind = "controller unreachable"


class ReplyTimeoutError(ControllerError):
    kind = "controller timeout"


class ConnectionLostError(ControllerError):
    kind = "controller connection lost"


class ProtocolError(ControllerError):
    kind = "garbled controller reply"


class RefusedError(ControllerError):
    kind = "controller refused"


class CameraError(RobotError):
    kind = "camera fault"


class DryRunDone(Exception):  # noqa: N818  not an error: how a dry run ends
    """A dry run has printed the plans it was asked for; nothing moved.

    Raised by ``YumiBackend.start`` after its ``dry_run``-th plan, so the episode stops
    there instead of replanning against a bin that nothing changed. ``plans`` are the
    printed plans (``MotionPlan``), in order.
    """

    def __init__(self, plans: list) -> None:
        super().__init__(f"dry run: {len(plans)} plan(s) printed; nothing moved")
        self.plans = list(plans)


__all__ = [
    "CameraError",
    "ConfigError",
    "ConnectionLostError",
    "ControllerError",
    "DryRunDone",
    "RefusedError",
    "ReplyTimeoutError",
    "UnreachableError",
    "GripperError",
    "HeightError",
    "OrientationError",
    "ProtocolError",
    "ReachError",
    "RobotError",
    "SpeedError",
    "UnsafeMotionError",
    "WorkspaceError",
]
