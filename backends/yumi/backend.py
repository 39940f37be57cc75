"""YumiBackend: the Backend protocol on an ABB YuMi (or the virtual controller).

``reset`` connects to both arms' RAPID servers (protocol version, task running, TCP
poses) and to the camera; ``observe`` is one RGB-D frame in the bin's frame (through the
cell's calibration) with ``ground_truth=None``: a robot knows no truth. ``start`` plans the
action (:mod:`backends.yumi.plans`), checks every pose and speed of the plan and raises a
named :class:`~backends.yumi.errors.UnsafeMotionError` before anything is sent, then runs
the plan on a worker thread; ``poll`` gives None while it runs, the result when it is done,
and raises the controller's named error if the link failed (after which nothing more is
sent). With ``dry_run`` N the first N plans are printed, nothing is sent to the
controller, and the N-th plan ends the episode with :class:`~backends.yumi.errors.DryRunDone`.

What a robot can know of an action: a grasp ``lifted`` when the arm still holds something
(vacuum switch, jaws not closed) after the lift and over the drop bin, ``nothing`` when it
held nothing after the lift, ``dropped`` when it lost it on the way, ``collision`` when
motion supervision stopped the arm (it then retracts along its plan); a push ``moved``
when the depth along its line changed (:mod:`backends.yumi.push_check`; the frame taken
after the push is the next observation), else ``nothing``.
``status()`` cannot see the target: ``target_extracted`` stays False and ``target_in_bin``
and ``objects_in_bin`` are None (unknown); the ``execute`` leaf then counts a grasp that
lifted the mask the tree recognised as the target as the target extracted.

``timers``: ``rendering`` (seconds reading the camera) and ``motion`` (seconds the tree's
thread waited in ``poll`` for the arm), so that an episode's ``timing`` does not count
the robot's motion as the tree's own time.
"""

from __future__ import annotations

import dataclasses
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backends.base import ActionResult, BackendStatus
from backends.yumi import protocol
from backends.yumi.camera import RGBDSensor, open_sensor
from backends.yumi.client import YumiClient
from backends.yumi.config import CellConfig, load_cell
from backends.yumi.errors import CameraError, DryRunDone, RefusedError, RobotError
from backends.yumi.plans import CheckHold, MotionPlan, Move, check_plan, plan_action
from backends.yumi.push_check import changed_area
from primitives.types import Action, Observation, TargetView

DEFAULT_ROBOT = "127.0.0.1:5000"


@dataclass(frozen=True)
class RobotHeap:
    """What the runner needs of a heap on a robot: how many objects (the operator says)."""

    n: int
    seed: int = 0

    @property
    def models(self) -> tuple[str, ...]:
        return ("unknown",) * self.n

    target = None
    visible_fraction = ()

    def __len__(self) -> int:
        return self.n


def parse_robot(address: str) -> tuple[str, int]:
    """``HOST[:PORT]`` -> (host, first arm's port; default 5000)."""
    host, sep, port = address.rpartition(":")
    if not sep:
        return address, 5000
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--robot {address!r}: the port must be a number in 1..65535")
    return host or "127.0.0.1", int(port)


def load_target_views(folder: str | Path) -> tuple:
    """Reference images of the target: ``*.png`` colour images, each with a ``*_mask.png``
    (white where the target is) or, without one, the whole image."""
    import cv2

    folder = Path(folder)
    files = sorted(f for f in folder.glob("*.png") if not f.stem.endswith("_mask"))
    if not files:
        raise CameraError(f"--target-images {folder}: no .png images")
    views = []
    for f in files:
        bgr = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if bgr is None:
            raise CameraError(f"--target-images: cannot read {f}")
        mpath = f.with_name(f.stem + "_mask.png")
        m = cv2.imread(str(mpath), cv2.IMREAD_GRAYSCALE) if mpath.exists() else None
        mask = (m > 127) if m is not None else np.ones(bgr.shape[:2], dtype=bool)
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        views.append(TargetView(rgb=rgb, mask=mask))
    return tuple(views)


