"""YuMi backend end to end over loopback sockets against the virtual controller: a whole
episode of an image-only tree, the command line's run and dry run, the replay camera, and
what the virtual controller refuses."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from backends.yumi import protocol
from backends.yumi.backend import RobotHeap, YumiBackend, write_target_views
from backends.yumi.camera import ReplaySensor, VirtualCameraSensor
from backends.yumi.client import ArmLink
from backends.yumi.errors import CameraError, RefusedError
from backends.yumi.virtual import VirtualController
from bt_search.cli import main
from bt_search.language.loader import load_tree
from bt_search.run.episode import run_episode
from bt_search.run.planning import GraspPlanner, resolve_planner
from primitives.types import SuctionGrasp

TREES = Path(__file__).parent / "trees"


class TopSuctionPlanner(GraspPlanner):
    """Test-only image planner (no GQ-CNN here): a straight-down suction grasp on the middle
    of a mask's top surface, quality by that surface's size. Only for the plumbing."""

    def grasp(self, obs, object_id, policy, planner="auto", exclude=()):
        if resolve_planner(planner, obs) != "image":
            return super().grasp(obs, object_id, policy, planner, exclude)
        if policy != "suction":
            return None, "test planner: suction only"
        m = self.mask(obs, object_id)
        pts = self._world_points(obs)[m.mask & (obs.depth > 0)]
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts) < 20:
            return None, "too few points"
        top = pts[pts[:, 2] >= pts[:, 2].max() - 0.004]
        c = np.median(top, axis=0)
        p = top[np.argmin(np.linalg.norm(top - c, axis=1))]
        if any(np.linalg.norm(np.asarray(e) - p) < 0.01 for e in exclude):
            return None, "excluded"
        point = (float(p[0]), float(p[1]), float(p[2]))
        return SuctionGrasp(object_id, point, (0.0, 0.0, -1.0), min(1.0, len(top) / 200)), ""


@pytest.fixture()
def vc():
    """The virtual controller over the convex set's heap of 6 (seed 3): the image-only
    tree's episode below was found on it, and the shipped networks were trained on that
    set."""
    v = VirtualController(heap_size=6, seed=3, object_set="convex").start()
    yield v
    v.shutdown()


def _yumi_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "yumi-plan"]


def test_whole_episode_of_an_image_only_tree_against_the_virtual_controller(
    vc, tmp_path, grasp_cache
):
    write_target_views(vc.target_views(), tmp_path / "target")
    backend = YumiBackend(
        robot=vc.robot_address,
        camera=vc.camera_address,
        target_images=tmp_path / "target",
    )
    tree = load_tree(TREES / "yumi_image.yaml")
    try:
        result = run_episode(
            tree, backend, RobotHeap(6), 0, planner=TopSuctionPlanner(cache_dir=grasp_cache)
        )
        obs = backend.observe()
        links = backend.client.links
        sent = [r for link in links.values() for r in link.sent]
    finally:
        backend.close()
    assert obs.ground_truth is None and len(obs.target_views) == 5
    assert result.success and result.failure_mode is None
    assert vc.truth.target_extracted  # the simulation agrees: the target is in the drop bin
    assert result.steps[-1].outcome == "lifted" and result.steps[-1].target
    sent = (
        [r for link in backend.client.links.values() for r in link.sent] if backend.client else []
    )
    assert not sent  # close() drops the client; what went over the wire is in the log:
    log = "\n".join(vc.truth.log)
    assert "left: Vacuum -> 1" in log and "suction on object" in log
    assert not _yumi_threads()


def test_run_command_drives_the_virtual_controller(vc, tmp_path, capsys):
    rc = main(
        [
            "run", str(TREES / "yumi_push.yaml"), "--backend", "yumi", "--robot",
            vc.robot_address, "--camera", vc.camera_address, "--heap-size", "6", "--json",
        ]
    )  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["failure_mode"] == "step_limit"
    assert [s["primitive"] for s in out["steps"]] == ["push", "push"]
    assert all(s["outcome"] == "moved" for s in out["steps"])
    assert sum("push: " in line for line in vc.truth.log) == 2  # pushed through the physics
    assert not _yumi_threads()


def _capture(vc, folder, n):
    """Frames of the virtual camera stored as a lab stores captures (16-bit mm depth PNGs)."""
    folder.mkdir()
    cam = VirtualCameraSensor("127.0.0.1", vc.ports["camera"])
    try:
        for i in range(n):
            f = cam.read()
            cv2.imwrite(str(folder / f"color_{i:04d}.png"), cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))
            cv2.imwrite(
                str(folder / f"depth_{i:04d}.png"), np.round(f.depth * 1000).astype(np.uint16)
            )
    finally:
        cam.close()
    K = f.K
    info = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": 320,
            "height": 240, "depth_scale": 0.001}  # fmt: skip
    (folder / "intrinsics.json").write_text(json.dumps(info))
    return f


def test_replay_camera_and_a_dry_run_of_two_timesteps_move_nothing(vc, tmp_path, capsys):
    last = _capture(vc, tmp_path / "cap", 3)
    sensor = ReplaySensor(tmp_path / "cap")
    frames = [sensor.read() for _ in range(3)]
    assert frames[2].depth.dtype == np.float32
    assert np.abs(frames[2].depth - last.depth).max() < 0.0006  # metres, from 1 mm units
    with pytest.raises(CameraError, match="all 3 frames were used"):
        sensor.read()
    n_log = len(vc.truth.log)
    rc = main(
        [
            "run", str(TREES / "yumi_push.yaml"), "--backend", "yumi", "--dry-run", "2",
            "--camera", f"replay:{tmp_path / 'cap'}", "--heap-size", "6",
        ]
    )  # fmt: skip
    cap = capsys.readouterr()
    assert rc == 0
    assert cap.err.count("dry run, plan ") == 2 and "dry run, plan 2 of 2: push on" in cap.err
    assert "  4. push                 2 " in cap.err  # the plan's requests, as they would be sent
    assert cap.out.strip().endswith("nothing was sent to the controller, nothing moved")
    assert len(vc.truth.log) == n_log  # nothing reached the controller


def test_virtual_controller_refuses_what_a_controller_would(vc):
    def link(name="left"):
        return ArmLink(name, "127.0.0.1", vc.ports[name])

    with pytest.raises(RefusedError, match="unreachable"):
        link().request(protocol.movel((0.9, 0.0, 0.3), (0, 1, 0, 0), 0.1, 90), 2.0)
    with pytest.raises(RefusedError, match="parse error: MoveL takes 9 values, got 2"):
        link().request("2 1 2 #", 2.0)
    with pytest.raises(RefusedError, match="parse error"):
        link().request("2 a b c d e f g h i #", 2.0)
    ok = link()
    ok.request(protocol.encode_request(protocol.STOP), 2.0)
    assert ok.request(protocol.encode_request(protocol.STATE), 2.0).payload == "stopped"
    reach = protocol.movel((0.25, 0.30, 0.30), (0, 1, 0, 0), 0.1, 90)
    with pytest.raises(RefusedError, match="not allowed: the controller is stopped"):
        ok.request(reach, 2.0)
    again = link()
    again.request(protocol.encode_request(protocol.START), 2.0)
    assert again.request(reach, 2.0).status == protocol.DONE
    pose = again.request(protocol.encode_request(protocol.GET_POSE), 2.0).numbers()
    assert np.allclose(pose[:3], (250.0, 300.0, 300.0))
    with pytest.raises(RefusedError, match="speed 300 mm/s"):
        link().request(protocol.movel((0.25, 0.30, 0.30), (0, 1, 0, 0), 0.3, 90), 2.0)
    with pytest.raises(RefusedError, match="no suction cup"):
        link("right").request(protocol.vacuum(True), 2.0)


def test_yumi_is_a_registered_backend_that_knows_no_truth():
    from backends import available_backends, get_backend
    from backends.base import Backend

    assert available_backends()["yumi"] == "backends.yumi:YumiBackend"
    b = get_backend("yumi")  # bench-style: constructible by name alone; connects on reset
    try:
        assert isinstance(b, Backend) and b.name == "yumi" and b.client is None
        s = b.status()
        assert (s.target_extracted, s.target_in_bin, s.objects_in_bin) == (False, None, None)
    finally:
        b.close()


def test_a_collision_stop_retracts_along_the_plan(vc):
    """Suction 1 cm inside the highest object: the suction rollout's tool check collides,
    the controller answers status 2, the arm retracts, releases and goes home."""
    w = vc.sim.world
    oid = max(w.bodies, key=lambda o: w.vertices_world(o)[:, 2].max())
    v = w.vertices_world(oid)
    top = v[np.argmax(v[:, 2])]
    backend = YumiBackend(robot=vc.robot_address, camera=vc.camera_address)
    try:
        backend.reset(RobotHeap(6))
        backend.start(SuctionGrasp(0, (top[0], top[1], top[2] - 0.01), (0.0, 0.0, -1.0), 0.9))
        result = None
        while result is None:
            result = backend.poll()
        sent = backend.client.links["left"].sent
    finally:
        backend.close()
    assert result.outcome == "collision" and result.lifted is None
    assert result.message.startswith("motion supervision: suction tool hits object")
    # vacuum on -> status 2; where it stopped; back to the pre-grasp, vacuum off, home
    i = sent.index("5 1 #")
    assert sent[i + 1] == "1 #" and sent[i + 2] == sent[3]  # 3: the plan's pre-grasp
    assert sent[i + 3 :] == ["5 0 #", sent[-1]] and sent[-1].startswith("2 220.0 380.0 360.0")
    assert oid in w.bodies and not vc.truth.dropped  # nothing was lifted


def test_a_paper_robot_tree_with_the_shipped_learned_pipeline(vc, tmp_path, grasp_cache):
    # trees/yumi/ runs the paper's trees with the robot's thresholds and `auto` perception:
    # on the robot that is the learned segmenter, the Siamese recognizer and the GQ-CNNs
    write_target_views(vc.target_views(), tmp_path / "target")
    backend = YumiBackend(
        robot=vc.robot_address, camera=vc.camera_address, target_images=tmp_path / "target"
    )
    tree = load_tree(Path(__file__).parents[1] / "trees" / "yumi" / "largest_first_push.yaml")
    try:
        result = run_episode(
            tree, backend, RobotHeap(6), 0, planner=GraspPlanner(cache_dir=grasp_cache)
        )
    finally:
        backend.close()
    assert result.n_actions >= 1 and result.timing["perception"] > 0
    assert result.failure_mode != "robot_error"
    # what the tree believed agrees with the simulated cell: a lifted target is really out
    assert result.success == vc.truth.target_extracted
    assert not _yumi_threads()
