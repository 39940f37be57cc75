"""Real episodes in pybullet, one per paper tree, through the public runner and CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import OUR_TREES, PAPER_TREES, ROOT, TREES

from bt_search.language.loader import load_tree
from bt_search.run.episode import run_episode
from bt_search.run.state import FAILURE_MODES


@pytest.mark.parametrize("name", PAPER_TREES + OUR_TREES)
def test_paper_tree_episode_ends_in_success_or_a_named_failure(name, backend, planner):
    tree = load_tree(TREES / f"{name}.yaml")
    assert tree.name == name
    heap = backend.generate_heap(5, seed=2)
    r = run_episode(tree, backend, heap, seed=2, planner=planner)
    assert r.success or r.failure_mode in FAILURE_MODES
    assert r.n_actions <= 2 * 5
    if r.success:
        assert r.steps[-1].target and r.steps[-1].outcome == "lifted"
        assert r.failure_mode is None
    push_tree = "push_limit" in tree.params  # the trees with pushing declare a push limit
    t_thresh, t_high = tree.params["t_thresh"], tree.params.get("t_high", tree.params["t_thresh"])
    for s in r.steps:
        assert s.primitive in ("suction", "parallel_jaw", "push")
        if s.primitive == "push":
            assert push_tree and s.quality == 1.0
        else:
            assert s.quality >= (t_thresh if s.target else (t_high if push_tree else t_thresh))
    d = r.to_json()
    assert set(d["actions"]) == {"suction", "parallel_jaw", "push"}
    assert sum(d["actions"].values()) == d["n_actions"] == len(d["steps"])
    assert set(d["timing"]) >= {"total", "physics", "rendering", "planning", "tree"}


def test_rewards_follow_the_grasp_value(backend, planner):
    tree = load_tree(TREES / "largest_first.yaml")
    r = run_episode(tree, backend, backend.generate_heap(5, seed=4), seed=4, planner=planner)
    for a, b in zip(r.steps, r.steps[1:], strict=False):
        assert a.reward == pytest.approx(b.v_t - a.v_t)
    if r.steps:
        last = r.steps[-1]
        assert last.reward == pytest.approx((1.0 if r.success else 0.0) - last.v_t)


def test_step_limit_is_a_named_failure(backend, planner):
    tree = load_tree(TREES / "random.yaml", {"steps_per_object": 1})
    heap = backend.generate_heap(3, seed=0)
    r = run_episode(tree, backend, heap, seed=0, planner=planner)
    assert r.n_actions <= 3
    assert r.success or r.failure_mode in ("step_limit", "no_action", "target_lost")


def _run_json(*args: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-m", "bt_search.cli", "run", *args, "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout)


def test_same_seed_same_json_apart_from_timing(tmp_path):
    args = (str(TREES / "preempted_random_push.yaml"), "--heap-size", "5", "--seed", "9")
    a, b = _run_json(*args), _run_json(*args)
    for d in (a, b):
        d.pop("timing")
    assert a == b
    assert a["tree"] == "preempted_random_push" and a["seed"] == 9 and a["heap_size"] == 5
    assert a["failure_mode"] in (None, *FAILURE_MODES)
    for step in a["steps"]:
        assert {"primitive", "object", "quality", "v_t", "reward", "outcome"} <= set(step)
