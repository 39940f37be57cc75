"""RGB-D sensors for the robot: a replay folder, an Intel RealSense, the virtual camera.

Every sensor's :meth:`read` gives a :class:`Frame`: colour (H, W, 3) uint8, depth (H, W)
float32 in metres along the optical axis (0 where the sensor saw nothing) and the pinhole
intrinsics K. The camera's pose comes from the cell's calibration, not from the sensor.

Replay folder (as labs store captures): ``intrinsics.json`` with ``fx``, ``fy``, ``cx``,
``cy``, ``width``, ``height`` and ``depth_scale`` (metres per unit of a 16-bit depth
PNG; default 0.001), and frames ``color_NNNN.png`` with ``depth_NNNN.png`` (16-bit) or
``depth_NNNN.npy`` (float32 metres), read in name order, one per look.

The virtual camera (``bt-search yumi-virtual``) answers ``FRAME\\n`` on its own port with
one JSON header line (``width``, ``height``, ``K``, ``rgb_bytes``, ``depth_bytes``,
``depth_unit: "m"``) followed by the raw colour bytes and the float32 little-endian depth.
"""

from __future__ import annotations

import contextlib
import json
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from backends.yumi.errors import CameraError

MAX_HEADER = 4096


@dataclass(frozen=True)
class Frame:
    rgb: np.ndarray = field(repr=False)
    depth: np.ndarray = field(repr=False)
    K: np.ndarray = field(repr=False)


class RGBDSensor(Protocol):
    name: str

    def read(self) -> Frame: ...

    def close(self) -> None: ...


