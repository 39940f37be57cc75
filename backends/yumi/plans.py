"""Actions -> motion plans in the robot frame, and the safety checks every plan must pass.

A plan is a list of steps for one arm: ``Move`` (a linear move of the TCP to a pose),
``Gripper`` (open/close the jaws to a width), ``Grip`` (close the jaws on an object with a
force), ``Vacuum`` (suction on/off), ``Wait`` and ``CheckHold`` (read the vacuum switch or
the jaws' width: does the arm hold something?). Actions come in the world (bin) frame; the
cell's calibration ``T_robot_bin`` takes them to the robot frame.

Tool frames (ABB's convention): z points out of the tool (the approach direction), the
parallel jaws close along x. The TCP of the jaws is the grasp centre between the
fingertip pads (the fingertips reach ``tip_depth`` further along z), that of the suction
tool the cup's lip. :func:`check_plan` refuses, before anything is sent, any pose outside
the workspace box, below the rim outside the bin, lower than the least height over the
floor, tilted beyond the limit or out of the arm's reach, any move faster than the cap and
any gripper opening beyond the jaws' range; every move is checked along its whole line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from backends.yumi import protocol
from backends.yumi.config import ArmConfig, CellConfig
from backends.yumi.errors import (
    GripperError,
    HeightError,
    OrientationError,
    ReachError,
    SpeedError,
    WorkspaceError,
)
from primitives.geometry import matrix_to_quat, normalize
from primitives.grasp_parallel_jaw import ParallelJawSpec
from primitives.types import Action, ParallelJawGrasp, Push, SuctionGrasp

TIP_DEPTH = ParallelJawSpec().tip_depth


@dataclass(frozen=True)
class Move:
    position: tuple[float, float, float]  # m, robot frame
    quat: tuple[float, float, float, float]  # (w, x, y, z), robot frame
    speed: float  # m/s
    rot_speed: float  # deg/s
    label: str

    def request(self) -> str:
        return protocol.movel(self.position, self.quat, self.speed, self.rot_speed)


@dataclass(frozen=True)
class Gripper:
    width: float  # m
    label: str

    def request(self) -> str:
        return protocol.gripper_move(self.width)


@dataclass(frozen=True)
class Grip:
    force: float  # N
    label: str

    def request(self) -> str:
        return protocol.grip(self.force)


@dataclass(frozen=True)
class Vacuum:
    on: bool
    label: str

    def request(self) -> str:
        return protocol.vacuum(self.on)


@dataclass(frozen=True)
class Wait:
    seconds: float
    label: str

    def request(self) -> str:
        return protocol.wait(self.seconds)


@dataclass(frozen=True)
class CheckHold:
    """Read whether the arm holds something; ``then`` is the outcome if it does not."""

    then: str  # "nothing" (after the lift) or "dropped" (over the drop bin)
    label: str

    def request(self) -> str:
        return protocol.encode_request(protocol.READ_HOLD)


Step = Move | Gripper | Grip | Vacuum | Wait | CheckHold


@dataclass(frozen=True)
class MotionPlan:
    """The steps for one action on one arm; ``note`` says what the planner adjusted."""

    action: Action
    arm: str
    tool: str
    steps: tuple[Step, ...]
    note: str = ""
    world_poses: tuple[tuple[float, float, float], ...] = field(default=(), repr=False)

    def requests(self) -> list[str]:
        return [s.request() for s in self.steps]

    def describe(self) -> str:
        """The plan as lines a person can check before it runs (``--dry-run``)."""
        a = self.action
        head = f"{a.primitive} on mask {a.object_id} (q={a.quality:.2f}): {self.arm} arm, "
        head += f"{self.tool} tool, {len(self.steps)} steps" + (
            f"; {self.note}" if self.note else ""
        )
        lines = [head]
        for i, s in enumerate(self.steps, 1):
            lines.append(f"  {i:2d}. {s.label:20s} {s.request()}")
        return "\n".join(lines)


# ---- frames ---------------------------------------------------------------------------


def _to_robot(cell: CellConfig, p_world: np.ndarray) -> np.ndarray:
    T = cell.T_robot_bin
    return T[:3, :3] @ np.asarray(p_world, dtype=float) + T[:3, 3]


def _rot_to_robot(cell: CellConfig, R_world: np.ndarray) -> np.ndarray:
    return cell.T_robot_bin[:3, :3] @ R_world


def _tool_rotation(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    z = normalize(np.asarray(z, dtype=float))
    x = np.asarray(x, dtype=float)
    x = normalize(x - (x @ z) * z)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _symmetric_x(R: np.ndarray) -> np.ndarray:
    """The jaws are symmetric: of the two closing-axis signs take the one whose x points
    forward (robot +x; +y if sideways), which keeps the wrist near its middle."""
    x = R[:, 0]
    if x[0] < -1e-9 or (abs(x[0]) <= 1e-9 and x[1] < 0):
        return R @ np.diag([-1.0, -1.0, 1.0])
    return R


def _quat_wxyz(R: np.ndarray) -> tuple[float, float, float, float]:
    x, y, z, w = (float(v) for v in matrix_to_quat(R))
    q = protocol.canonical_quat((w, x, y, z))
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


# ---- plans ----------------------------------------------------------------------------


class _Builder:
    def __init__(self, cell: CellConfig, arm: ArmConfig, R_robot: np.ndarray) -> None:
        self.cell, self.arm = cell, arm
        self.quat = _quat_wxyz(R_robot)
        self.steps: list[Step] = []
        self.world: list[tuple[float, float, float]] = []

    def move(self, p_world: np.ndarray | None, speed_key: str, label: str, robot=None) -> None:
        sp = self.cell.speeds
        if robot is None:
            pr = _to_robot(self.cell, p_world)
            self.world.append(tuple(float(v) for v in p_world))
        else:
            pr = np.asarray(robot, dtype=float)
            T_bin_robot = np.linalg.inv(self.cell.T_robot_bin)
            self.world.append(
                tuple(float(v) for v in T_bin_robot[:3, :3] @ pr + T_bin_robot[:3, 3])
            )
        pos = tuple(float(v) for v in pr)
        self.steps.append(Move(pos, self.quat, sp[speed_key], sp["orientation"], label))  # type: ignore[arg-type]

    def add(self, step: Step) -> None:
        self.steps.append(step)


def plan_action(action: Action, cell: CellConfig) -> MotionPlan:
    """The plan for ``action`` (world frame) on the arm holding its tool, robot frame.

    Not yet checked: call :func:`check_plan` (``YumiBackend.start`` does) before sending.
    """
    m = cell.motion
    rim = cell.bin.floor_z + cell.bin.wall_height
    up = np.array([0.0, 0.0, 1.0])
    note = ""
    if isinstance(action, ParallelJawGrasp):
        arm = cell.arm_for("parallel_jaw")
        axis = normalize(np.asarray(action.axis, dtype=float))
        app = np.asarray(action.approach, dtype=float)
        app = normalize(app - (app @ axis) * axis)
        c = np.asarray(action.center, dtype=float)
        lowest = c[2] + TIP_DEPTH * app[2]
        floor_min = cell.bin.floor_z + cell.min_height
        if lowest < floor_min and floor_min - lowest <= cell.floor_stop + 1e-9 and app[2] < -0.7:
            raise_by = floor_min - lowest
            c = c + up * raise_by  # as the guarded descent of the rollouts: stop on the floor
            note = f"raised {raise_by * 1000:.1f} mm to the least height over the floor"
        R = _symmetric_x(_rot_to_robot(cell, _tool_rotation(axis, app)))
        b = _Builder(cell, arm, R)
        b.add(Gripper(action.width, "open"))  # an opening beyond the jaws: check_plan refuses
        b.move(c + up * m["pregrasp_height"], "travel", "pre-grasp")
        b.move(c, "approach", "approach")
        b.add(Grip(cell.grip_force, "close"))
        b.move(np.array([c[0], c[1], rim + m["lift_above_rim"]]), "lift", "lift")
        b.add(CheckHold("nothing", "lifted?"))
        b.move(None, "travel", "over the drop bin", robot=arm.drop)
        b.add(CheckHold("dropped", "still held?"))
        b.add(Gripper(cell.max_opening, "release"))
        b.move(None, "travel", "home", robot=arm.home)
        tool = "parallel_jaw"
    elif isinstance(action, SuctionGrasp):
        arm = cell.arm_for("suction")
        app = normalize(np.asarray(action.approach, dtype=float))
        R = _rot_to_robot(cell, _tool_rotation(np.array([1.0, 0.0, 0.0]), app))
        p = np.asarray(action.point, dtype=float)
        b = _Builder(cell, arm, R)
        b.move(p - app * m["pregrasp_height"], "travel", "pre-grasp")
        b.move(p, "approach", "approach")
        b.add(Vacuum(True, "vacuum on"))
        b.add(Wait(m["seal_wait"], "seal"))
        b.move(np.array([p[0], p[1], rim + m["lift_above_rim"]]), "lift", "lift")
        b.add(CheckHold("nothing", "lifted?"))
        b.move(None, "travel", "over the drop bin", robot=arm.drop)
        b.add(CheckHold("dropped", "still held?"))
        b.add(Vacuum(False, "release"))
        b.move(None, "travel", "home", robot=arm.home)
        tool = "suction"
    elif isinstance(action, Push):
        arm = cell.arms[cell.push_arm]
        s = np.asarray(action.start, dtype=float)
        e = np.asarray(action.end, dtype=float)
        d = e - s
        d[2] = 0.0
        if np.linalg.norm(d) < 1e-6:  # no direction: close the jaws along the bin's x
            d = np.array([1.0, 0.0, 0.0])
        R = _symmetric_x(_rot_to_robot(cell, _tool_rotation(d, -up)))
        tip = up * TIP_DEPTH  # the push line is the fingertips'; the TCP is above them
        b = _Builder(cell, arm, R)
        b.add(Gripper(0.0, "close jaws"))
        b.move(s + tip + up * m["push_above"], "travel", "above the start")
        b.move(s + tip, "approach", "descend")
        b.move(e + tip, "push", "push")
        b.move(e + tip + up * m["push_above"], "lift", "retract")
        b.move(None, "travel", "home", robot=arm.home)
        tool = "parallel_jaw"
    else:
        raise TypeError(f"unknown action type {type(action).__name__}")
    return MotionPlan(action, arm.name, tool, tuple(b.steps), note, tuple(b.world))


# ---- safety ---------------------------------------------------------------------------

_SEGMENT_SAMPLES = 8


def _check_pose(
    cell: CellConfig,
    arm: ArmConfig,
    tool: str,
    p_robot: np.ndarray,
    R_robot: np.ndarray,
    where: str,
) -> None:
    lo, hi = np.asarray(cell.workspace_min), np.asarray(cell.workspace_max)
    mm = ", ".join(f"{v * 1000:.1f}" for v in p_robot)
    if np.any(p_robot < lo - 1e-9) or np.any(p_robot > hi + 1e-9):
        raise WorkspaceError(f"{where}: TCP ({mm}) mm (robot frame) is outside the workspace box")
    z_tool = R_robot[:, 2]
    T_bin_robot = np.linalg.inv(cell.T_robot_bin)
    z_world = T_bin_robot[:3, :3] @ z_tool
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, -float(z_world[2])))))
    if tilt > math.degrees(cell.max_tilt) + 1e-6:
        raise OrientationError(
            f"{where}: the tool points {tilt:.1f} deg from straight down "
            f"(limit {math.degrees(cell.max_tilt):.0f} deg)"
        )
    pw = T_bin_robot[:3, :3] @ p_robot + T_bin_robot[:3, 3]
    b = cell.bin
    rim = b.floor_z + b.wall_height
    lowest = pw + (TIP_DEPTH * z_world if tool == "parallel_jaw" else 0.0)
    if min(pw[2], lowest[2]) < rim:
        xmin, xmax, ymin, ymax = b.bounds
        mg = cell.wall_margin
        if not (xmin + mg <= pw[0] <= xmax - mg and ymin + mg <= pw[1] <= ymax - mg):
            raise WorkspaceError(
                f"{where}: TCP ({mm}) mm is below the bin's rim but not inside its walls"
            )
        least = b.floor_z + cell.min_height
        if lowest[2] < least - 1e-9:
            raise HeightError(
                f"{where}: the tool's lowest point is {(least - lowest[2]) * 1000:.1f} mm below "
                f"the least height ({cell.min_height * 1000:.1f} mm over the bin's floor)"
            )
    flange = p_robot - arm.tool_length * z_tool
    dist = float(np.linalg.norm(flange - np.asarray(arm.shoulder)))
    if dist > arm.reach + 1e-9:
        raise ReachError(
            f"{where}: the {arm.name} arm's flange would be {dist * 1000:.0f} mm from its "
            f"shoulder (reach {arm.reach * 1000:.0f} mm)"
        )


def _quat_matrix(q_wxyz: tuple[float, float, float, float]) -> np.ndarray:
    w, x, y, z = q_wxyz
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def check_plan(plan: MotionPlan, cell: CellConfig, start: np.ndarray | None = None) -> None:
    """Raise the named UnsafeMotionError error of the first step that breaks a limit.

    ``start`` is where the arm's TCP is (robot frame, m); the line from it to the first
    move is checked too. Without it the first target alone is.
    """
    arm = cell.arms[plan.arm]
    sp = cell.speeds
    prev = None if start is None else np.asarray(start, dtype=float)
    for i, step in enumerate(plan.steps, 1):
        where = f"step {i} ({step.label}) of the {plan.arm} arm's {plan.action.primitive} plan"
        if isinstance(step, Move):
            if not 0 < step.speed <= sp["max"] + 1e-9:
                raise SpeedError(
                    f"{where}: {step.speed * 1000:.0f} mm/s, the cap is {sp['max'] * 1000:.0f} mm/s"
                )
            if not 0 < step.rot_speed <= sp["max_orientation"] + 1e-9:
                raise SpeedError(
                    f"{where}: {step.rot_speed:.0f} deg/s, the cap is {sp['max_orientation']:.0f}"
                )
            R = _quat_matrix(step.quat)
            p1 = np.asarray(step.position, dtype=float)
            ts = [1.0] if prev is None else np.linspace(0.0, 1.0, _SEGMENT_SAMPLES + 1)[1:]
            for t in ts:
                p = p1 if prev is None else prev + t * (p1 - prev)
                _check_pose(cell, arm, plan.tool, p, R, where)
            prev = p1
        elif isinstance(step, Gripper) and not 0.0 <= step.width <= cell.max_opening + 1e-9:
            raise GripperError(
                f"{where}: opening {step.width * 1000:.1f} mm outside "
                f"[0, {cell.max_opening * 1000:.1f}] mm"
            )


__all__ = [
    "CheckHold",
    "Grip",
    "Gripper",
    "MotionPlan",
    "Move",
    "Vacuum",
    "Wait",
    "check_plan",
    "plan_action",
]
