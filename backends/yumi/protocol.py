"""The wire protocol between the YuMi backend and the RAPID server on each arm's task.

In the style of the socket servers that YuMi labs run (one TCP port per arm task, ASCII
requests, millimetres and quaternions): a request is ``CODE ARG ... #`` and its reply
``CODE STATUS PAYLOAD... #``, one at a time per connection. Positions are millimetres in
the robot's base frame (``wobj0``) with one decimal, orientations the RAPID quaternion
``[q1, q2, q3, q4]`` = (w, x, y, z) with six decimals, normalised and with q1 >= 0, speeds
mm/s and deg/s as whole numbers. A move is acknowledged when the arm has reached its
target (RAPID ``MoveL ... fine``).

Statuses: 1 done; 0 refused (the payload says why: parse error, unreachable, stopped);
2 stopped by motion supervision (a collision; the arm stands where it stopped).

``backends/yumi/rapid/BTS_SERVER.mod`` is the controller side; ``backends/yumi/virtual.py``
serves the same protocol in simulation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

VERSION = "BTS1"
TERMINATOR = "#"
MAX_MESSAGE = 512

PING = 0
GET_POSE = 1
MOVEL = 2
GRIPPER_MOVE = 3
GRIP = 4
VACUUM = 5
READ_HOLD = 6
STOP = 7
START = 8
STATE = 9
WAIT = 10

CODE_NAMES = {
    PING: "Ping",
    GET_POSE: "GetPose",
    MOVEL: "MoveL",
    GRIPPER_MOVE: "GripperMove",
    GRIP: "Grip",
    VACUUM: "Vacuum",
    READ_HOLD: "ReadHold",
    STOP: "Stop",
    START: "Start",
    STATE: "State",
    WAIT: "Wait",
}
ARG_COUNTS = {
    PING: 0,
    GET_POSE: 0,
    MOVEL: 9,
    GRIPPER_MOVE: 1,
    GRIP: 1,
    VACUUM: 1,
    READ_HOLD: 0,
    STOP: 0,
    START: 0,
    STATE: 0,
    WAIT: 1,
}

DONE, REFUSED, COLLISION = 1, 0, 2


class ParseError(ValueError):
    """A message that does not follow the protocol."""


def _num(v: float, decimals: int) -> str:
    r = round(float(v), decimals) + 0.0  # no "-0.0"
    return f"{r:.{decimals}f}"


def canonical_quat(q_wxyz: object) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 (the first non-zero component positive)."""
    q = np.asarray(q_wxyz, dtype=float).reshape(4)
    n = float(np.linalg.norm(q))
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError("quaternion of zero length")
    q = q / n
    for c in q:
        if abs(c) > 1e-12:
            return q if c > 0 else -q
    return q


def encode_request(code: int, *args: float | str) -> str:
    return " ".join([str(code), *map(str, args)]) + " " + TERMINATOR


def movel(position_m: object, quat_wxyz: object, speed_mps: float, rot_dps: float) -> str:
    """The MoveL request: position (m, robot frame) -> mm, one decimal; RAPID quaternion."""
    x, y, z = (float(v) * 1000.0 for v in np.asarray(position_m, dtype=float).reshape(3))
    q = canonical_quat(quat_wxyz)
    return encode_request(
        MOVEL,
        _num(x, 1),
        _num(y, 1),
        _num(z, 1),
        *(_num(c, 6) for c in q),
        str(round(speed_mps * 1000.0)),
        str(round(rot_dps)),
    )


def gripper_move(width_m: float) -> str:
    return encode_request(GRIPPER_MOVE, _num(width_m * 1000.0, 1))


def grip(force_n: float) -> str:
    return encode_request(GRIP, _num(force_n, 1))


def vacuum(on: bool) -> str:
    return encode_request(VACUUM, 1 if on else 0)


def wait(seconds: float) -> str:
    return encode_request(WAIT, _num(seconds, 2))


@dataclass(frozen=True)
class Request:
    code: int
    args: tuple[float, ...]

    @property
    def name(self) -> str:
        return CODE_NAMES.get(self.code, str(self.code))


def parse_request(text: str) -> Request:
    """A request from its text (without or with the terminator). ParseError if malformed."""
    body = text.strip()
    if not body.endswith(TERMINATOR):
        raise ParseError("no terminating '#'")
    parts = body[:-1].split()
    if not parts:
        raise ParseError("empty request")
    try:
        code = int(parts[0])
    except ValueError:
        raise ParseError(f"request code {parts[0]!r} is not a number") from None
    if code not in ARG_COUNTS:
        raise ParseError(f"unknown request code {code}")
    if len(parts) - 1 != ARG_COUNTS[code]:
        raise ParseError(
            f"{CODE_NAMES[code]} takes {ARG_COUNTS[code]} values, got {len(parts) - 1}"
        )
    try:
        args = tuple(float(a) for a in parts[1:])
    except ValueError:
        raise ParseError(f"{CODE_NAMES[code]}: a value is not a number") from None
    if not all(math.isfinite(a) for a in args):
        raise ParseError(f"{CODE_NAMES[code]}: a value is not finite")
    return Request(code, args)


@dataclass(frozen=True)
class Reply:
    code: int
    status: int
    payload: str

    def numbers(self) -> tuple[float, ...]:
        try:
            return tuple(float(v) for v in self.payload.split())
        except ValueError:
            raise ParseError(f"payload {self.payload!r} is not numbers") from None


def encode_reply(code: int, status: int, payload: str = "") -> str:
    payload = " ".join(payload.replace(TERMINATOR, " ").split())
    return f"{code} {status}" + (f" {payload}" if payload else "") + f" {TERMINATOR}"


def parse_reply(text: str) -> Reply:
    body = text.strip()
    if not body.endswith(TERMINATOR):
        raise ParseError("no terminating '#'")
    parts = body[:-1].split(None, 2)
    if len(parts) < 2:
        raise ParseError(f"reply {text.strip()!r} has no code and status")
    try:
        code, status = int(parts[0]), int(parts[1])
    except ValueError:
        raise ParseError(f"reply {text.strip()!r} does not start with two numbers") from None
    if status not in (DONE, REFUSED, COLLISION):
        raise ParseError(f"reply status {status} is not 0, 1 or 2")
    return Reply(code, status, parts[2].strip() if len(parts) > 2 else "")


__all__ = [
    "COLLISION",
    "DONE",
    "REFUSED",
    "ParseError",
    "Reply",
    "Request",
    "canonical_quat",
    "encode_reply",
    "encode_request",
    "movel",
    "parse_reply",
    "parse_request",
]
