"""The virtual YuMi controller: a TEST AND REHEARSAL TOOL, not a robot.

It serves the wire protocol of :mod:`backends.yumi.protocol` on 127.0.0.1 (one port per
arm task, as the RAPID server module does on a real controller) and the overhead camera's
frames on a port of its own, and executes what it receives on the YuMi's two grippers,
moved as free bodies in a pybullet world over a heap (no YuMi model ships here): a move
beyond the arm's published reach, a request that does not parse and any motion while the
controller is stopped are refused, as a real controller would.

Outcomes are decided by the same physics as the pybullet backend (its world, heaps and
rollouts, with execution noise): closing the jaws runs the parallel-jaw rollout at the
jaws' pose and opening (the object between the pads is the one grasped), switching the
vacuum on runs the suction rollout at the cup, and a move of the closed jaws along the
floor below the rim runs the push rollout between its ends. A rollout's lift carries the
object out of the bin; the moves after it only carry it (kinematically) to the drop bin.
What the rollouts collision-check (the grasp's vertical descent, the suction tool, the
pusher at its start) is what can collide here: a collision is answered with status 2,
as motion supervision would stop the arm. Other moves are not collision-checked.

The camera's frames go through the pybullet backend's sensor model (``noisy``: depth
noise and dropout, colour noise), as a real RGB-D sensor's would; ``target_views()`` are
the target's reference images, which the command line writes as a lab's photographs.

Each new client starts on the heap as it was built (``keep_bin=False``, the default): the
first request of a connection that is a ``Ping`` (a client's handshake) rebuilds the heap,
the arms and the camera's noise if anything was done since they were built, so a second
``bt-search run`` against one virtual controller runs on the same bin as the first, as an
operator would set the bin up again between runs. ``keep_bin=True`` keeps the bin as the
last client left it (``log`` says which happened).

Faults for tests (``faults``): ``die@N`` (the controller dies during its N-th move),
``garble@N`` (the N-th reply is garbage), ``slow@N`` (the N-th reply comes ``slow_s``
late), ``lose@N`` (the arm of the N-th request lets go of what it holds, where it is,
before doing it), ``camera-gone@N`` (the camera stops after N frames). N counts requests over both
arms (frames for the camera), from 1.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import random
import socket
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from backends.pybullet import PybulletBackend, rollouts
from backends.yumi import protocol
from backends.yumi.camera import encode_frame
from backends.yumi.config import ArmConfig, CellConfig, load_cell
from backends.yumi.plans import TIP_DEPTH, _quat_matrix
from primitives.geometry import matrix_to_quat
from primitives.types import ParallelJawGrasp, Push, SuctionGrasp

MAX_SPEED = 0.25  # m/s and deg/s: the RAPID module's own caps (BTS_MAX_TCP, BTS_MAX_ORI)
MAX_ROT_SPEED = 180.0
FAULT_KINDS = ("die", "garble", "slow", "lose", "camera-gone")


@dataclass
class _Arm:
    cfg: ArmConfig
    position: np.ndarray  # robot frame, m
    R: np.ndarray  # robot frame
    opening: float = 0.05
    vacuum: bool = False
    held: tuple[int, object] | None = None  # (object id, model)
    visual: int = -1


@dataclass(frozen=True)
class Fault:
    kind: str
    at: int

    @staticmethod
    def parse(text: str) -> Fault:
        kind, _, n = text.partition("@")
        if kind not in FAULT_KINDS or not n.isdigit() or int(n) < 1:
            raise ValueError(f"fault {text!r}: expected KIND@N with KIND one of {FAULT_KINDS}")
        return Fault(kind, int(n))


@dataclass
class Truth:
    """What only the simulation knows (tests read it; the backend never does)."""

    target: int
    dropped: list[int] = field(default_factory=list)
    out_of_bin: list[int] = field(default_factory=list)
    log: list[str] = field(default_factory=list)

    @property
    def target_extracted(self) -> bool:
        return self.target in self.dropped


class VirtualController:
    """Simulated YuMi cell serving the protocol; :meth:`start` opens the ports.

    ``port`` is the first arm's port (each arm at ``port + port_offset``, the camera one
    past the last arm; 0: free ports, see :attr:`ports`). ``time_scale`` multiplies the
    moves' durations (1: real time; 0: as fast as the physics runs). ``exit_on_die``: the
    ``die`` fault ends the process (the command line tool) instead of closing its sockets.
    ``object_set``: the set the heap is drawn from (what the pybullet backend's
    ``object_set`` takes; default its default set).
    """

    def __init__(
        self,
        heap_size: int = 10,
        seed: int = 0,
        port: int = 0,
        cell: CellConfig | None = None,
        time_scale: float = 0.0,
        faults: tuple[Fault, ...] = (),
        slow_s: float = 30.0,
        exit_on_die: bool = False,
        noisy: bool = True,
        keep_bin: bool = False,
        log=None,
        object_set=None,
    ) -> None:
        self.cell = cell or load_cell()
        self.keep_bin = bool(keep_bin)
        self.log = log or (lambda line: None)
        self.seed = int(seed)
        self.time_scale = float(time_scale)
        self.faults = {f.kind: f for f in faults}
        self.slow_s = slow_s
        self.exit_on_die = exit_on_die
        w, h = self.cell.camera_size
        self.sim = PybulletBackend(
            bin=self.cell.bin,
            width=w,
            height=h,
            perception="image" if noisy else "ground_truth",
            object_set=object_set,
        )
        cam_T = self.cell.T_world_camera
        if not np.allclose(cam_T, self.sim.camera.T_world_camera, atol=1e-6):
            raise ValueError(
                f"{self.cell.source}: its calibration does not put the camera where the "
                "simulated camera is"
            )
        self.heap = self.sim.generate_heap(heap_size, seed)
        self.truth = Truth(target=self.heap.target)
        self.lock = threading.Lock()  # pybullet and the cell state: one request at a time
        self.stopped = False
        self.dead = False
        self.requests = 0
        self.frames = 0
        self.arms: dict[str, _Arm] = {}
        self._build()
        self._servers: list[socket.socket] = []
        self._conns: set[socket.socket] = set()
        self._threads: list[threading.Thread] = []
        self.base_port = int(port)
        self.ports: dict[str, int] = {}

    def _build(self) -> None:
        """The cell as it starts: the heap at rest, both arms at home with nothing held,
        the execution and camera noise seeded afresh."""
        self.sim.reset(self.heap)
        self.rng = np.random.default_rng([self.seed, 0x7E1])
        for name, a in self.cell.arms.items():
            R = np.diag([1.0, -1.0, -1.0])  # tool pointing down
            self.arms[name] = _Arm(a, np.asarray(a.home, dtype=float), R)
            self.arms[name].visual = self._gripper_body(a.tool)
            self._place(self.arms[name])
        self.truth.target, self.truth.dropped, self.truth.out_of_bin = self.heap.target, [], []
        self.pristine = True

    def _new_client(self) -> None:
        """A client's handshake: start it on the heap as built (unless ``keep_bin``)."""
        if self.pristine:
            return
        if self.keep_bin:
            line = "a new client: the bin is as the last client left it (keep_bin)"
        else:
            with self.lock:
                self._build()
            n = len(self.heap.models)
            line = f"a new client: the bin is set up again (the heap of {n}, seed {self.seed})"
        self.truth.log.append(line)
        self.log(line)

    # ---- serving ----------------------------------------------------------------------

    def start(self) -> VirtualController:
        """Listen on the ports: the arms' at ``port + port_offset``, the camera's after them
        (with ``port`` 0, the first free block of consecutive ports above a random one)."""
        arms = sorted(self.cell.arms.items(), key=lambda kv: kv[1].port_offset)
        n = max(a.port_offset for a in self.cell.arms.values()) + 2
        bases = [self.base_port] if self.base_port else list(range(20000, 60000 - n, n))
        if not self.base_port:
            random.Random().shuffle(bases)
        for base in bases[:200]:
            try:
                socks = [self._bind(base + a.port_offset) for _, a in arms]
                socks.append(self._bind(base + n - 1))
            except OSError:
                for s in self._servers:
                    s.close()
                self._servers = []
                if self.base_port:
                    raise
                continue
            break
        else:
            raise OSError("no free block of ports for the virtual controller")
        for (name, _), srv in zip(arms, socks[:-1], strict=True):
            self.ports[name] = srv.getsockname()[1]
            self._spawn(srv, lambda c, n=name: self._serve_arm(c, n))
        self.ports["camera"] = socks[-1].getsockname()[1]
        self._spawn(socks[-1], self._serve_camera)
        return self

    @property
    def robot_address(self) -> str:
        first = min(self.cell.arms.values(), key=lambda a: a.port_offset)
        return f"127.0.0.1:{self.ports[first.name] - first.port_offset}"

    @property
    def camera_address(self) -> str:
        return f"virtual:127.0.0.1:{self.ports['camera']}"

    def _bind(self, port: int) -> socket.socket:
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            srv.bind(("127.0.0.1", port))
        except OSError:
            srv.close()
            raise
        srv.listen(4)
        self._servers.append(srv)
        return srv

    def _spawn(self, srv: socket.socket, handler) -> None:
        t = threading.Thread(target=self._accept, args=(srv, handler), daemon=True)
        t.start()
        self._threads.append(t)

    def _accept(self, srv: socket.socket, handler) -> None:
        while not self.dead:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._conns.add(conn)
            t = threading.Thread(target=self._run_conn, args=(conn, handler), daemon=True)
            t.start()

    def _run_conn(self, conn: socket.socket, handler) -> None:
        try:
            handler(conn)
        except OSError:
            pass
        finally:
            self._conns.discard(conn)
            with contextlib.suppress(OSError):
                conn.close()

    def _messages(self, conn: socket.socket, end: bytes):
        """The messages arriving on ``conn``, each up to and including ``end``."""
        buf = b""
        while not self.dead:
            chunk = conn.recv(256)
            if not chunk:
                return
            buf += chunk
            while end in buf:
                i = buf.index(end) + len(end)
                message, buf = buf[:i], buf[i:]
                yield message
            if len(buf) > protocol.MAX_MESSAGE:
                yield buf  # no terminator: answered as a parse error
                buf = b""

    def _serve_arm(self, conn: socket.socket, arm: str) -> None:
        first = True
        for text in self._messages(conn, b"#"):
            if first and text.split()[:1] == [str(protocol.PING).encode()]:
                self._new_client()
            first = False
            reply = self._answer(arm, text)
            if reply is None:
                return
            conn.sendall(reply.encode("latin-1"))

    def _answer(self, arm: str, raw: bytes) -> str | None:
        self.requests += 1
        n = self.requests
        try:
            req = protocol.parse_request(raw.decode("ascii"))
        except (UnicodeDecodeError, protocol.ParseError) as e:
            code = raw.split(None, 1)[0].decode("ascii", "replace") if raw.split() else "99"
            code = code if code.isdigit() else "99"
            self.truth.log.append(f"{arm}: refused {raw[:40]!r}: {e}")
            return protocol.encode_reply(int(code), protocol.REFUSED, f"parse error: {e}")
        fault = self._fault_at(n)
        if fault == "die" and req.code == protocol.MOVEL:
            time.sleep(0.2)  # mid-motion
            self._die()
            return None
        if req.code not in (protocol.PING, protocol.STATE, protocol.GET_POSE, protocol.READ_HOLD):
            self.pristine = False
        held = self.arms[arm].held
        if fault == "lose" and held is not None:
            self.truth.log.append(f"fault lose: the {arm} arm loses object {held[0]}")
            with self.lock:
                self._release(self.arms[arm])
        status, payload = self._execute(arm, req)
        self.truth.log.append(f"{arm}: {req.name} -> {status} {payload}")
        if fault == "garble":
            return "\x00?? garbled \xff #"
        if fault == "slow":
            time.sleep(self.slow_s)
        return protocol.encode_reply(req.code, status, payload)

    def _fault_at(self, n: int) -> str | None:
        for kind in ("die", "garble", "slow", "lose"):
            f = self.faults.get(kind)
            if f is not None and f.at == n:
                return kind
        return None

    def _die(self) -> None:
        self.truth.log.append("fault die: the controller dies mid-motion")
        if self.exit_on_die:
            print("yumi-virtual: injected fault: dying mid-motion", file=sys.stderr, flush=True)
            os._exit(70)
        self.close()

    def _serve_camera(self, conn: socket.socket) -> None:
        for line in self._messages(conn, b"\n"):
            if line.strip() != b"FRAME":
                conn.sendall(b'{"error": "unknown request"}\n')
                continue
            self.frames += 1
            f = self.faults.get("camera-gone")
            if f is not None and self.frames > f.at:
                return  # the camera went away: close without a frame
            with self.lock:
                obs = self.sim.observe()
            conn.sendall(encode_frame(obs.rgb, obs.depth, obs.K))

    def target_views(self) -> tuple:
        """Reference images of the heap's target (what a lab photographs before a run)."""
        with self.lock:
            return self.sim.target_views()

    def close(self) -> None:
        """Close every port and connection (idempotent); the simulation stays readable."""
        self.dead = True
        for s in list(self._servers) + list(self._conns):
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            with contextlib.suppress(OSError):
                s.close()
        self._servers = []

    def shutdown(self) -> None:
        self.close()
        with self.lock:
            self.sim.close()

    def __enter__(self) -> VirtualController:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    # ---- frames -----------------------------------------------------------------------

    def _to_world(self, p_robot: np.ndarray) -> np.ndarray:
        T = np.linalg.inv(self.cell.T_robot_bin)
        return T[:3, :3] @ p_robot + T[:3, 3]

    def _rot_world(self, R_robot: np.ndarray) -> np.ndarray:
        return np.linalg.inv(self.cell.T_robot_bin)[:3, :3] @ R_robot

    def _gripper_body(self, tool: str) -> int:
        c = self.sim.world.client
        if tool == "suction":
            vis = p.createVisualShape(
                p.GEOM_CYLINDER, radius=0.012, length=0.15, rgbaColor=(0.8, 0.8, 0.85, 1),
                visualFramePosition=(0, 0, -0.075), physicsClientId=c,
            )  # fmt: skip
        else:
            vis = p.createVisualShape(
                p.GEOM_BOX, halfExtents=(0.03, 0.01, 0.05), rgbaColor=(0.8, 0.8, 0.85, 1),
                visualFramePosition=(0, 0, -0.05 - TIP_DEPTH), physicsClientId=c,
            )  # fmt: skip
        return p.createMultiBody(0.0, -1, vis, (0, 0, 5.0), physicsClientId=c)

    def _place(self, arm: _Arm) -> None:
        pw = self._to_world(arm.position)
        q = matrix_to_quat(self._rot_world(arm.R))
        p.resetBasePositionAndOrientation(
            arm.visual, pw.tolist(), [float(v) for v in q], physicsClientId=self.sim.world.client
        )

    # ---- executing --------------------------------------------------------------------

    def _sleep(self, seconds: float) -> None:
        if self.time_scale > 0 and seconds > 0:
            time.sleep(seconds * self.time_scale)

    def _execute(self, name: str, req: protocol.Request) -> tuple[int, str]:
        arm = self.arms[name]
        a = req.args
        if req.code == protocol.PING:
            return protocol.DONE, f"{protocol.VERSION} {arm.cfg.task}"
        if req.code == protocol.STATE:
            return protocol.DONE, "stopped" if self.stopped else "running"
        if req.code == protocol.STOP:
            self.stopped = True
            return protocol.DONE, ""
        if req.code == protocol.START:
            self.stopped = False
            return protocol.DONE, ""
        if req.code == protocol.GET_POSE:
            x, y, z, w = matrix_to_quat(arm.R)
            q = protocol.canonical_quat((w, x, y, z))
            vals = [*(arm.position * 1000.0), *q]
            return protocol.DONE, " ".join(f"{v:.6f}" for v in vals)
        if req.code == protocol.READ_HOLD:
            held = arm.held is not None
            return protocol.DONE, f"{int(held)} {arm.opening * 1000:.1f}"
        if self.stopped:
            return protocol.REFUSED, f"{req.name} not allowed: the controller is stopped"
        if req.code == protocol.WAIT:
            self._sleep(a[0])
            return protocol.DONE, ""
        if req.code == protocol.MOVEL:
            return self._movel(arm, a)
        if req.code == protocol.GRIPPER_MOVE:
            if arm.cfg.tool != "parallel_jaw":
                return protocol.REFUSED, f"the {name} arm has no jaws"
            w = a[0] / 1000.0
            if not 0.0 <= w <= self.cell.max_opening + 1e-9:
                return protocol.REFUSED, f"opening {a[0]:.1f} mm outside the jaws' range"
            with self.lock:
                if arm.held is not None and w > arm.opening:
                    self._release(arm)
                arm.opening = w
            self._sleep(0.3)
            return protocol.DONE, ""
        if req.code == protocol.GRIP:
            if arm.cfg.tool != "parallel_jaw":
                return protocol.REFUSED, f"the {name} arm has no jaws"
            with self.lock:
                return self._grip(arm, a[0])
        if req.code == protocol.VACUUM:
            if arm.cfg.tool != "suction":
                return protocol.REFUSED, f"the {name} arm has no suction cup"
            with self.lock:
                if a[0] >= 0.5:
                    return self._suck(arm)
                arm.vacuum = False
                if arm.held is not None:
                    self._release(arm)
                return protocol.DONE, ""
        return protocol.REFUSED, f"unsupported request {req.code}"

    def _movel(self, arm: _Arm, a: tuple[float, ...]) -> tuple[int, str]:
        target = np.array(a[:3]) / 1000.0
        q = np.array(a[3:7])
        if abs(float(np.linalg.norm(q)) - 1.0) > 1e-3:
            return protocol.REFUSED, "parse error: the orientation is not a unit quaternion"
        v = a[7] / 1000.0
        if not 0 < v <= MAX_SPEED + 1e-9 or not 0 < a[8] <= MAX_ROT_SPEED:
            return protocol.REFUSED, f"speed {a[7]:.0f} mm/s {a[8]:.0f} deg/s out of range"
        R = _quat_matrix(tuple(q / np.linalg.norm(q)))
        flange = target - arm.cfg.tool_length * R[:, 2]
        dist = float(np.linalg.norm(flange - np.asarray(arm.cfg.shoulder)))
        if dist > arm.cfg.reach:
            mm = ", ".join(f"{x:.1f}" for x in a[:3])
            return (
                protocol.REFUSED,
                f"unreachable: ({mm}) mm is {dist * 1000:.0f} mm from the shoulder",
            )
        start_w = self._to_world(arm.position)
        end_w = self._to_world(target)
        length = float(np.linalg.norm(target - arm.position))
        rim = self.cell.bin.floor_z + self.cell.bin.wall_height
        tip = np.array([0.0, 0.0, TIP_DEPTH])
        pushing = (
            arm.cfg.tool == "parallel_jaw"
            and arm.opening < 0.001
            and arm.held is None
            and max(start_w[2], end_w[2]) - TIP_DEPTH < rim
            and abs(end_w[2] - start_w[2]) < 0.005
            and np.linalg.norm((end_w - start_w)[:2]) > 0.001
        )
        if pushing:
            with self.lock:
                line = Push(-1, tuple(start_w - tip), tuple(end_w - tip))  # type: ignore[arg-type]
                oid = self.sim.touched(line)  # the first object down the fingertips' line
                if oid is None:
                    result = None
                else:
                    cmd = dataclasses.replace(line, object_id=oid)
                    real = rollouts.perturb(cmd, self.rng, self.sim.rollout_config)
                    result = rollouts.push(self.sim.world, real, self.sim.rollout_config, cmd)
                    self._note_removed(result.removed, None)
            if result is None:
                self.truth.log.append("push: nothing (no object along the line)")
            elif result.outcome == "collision":
                return protocol.COLLISION, f"motion supervision: {result.message}"
            else:
                self.truth.log.append(f"push: {result.outcome} ({result.message})")
        self._sleep(length / v)
        arm.position, arm.R = target, R
        with self.lock:
            self._place(arm)
        return protocol.DONE, ""

    def _note_removed(self, removed: tuple[int, ...], lifted: int | None) -> None:
        for oid in removed:
            if oid != lifted:
                self.truth.out_of_bin.append(oid)

    def _object_between(self, points_a: np.ndarray, points_b: np.ndarray) -> int | None:
        w = self.sim.world
        hits = p.rayTestBatch(points_a.tolist(), points_b.tolist(), physicsClientId=w.client)
        for h in sorted((h for h in hits if h[0] >= 0), key=lambda h: h[2]):
            oid = w.object_id_of_body(h[0])
            if oid is not None:
                return oid
        return None

    def _grip(self, arm: _Arm, force: float) -> tuple[int, str]:
        c = self._to_world(arm.position)
        Rw = self._rot_world(arm.R)
        axis, app = Rw[:, 0], Rw[:, 2]
        width = arm.opening
        offs = np.array([0.0, 0.3 * TIP_DEPTH, 0.6 * TIP_DEPTH])[:, None] * app
        oid = self._object_between(c - axis * width / 2 + offs, c + axis * width / 2 + offs)
        if oid is None or width <= 0:
            arm.opening = 0.0
            return protocol.DONE, "0.0"
        g = ParallelJawGrasp(oid, tuple(c), tuple(axis), tuple(app), width)  # type: ignore[arg-type]
        result = self._rollout(arm, rollouts.parallel_jaw, g)
        if result.outcome == "collision":
            return protocol.COLLISION, f"motion supervision: {result.message}"
        if result.outcome == "lifted":
            arm.opening = max(0.0, width - self.sim.rollout_config.parallel_jaw.clearance)
            return protocol.DONE, f"{arm.opening * 1000:.1f}"
        arm.opening = 0.0
        return protocol.DONE, "0.0"

    def _suck(self, arm: _Arm) -> tuple[int, str]:
        arm.vacuum = True
        pt = self._to_world(arm.position)
        app = self._rot_world(arm.R)[:, 2]
        oid = self._object_between((pt - 0.03 * app)[None], (pt + 0.03 * app)[None])
        if oid is None:
            return protocol.DONE, ""
        result = self._rollout(arm, rollouts.suction, SuctionGrasp(oid, tuple(pt), tuple(app)))  # type: ignore[arg-type]
        if result.outcome == "collision":
            return protocol.COLLISION, f"motion supervision: {result.message}"
        return protocol.DONE, ""

    def _rollout(self, arm: _Arm, run, g):
        """The pybullet backend's rollout of grasp ``g`` (with execution noise); a lifted
        object is then held by ``arm``."""
        model = self.sim.world.models[g.object_id]
        real = rollouts.perturb(g, self.rng, self.sim.rollout_config)
        result = run(self.sim.world, real, self.sim.rollout_config, g)
        self.truth.log.append(
            f"{g.primitive} on object {g.object_id}: {result.outcome} ({result.message})"
        )
        self._note_removed(result.removed, result.lifted)
        if result.outcome == "lifted":
            arm.held = (g.object_id, model)
        return result

    def _release(self, arm: _Arm) -> None:
        """Let go of the held object: into the drop bin, or back onto the heap."""
        assert arm.held is not None
        oid, model = arm.held
        arm.held = None
        pw = self._to_world(arm.position)
        if self.cell.bin.contains(pw, margin=-0.02):
            w = self.sim.world
            w.add_object(oid, model, (pw[0], pw[1], pw[2] - 0.03), (0.0, 0.0, 0.0, 1.0))
            w.settle(max_steps=480)
            self.truth.log.append(f"object {oid} released over the bin")
        else:
            self.truth.dropped.append(oid)
            self.truth.log.append(f"object {oid} dropped in the drop bin")


__all__ = ["FAULT_KINDS", "Fault", "Truth", "VirtualController"]
