"""A whole episode with image-only perception, proven to use no ground truth: the tree
sees a backend that offers only the Backend protocol, observations without ground truth,
a status that knows only whether the target came out, and mesh planning that raises."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import bt_search.run.planning as planning
from backends.base import BackendStatus
from backends.pybullet.backend import PybulletBackend
from bt_search.cli import main
from bt_search.language.loader import load_tree
from bt_search.run.episode import run_episode
from bt_search.run.planning import GraspPlanner

TREES = Path(__file__).resolve().parents[1] / "trees"


class RobotLikeBackend:
    """A simulated bin seen as a robot sees its cell: the protocol and nothing else."""

    PROTOCOL = ("name", "timers", "reset", "observe", "start", "poll", "status", "close")

    def __init__(self) -> None:
        object.__setattr__(self, "_sim", PybulletBackend(perception="image", split="test"))
        object.__setattr__(self, "observations", 0)

    def __getattr__(self, name: str):
        if name not in self.PROTOCOL:
            raise AssertionError(f"the tree asked the backend for {name!r}: not on a robot")
        return getattr(object.__getattribute__(self, "_sim"), name)

    def observe(self):
        obs = self._sim.observe()
        assert obs.ground_truth is None
        object.__setattr__(self, "observations", self.observations + 1)
        return obs

    def status(self) -> BackendStatus:
        s = self._sim.status()  # whether the target came out is how the episode is judged
        return BackendStatus(s.target_extracted, None, None)


def _forbidden(*args, **kwargs):
    raise AssertionError("mesh grasp planning (ground-truth poses) was used")


@pytest.fixture()
def no_mesh_planning(monkeypatch):
    monkeypatch.setattr(planning, "plan_parallel_jaw", _forbidden)
    monkeypatch.setattr(planning, "plan_suction", _forbidden)


def test_an_image_only_episode_uses_no_ground_truth(no_mesh_planning, grasp_cache):
    backend = RobotLikeBackend()
    try:
        heap = backend._sim.generate_heap(8, 21)
        tree = load_tree(TREES / "largest_first_push.yaml")  # the paper's tree, unchanged
        result = run_episode(tree, backend, heap, 21, planner=GraspPlanner(cache_dir=grasp_cache))
    finally:
        backend.close()
    assert backend.observations >= 1
    assert result.n_actions >= 1
    assert result.failure_mode in (None, "no_action", "step_limit", "target_lost", "push_streak")
    assert result.timing["perception"] > 0
    # grasps were planned on masks by the networks: each step's quality is a probability
    assert all(0.0 <= s.quality <= 1.0 for s in result.steps)


def test_run_with_image_perception_from_the_command_line(capsys, tmp_path):
    # on the default (concave) set: the networks trained on the convex one still run it
    tree = str(TREES / "largest_first_push.yaml")
    args = ["--heap-size", "6", "--seed", "3", "--perception", "image", "--split", "test"]
    assert main(["run", tree, *args, "--json", "--out", str(tmp_path)]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["n_actions"] >= 1 and record["timing"]["perception"] > 0
    # the record names its models; the pictures show the tree's own segmentation
    assert record["backend_options"] == {
        "perception": "image",
        "split": "test",
        "object_set": "concave",
    }
    # the image pipeline's four, and the shipped models of issue 22 (the selector and the
    # occupancy network)
    from primitives.learned.checkpoint import digests

    assert {"segmenter", "recognizer", "gqcnn-pj", "gqcnn-suction"} <= set(record["models"])
    assert record["models"] == digests() and {"occupancy", "selector"} <= set(record["models"])
    assert all(record["models"].values())
    saved = json.loads((tmp_path / "result.json").read_text())
    assert saved["models"] == record["models"]
    assert (tmp_path / "before.png").exists() and (tmp_path / "steps" / "step_01.png").exists()
