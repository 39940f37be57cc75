"""The controller client: one TCP connection per arm task, one request at a time.

Every failure of the link is a named :class:`~backends.yumi.errors.ControllerError`
(unreachable, timeout, connection lost, garbled reply, refused) and latches: once an arm's
link has faulted, it sends nothing again (the robot's state is unknown; a person looks
first), and every later request raises saying so.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time

from backends.yumi import protocol
from backends.yumi.errors import (
    ConnectionLostError,
    ControllerError,
    ProtocolError,
    RefusedError,
    ReplyTimeoutError,
    UnreachableError,
)


class ArmLink:
    """The connection to one arm's RAPID server at ``host:port``."""

    def __init__(self, name: str, host: str, port: int, connect_timeout: float = 3.0) -> None:
        self.name, self.host, self.port = name, host, int(port)
        self.connect_timeout = connect_timeout
        self.sock: socket.socket | None = None
        self.fault: ControllerError | None = None
        self.sent: list[str] = []  # every request sent, in order (tests and logs read it)
        self._lock = threading.Lock()

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def connect(self) -> None:
        if self.sock is not None:
            return
        try:
            self.sock = socket.create_connection(
                (self.host, self.port), timeout=self.connect_timeout
            )
        except TimeoutError:
            raise self._latch(
                UnreachableError(
                    f"the {self.name} arm's server at {self.address} did not answer within "
                    f"{self.connect_timeout:g} s"
                )
            ) from None
        except OSError as e:
            why = "connection refused" if isinstance(e, ConnectionRefusedError) else str(e)
            raise self._latch(
                UnreachableError(f"the {self.name} arm's server at {self.address}: {why}")
            ) from None
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def _latch(self, error: ControllerError) -> ControllerError:
        self.fault = error
        self._drop()
        return error

    def _drop(self) -> None:
        if self.sock is not None:
            with contextlib.suppress(OSError):
                self.sock.close()
            self.sock = None

    def request(self, text: str, timeout: float) -> protocol.Reply:
        """Send one request and wait up to ``timeout`` s for its reply (status 1 or 2).

        Raises RefusedError for status 0 and the link's faults as named errors.
        """
        with self._lock:
            if self.fault is not None:
                raise ControllerError(
                    f"not sent to the {self.name} arm: its link faulted earlier ({self.fault})"
                )
            code = text.split(None, 1)[0]
            what = protocol.CODE_NAMES.get(int(code), code)
            self.connect()
            assert self.sock is not None
            try:
                self.sock.settimeout(timeout)
                self.sock.sendall(text.encode("ascii"))
                self.sent.append(text)
                raw = self._read_reply(time.monotonic() + timeout)
            except TimeoutError:
                raise self._latch(
                    ReplyTimeoutError(
                        f"no reply from the {self.name} arm ({self.address}) to {what} within "
                        f"{timeout:.1f} s; nothing more is sent"
                    )
                ) from None
            except (ConnectionError, OSError) as e:
                raise self._latch(
                    ConnectionLostError(
                        f"the {self.name} arm ({self.address}) dropped the connection during "
                        f"{what} ({e}); nothing more is sent"
                    )
                ) from None
            try:
                reply = protocol.parse_reply(raw)
            except (protocol.ParseError, UnicodeDecodeError) as e:
                raise self._latch(
                    ProtocolError(
                        f"the {self.name} arm answered {what} with {raw[:60]!r} ({e}); "
                        "nothing more is sent"
                    )
                ) from None
            if str(reply.code) != code:
                raise self._latch(
                    ProtocolError(
                        f"the {self.name} arm answered request {code} ({what}) with code "
                        f"{reply.code}; nothing more is sent"
                    )
                )
            if reply.status == protocol.REFUSED:
                raise self._latch(
                    RefusedError(f"the {self.name} arm refused {what}: {reply.payload}")
                )
            return reply

    def _read_reply(self, deadline: float) -> str:
        assert self.sock is not None
        buf = bytearray()
        while protocol.TERMINATOR.encode() not in buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError
            self.sock.settimeout(left)
            chunk = self.sock.recv(256)
            if not chunk:
                raise ConnectionError("connection closed by the controller")
            buf += chunk
            if len(buf) > protocol.MAX_MESSAGE:
                return buf[: protocol.MAX_MESSAGE].decode("latin-1")
        end = buf.index(protocol.TERMINATOR.encode()) + 1
        return buf[:end].decode("latin-1")  # a non-ASCII reply fails to parse, named

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._drop()


class YumiClient:
    """Both arms' links: ``base_port`` + each arm's ``port_offset``."""

    def __init__(self, host: str, base_port: int, arms: dict, connect_timeout: float = 3.0):
        self.links = {
            name: ArmLink(name, host, base_port + arm.port_offset, connect_timeout)
            for name, arm in arms.items()
        }

    def connect(self, reply_timeout: float) -> dict[str, tuple[float, ...]]:
        """Connect, check each server's protocol version and that it accepts motion;
        the arms' TCP poses (mm, quaternion)."""
        poses = {}
        for name, link in self.links.items():
            reply = link.request(protocol.encode_request(protocol.PING), reply_timeout)
            version = reply.payload.split()[:1]
            if version != [protocol.VERSION]:
                raise link._latch(
                    ProtocolError(
                        f"the {name} arm's server speaks {reply.payload!r}, not {protocol.VERSION}"
                    )
                )
            state = link.request(protocol.encode_request(protocol.STATE), reply_timeout)
            if state.payload.strip() != "running":
                raise link._latch(
                    RefusedError(
                        f"the {name} arm's task is {state.payload.strip() or '?'}, not running "
                        "(motors on, program started?)"
                    )
                )
            poses[name] = link.request(
                protocol.encode_request(protocol.GET_POSE), reply_timeout
            ).numbers()
        return poses

    def close(self) -> None:
        for link in self.links.values():
            link.close()


__all__ = ["ArmLink", "YumiClient"]
