"""YuMi backend without a controller: the wire format, the motion plans of each action type
against golden values (units, frames, rounding, signs), the safety checks refusing unsafe
poses, and the cell file's errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from backends.pybullet.camera import Camera
from backends.yumi import protocol
from backends.yumi.config import VIRTUAL_CELL, load_cell
from backends.yumi.errors import (
    ConfigError,
    GripperError,
    HeightError,
    OrientationError,
    ReachError,
    SpeedError,
    UnsafeMotionError,
    WorkspaceError,
)
from backends.yumi.plans import _quat_matrix, check_plan, plan_action
from primitives.types import ParallelJawGrasp, Push, SuctionGrasp


@pytest.fixture(scope="module")
def cell():
    return load_cell()


def requests(action, cell):
    plan = plan_action(action, cell)
    check_plan(plan, cell, start=np.asarray(cell.arms[plan.arm].home))
    return plan, [(s.label, s.request()) for s in plan.steps]


def test_wire_format_units_rounding_and_signs():
    # metres -> mm with one decimal, no "-0.0"; RAPID quaternion order (w, x, y, z),
    # normalised, six decimals, q1 >= 0; speeds in whole mm/s and deg/s
    text = protocol.movel((0.1, -0.00004, 0.25), (-2.0, 0.0, 0.0, 0.0), 0.2, 90)
    assert text == "2 100.0 0.0 250.0 1.000000 0.000000 0.000000 0.000000 200 90 #"
    assert protocol.movel((0.12346, 0.0, 0.0), (0.0, 0.0, 0.0, -1.0), 0.05, 30.4).startswith(
        "2 123.5 0.0 0.0 0.000000 0.000000 0.000000 1.000000 50 30 #"
    )
    assert protocol.gripper_move(0.0315) == "3 31.5 #"
    # every request fits a RAPID string (80 characters), the longest MoveL included
    longest = protocol.movel((-1.2345,) * 3, (0.1, -0.7, -0.5, -0.5), 1.5, 540)
    assert len(longest) == 75
    assert protocol.vacuum(True) == "5 1 #" and protocol.vacuum(False) == "5 0 #"
    req = protocol.parse_request(text)
    assert req.code == protocol.MOVEL and req.args[:3] == (100.0, 0.0, 250.0)
    reply = protocol.parse_reply("6 1 1 11.3 #")
    assert (reply.code, reply.status, reply.numbers()) == (6, 1, (1.0, 11.3))
    for bad in ("2 1 2 #", "2 100 0 250 1 0 0 0 200 90", "x 1 #", "42 #", "2 a b c d e f g h i #"):
        with pytest.raises(protocol.ParseError):
            protocol.parse_request(bad)
    for bad in ("\x00?? garbled \xff #", "6 #", "6 7 #", "6 1 1 11.3"):
        with pytest.raises(protocol.ParseError):
            protocol.parse_reply(bad)


def test_parallel_jaw_plan_golden(cell):
    g = ParallelJawGrasp(3, (0.05, -0.02, 0.03), (1.0, 0.0, 0.0), width=0.04, quality=0.8)
    plan, reqs = requests(g, cell)
    assert plan.arm == "right" and plan.tool == "parallel_jaw"
    # world (bin frame) -> robot: the bin is turned 90 deg, its floor centre at (300, 0, 20) mm;
    # the jaws' axis (world x) is robot y, the tool's z points down
    q = "0.000000 0.707107 0.707107 0.000000"
    assert reqs == [
        ("open", "3 40.0 #"),
        ("pre-grasp", f"2 320.0 50.0 150.0 {q} 200 90 #"),
        ("approach", f"2 320.0 50.0 50.0 {q} 50 90 #"),
        ("close", "4 20.0 #"),
        ("lift", f"2 320.0 50.0 270.0 {q} 100 90 #"),  # 15 cm above the rim
        ("lifted?", "6 #"),
        ("over the drop bin", f"2 300.0 -340.0 200.0 {q} 200 90 #"),
        ("still held?", "6 #"),
        ("release", "3 50.0 #"),
        ("home", f"2 220.0 -380.0 360.0 {q} 200 90 #"),
    ]
    R = _quat_matrix(plan.steps[1].quat)
    assert np.allclose(R[:, 0], (0, 1, 0)) and np.allclose(R[:, 2], (0, 0, -1))


def test_suction_plan_golden(cell):
    s = SuctionGrasp(2, (0.1, 0.05, 0.04), (0.0, 0.0, -1.0), quality=0.7)
    plan, reqs = requests(s, cell)
    assert plan.arm == "left" and plan.tool == "suction"
    q = "0.000000 0.707107 0.707107 0.000000"
    assert [r for _, r in reqs] == [
        f"2 250.0 100.0 160.0 {q} 200 90 #",
        f"2 250.0 100.0 60.0 {q} 50 90 #",  # the cup's lip on the contact point
        "5 1 #",
        "10 0.20 #",
        f"2 250.0 100.0 270.0 {q} 100 90 #",
        "6 #",
        f"2 300.0 340.0 200.0 {q} 200 90 #",
        "6 #",
        "5 0 #",
        f"2 220.0 380.0 360.0 {q} 200 90 #",
    ]
    # a tilted approach: the pre-grasp lies back along it, the tool's z is the approach
    tilt = np.array([np.sin(0.3), 0.0, -np.cos(0.3)])
    plan = plan_action(SuctionGrasp(2, (0.0, 0.0, 0.05), tuple(tilt)), cell)
    pre, at = (np.asarray(m.position) for m in plan.steps[:2])
    z_robot = _quat_matrix(plan.steps[0].quat)[:, 2]
    assert np.allclose((at - pre) / np.linalg.norm(at - pre), z_robot, atol=1e-6)
    assert np.allclose(z_robot, cell.T_robot_bin[:3, :3] @ tilt, atol=1e-6)


def test_push_plan_golden(cell):
    a = Push(1, (-0.1, 0.0, 0.015), (0.05, 0.02, 0.015), quality=1.0)
    plan, reqs = requests(a, cell)
    assert plan.arm == "right"
    # the push line is the fingertips' (1.5 cm over the floor): the TCP is 1 cm above them
    q = "0.000000 0.752384 -0.658725 0.000000"
    assert [r for _, r in reqs] == [
        "3 0.0 #",
        f"2 300.0 -100.0 125.0 {q} 200 90 #",
        f"2 300.0 -100.0 45.0 {q} 50 90 #",
        f"2 280.0 50.0 45.0 {q} 100 90 #",
        f"2 280.0 50.0 125.0 {q} 100 90 #",
        f"2 220.0 -380.0 360.0 {q} 200 90 #",
    ]
    R = _quat_matrix(plan.steps[1].quat)
    d = np.array([-0.02, 0.15, 0.0]) / np.linalg.norm([-0.02, 0.15])  # robot frame
    assert abs(abs(R[:, 0] @ d) - 1) < 1e-6 and np.allclose(R[:, 2], (0, 0, -1))


def test_virtual_cell_calibration_is_the_simulated_camera(cell):
    cam = Camera.overhead(cell.bin, *cell.camera_size)
    assert np.allclose(cell.T_world_camera, cam.T_world_camera)
    assert cell.bin.center == (0.0, 0.0, 0.0)


def _refused(action, cell, kind, words, start=None):
    plan = plan_action(action, cell)
    with pytest.raises(kind) as e:
        check_plan(plan, cell, start=start)
    assert isinstance(e.value, UnsafeMotionError)
    text = str(e.value)
    assert "\n" not in text and words in text, text
    return text


def test_safety_checks_refuse_unsafe_poses(cell):
    down = (0.0, 0.0, -1.0)
    # fingertips 1.7 cm below the floor: more than the guarded-descent allowance
    text = _refused(ParallelJawGrasp(0, (0.0, 0.0, -0.005), (1, 0, 0), down, 0.03), cell,
                    HeightError, "below the least height")  # fmt: skip
    assert text.startswith("below the least height: step 3 (approach) of the right arm's")
    # 9 mm below: raised to the least height, as the rollouts' guarded descent stops
    plan = plan_action(ParallelJawGrasp(0, (0.0, 0.0, 0.003), (1, 0, 0), down, 0.03), cell)
    check_plan(plan, cell)
    assert plan.note.startswith("raised 9.0 mm")
    # below the rim outside the walls
    _refused(SuctionGrasp(0, (0.25, 0.0, 0.05), down), cell, WorkspaceError, "inside its walls")
    # tilted 70 deg
    tilted = (np.sin(np.radians(70)), 0.0, -np.cos(np.radians(70)))
    _refused(SuctionGrasp(0, (0.0, 0.0, 0.05), tilted), cell, OrientationError, "70.0 deg")
    _refused(ParallelJawGrasp(0, (0.0, 0.0, 0.03), (1, 0, 0), down, 0.08), cell,
             GripperError, "opening 80.0 mm")  # fmt: skip
    small = dataclasses.replace(cell, workspace_max=(0.60, 0.50, 0.30))
    _refused(SuctionGrasp(0, (0.0, 0.0, 0.05), down), small, WorkspaceError, "workspace box")
    short = dataclasses.replace(
        cell, arms={**cell.arms, "left": dataclasses.replace(cell.arms["left"], reach=0.35)}
    )
    _refused(SuctionGrasp(0, (0.0, 0.0, 0.05), down), short, ReachError, "reach 350 mm")
    fast = dataclasses.replace(cell, speeds={**cell.speeds, "travel": 0.5})
    _refused(Push(0, (0.0, 0.0, 0.015), (0.05, 0.0, 0.015)), fast, SpeedError, "cap is 250")
    # the line from where the arm is: from the far side of the bin wall, below the rim
    start = np.array([0.30, -0.30, 0.05])
    _refused(Push(0, (0.0, 0.0, 0.015), (0.05, 0.0, 0.015)), cell, WorkspaceError,
             "step 2 (above the start)", start=start)  # fmt: skip


def test_cell_file_errors_are_one_line(tmp_path):
    d = yaml.safe_load(VIRTUAL_CELL.read_text())
    broken = dict(d)
    del broken["safety"]
    f = tmp_path / "cell.yaml"
    f.write_text(yaml.safe_dump(broken))
    with pytest.raises(ConfigError, match="missing key 'safety'"):
        load_cell(f)
    bad = dict(d, calibration={**d["calibration"], "T_robot_bin": np.diag([1, 1, -1, 1]).tolist()})
    f.write_text(yaml.safe_dump(bad))
    with pytest.raises(ConfigError, match="not a proper rotation"):
        load_cell(f)
    with pytest.raises(ConfigError, match="cannot read"):
        load_cell(tmp_path / "none.yaml")


@pytest.mark.parametrize(
    "name", ["random", "largest_first", "preempted_random", "largest_first_push",
             "preempted_random_push"],
)  # fmt: skip
def test_robot_trees_carry_the_papers_physical_thresholds(name):
    from bt_search.language.loader import load_tree

    root = Path(__file__).resolve().parent.parent / "trees"
    robot, sim = load_tree(root / "yumi" / f"{name}.yaml"), load_tree(root / f"{name}.yaml")
    grasps = [b for b in robot.root.iterate() if getattr(b, "leaf_name", None) == "plan_grasp"]
    assert grasps
    for leaf in grasps:
        target = leaf.args["target_threshold"]
        target = leaf.args["threshold"] if target is None else target
        assert target == 0.10
        assert leaf.args["threshold"] == (0.50 if name.endswith("_push") else 0.10)
    # the same policy as the simulation's tree: only the thresholds differ
    names = [getattr(b, "leaf_name", type(b).__name__) for b in robot.root.iterate()]
    assert names == [getattr(b, "leaf_name", type(b).__name__) for b in sim.root.iterate()]
