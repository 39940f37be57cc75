"""A robot run as its user sees it (issue 19, section 4), against the virtual controller:
a dry run prints one timestep's plans (or N) and says nothing moved; a robot run's heading
shows no heap seed and its timing gives the arm's motion a timer of its own; each new
client of the virtual controller starts on the heap afresh; a push is judged ``moved`` or
``nothing`` by the depth change along it."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from test_yumi_episode import TopSuctionPlanner

from backends.yumi.backend import RobotHeap, YumiBackend, write_target_views
from backends.yumi.camera import VirtualCameraSensor
from backends.yumi.config import VIRTUAL_CELL, load_cell
from backends.yumi.errors import ConfigError
from backends.yumi.push_check import changed_area
from backends.yumi.virtual import VirtualController
from bt_search.cli import main
from bt_search.language.loader import load_tree
from bt_search.run.episode import run_episode
from primitives.types import Push

TREES = Path(__file__).parent / "trees"
PUSH_TREE = str(TREES / "yumi_push.yaml")


@pytest.fixture()
def vc():
    """The virtual controller over the convex set's heap of 6 (seed 3): the actions and
    outcomes below were found on it."""
    v = VirtualController(heap_size=6, seed=3, object_set="convex").start()
    yield v
    v.shutdown()


def _capture(vc, folder: Path, n: int) -> None:
    """``n`` frames of the virtual camera as a replay folder (16-bit mm depth PNGs)."""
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
            "height": 240}  # fmt: skip
    (folder / "intrinsics.json").write_text(json.dumps(info))


def _dry(camera: str, *extra: str) -> list[str]:
    return ["run", PUSH_TREE, "--backend", "yumi", "--camera", camera, "--heap-size", "6", *extra]


# ---- the dry run -------------------------------------------------------------------------


def test_a_dry_run_prints_one_timestep_says_nothing_moved_and_is_no_failed_episode(
    vc, tmp_path, capsys
):
    # one capture is enough: a dry run looks once, plans once and stops
    _capture(vc, tmp_path / "one", 1)
    n_log, n_requests = len(vc.truth.log), vc.requests
    assert main(["run", PUSH_TREE, "--backend", "yumi", "--dry-run",
                 "--camera", f"replay:{tmp_path / 'one'}", "--heap-size", "6"]) == 0  # fmt: skip
    cap = capsys.readouterr()
    assert cap.err.count("dry run, plan ") == 1 and "dry run, plan 1 of 1: push on" in cap.err
    assert "  4. push                 2 " in cap.err  # the requests, as they would be sent
    out = cap.out.strip().splitlines()
    assert out[-1] == (
        f"dry run of {PUSH_TREE}: 1 plan(s) printed, as asked; nothing was sent to the "
        "controller, nothing moved"
    )
    assert "FAILURE" not in cap.out and "seed" not in cap.out and "step_limit" not in cap.out
    assert (len(vc.truth.log), vc.requests) == (n_log, n_requests)  # nothing reached it


def test_a_dry_run_of_n_timesteps_and_its_json(vc, tmp_path, capsys):
    _capture(vc, tmp_path / "two", 2)
    camera = f"replay:{tmp_path / 'two'}"
    assert main(_dry(camera, "--dry-run", "2", "--json")) == 0
    cap = capsys.readouterr()
    record = json.loads(cap.out)
    assert record["dry_run"] == 2 and record["moved"] is False
    assert [p["summary"].split(" (")[0] for p in record["plans"]] == ["push on mask 1"] * 2
    # the requests of the JSON are the ones printed on stderr, step by step
    steps = [re.match(r"^ +\d+\. .{20} (.*)$", ln) for ln in cap.err.splitlines()]
    printed = [m.group(1) for m in steps if m]
    assert printed == [r for p in record["plans"] for r in p["requests"]]
    assert "success" not in record and "failure_mode" not in record
    # a tree that ends before the N-th plan says so (the push tree stops after 2 timesteps)
    _capture(vc, tmp_path / "three", 3)
    assert main(_dry(f"replay:{tmp_path / 'three'}", "--dry-run", "3")) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith(f"dry run of {PUSH_TREE}: the tree ended after 2 plan(s): FAILURE")
    assert last.endswith("nothing was sent to the controller, nothing moved")


def test_dry_run_usage_errors(capsys):
    with pytest.raises(SystemExit) as e:  # argparse's own exit
        main(_dry("virtual:127.0.0.1:1", "--dry-run", "0"))
    assert e.value.code == 2 and "--dry-run must be >= 1, got 0" in capsys.readouterr().err
    assert main(_dry("virtual:127.0.0.1:1", "--dry-run", "--out", "x")) == 2
    assert capsys.readouterr().err.strip() == (
        "bt-search: error: --out: a dry run moves nothing and writes no result; leave --out out"
    )


# ---- a robot run's heading and timing ----------------------------------------------------


def test_a_robot_runs_heading_shows_no_seed_and_its_timing_shows_the_motion(capsys):
    # moves at 0.15 of their real duration: two pushes take longer than the 4N + 20 ticks
    # of a simulated episode would last (N = 2): a robot's run is paced by its arm instead
    v = VirtualController(heap_size=6, seed=3, object_set="convex", time_scale=0.15).start()
    try:
        args = ["--robot", v.robot_address, "--camera", v.camera_address, "--seed", "5"]
        assert main(["run", PUSH_TREE, "--backend", "yumi", "--heap-size", "2", *args]) == 0
    finally:
        v.shutdown()
    out = capsys.readouterr().out.splitlines()
    assert out[0] == (
        "yumi_push on the robot's bin (2 objects): FAILURE (step_limit) in 2 actions (2 push)"
    )
    assert not any("seed" in line for line in out)
    (time_line,) = [line for line in out if line.startswith("time ")]
    assert ", motion " in time_line and "physics" not in time_line


def test_motion_has_its_own_timer_and_is_not_the_trees_time(grasp_cache):
    # moves at 1/20 of their real duration: the arm's time is what the episode waits for
    v = VirtualController(heap_size=6, seed=3, object_set="convex", time_scale=0.05).start()
    backend = YumiBackend(robot=v.robot_address, camera=v.camera_address)
    try:
        result = run_episode(load_tree(PUSH_TREE), backend, RobotHeap(6), 0)
    finally:
        backend.close()
        v.shutdown()
    t = result.timing
    assert [s.primitive for s in result.steps] == ["push", "push"]
    assert backend.timers["motion"] > 0 and t["motion"] > 0
    assert t["tree"] < t["motion"]


# ---- the virtual controller's bin from one run to the next -------------------------------


def test_each_new_client_starts_on_the_heap_afresh(vc, tmp_path, grasp_cache):
    """The issue's second run found the target gone: now both runs extract it."""
    write_target_views(vc.target_views(), tmp_path / "target")
    tree = load_tree(TREES / "yumi_image.yaml")
    results = []
    for _ in range(2):
        backend = YumiBackend(
            robot=vc.robot_address, camera=vc.camera_address, target_images=tmp_path / "target"
        )
        try:
            r = run_episode(
                tree, backend, RobotHeap(6), 0, planner=TopSuctionPlanner(cache_dir=grasp_cache)
            )
        finally:
            backend.close()
        results.append((r, vc.truth.target_extracted, list(vc.truth.dropped)))
    (first, out1, dropped1), (second, out2, dropped2) = results
    assert first.success and out1 and second.success and out2
    assert dropped1 == dropped2 == [vc.heap.target]  # the second run's drop bin is its own
    assert [s.to_json() for s in first.steps] == [s.to_json() for s in second.steps]
    assert sum("a new client: the bin is set up again" in line for line in vc.truth.log) == 1