def write_target_views(views: tuple, folder: str | Path) -> list[Path]:
    """Write reference views as :func:`load_target_views` reads them."""
    import cv2

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for i, v in enumerate(views):
        f = folder / f"target_{i:02d}.png"
        cv2.imwrite(str(f), cv2.cvtColor(np.asarray(v.rgb, dtype=np.uint8), cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(folder / f"target_{i:02d}_mask.png"), np.asarray(v.mask, np.uint8) * 255)
        written.append(f)
    return written


class YumiBackend:
    """The robot behind the Backend protocol (see the module docstring).

    ``robot``: ``HOST[:PORT]`` of the first arm's server; ``camera``: ``replay:DIR``,
    ``realsense`` or ``virtual:HOST:PORT``; ``cell``: a cell file (default the virtual
    cell); ``dry_run``: 0 (move) or N (print the first N plans of an episode, send nothing,
    end the episode after the N-th: ``True`` is 1); ``log``: where dry-run plans and
    progress lines go (default stderr).
    """

    name = "yumi"
    paced = True
    """poll() waits up to ``poll_wait`` s for the action: the tree ticks at most ~20 times a
    second while the arm moves, and a run needs no tick limit beyond its step guards."""
    poll_wait = 0.05

    def __init__(
        self,
        robot: str = DEFAULT_ROBOT,
        camera: str = "virtual:127.0.0.1:5002",
        cell: str | Path | CellConfig | None = None,
        target_images: str | Path | None = None,
        dry_run: int | bool = 0,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.cell = cell if isinstance(cell, CellConfig) else load_cell(cell)
        self.host, self.port = parse_robot(robot)
        self.camera_spec = camera
        self.dry_run = int(dry_run)
        self.log = log or (lambda s: print(s, file=sys.stderr, flush=True))
        self.target_views = load_target_views(target_images) if target_images else ()
        self.timers: dict[str, float] = {"rendering": 0.0, "motion": 0.0}
        self.client: YumiClient | None = None
        self.sensor: RGBDSensor | None = None
        self.tcp: dict[str, np.ndarray] = {}
        self.plans: list[MotionPlan] = []
        self._worker: threading.Thread | None = None
        self._result: ActionResult | None = None
        self._error: BaseException | None = None
        self._cancel = threading.Event()
        self._frame = None  # the last frame seen, while no action has run since
        self._next_frame = None  # the frame that judged a push: the next observation
        self._before = None  # a push's before-frame

    # ---- heaps ------------------------------------------------------------------------

    def generate_heap(self, n: int, seed: int, reset: bool = True) -> RobotHeap:
        """A robot's bin is what it is: the heap only says how many objects it holds."""
        heap = RobotHeap(int(n), int(seed))
        if reset:
            self.reset(heap, seed)
        return heap

    # ---- Backend protocol -------------------------------------------------------------

    def reset(self, heap: object = None, seed: int | None = None) -> None:
        """Connect (again) to the arms and the camera; the bin is as the operator left it."""
        self._join()
        self._result, self._error = None, None
        self.plans = []
        self._frame = self._next_frame = self._before = None
        if self.sensor is None:
            self.sensor = open_sensor(self.camera_spec, self.cell.timeouts["camera"])
        if self.dry_run:
            self.tcp = {n: np.asarray(a.home, dtype=float) for n, a in self.cell.arms.items()}
            return
        if self.client is None:
            self.client = YumiClient(
                self.host, self.port, self.cell.arms, self.cell.timeouts["connect"]
            )
            poses = self.client.connect(self.cell.timeouts["reply"])
            self.tcp = {n: np.asarray(v[:3], dtype=float) / 1000.0 for n, v in poses.items()}

    def _read(self):
        if self.sensor is None:
            raise RuntimeError("the backend is not connected: call reset first")
        t0 = time.perf_counter()
        frame = self.sensor.read()
        self.timers["rendering"] += time.perf_counter() - t0
        return frame

    def observe(self) -> Observation:
        frame, self._next_frame = self._next_frame or self._read(), None
        self._frame = frame
        return Observation(
            rgb=frame.rgb,
            depth=frame.depth,
            K=frame.K,
            T_world_camera=self.cell.T_world_camera,
            bin=self.cell.bin,
            ground_truth=None,
            target_views=self.target_views,
        )

    def plan(self, action: Action) -> MotionPlan:
        """The checked plan for ``action`` (UnsafeMotionError if a limit is broken)."""
        plan = plan_action(action, self.cell)
        check_plan(plan, self.cell, start=self.tcp.get(plan.arm))
        return plan

    def start(self, action: Action) -> None:
        if self._worker is not None and self._worker.is_alive():
            raise RuntimeError("an action is still running")
        plan = self.plan(action)
        self.plans.append(plan)
        if self.dry_run:
            self.log(f"dry run, plan {len(self.plans)} of {self.dry_run}: " + plan.describe())
            if len(self.plans) >= self.dry_run:
                raise DryRunDone(self.plans)
            self._result = ActionResult(action, "nothing", message="dry run: nothing moved")
            return
        if action.primitive == "push":  # the depth before it, to judge it by
            self._before = self._frame or self._read()
        self._frame = self._next_frame = None
        self._result, self._error = None, None
        self._cancel.clear()
        self._worker = threading.Thread(
            target=self._run, args=(plan,), name="yumi-plan", daemon=True
        )
        self._worker.start()

    def poll(self) -> ActionResult | None:
        if self._worker is not None:
            t0 = time.perf_counter()
            self._worker.join(timeout=self.poll_wait)
            self.timers["motion"] += time.perf_counter() - t0
            if self._worker.is_alive():
                return None
            self._worker = None
        if self._error is not None:
            error, self._error = self._error, None
            raise error
        r, self._result = self._result, None
        if r is not None and r.outcome == "moved" and self._before is not None:
            r = self._judge_push(r)
        return r

    def _judge_push(self, r: ActionResult) -> ActionResult:
        """``moved`` or ``nothing`` by the depth change along the push (the arm is home)."""
        before, self._before = self._before, None
        after = self._read()
        self._next_frame = after
        c = self.cell.push_check
        a = r.action
        area = changed_area(
            before.depth, after.depth, after.K, self.cell.T_world_camera,
            a.start, a.end, c["corridor"], c["depth_change"],
        )  # fmt: skip
        seen = f"the depth changed over {area * 1e4:.1f} cm² along the push"
        if area >= c["min_area"]:
            return dataclasses.replace(r, message=f"{r.message}; {seen}")
        return dataclasses.replace(
            r,
            outcome="nothing",
            message=f"{r.message}, but {seen} (less than {c['min_area'] * 1e4:g} cm²)",
        )

    def cancel(self) -> None:
        """Send no further step of the running plan (the current one completes)."""
        self._cancel.set()

    def status(self) -> BackendStatus:
        return BackendStatus(target_extracted=False, target_in_bin=None, objects_in_bin=None)

    def close(self) -> None:
        """Stop sending, close the links and the camera (idempotent)."""
        self._cancel.set()
        if self.client is not None:
            self.client.close()  # a blocked request fails at once; the worker ends
        self._join()
        self.client = None
        if self.sensor is not None:
            self.sensor.close()
            self.sensor = None

    def _join(self) -> None:
        if self._worker is not None:
            self._worker.join(timeout=10.0)
            self._worker = None

    def __enter__(self) -> YumiBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- running a plan ---------------------------------------------------------------

    def _timeout(self, arm: str, step) -> float:
        t = self.cell.timeouts
        if isinstance(step, Move):
            dist = float(np.linalg.norm(np.asarray(step.position) - self.tcp[arm]))
            return dist / step.speed + t["motion_margin"]
        if hasattr(step, "seconds"):
            return step.seconds + t["reply"]
        return t["reply"]

    def _run(self, plan: MotionPlan) -> None:
        try:
            self._result = self._execute(plan)
        except BaseException as e:  # handed to poll(), which raises it in the tree's thread
            self._error = e

    def _execute(self, plan: MotionPlan) -> ActionResult:
        assert self.client is not None
        link = self.client.links[plan.arm]
        t0 = time.monotonic()
        action = plan.action
        outcome = "moved" if action.primitive == "push" else "lifted"
        message = ""
        steps = list(plan.steps)
        i = 0
        while i < len(steps):
            if self._cancel.is_set():
                raise RobotError(
                    "the action was cancelled; the arm stands where its last step left it"
                )
            step = steps[i]
            reply = link.request(step.request(), self._timeout(plan.arm, step))
            if isinstance(step, Move) and reply.status == protocol.DONE:
                self.tcp[plan.arm] = np.asarray(step.position, dtype=float)
            if reply.status == protocol.COLLISION:
                if outcome == "collision":
                    raise RefusedError(
                        f"the {plan.arm} arm collided again while retracting ({reply.payload}); "
                        "nothing more is sent"
                    )
                outcome, message = "collision", reply.payload
                # where the arm stopped; then retract along the plan (straight back to its
                # first pose, release, home), checked from there like any plan
                pose = link.request(
                    protocol.encode_request(protocol.GET_POSE), self.cell.timeouts["reply"]
                )
                self.tcp[plan.arm] = np.asarray(pose.numbers()[:3], dtype=float) / 1000.0
                first = next(s for s in plan.steps if isinstance(s, Move))
                back = [first] + [s for s in plan.steps if s.label in ("release", "home")]
                check_plan(
                    dataclasses.replace(plan, steps=tuple(back)), self.cell, self.tcp[plan.arm]
                )
                steps = steps[: i + 1] + back
            elif isinstance(step, CheckHold):
                held = reply.numbers()[:1] == (1.0,)
                if not held:
                    outcome = step.then
                    message = (
                        "nothing held after the lift"
                        if step.then == "nothing"
                        else "the object was lost on the way to the drop bin"
                    )
                    steps = steps[: i + 1] + [
                        s for s in steps[i + 1 :] if s.label in ("release", "home")
                    ]
            i += 1
        lifted = action.object_id if outcome == "lifted" else None
        if lifted is not None:
            message = f"object {lifted} lifted out and dropped in the drop bin"
        elif outcome == "moved":
            message = "push done"
        return ActionResult(
            action=action,
            outcome=outcome,  # type: ignore[arg-type]
            removed=(lifted,) if lifted is not None else (),
            lifted=lifted,
            duration_s=time.monotonic() - t0,
            message=message + (f" ({plan.note})" if plan.note else ""),
        )


__all__ = [
    "DEFAULT_ROBOT",
    "RobotHeap",
    "YumiBackend",
    "load_target_views",
    "parse_robot",
    "write_target_views",
]
