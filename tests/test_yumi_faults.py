"""YuMi faults: each ends the episode with one clear line (exit status 3) and leaves no
process or worker thread behind: the controller dying mid-motion, a garbled reply, a slow
reply, a refused connection, the camera going away, an unsafe plan refused before anything
is sent."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import yaml

from backends.yumi.config import VIRTUAL_CELL
from backends.yumi.virtual import Fault, VirtualController
from bt_search.cli import main

ROOT = Path(__file__).resolve().parent.parent
PUSH_TREE = str(ROOT / "tests" / "trees" / "yumi_push.yaml")
BT_SEARCH = str(Path(sys.executable).parent / "bt-search")
# requests 1-6 connect (Ping, State, GetPose on each arm); the first push plan is then
# 7 GripperMove, 8 MoveL above the start, 9 MoveL descend, 10 MoveL push, ...


def _children(*parents: int) -> list[int]:
    """Pids of the live children of ``parents``."""
    kids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            fields = stat.rsplit(")", 1)[1].split()
            if int(fields[1]) in parents and fields[0] != "Z":
                kids.append(int(d.name))
    return kids


def _run(vc: VirtualController | None, capsys, *extra: str, robot=None, camera=None) -> tuple:
    rc = main(
        [
            "run", PUSH_TREE, "--backend", "yumi", "--heap-size", "6",
            "--robot", robot or vc.robot_address, "--camera", camera or vc.camera_address, *extra,
        ]
    )  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert not [t for t in threading.enumerate() if t.name == "yumi-plan"]
    return rc, err


def _fault_vc(*faults: Fault, slow_s: float = 30.0) -> VirtualController:
    return VirtualController(heap_size=6, seed=3, faults=faults, slow_s=slow_s).start()


def test_controller_dying_mid_motion_ends_the_run_with_one_line_and_no_process_left():
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    vc = subprocess.Popen(
        [BT_SEARCH, "yumi-virtual", "--port", "0", "--heap-size", "6", "--seed", "3",
         "--time-scale", "0", "--fault", "die@9"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT,
    )  # fmt: skip
    run = None
    try:
        args = vc.stdout.readline().split()
        assert args[0] == "--robot", vc.stderr.read()
        run = subprocess.Popen(
            [BT_SEARCH, "run", PUSH_TREE, "--backend", "yumi", "--heap-size", "6", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT,
        )  # fmt: skip
        _, run_err = run.communicate(timeout=60)
        vc_rc = vc.wait(timeout=10)
    finally:
        for proc in (vc, run):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    lines = run_err.strip().splitlines()
    assert run.returncode == 3, run_err
    assert len(lines) == 1 and lines[0].startswith(
        "bt-search: robot: controller connection lost: the right arm (127.0.0.1:"
    ), run_err
    assert "during MoveL" in lines[0] and "nothing more is sent" in lines[0]
    assert vc_rc == 70 and "dying mid-motion" in vc.stderr.read()
    # both ended by themselves (the kill above is only for a failing test), none left behind
    assert not _children(vc.pid, run.pid)
    assert not {vc.pid, run.pid} & set(_children(os.getpid()))


def test_garbled_reply_and_the_result_records_how_the_episode_ended(tmp_path, capsys):
    vc = _fault_vc(Fault("garble", 14))  # the second push's 'above the start'
    try:
        rc = main(
            [
                "run", PUSH_TREE, "--backend", "yumi", "--heap-size", "6", "--json",
                "--robot", vc.robot_address, "--camera", vc.camera_address,
                "--out", str(tmp_path / "out"),
            ]
        )  # fmt: skip
    finally:
        vc.shutdown()
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert rc == 3 and len(err) == 1
    assert err[0].startswith(
        "bt-search: robot: garbled controller reply: the right arm answered MoveL"
    )
    assert vc.truth.log[-1].startswith("right: MoveL")  # nothing sent after it
    record = json.loads(cap.out)
    assert record == json.loads((tmp_path / "out" / "result.json").read_text())
    assert record["failure_mode"] == "robot_error" and record["robot_error"] == "ProtocolError"
    assert record["failure_message"] == err[0].removeprefix("bt-search: robot: ")
    assert record["n_actions"] == 1 and record["steps"][0]["outcome"] == "moved"


def test_slow_reply_times_out(tmp_path, capsys):
    d = yaml.safe_load(VIRTUAL_CELL.read_text())
    d["timeouts"] = {"connect": 1.0, "reply": 0.4, "motion_margin": 0.5, "camera": 5.0}
    cell = tmp_path / "cell.yaml"
    cell.write_text(yaml.safe_dump(d))
    vc = _fault_vc(Fault("slow", 7), slow_s=1.5)
    try:
        rc, err = _run(vc, capsys, "--robot-config", str(cell))
    finally:
        vc.shutdown()
    assert rc == 3 and len(err) == 1
    assert err[0] == (
        f"bt-search: robot: controller timeout: no reply from the right arm "
        f"(127.0.0.1:{vc.ports['right']}) to GripperMove within 0.4 s; nothing more is sent"
    )


def test_refused_connection(capsys):
    vc = _fault_vc()
    port = vc.ports["left"]
    vc.shutdown()  # nothing listens there now
    rc, err = _run(None, capsys, robot=f"127.0.0.1:{port}", camera=f"virtual:127.0.0.1:{port + 2}")
    assert rc == 3 and err == [
        f"bt-search: robot: controller unreachable: the left arm's server at 127.0.0.1:{port}: "
        "connection refused"
    ]


def test_camera_going_away(capsys):
    vc = _fault_vc(Fault("camera-gone", 1))
    try:
        rc, err = _run(vc, capsys)
    finally:
        vc.shutdown()
    assert rc == 3 and len(err) == 1
    assert err[0].startswith(
        f"bt-search: robot: camera fault: the camera at 127.0.0.1:{vc.ports['camera']} went away"
    )
    assert sum("push: " in line for line in vc.truth.log) == 1  # the first action ran


def test_unsafe_plan_is_refused_before_anything_is_sent(tmp_path, capsys):
    d = yaml.safe_load(VIRTUAL_CELL.read_text())
    d["speeds"]["push"] = 0.4  # above the 0.25 m/s cap
    cell = tmp_path / "cell.yaml"
    cell.write_text(yaml.safe_dump(d))
    vc = _fault_vc()
    try:
        rc, err = _run(vc, capsys, "--robot-config", str(cell))
    finally:
        vc.shutdown()
    assert rc == 3 and err == [
        "bt-search: robot: speed cap: step 4 (push) of the right arm's push plan: 400 mm/s, "
        "the cap is 250 mm/s"
    ]
    assert len(vc.truth.log) == 6  # the connection's Ping, State, GetPose on each arm only


@pytest.mark.parametrize("flag", ["--robot", "--dry-run"])
def test_robot_options_need_the_yumi_backend(flag, capsys):
    args = [flag, "127.0.0.1"] if flag == "--robot" else [flag]
    assert main(["run", PUSH_TREE, *args]) == 2
    assert capsys.readouterr().err.strip().endswith(f"{flag}: only with --backend yumi")


def test_bad_robot_address_and_missing_options_are_usage_errors(capsys):
    rc = main(["run", PUSH_TREE, "--backend", "yumi", "--robot", "127.0.0.1:abc", "--camera",
               "virtual:127.0.0.1:1"])  # fmt: skip
    assert rc == 2 and "the port must be a number" in capsys.readouterr().err
    assert main(["run", PUSH_TREE, "--backend", "yumi"]) == 2
    assert capsys.readouterr().err.strip() == (
        "bt-search: error: --backend yumi needs --robot HOST[:PORT] and --camera SPEC"
    )
