"""Guards on the robot path (issue 23): for each check, default and constant of
``backends/yumi/`` a test that fails when it is wrong. The first three are the table's
breakages that passed the whole suite: a reply to another request taken as the answer, a
move's timeout without its margin, a replay folder's depth read in the wrong units."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import socket
import threading
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from backends.yumi import protocol
from backends.yumi.backend import (
    RobotHeap,
    YumiBackend,
    load_target_views,
    parse_robot,
    write_target_views,
)
from backends.yumi.camera import ReplaySensor, VirtualCameraSensor, open_sensor
from backends.yumi.client import ArmLink, YumiClient
from backends.yumi.config import VIRTUAL_CELL, load_cell
from backends.yumi.errors import (
    CameraError,
    ConfigError,
    ConnectionLostError,
    ControllerError,
    DryRunDone,
    HeightError,
    OrientationError,
    ProtocolError,
    RefusedError,
    ReplyTimeoutError,
    RobotError,
    SpeedError,
    WorkspaceError,
)
from backends.yumi.plans import _quat_matrix, check_plan, plan_action
from backends.yumi.virtual import Fault, VirtualController
from bt_search.cli import main
from bt_search.language.loader import load_tree
from bt_search.run.episode import run_episode
from primitives.types import ParallelJawGrasp, Push, SuctionGrasp, TargetView

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture()
def vc():
    """The virtual controller over the convex set's heap of 6 (seed 3): the actions and
    outcomes below were found on it."""
    v = VirtualController(heap_size=6, seed=3, object_set="convex").start()
    yield v
    v.shutdown()


class OneServer:
    """A controller stand-in on a real loopback socket: answers each request with the
    next of ``replies`` and records what it received."""

    def __init__(self, *replies: str) -> None:
        self.replies = list(replies)
        self.received: list[str] = []
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.port = self.srv.getsockname()[1]
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        conn, _ = self.srv.accept()
        with conn:
            buf = b""
            while self.replies:
                chunk = conn.recv(256)
                if not chunk:
                    return
                buf += chunk
                while b"#" in buf and self.replies:
                    i = buf.index(b"#") + 1
                    self.received.append(buf[:i].decode())
                    buf = buf[i:]
                    conn.sendall(self.replies.pop(0).encode())
            conn.recv(256)  # until the client closes

    def close(self) -> None:
        self.srv.close()


# ---- the table's three -------------------------------------------------------------------


def test_a_reply_to_another_request_is_refused_and_the_link_sends_nothing_more():
    # asked Ping (0), the server answers as if to GetPose (1): a stale or crossed reply
    server = OneServer("1 1 300.0 0.0 200.0 0 1 0 0 #", "0 1 BTS1 T_ROB_L #")
    link = ArmLink("left", "127.0.0.1", server.port)
    try:
        with pytest.raises(ProtocolError) as e:
            link.request(protocol.encode_request(protocol.PING), 2.0)
        assert str(e.value) == (
            "garbled controller reply: the left arm answered request 0 (Ping) with code 1; "
            "nothing more is sent"
        )
        with pytest.raises(ControllerError, match="its link faulted earlier"):
            link.request(protocol.encode_request(protocol.PING), 2.0)
        assert server.received == ["0 #"]
    finally:
        link.close()
        server.close()


def _fast_cell(tmp_path: Path) -> Path:
    """The virtual cell with a fast descent (0.08 m at 0.25 m/s: 0.32 s) and a 0.6 s margin."""
    d = yaml.safe_load(VIRTUAL_CELL.read_text())
    d["speeds"]["approach"] = 0.25
    d["timeouts"].update(reply=0.4, motion_margin=0.6)
    f = tmp_path / "fast_cell.yaml"
    f.write_text(yaml.safe_dump(d))
    return f


PUSH = Push(3, (-0.04, -0.075, 0.015), (0.15, -0.075, 0.015), quality=1.0)
DESCEND = 9  # requests 1-6 connect; then GripperMove, MoveL above the start, MoveL descend


def _push_with_a_late_reply(tmp_path: Path, late_s: float):
    vc = VirtualController(
        heap_size=6, seed=3, faults=(Fault("slow", DESCEND),), slow_s=late_s, object_set="convex"
    ).start()
    backend = YumiBackend(
        robot=vc.robot_address, camera=vc.camera_address, cell=_fast_cell(tmp_path)
    )
    try:
        backend.reset(RobotHeap(6))
        backend.observe()
        backend.start(PUSH)
        result = None
        while result is None:
            result = backend.poll()
        return result
    finally:
        backend.close()
        vc.shutdown()


def test_a_moves_timeout_is_its_duration_plus_the_margin(tmp_path):
    # the descent's reply comes 0.6 s late: later than 0.32 s, within 0.32 + 0.6 s
    result = _push_with_a_late_reply(tmp_path, 0.6)
    assert result.outcome in ("moved", "nothing")
    # 1.5 s late: the timeout says how long it waited, distance / speed + margin
    with pytest.raises(ReplyTimeoutError) as e:
        _push_with_a_late_reply(tmp_path, 1.5)
    assert "to MoveL within 0.9 s; nothing more is sent" in str(e.value)


def test_a_replay_folder_without_a_depth_scale_is_read_in_millimetres(tmp_path):
    info = {"fx": 400.0, "fy": 400.0, "cx": 16.0, "cy": 12.0, "width": 32, "height": 24}
    (tmp_path / "intrinsics.json").write_text(json.dumps(info))
    cv2.imwrite(str(tmp_path / "color_0000.png"), np.zeros((24, 32, 3), np.uint8))
    raw = np.full((24, 32), 750, np.uint16)
    raw[5, 7] = 0
    cv2.imwrite(str(tmp_path / "depth_0000.png"), raw)
    frame = ReplaySensor(tmp_path).read()
    assert frame.depth.dtype == np.float32
    assert frame.depth[0, 0] == pytest.approx(0.75) and frame.depth[5, 7] == 0.0
    # a folder that says its scale is read with it
    (tmp_path / "intrinsics.json").write_text(json.dumps({**info, "depth_scale": 0.0001}))
    assert ReplaySensor(tmp_path).read().depth[0, 0] == pytest.approx(0.075)


# ---- the client: what it accepts of a controller -----------------------------------------


def test_connect_checks_the_servers_version():
    server = OneServer("0 1 BTS2 T_ROB_L #")
    client = YumiClient("127.0.0.1", server.port, {"left": load_cell().arms["left"]})
    try:
        with pytest.raises(ProtocolError, match="speaks 'BTS2 T_ROB_L', not BTS1"):
            client.connect(2.0)
        assert client.links["left"].fault is not None  # latched: nothing more is sent
    finally:
        client.close()
        server.close()


def test_connect_refuses_a_stopped_controller(vc):
    ArmLink("right", "127.0.0.1", vc.ports["right"]).request(
        protocol.encode_request(protocol.STOP), 2.0
    )
    backend = YumiBackend(robot=vc.robot_address, camera=vc.camera_address)
    try:
        with pytest.raises(RefusedError, match="task is stopped, not running"):
            backend.reset(RobotHeap(6))
    finally:
        backend.close()


def test_a_reply_without_an_end_is_garbled_not_waited_for():
    server = OneServer("x" * (protocol.MAX_MESSAGE + 100))
    link = ArmLink("left", "127.0.0.1", server.port)
    try:
        with pytest.raises(ProtocolError, match="answered Ping with 'xxxx"):
            link.request(protocol.encode_request(protocol.PING), 3.0)
    finally:
        link.close()
        server.close()


def test_a_controller_that_hangs_up_is_a_lost_connection():
    server = OneServer()  # accepts, then closes at once
    link = ArmLink("left", "127.0.0.1", server.port)
    try:
        with pytest.raises(ConnectionLostError, match="dropped the connection during Ping"):
            link.request(protocol.encode_request(protocol.PING), 3.0)
    finally:
        link.close()
        server.close()


def test_each_arm_has_its_own_port(vc):
    client = YumiClient("127.0.0.1", vc.ports["left"], load_cell().arms)
    try:
        poses = client.connect(2.0)
    finally:
        client.close()
    cell = load_cell()
    for name in ("left", "right"):  # each arm's server answered with its own arm's pose
        assert np.allclose(np.asarray(poses[name][:3]) / 1000, cell.arms[name].home)


# ---- the backend ---------------------------------------------------------------------------


def test_robot_addresses():
    assert parse_robot("192.168.125.1") == ("192.168.125.1", 5000)
    assert parse_robot("robot.lab:6000") == ("robot.lab", 6000)
    assert parse_robot(":5010") == ("127.0.0.1", 5010)
    for bad in ("h:0", "h:65536", "h:x"):
        with pytest.raises(ValueError, match="the port must be a number in 1..65535"):
            parse_robot(bad)


def test_target_images_round_trip_and_a_view_without_a_mask(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    mask = np.zeros((20, 30), bool)
    mask[5:12, 8:20] = True
    write_target_views((TargetView(rgb=rgb, mask=mask),), tmp_path / "t")
    (view,) = load_target_views(tmp_path / "t")
    assert np.array_equal(view.rgb, rgb) and np.array_equal(view.mask, mask)
    # a lab's mask image: white on the target, whatever grey its edges are, half-way cuts
    grey = np.zeros((20, 30), np.uint8)
    grey[:, 10:] = 100
    grey[:, 20:] = 200
    cv2.imwrite(str(tmp_path / "t" / "target_00_mask.png"), grey)
    (view,) = load_target_views(tmp_path / "t")
    assert np.array_equal(view.mask, grey >= 200)
    (tmp_path / "t" / "target_00_mask.png").unlink()
    (view,) = load_target_views(tmp_path / "t")
    assert view.mask.all()  # no mask: the whole image is the target
    with pytest.raises(CameraError, match="no .png images"):
        load_target_views(tmp_path)
    (tmp_path / "t" / "broken.png").write_bytes(b"not a png")
    with pytest.raises(CameraError, match="cannot read .*broken.png"):
        load_target_views(tmp_path / "t")


def _wait(backend):
    result = None
    while result is None:
        result = backend.poll()
    return result


def _top(vc, oid: int) -> tuple[float, float, float]:
    v = vc.sim.world.vertices_world(oid)
    c = v[v[:, 2] > v[:, 2].max() - 0.003].mean(axis=0)
    return (float(c[0]), float(c[1]), float(v[:, 2].max()))


def test_a_grasp_that_holds_nothing_skips_the_drop_bin(vc):
    backend = YumiBackend(robot=vc.robot_address, camera=vc.camera_address)
    try:
        backend.reset(RobotHeap(6))
        backend.start(SuctionGrasp(1, _top(vc, 1), (0.0, 0.0, -1.0), 0.9))
        result = _wait(backend)
        sent = backend.client.links["left"].sent[3:]
    finally:
        backend.close()
    assert (result.outcome, result.message) == ("nothing", "nothing held after the lift")
    assert result.lifted is None and result.removed == ()
    # lift, is it held? (no), then release and home: not over the drop bin
    assert sent[5] == "6 #" and sent[6:] == ["5 0 #", sent[-1]] and len(sent) == 8


def test_a_push_after_another_action_is_judged_against_a_fresh_frame(vc):
    # a grasp that holds nothing, then, without a new look, a push through empty floor:
    # the tree's last frame is from before the grasp, so the push takes its own
    backend = YumiBackend(robot=vc.robot_address, camera=vc.camera_address)
    try:
        backend.reset(RobotHeap(6))
        backend.observe()
        backend.start(SuctionGrasp(1, _top(vc, 1), (0.0, 0.0, -1.0), 0.9))
        assert _wait(backend).outcome == "nothing"
        frames = vc.frames
        backend.start(Push(0, (0.15, -0.09, 0.015), (0.15, 0.09, 0.015)))
        result = _wait(backend)
    finally:
        backend.close()
    assert vc.frames == frames + 2  # before and after the push
    assert result.outcome == "nothing" and "the depth changed over" in result.message


def test_a_dry_run_counts_its_plans_per_episode(vc):
    # a bench-style backend runs episode after episode: each dry run prints its own N plans
    lines: list[str] = []
    backend = YumiBackend(camera=vc.camera_address, dry_run=2, log=lines.append)
    tree = load_tree(ROOT / "tests" / "trees" / "yumi_push.yaml")
    try:
        for _ in range(2):
            with pytest.raises(DryRunDone) as e:
                run_episode(tree, backend, RobotHeap(6), 0)
            assert len(e.value.plans) == 2
    finally:
        backend.close()
    assert [ln.split(":")[0] for ln in lines] == [
        "dry run, plan 1 of 2",
        "dry run, plan 2 of 2",
    ] * 2


def test_a_grasp_that_loses_its_object_on_the_way_is_dropped():
    # suction on object 0's top lifts it; the 13th request (over the drop bin) loses it
    vc = VirtualController(
        heap_size=6, seed=3, object_set="convex", faults=(Fault("lose", 13),)
    ).start()
    backend = YumiBackend(robot=vc.robot_address, camera=vc.camera_address)
    try:
        backend.reset(RobotHeap(6))
        backend.start(SuctionGrasp(0, _top(vc, 0), (0.0, 0.0, -1.0), 0.9))
        result = _wait(backend)
        sent = backend.client.links["left"].sent[3:]
    finally:
        backend.close()
        vc.shutdown()
    assert result.outcome == "dropped" and result.lifted is None and result.removed == ()
    assert result.message == "the object was lost on the way to the drop bin"
    assert "fault lose: the left arm loses object 0" in vc.truth.log and not vc.truth.dropped
    assert sent[7:] == ["6 #", "5 0 #", sent[-1]]  # still held? (no), release, home


def test_one_action_at_a_time_and_a_cancel_sends_no_further_step():
    vc = VirtualController(heap_size=6, seed=3, object_set="convex", time_scale=0.05).start()
    backend = YumiBackend(robot=vc.robot_address, camera=vc.camera_address)
    try:
        backend.reset(RobotHeap(6))
        backend.observe()
        backend.start(PUSH)
        with pytest.raises(RuntimeError, match="an action is still running"):
            backend.start(PUSH)
        backend.cancel()
        with pytest.raises(RobotError, match="the action was cancelled"):
            _wait(backend)
        sent = backend.client.links["right"].sent[3:]
    finally:
        backend.close()
        vc.shutdown()
    assert 1 <= len(sent) < 6  # the push plan has 6 steps


def test_a_waits_timeout_is_its_length_plus_the_reply_timeout(tmp_path):
    # the seal wait (1 s here) is the 10th request; its reply comes 0.9 s late: later than
    # the reply timeout (0.4 s), within the wait plus it
    d = yaml.safe_load(VIRTUAL_CELL.read_text())
    d["motion"]["seal_wait"] = 1.0
    d["timeouts"]["reply"] = 0.4
    cell = tmp_path / "cell.yaml"
    cell.write_text(yaml.safe_dump(d))
    vc = VirtualController(
        heap_size=6, seed=3, object_set="convex", faults=(Fault("slow", 10),), slow_s=0.9
    ).start()
    backend = YumiBackend(robot=vc.robot_address, camera=vc.camera_address, cell=cell)
    try:
        backend.reset(RobotHeap(6))
        backend.start(SuctionGrasp(1, _top(vc, 1), (0.0, 0.0, -1.0), 0.9))
        result = _wait(backend)
        sent = backend.client.links["left"].sent[3:]
    finally:
        backend.close()
        vc.shutdown()
    assert sent[3] == "10 1.00 #" and result.outcome == "nothing"


# ---- the cameras -----------------------------------------------------------------------


def _replay(folder: Path, info: dict | None = None, w: int = 32, h: int = 24) -> None:
    folder.mkdir(exist_ok=True)
    info = info or {"fx": 400.0, "fy": 400.0, "cx": 16.0, "cy": 12.0, "width": w, "height": h}
    (folder / "intrinsics.json").write_text(json.dumps(info))
    cv2.imwrite(str(folder / "color_0000.png"), np.zeros((h, w, 3), np.uint8))


def test_replay_depth_as_float_metres_and_what_a_folder_lacks(tmp_path):
    _replay(tmp_path / "a")
    depth = np.full((24, 32), 0.6, np.float32)
    depth[0, 0], depth[1, 1] = np.nan, np.inf  # unseen pixels
    np.save(tmp_path / "a" / "depth_0000.npy", depth)
    cv2.imwrite(str(tmp_path / "a" / "depth_0000.png"), np.full((24, 32), 100, np.uint16))
    frame = ReplaySensor(tmp_path / "a").read()  # the .npy first: metres as they are
    assert frame.depth[5, 5] == pytest.approx(0.6) and frame.depth[0, 0] == frame.depth[1, 1] == 0
    assert np.array_equal(frame.K, [[400, 0, 16], [0, 400, 12], [0, 0, 1]])
    _replay(tmp_path / "b")
    with pytest.raises(CameraError, match="no depth_0000.png or .npy beside color_0000.png"):
        ReplaySensor(tmp_path / "b").read()
    cv2.imwrite(str(tmp_path / "b" / "depth_0000.png"), np.zeros((24, 32), np.uint8))
    with pytest.raises(CameraError, match="depth_0000.png is not a 16-bit depth image"):
        ReplaySensor(tmp_path / "b").read()
    _replay(tmp_path / "c", w=30)  # intrinsics say 30 wide; the frames are 32
    (tmp_path / "c" / "color_0000.png").unlink()
    cv2.imwrite(str(tmp_path / "c" / "color_0000.png"), np.zeros((24, 32, 3), np.uint8))
    np.save(tmp_path / "c" / "depth_0000.npy", np.zeros((24, 32), np.float32))
    with pytest.raises(CameraError, match="frame 0000 is not 30x24 as intrinsics.json says"):
        ReplaySensor(tmp_path / "c").read()
    (tmp_path / "d").mkdir()
    with pytest.raises(CameraError, match="cannot read intrinsics.json"):
        ReplaySensor(tmp_path / "d")
    (tmp_path / "d" / "intrinsics.json").write_text('{"fx": 1}')
    with pytest.raises(CameraError, match="intrinsics.json is malformed"):
        ReplaySensor(tmp_path / "d")
    (tmp_path / "d" / "intrinsics.json").write_text(
        (tmp_path / "a" / "intrinsics.json").read_text()
    )
    with pytest.raises(CameraError, match="no color_\\*.png frames"):
        ReplaySensor(tmp_path / "d")


def test_camera_specs():
    for bad, words in [
        ("virtual:5002", "expected virtual:HOST:PORT"),
        ("virtual:h:x", "expected virtual:HOST:PORT"),
        ("webcam", "expected replay:DIR, realsense or virtual:HOST:PORT"),
    ]:
        with pytest.raises(CameraError, match=words):
            open_sensor(bad)


def test_the_realsense_hint_is_the_documented_install():
    try:
        import pyrealsense2  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("pyrealsense2 is installed: the hint is not shown")
    with pytest.raises(CameraError) as e:
        open_sensor("realsense")
    hint = "pip install -e '.[realsense]'"
    assert str(e.value) == f"camera fault: realsense: pyrealsense2 is not installed ({hint})"
    assert hint in (ROOT / "docs" / "yumi.md").read_text()
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert any(r.startswith("pyrealsense2") for r in extras["optional-dependencies"]["realsense"])


@pytest.mark.parametrize(
    "sent, words",
    [
        (
            json.dumps(
                {
                    "width": 2,
                    "height": 2,
                    "K": np.eye(3).tolist(),
                    "rgb_bytes": 5,
                    "depth_bytes": 16,
                }
            ).encode()
            + b"\n",
            "sent a bad frame \\(frame sizes disagree with the header\\)",
        ),
        (b"{" + b" " * 5000, "sent a bad frame \\(header too long\\)"),
    ],
)
def test_a_virtual_camera_frame_that_breaks_the_protocol(sent, words):
    server = socket.create_server(("127.0.0.1", 0))

    def serve():
        conn, _ = server.accept()
        with conn, contextlib.suppress(OSError):  # the camera hangs up part-way
            conn.recv(64)
            conn.sendall(sent)
            conn.recv(64)

    threading.Thread(target=serve, daemon=True).start()
    cam = VirtualCameraSensor("127.0.0.1", server.getsockname()[1])
    try:
        with pytest.raises(CameraError, match=words):
            cam.read()
        assert cam.sock is None  # dropped: the next read connects afresh
    finally:
        cam.close()
        server.close()


# ---- the cell file -----------------------------------------------------------------------


def _cell_with(tmp_path: Path, change) -> Path:
    d = yaml.safe_load(VIRTUAL_CELL.read_text())
    change(d)
    f = tmp_path / "cell.yaml"
    f.write_text(yaml.safe_dump(d))
    return f


def _set(path: str, value):
    def change(d):
        *head, last = path.split(".")
        for k in head:
            d = d[k]
        if value is None:
            del d[last]
        else:
            d[last] = value

    return change


@pytest.mark.parametrize(
    "path, value, words",
    [
        ("calibration.T_robot_camera", [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "must be 4x4"),
        ("calibration.T_robot_camera", "x", "must be a 4x4 matrix of numbers"),
        (
            "calibration.T_robot_bin",
            [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]],
            "its last row must be 0 0 0 1",
        ),
        ("arms.left.tool", "hook", "arm left: tool must be one of suction, parallel_jaw"),
        ("arms.left.home", [0.2, 0.3], "arms.left.home must be three numbers"),
        ("push_arm", "middle", "push_arm 'middle' is not an arm"),
        ("push_arm", "left", "the push arm must hold the parallel-jaw gripper"),
        ("bin.wall_thickness", None, "missing key 'wall_thickness'"),
        ("speeds.max_orientation", None, "missing key 'speeds.max_orientation'"),
        ("motion.seal_wait", None, "missing key 'motion.seal_wait'"),
        ("timeouts.camera", None, "missing key 'timeouts.camera'"),
        ("timeouts.motion_margin", None, "missing key 'timeouts.motion_margin'"),
    ],
)
def test_each_cell_file_check(tmp_path, path, value, words):
    with pytest.raises(ConfigError) as e:
        load_cell(_cell_with(tmp_path, _set(path, value)))
    assert words in str(e.value) and "\n" not in str(e.value)


def test_without_floor_stop_a_grasp_below_the_least_height_is_refused(tmp_path):
    low = ParallelJawGrasp(0, (0.0, 0.0, 0.003), (1, 0, 0), (0.0, 0.0, -1.0), 0.03)
    plan = plan_action(low, load_cell())
    assert plan.note.startswith("raised 9.0 mm")  # the virtual cell allows 10 mm
    strict = load_cell(_cell_with(tmp_path, _set("safety.floor_stop", None)))
    with pytest.raises(HeightError):
        check_plan(plan_action(low, strict), strict)


def test_a_cell_without_the_tool_an_action_needs(tmp_path):
    def jaws_only(d):
        d["arms"]["left"]["tool"] = "parallel_jaw"

    cell = load_cell(_cell_with(tmp_path, jaws_only))
    with pytest.raises(ConfigError, match="no arm holds the suction tool"):
        plan_action(SuctionGrasp(0, (0.0, 0.0, 0.05), (0.0, 0.0, -1.0)), cell)


# ---- the plans' safety -------------------------------------------------------------------


def test_only_a_near_vertical_grasp_is_raised_to_the_floor():
    cell = load_cell()
    s = np.sin(np.radians(50))  # a 50 deg tilt (within the 60 deg limit): not raised
    tilted = ParallelJawGrasp(
        0, (0.0, 0.0, 0.004), (0, 1, 0), (s, 0.0, -np.cos(np.radians(50))), 0.03
    )
    plan = plan_action(tilted, cell)
    assert plan.note == ""
    with pytest.raises(HeightError):
        check_plan(plan, cell)


def test_degenerate_actions_plan_proper_orientations(tmp_path):
    cell = load_cell()
    sideways = plan_action(SuctionGrasp(0, (0.0, 0.0, 0.05), (1.0, 0.0, 0.0)), cell)
    with pytest.raises(OrientationError, match="90.0 deg from straight down"):
        check_plan(sideways, cell)
    # a cell that allows it gets the tool's z along the approach
    lax = load_cell(_cell_with(tmp_path, _set("safety.max_tilt_deg", 90)))
    step = plan_action(SuctionGrasp(0, (0.0, 0.0, 0.05), (1.0, 0.0, 0.0)), lax).steps[0]
    z = _quat_matrix(step.quat)[:, 2]
    assert np.allclose(z, lax.T_robot_bin[:3, :3] @ (1.0, 0.0, 0.0), atol=1e-9)
    # a push without a direction closes the jaws along the bin's x, tool pointing down
    still = plan_action(Push(0, (0.0, 0.0, 0.015), (0.0, 0.0, 0.015)), cell)
    R = _quat_matrix(still.steps[1].quat)
    assert np.allclose(np.abs(R[:, 0]), np.abs(cell.T_robot_bin[:3, :3] @ (1.0, 0.0, 0.0)))
    assert np.allclose(R[:, 2], (0.0, 0.0, -1.0))
    check_plan(still, cell)


def test_a_dry_run_checks_the_first_move_from_home(vc, tmp_path):
    # the suction arm's home just beside the bin, 1 mm over the rim (world x 0.30, z 0.101):
    # the line from it to a low pre-grasp inside the bin passes below the rim outside the
    # wall; the dry run, which knows no pose, checks it from home as a run started at home
    cell = _cell_with(tmp_path, _set("arms.left.home", [0.30, 0.30, 0.121]))
    a = np.radians(45)
    grasp = SuctionGrasp(0, (0.05, 0.0, 0.01), (np.sin(a), 0.0, -np.cos(a)), 0.9)
    backend = YumiBackend(camera=vc.camera_address, cell=cell, dry_run=1, log=lambda s: None)
    try:
        backend.reset(RobotHeap(6))
        with pytest.raises(WorkspaceError, match="step 1 \\(pre-grasp\\).*inside its walls"):
            backend.start(grasp)
    finally:
        backend.close()
    check_plan(plan_action(grasp, load_cell(cell)), load_cell(cell))  # its poses alone pass


def test_rotation_speed_cap_zero_speed_and_the_walls_margin():
    cell = load_cell()
    push = Push(0, (0.0, 0.0, 0.015), (0.05, 0.0, 0.015))
    fast = dataclasses.replace(cell, speeds={**cell.speeds, "orientation": 200.0})
    with pytest.raises(SpeedError, match="200 deg/s, the cap is 180"):
        check_plan(plan_action(push, fast), fast)
    still = dataclasses.replace(cell, speeds={**cell.speeds, "push": 0.0})
    with pytest.raises(SpeedError, match="0 mm/s, the cap is 250 mm/s"):
        check_plan(plan_action(push, still), still)
    # 1 mm inside the wall, below the rim: within the 2 mm margin
    xmax = cell.bin.bounds[1]
    near = SuctionGrasp(0, (xmax - 0.001, 0.0, 0.05), (0.0, 0.0, -1.0))
    with pytest.raises(WorkspaceError, match="inside its walls"):
        check_plan(plan_action(near, cell), cell)
    check_plan(
        plan_action(SuctionGrasp(0, (xmax - 0.003, 0.0, 0.05), (0.0, 0.0, -1.0)), cell), cell
    )


# ---- the wire ----------------------------------------------------------------------------


def test_a_reply_payload_cannot_end_the_reply_early():
    text = protocol.encode_reply(2, protocol.REFUSED, "unreachable # (1, 2) mm")
    assert text == "2 0 unreachable (1, 2) mm #"
    assert protocol.parse_reply(text).payload == "unreachable (1, 2) mm"
    for bad in ("2 nan 0 0 1 0 0 0 100 90 #", "10 inf #"):
        with pytest.raises(protocol.ParseError, match="a value is not finite"):
            protocol.parse_request(bad)


# ---- the virtual controller refuses what the RAPID module refuses ----------------------


def test_the_virtual_controllers_other_refusals(vc):
    def ask(arm: str, text: str):
        return ArmLink(arm, "127.0.0.1", vc.ports[arm]).request(text, 2.0)

    down = (0, 1, 0, 0)
    with pytest.raises(RefusedError, match="speed 100 mm/s 200 deg/s out of range"):
        ask("left", protocol.movel((0.25, 0.30, 0.30), down, 0.1, 200))
    with pytest.raises(RefusedError, match="the orientation is not a unit quaternion"):
        ask("left", "2 250.0 300.0 300.0 0.5 0.5 0.0 0.0 100 90 #")
    with pytest.raises(RefusedError, match="the left arm has no jaws"):
        ask("left", protocol.gripper_move(0.02))
    with pytest.raises(RefusedError, match="the left arm has no jaws"):
        ask("left", protocol.grip(20))
    with pytest.raises(RefusedError, match="opening 60.0 mm outside the jaws' range"):
        ask("right", protocol.gripper_move(0.06))
    assert ask("right", protocol.gripper_move(0.05)).status == protocol.DONE


def test_fault_specs_and_a_cell_whose_camera_is_elsewhere(tmp_path, capsys):
    assert Fault.parse("lose@3") == Fault("lose", 3)
    for bad in ("die", "die@0", "melt@2", "slow@x"):
        with pytest.raises(ValueError, match="expected KIND@N"):
            Fault.parse(bad)
    assert main(["yumi-virtual", "--fault", "die@0"]) == 2
    assert "--fault: fault 'die@0': expected KIND@N" in capsys.readouterr().err

    def moved_camera(d):
        d["calibration"]["T_robot_camera"][0][3] = 0.35

    with pytest.raises(ValueError, match="does not put the camera where the simulated camera"):
        VirtualController(heap_size=3, seed=0, cell=load_cell(_cell_with(tmp_path, moved_camera)))


# ---- the command line's robot options ----------------------------------------------------


def test_a_dry_run_needs_a_camera_and_a_busy_port_is_one_line(capsys):
    tree = str(ROOT / "tests" / "trees" / "yumi_push.yaml")
    assert main(["run", tree, "--backend", "yumi", "--dry-run"]) == 2
    assert capsys.readouterr().err.strip() == (
        "bt-search: error: --dry-run still looks at the bin: give --camera SPEC"
    )
    busy = socket.create_server(("127.0.0.1", 0))
    try:
        port = busy.getsockname()[1]
        assert main(["yumi-virtual", "--port", str(port), "--heap-size", "3"]) == 2
    finally:
        busy.close()
    assert (
        capsys.readouterr()
        .err.strip()
        .splitlines()[-1]
        .startswith(f"bt-search: error: --port {port}: ")
    )
