"""Every end of an episode, forced on heaps built by hand, with its exact failure mode and
message; the defaults that decide them (2N steps, a push limit of 3, t_r); the seed.

The heaps are a few procedural boxes lying flat at fixed places (no settling, no random
generation), and the trees in ``tests/trees/`` are small enough that each can end only
one way. Each episode takes well under a second.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT, TREES
from hand_heaps import GROUND_Z, RIM_X, A, B, C, D, hand_heap, lone_box, two_boxes

import bt_search

TEST_TREES = Path(__file__).resolve().parent / "trees"
BT_SEARCH = Path(sys.executable).with_name("bt-search")  # the venv's command


def _run(backend, planner, tree: str, heap, seed: int = 0, overrides=None, **kw):
    path = TEST_TREES / f"{tree}.yaml" if "/" not in tree else Path(tree)
    loaded = bt_search.load_tree(path, overrides)
    return bt_search.run_episode(loaded, backend, heap, seed=seed, planner=planner, **kw)


def _actions(r) -> list[tuple[str, int, str]]:
    return [(s.primitive, s.object, s.outcome) for s in r.steps]


# -- step_limit ---------------------------------------------------------------------------


def test_default_step_limit_is_2n(backend, planner):
    # push_target omits within_step_limit's args: per_object 2, so 2 x 2 objects = 4 steps
    r = _run(backend, planner, "push_target", two_boxes(backend))
    assert (r.success, r.failure_mode) == (False, "step_limit")
    assert r.failure_message == "within_step_limit: 4/4 timesteps"
    assert _actions(r) == [("push", 0, "moved")] * 4
    assert r.ticks == 5  # four timesteps, then the guard fails


def test_a_fixed_step_limit(backend, planner):
    r = _run(backend, planner, "push_streak", two_boxes(backend), overrides={"steps": 2})
    assert (r.failure_mode, r.failure_message) == ("step_limit", "within_step_limit: 2/2 timesteps")
    assert _actions(r) == [("push", 0, "moved")] * 2


def test_running_past_max_ticks_is_step_limit(backend, planner):
    heap = lone_box(backend)
    r = _run(backend, planner, "observe_forever", heap, max_ticks=3)
    assert (r.success, r.failure_mode) == (False, "step_limit")
    assert r.failure_message == "still running after 3 ticks" and r.ticks == 3
    r = _run(backend, planner, "observe_forever", heap)  # default: 4N + 20 ticks
    assert r.failure_message == "still running after 24 ticks" and r.ticks == 24
    assert r.steps == []


# -- push_streak, and a grasp resetting it ------------------------------------------------------


def test_fourth_push_in_a_row_is_push_streak(backend, planner):
    # no grasp reaches t_thresh 1.5, so every timestep pushes; push_streak_below's default
    # max is 3. In the failing tick plan_grasp fails too: the last failing leaf names it.
    r = _run(backend, planner, "push_streak", two_boxes(backend))
    assert (r.success, r.failure_mode) == (False, "push_streak")
    assert r.failure_message == "push_streak_below: 3 pushes in a row (limit)"
    assert _actions(r) == [("push", 0, "moved")] * 3
    assert [s.target for s in r.steps] == [True] * 3 and r.ticks == 4


def test_success_after_a_push_and_a_grasp_resets_the_streak(backend, planner):
    # push_then_grasp pushes the target only when no push was the last action, else
    # grasps another object, else the target: push, grasp 1, push again (the grasp reset
    # the streak), then the target (the streak guard stops a second push in a row).
    heap = hand_heap(backend, [(A, (0.08, 0.0)), (B, (-0.08, 0.0))], target=0)
    r = _run(backend, planner, "push_then_grasp", heap)
    assert (r.success, r.failure_mode, r.failure_message) == (True, None, "")
    assert [(s.primitive == "push", s.object, s.outcome) for s in r.steps] == [
        (True, 0, "moved"),
        (False, 1, "lifted"),
        (True, 0, "moved"),
        (False, 0, "lifted"),
    ]
    assert [s.target for s in r.steps] == [True, False, True, True]
    assert r.steps[-1].removed == (0,)
    assert r.action_counts()["push"] == 2 and r.n_actions == 4


# -- target_lost ------------------------------------------------------------------------------


def test_target_dropped_out_of_the_bin_is_target_lost(backend, planner):
    # the target lies on the rim (its centre outside the bin's inner volume); grasping the
    # other box lets the heap settle, the backend removes what left the bin, and the next
    # timestep's target_in_bin fails
    heap = hand_heap(backend, [(A, (-0.05, 0.0)), (B, (RIM_X, 0.0), 0.1)], target=1)
    r = _run(backend, planner, "grasp_others", heap)
    assert (r.success, r.failure_mode) == (False, "target_lost")
    assert r.failure_message == "target_in_bin: target left the bin"
    assert [(s.object, s.outcome, s.removed) for s in r.steps] == [(0, "lifted", (0, 1))]
    assert r.steps[0].message.endswith("; object(s) 1 left the bin")
    assert (r.steps[0].v_t, r.steps[0].reward) == (1.0, -1.0)  # a failure: v ends at 0


# -- no_action --------------------------------------------------------------------------------


def test_no_grasp_reaching_the_threshold_is_no_action(backend, planner):
    heap = two_boxes(backend)
    backend.reset(heap)
    obs = backend.observe()
    best = {i: planner.best_grasp(obs, i)[0].quality for i in (0, 1)}
    top = max(best, key=best.get)
    r = _run(
        backend, planner, str(TREES / "largest_first.yaml"), heap, overrides={"t_thresh": 1.01}
    )
    assert (r.success, r.failure_mode, r.steps) == (False, "no_action", [])
    assert r.failure_message == (
        f"plan_grasp: no grasp reaches its threshold on 2 objects (best {best[top]:.2f} on "
        f"object {top})"
    )
    r = _run(backend, planner, str(TREES / "largest_first.yaml"), heap)  # t_thresh 0.15
    assert r.success and _actions(r)[0][1] == 0  # largest_first: the target first


def test_t_high_binds_the_others_and_t_thresh_the_target(backend, planner):
    # Largest-First + Pushing with t_high above every quality: the target (t_thresh 0.15)
    # is still grasped at once; with t_thresh above every quality instead, the first
    # action is a grasp on the other box (t_high 0.30), not on the target
    push_tree = str(TREES / "largest_first_push.yaml")
    r = _run(backend, planner, push_tree, two_boxes(backend), overrides={"t_high": 1.01})
    assert (r.success, [(s.object, s.outcome, s.target) for s in r.steps]) == (
        True,
        [(0, "lifted", True)],
    )
    r = _run(backend, planner, push_tree, two_boxes(backend), overrides={"t_thresh": 1.01})
    assert [(s.primitive == "push", s.object) for s in r.steps][:1] == [(False, 1)]


def test_no_valid_push_is_no_action(backend, planner):
    # a lone box at the bin's centre: pushed to a free point twice, the third push has
    # nowhere to go inside the bin (push_streak: t_thresh 1.5, so no grasp qualifies)
    heap = lone_box(backend)
    r = _run(backend, planner, "push_streak", heap)
    assert (r.success, r.failure_mode) == (False, "no_action")
    assert r.failure_message.startswith("plan_push: no valid push (0: no collision-free push")
    assert len(r.steps) == 2


def test_target_recognition_uses_default_t_r(backend, planner):
    # see_target: recognize_target without a threshold (t_r 0.9), then target_visible.
    # A visible target scores 1 and is recognised; with the target out of view the others
    # score 0 and none may be taken for it; target_visible names no failure mode.
    heap = lone_box(backend)
    r = _run(backend, planner, "see_target", heap)
    assert (r.success, r.failure_mode, r.ticks) == (True, None, 1)
    hidden = hand_heap(backend, [(A, (0.0, 0.0)), (B, (0.8, 0.0), GROUND_Z)], target=1)
    r = _run(backend, planner, "see_target", hidden)
    assert (r.success, r.failure_mode) == (False, "no_action")
    assert r.failure_message == "the tree failed without a named failure mode"


# -- the seed ---------------------------------------------------------------------------------


def test_random_policy_sequence_depends_on_the_seed(backend, planner):
    # four boxes apart, the target (2) among them: the Random policy grasps objects in
    # the order the episode's seeded shuffle gives
    heap = hand_heap(
        backend,
        [(A, (-0.1, -0.07)), (B, (0.1, -0.07)), (C, (-0.1, 0.07)), (D, (0.1, 0.07))],
        target=2,
    )
    tree = str(TREES / "random.yaml")
    first = [s.object for s in _run(backend, planner, tree, heap, seed=3).steps]
    again = [s.object for s in _run(backend, planner, tree, heap, seed=3).steps]
    other = [s.object for s in _run(backend, planner, tree, heap, seed=4).steps]
    assert first == again == [0, 1, 3, 2]
    assert other == [1, 0, 3, 2]


# -- --set through `bt-search run` -----------------------------------------------------------


def test_run_command_applies_set(tmp_path):
    cmd = [str(BT_SEARCH), "run", str(TREES / "largest_first.yaml"), "--heap-size", "3"]
    out = subprocess.run(
        [*cmd, "--seed", "0", "--set", "t_thresh=1.01", "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    d = json.loads(out.stdout)
    assert (d["success"], d["failure_mode"], d["n_actions"]) == (False, "no_action", 0)
    assert d["failure_message"].startswith("plan_grasp: no grasp reaches its threshold on 3 ")
    assert d["params"] == {"t_thresh": 1.01, "t_r": 0.9, "steps_per_object": 2}


@pytest.mark.parametrize("tree", ["push_target", "push_streak", "see_target"])
def test_trees_omit_the_defaults_they_test(tree):
    # the default tests above mean something only while these trees leave the args out
    text = (TEST_TREES / f"{tree}.yaml").read_text()
    body = text.split("root:", 1)[1]
    for arg in ("per_object", "push_streak_below:", "threshold: $t_r", "recognize_target:"):
        assert arg not in body