def test_keep_bin_keeps_what_the_last_client_left(capsys):
    v = VirtualController(
        heap_size=6, seed=3, object_set="convex", keep_bin=True, log=print
    ).start()
    try:
        runs = []
        for _ in range(2):
            args = ["--robot", v.robot_address, "--camera", v.camera_address, "--json"]
            assert main(["run", PUSH_TREE, "--backend", "yumi", "--heap-size", "6", *args]) == 0
            runs.append(json.loads(capsys.readouterr().out.splitlines()[-1])["steps"])
    finally:
        v.shutdown()
    assert runs[0] != runs[1]  # the second run pushes the bin the first one left
    assert "a new client: the bin is as the last client left it (keep_bin)" in v.truth.log


def test_yumi_virtual_says_what_a_new_client_finds(tmp_path, capsys):
    import subprocess
    import sys

    bt = str(Path(sys.executable).parent / "bt-search")
    root = Path(__file__).resolve().parent.parent
    proc = subprocess.Popen(
        [bt, "yumi-virtual", "--port", "0", "--heap-size", "6", "--seed", "3",
         "--time-scale", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=root,
    )  # fmt: skip
    try:
        opts = proc.stdout.readline().split()
        for _ in range(2):
            assert main(["run", PUSH_TREE, "--backend", "yumi", *opts, "--heap-size", "6"]) == 0
    finally:
        proc.terminate()
        err = proc.communicate(timeout=20)[1]
    assert "each new client starts on the heap afresh (--keep-bin keeps" in err
    assert err.count("yumi-virtual: a new client: the bin is set up again (the heap of 6") == 1


# ---- pushes judged by the depth change ---------------------------------------------------


def _push(vc, push: Push):
    """Observe, push, and observe again with one backend: (result, camera frames read)."""
    backend = YumiBackend(robot=vc.robot_address, camera=vc.camera_address)
    try:
        backend.reset(RobotHeap(6))
        frames0 = vc.frames
        before = backend.observe()
        backend.start(push)
        result = None
        while result is None:
            result = backend.poll()
        after = backend.observe()
        read = vc.frames - frames0
    finally:
        backend.close()
    return result, read, before, after


def test_a_push_that_moves_an_object_is_moved(vc):
    # through object 3 (x -0.009..0.059, y -0.096..-0.027) towards +x, clear of 4 and 5
    result, read, before, after = _push(vc, Push(3, (-0.04, -0.075, 0.015), (0.15, -0.075, 0.015)))
    assert result.outcome == "moved", result.message
    assert "the depth changed over" in result.message
    pushes = [line for line in vc.truth.log if line.startswith("push: ")]
    assert len(pushes) == 1 and pushes[0].startswith("push: moved")  # the simulation agrees
    # the frame that judged the push is the next observation: two frames for two looks
    assert read == 2 and not np.array_equal(before.depth, after.depth)


def test_a_push_through_empty_floor_did_nothing(vc):
    # along the free strip at x = 0.15 (the nearest object ends at x = 0.075)
    result, read, _, _ = _push(vc, Push(0, (0.15, -0.09, 0.015), (0.15, 0.09, 0.015)))
    assert result.outcome == "nothing", result.message
    assert result.message.endswith("(less than 2 cm²)")
    assert "push: nothing (no object along the line)" in vc.truth.log
    assert read == 2


def _scene(box_x: float) -> np.ndarray:
    """Depth (m) from 0.75 m over a floor, with a 4 x 4 cm box 3 cm tall centred at x."""
    depth = np.full((240, 320), 0.75, dtype=np.float32)
    u0 = int(round(160 + box_x * 458.8 / 0.75))
    depth[100:124, u0 - 12 : u0 + 12] = 0.72
    return depth


CAM_K = np.array([[458.8, 0.0, 160.0], [0.0, 458.8, 120.0], [0.0, 0.0, 1.0]])
DOWN = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 0.75], [0, 0, 0, 1.0]])


