"""The robot cell: calibration, bin, arms and tools, workspace, speed caps, timeouts.

Read from a YAML cell file (``backends/yumi/virtual_cell.yaml`` documents every key and
is the virtual controller's cell). SI units in the file and here; the wire protocol
converts to millimetres. Frames: ``robot`` is the YuMi's base frame, ``world`` the bin's
(origin at the centre of its inner floor), which observations and actions use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from backends.yumi.errors import ConfigError
from primitives.types import BinGeometry

HERE = Path(__file__).resolve().parent
VIRTUAL_CELL = HERE / "virtual_cell.yaml"
TOOLS = ("suction", "parallel_jaw")


@dataclass(frozen=True)
class ArmConfig:
    """One arm: its RAPID task and server port offset, its tool, reach, drop and home."""

    name: str
    task: str
    port_offset: int
    tool: str
    tool_length: float
    shoulder: tuple[float, float, float]
    reach: float
    drop: tuple[float, float, float]
    home: tuple[float, float, float]


@dataclass(frozen=True)
class CellConfig:
    T_robot_camera: np.ndarray
    T_robot_bin: np.ndarray
    bin: BinGeometry
    arms: dict[str, ArmConfig]
    push_arm: str
    workspace_min: tuple[float, float, float]
    workspace_max: tuple[float, float, float]
    min_height: float
    floor_stop: float
    wall_margin: float
    max_tilt: float  # radians
    speeds: dict[str, float]
    motion: dict[str, float]
    max_opening: float
    grip_force: float
    timeouts: dict[str, float]
    push_check: dict[str, float]
    camera_size: tuple[int, int]
    source: str = ""

    @property
    def T_robot_world(self) -> np.ndarray:  # noqa: N802
        return self.T_robot_bin

    @property
    def T_world_camera(self) -> np.ndarray:  # noqa: N802
        return np.linalg.inv(self.T_robot_bin) @ self.T_robot_camera

    def arm_for(self, tool: str) -> ArmConfig:
        for arm in self.arms.values():
            if arm.tool == tool:
                return arm
        raise ConfigError(f"{self.source}: no arm holds the {tool} tool")


def _matrix(value: Any, what: str) -> np.ndarray:
    try:
        T = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be a 4x4 matrix of numbers") from None
    if T.shape != (4, 4):
        raise ConfigError(f"{what} must be 4x4, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise ConfigError(f"{what}: its rotation is not a proper rotation matrix")
    if not np.allclose(T[3], (0, 0, 0, 1)):
        raise ConfigError(f"{what}: its last row must be 0 0 0 1")
    return T


def _vec3(value: Any, what: str) -> tuple[float, float, float]:
    try:
        a = np.asarray(value, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be three numbers") from None
    return (float(a[0]), float(a[1]), float(a[2]))


def load_cell(path: str | Path | None = None) -> CellConfig:
    """The cell described by ``path`` (default: the virtual cell). ConfigError if malformed."""
    path = Path(path) if path is not None else VIRTUAL_CELL
    try:
        d = yaml.safe_load(path.read_text())
    except OSError as e:
        raise ConfigError(f"cannot read {path}: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({e})") from None
    if not isinstance(d, dict):
        raise ConfigError(f"{path}: a cell file is a mapping")
    src = str(path)
    try:
        cal = d["calibration"]
        b = d["bin"]
        arms = {}
        for name, a in d["arms"].items():
            if a["tool"] not in TOOLS:
                raise ConfigError(f"{src}: arm {name}: tool must be one of {', '.join(TOOLS)}")
            arms[name] = ArmConfig(
                name=name,
                task=str(a["task"]),
                port_offset=int(a["port_offset"]),
                tool=a["tool"],
                tool_length=float(a["tool_length"]),
                shoulder=_vec3(a["shoulder"], f"arms.{name}.shoulder"),
                reach=float(a["reach"]),
                drop=_vec3(a["drop"], f"arms.{name}.drop"),
                home=_vec3(a["home"], f"arms.{name}.home"),
            )
        s, m = d["safety"], d["motion"]
        cell = CellConfig(
            T_robot_camera=_matrix(cal["T_robot_camera"], "calibration.T_robot_camera"),
            T_robot_bin=_matrix(cal["T_robot_bin"], "calibration.T_robot_bin"),
            bin=BinGeometry(
                center=(0.0, 0.0, 0.0),
                inner_size=(float(b["inner_size"][0]), float(b["inner_size"][1])),
                wall_height=float(b["wall_height"]),
                wall_thickness=float(b["wall_thickness"]),
            ),
            arms=arms,
            push_arm=str(d["push_arm"]),
            workspace_min=_vec3(d["workspace"]["min"], "workspace.min"),
            workspace_max=_vec3(d["workspace"]["max"], "workspace.max"),
            min_height=float(s["min_height"]),
            floor_stop=float(s.get("floor_stop", 0.0)),
            wall_margin=float(s["wall_margin"]),
            max_tilt=math.radians(float(s["max_tilt_deg"])),
            speeds={k: float(v) for k, v in d["speeds"].items()},
            motion={k: float(v) for k, v in m.items()},
            max_opening=float(d["gripper"]["max_opening"]),
            grip_force=float(d["gripper"]["grip_force"]),
            timeouts={k: float(v) for k, v in d["timeouts"].items()},
            push_check={k: float(v) for k, v in d["push_check"].items()},
            camera_size=(int(d["camera"]["width"]), int(d["camera"]["height"])),
            source=src,
        )
    except KeyError as e:
        raise ConfigError(f"{src}: missing key {e.args[0]!r}") from None
    except (TypeError, ValueError, AttributeError) as e:
        raise ConfigError(f"{src}: {e}") from None
    if cell.push_arm not in cell.arms:
        raise ConfigError(f"{src}: push_arm {cell.push_arm!r} is not an arm")
    if cell.arms[cell.push_arm].tool != "parallel_jaw":
        raise ConfigError(f"{src}: the push arm must hold the parallel-jaw gripper")
    for key in ("travel", "approach", "push", "lift", "orientation", "max", "max_orientation"):
        if key not in cell.speeds:
            raise ConfigError(f"{src}: missing key 'speeds.{key}'")
    for key in ("pregrasp_height", "lift_above_rim", "push_above", "seal_wait"):
        if key not in cell.motion:
            raise ConfigError(f"{src}: missing key 'motion.{key}'")
    for key in ("connect", "reply", "motion_margin", "camera"):
        if key not in cell.timeouts:
            raise ConfigError(f"{src}: missing key 'timeouts.{key}'")
    for key in ("corridor", "depth_change", "min_area"):
        if key not in cell.push_check:
            raise ConfigError(f"{src}: missing key 'push_check.{key}'")
    return cell


__all__ = ["VIRTUAL_CELL", "ArmConfig", "CellConfig", "load_cell"]