def _k(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


class ReplaySensor:
    """Frames from a folder of captures, one per :meth:`read`; CameraError once used up."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.name = f"replay:{self.folder}"
        try:
            info = json.loads((self.folder / "intrinsics.json").read_text())
            self.K = _k(float(info["fx"]), float(info["fy"]), float(info["cx"]), float(info["cy"]))
            self.size = (int(info["width"]), int(info["height"]))
            self.depth_scale = float(info.get("depth_scale", 0.001))
        except OSError as e:
            raise CameraError(f"{self.name}: cannot read intrinsics.json ({e.strerror})") from None
        except (ValueError, KeyError, TypeError) as e:
            raise CameraError(f"{self.name}: intrinsics.json is malformed ({e})") from None
        self.colors = sorted(self.folder.glob("color_*.png"))
        if not self.colors:
            raise CameraError(f"{self.name}: no color_*.png frames")
        self.index = 0

    def read(self) -> Frame:
        if self.index >= len(self.colors):
            raise CameraError(f"{self.name}: all {len(self.colors)} frames were used")
        color = self.colors[self.index]
        self.index += 1
        stem = color.stem.removeprefix("color_")
        bgr = cv2.imread(str(color), cv2.IMREAD_COLOR)
        if bgr is None:
            raise CameraError(f"{self.name}: cannot read {color.name}")
        npy = self.folder / f"depth_{stem}.npy"
        png = self.folder / f"depth_{stem}.png"
        if npy.exists():
            depth = np.load(npy).astype(np.float32)
        elif png.exists():
            raw = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
            if raw is None or raw.dtype != np.uint16:
                raise CameraError(f"{self.name}: {png.name} is not a 16-bit depth image")
            depth = raw.astype(np.float32) * np.float32(self.depth_scale)
        else:
            raise CameraError(f"{self.name}: no depth_{stem}.png or .npy beside {color.name}")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        w, h = self.size
        if rgb.shape[:2] != (h, w) or depth.shape != (h, w):
            raise CameraError(f"{self.name}: frame {stem} is not {w}x{h} as intrinsics.json says")
        return Frame(rgb, np.nan_to_num(depth, nan=0.0, posinf=0.0), self.K.copy())

    def close(self) -> None:
        pass


class RealSenseSensor:  # pragma: no cover - needs the camera
    """An Intel RealSense through ``pyrealsense2`` (optional): depth aligned to colour."""

    def __init__(self, width: int = 640, height: int = 480, fps: int = 30) -> None:
        self.name = "realsense"
        try:
            import pyrealsense2 as rs
        except ImportError:
            raise CameraError(
                "realsense: pyrealsense2 is not installed (pip install -e '.[realsense]')"
            ) from None
        self._rs = rs
        self.pipeline = rs.pipeline()
        cfg = rs.config()
        cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        try:
            profile = self.pipeline.start(cfg)
        except RuntimeError as e:
            raise CameraError(f"realsense: {e}") from None
        self.depth_scale = profile.get_device().first_depth_sensor().get_depth_scale()
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.K = _k(intr.fx, intr.fy, intr.ppx, intr.ppy)
        self.align = rs.align(rs.stream.color)

    def read(self) -> Frame:
        try:
            frames = self.align.process(self.pipeline.wait_for_frames(5000))
        except RuntimeError as e:
            raise CameraError(f"realsense: {e}") from None
        depth = np.asarray(frames.get_depth_frame().get_data(), dtype=np.float32)
        rgb = np.asarray(frames.get_color_frame().get_data(), dtype=np.uint8)
        return Frame(rgb.copy(), depth * np.float32(self.depth_scale), self.K.copy())

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.pipeline.stop()


def encode_frame(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray) -> bytes:
    """The virtual camera's reply to ``FRAME``."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    d = np.ascontiguousarray(depth, dtype="<f4")
    h, w = d.shape
    head = {
        "width": w,
        "height": h,
        "K": np.asarray(K, dtype=float).tolist(),
        "rgb_bytes": rgb.nbytes,
        "depth_bytes": d.nbytes,
        "depth_unit": "m",
    }
    return json.dumps(head).encode() + b"\n" + rgb.tobytes() + d.tobytes()


class VirtualCameraSensor:
    """The virtual controller's overhead camera over TCP (see the module docstring)."""

    def __init__(self, host: str, port: int, timeout: float = 5.0) -> None:
        self.host, self.port, self.timeout = host, int(port), timeout
        self.name = f"virtual:{host}:{port}"
        self.sock: socket.socket | None = None

    def _connect(self) -> socket.socket:
        if self.sock is None:
            try:
                self.sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
            except OSError as e:
                raise CameraError(f"cannot connect to the camera at {self.name[8:]}: {e}") from None
        return self.sock

    def _recv_exact(self, n: int) -> bytes:
        assert self.sock is not None
        buf = bytearray()
        while len(buf) < n:
            chunk = self.sock.recv(min(1 << 20, n - len(buf)))
            if not chunk:
                raise ConnectionError("the camera closed the connection")
            buf += chunk
        return bytes(buf)

    def read(self) -> Frame:
        sock = self._connect()
        try:
            sock.sendall(b"FRAME\n")
            head = bytearray()
            while not head.endswith(b"\n"):
                c = sock.recv(1)
                if not c:
                    raise ConnectionError("the camera closed the connection")
                head += c
                if len(head) > MAX_HEADER:
                    raise ValueError("header too long")
            info = json.loads(head)
            w, h = int(info["width"]), int(info["height"])
            if info["rgb_bytes"] != w * h * 3 or info["depth_bytes"] != w * h * 4:
                raise ValueError("frame sizes disagree with the header")
            rgb = np.frombuffer(self._recv_exact(w * h * 3), np.uint8).reshape(h, w, 3)
            depth = np.frombuffer(self._recv_exact(w * h * 4), "<f4").reshape(h, w)
            K = np.asarray(info["K"], dtype=float).reshape(3, 3)
        except (OSError, ConnectionError) as e:
            self.close()
            raise CameraError(f"the camera at {self.name[8:]} went away ({e})") from None
        except (ValueError, KeyError, TypeError) as e:
            self.close()
            raise CameraError(f"the camera at {self.name[8:]} sent a bad frame ({e})") from None
        return Frame(rgb.copy(), depth.astype(np.float32), K)

    def close(self) -> None:
        if self.sock is not None:
            with contextlib.suppress(OSError):
                self.sock.close()
            self.sock = None


def open_sensor(spec: str, timeout: float = 5.0) -> RGBDSensor:
    """``replay:DIR``, ``realsense`` or ``virtual:HOST:PORT``; CameraError if unusable."""
    if spec.startswith("replay:"):
        return ReplaySensor(spec[len("replay:") :])
    if spec == "realsense":
        return RealSenseSensor()
    if spec.startswith("virtual:"):
        host, _, port = spec[len("virtual:") :].rpartition(":")
        if not host or not port.isdigit():
            raise CameraError(f"camera {spec!r}: expected virtual:HOST:PORT")
        return VirtualCameraSensor(host, int(port), timeout)
    raise CameraError(f"camera {spec!r}: expected replay:DIR, realsense or virtual:HOST:PORT")


__all__ = [
    "Frame",
    "RGBDSensor",
    "RealSenseSensor",
    "ReplaySensor",
    "VirtualCameraSensor",
    "encode_frame",
    "open_sensor",
]