def test_changed_area_counts_what_changed_along_the_push_only():
    before, after = _scene(0.0), _scene(0.02)  # the box moved 2 cm along x
    # y of the box's rows: v 100..124 -> y = -(v - 120) * 0.75 / 458.8 ~ 0 .. 0.033
    line = ((-0.1, 0.015, 0.0), (0.1, 0.015, 0.0))
    area = changed_area(before, after, CAM_K, DOWN, *line, corridor=0.05, depth_change=0.01)
    strips = 2 * 24 * round(0.02 * 458.8 / 0.75)  # leading and trailing strips, in pixels
    assert area == pytest.approx(strips * (0.75 / 458.8) ** 2, rel=0.1)
    far = ((-0.1, 0.12, 0.0), (0.1, 0.12, 0.0))  # a line 10 cm away
    assert changed_area(before, after, CAM_K, DOWN, *far, corridor=0.05, depth_change=0.01) == 0
    # less change than depth_change, and pixels the sensor missed, do not count
    assert changed_area(before, after, CAM_K, DOWN, *line, corridor=0.05, depth_change=0.04) == 0
    missed = after.copy()
    missed[100:124] = 0.0
    assert changed_area(before, missed, CAM_K, DOWN, *line, corridor=0.05, depth_change=0.01) == 0


def test_noise_alone_is_no_change(vc):
    cam = VirtualCameraSensor("127.0.0.1", vc.ports["camera"])
    try:
        a, b = cam.read(), cam.read()
    finally:
        cam.close()
    assert not np.array_equal(a.depth, b.depth)  # the sensor model's noise
    c = load_cell().push_check
    line = ((-0.15, 0.0, 0.015), (0.15, 0.0, 0.015))
    area = changed_area(a.depth, b.depth, a.K, load_cell().T_world_camera, *line,
                        c["corridor"], c["depth_change"])  # fmt: skip
    assert area < 0.05 * c["min_area"]


def test_the_cell_file_needs_its_push_check(tmp_path):
    d = yaml.safe_load(VIRTUAL_CELL.read_text())
    assert d["push_check"] == {"corridor": 0.05, "depth_change": 0.01, "min_area": 0.0002}
    del d["push_check"]["min_area"]
    f = tmp_path / "cell.yaml"
    f.write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError, match="missing key 'push_check.min_area'"):
        load_cell(f)
