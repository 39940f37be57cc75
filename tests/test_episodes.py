"""Real episodes in pybullet, one per paper tree, through the public runner and CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import OUR_TREES, PAPER_TREES, ROOT, TREES

from bt_search.language.loader import load_tree
from bt_search.run.episode import run_episode

S, J = "suction", "parallel_jaw"


@pytest.fixture(scope="module")
def backend(convex_backend):
    """The convex set's bin: the expected episodes below were found on its heaps."""
    return convex_backend


# what each tree does on the convex set's generate_heap(5, seed=2) (target: object 1) with
# seed 2: the objects it grasps, in order, every grasp lifting its object. Failure modes,
# pushes and step limits are forced on hand-built heaps in test_episode_outcomes.py.
EXPECTED = {
    "random": [(S, 4), (S, 2), (J, 3), (J, 1)],
    "preempted_random": [(S, 4), (S, 2), (J, 1)],
    "preempted_random_push": [(S, 4), (S, 2), (J, 1)],
    "largest_first": [(S, 0), (S, 2), (J, 1)],
    "largest_first_push": [(S, 0), (S, 2), (J, 1)],
    "occluders_first_push": [(S, 2), (J, 1)],
    "singulate_first": [(S, 2), (J, 1)],
}


@pytest.mark.parametrize("name", PAPER_TREES + OUR_TREES)
def test_paper_tree_episode_ends_in_success_or_a_named_failure(name, backend, planner):
    tree = load_tree(TREES / f"{name}.yaml")
    assert tree.name == name
    heap = backend.generate_heap(5, seed=2)
    r = run_episode(tree, backend, heap, seed=2, planner=planner)
    assert (r.success, r.failure_mode, r.failure_message) == (True, None, "")
    assert [(s.primitive, s.object) for s in r.steps] == EXPECTED[name]
    assert [s.outcome for s in r.steps] == ["lifted"] * r.n_actions
    assert [s.target for s in r.steps] == [False] * (r.n_actions - 1) + [True]
    assert r.target == heap.target == 1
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


@pytest.mark.parametrize("name", PAPER_TREES)
def test_paper_trees_have_the_papers_params(name):
    # the paper's simulation (Sec. V, appendix): t_thresh 0.15, t_r 0.9, 2N timesteps;
    # with pushing t_high 0.30 for non-targets and a 4th push in a row failing
    params = load_tree(TREES / f"{name}.yaml").params
    paper = {"t_thresh": 0.15, "t_r": 0.9, "steps_per_object": 2}
    if name.endswith("_push"):
        paper.update(t_high=0.30, push_limit=3)
    assert params == paper


def test_rewards_follow_the_grasp_value(backend, planner):
    # on this heap the target (1) is hidden for two grasps (v = 0), then graspable (v = 1):
    # R_t = v_{t+1} - v_t is 1 for the grasp that uncovers it, 0 after the last (v = 1)
    tree = load_tree(TREES / "largest_first.yaml")
    r = run_episode(tree, backend, backend.generate_heap(5, seed=2), seed=2, planner=planner)
    assert [s.v_t for s in r.steps] == [0.0, 0.0, 1.0]
    assert [s.reward for s in r.steps] == [0.0, 1.0, 0.0]
    for a, b in zip(r.steps, r.steps[1:], strict=False):
        assert a.reward == pytest.approx(b.v_t - a.v_t)


def test_step_limit_param_allows_n_actions(backend, planner):
    # Random on a heap of 5 (seed 6) needs all 5 grasps: one timestep per object is just
    # enough (the guard lets the 5th action start, 4 < 5), the limit is never hit
    heap = backend.generate_heap(5, seed=6)
    tree = load_tree(TREES / "random.yaml", {"steps_per_object": 1})
    r = run_episode(tree, backend, heap, seed=6, planner=planner)
    assert (r.success, r.n_actions) == (True, 5)
    assert r.params["steps_per_object"] == 1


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
    # Random on this convex-set heap grasps all five objects in the order its seeded
    # shuffles give, so the episode consumes randomness at every step
    args = (str(TREES / "random.yaml"), "--heap-size", "5", "--seed", "9", "--objects", "convex")
    a, b = _run_json(*args), _run_json(*args)
    for d in (a, b):
        d.pop("timing")
        d.pop("environment", None)
    assert a == b
    assert a["tree"] == "random" and a["seed"] == 9 and a["heap_size"] == 5
    assert (a["success"], a["failure_mode"], a["failure_message"]) == (True, None, "")
    assert [s["object"] for s in a["steps"]] == [2, 0, 1, 4, 3]
    for step in a["steps"]:
        assert {"primitive", "object", "quality", "v_t", "reward", "outcome"} <= set(step)


LANG_TREES = ROOT / "tests" / "trees"


def test_a_user_leafs_own_key_does_not_reach_the_next_episode(backend, planner):
    # lang_keep_note writes its own key 'lang_note' on its first tick (RUNNING) and fails
    # on the tick that finds it: two ticks in an episode that starts with an empty
    # blackboard. A note left over from the episode before would end the next at tick 1.
    tree = load_tree(LANG_TREES / "lang_note.yaml")
    assert tree.imports == ["lang_note_leaves"]
    heap = backend.generate_heap(3, seed=1)
    for seed in (1, 2):
        r = run_episode(tree, backend, heap, seed=seed, planner=planner)
        assert (r.failure_mode, r.ticks) == ("note_found", 2), r.failure_message
        assert r.failure_message == "lang_keep_note: found 'written in this episode'"


class _RobotLikeBackend:
    """The real pybullet backend with two timers more, as a robot backend has: ``motion``
    (each finished action counts 1000 s of arm motion) and one named ``planning`` like
    the loop's own timer."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.motion = 0.0
        self.polls = 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    @property
    def timers(self) -> dict[str, float]:
        return {**self.inner.timers, "motion": self.motion, "planning": 5.0 * self.polls}

    def poll(self):
        result = self.inner.poll()
        if result is not None:
            self.polls += 1
            self.motion += 1000.0
        return result


def test_timing_reports_every_backend_timer_and_takes_them_out_of_the_tree(backend, planner):
    tree = load_tree(TREES / "largest_first.yaml")
    heap = backend.generate_heap(5, seed=2)
    plain = run_episode(tree, backend, heap, seed=2, planner=planner)
    # the pybullet backend's keys, in the order records have always had
    keys = ["total", "reset", "physics", "rendering", "planning", "perception", "tree"]
    assert list(plain.timing) == keys
    assert plain.timing["tree"] > 0.0
    robot = _RobotLikeBackend(backend)
    r = run_episode(tree, robot, heap, seed=2, planner=planner)
    assert r.n_actions == robot.polls == 3
    assert list(r.timing) == [*keys[:4], "motion", "backend_planning", *keys[4:]]
    assert r.timing["motion"] == 3000.0 and r.timing["backend_planning"] == 15.0
    assert r.timing["planning"] < 15.0  # the loop's own planning timer is its own
    # 3015 s of backend time are not the tree's: what is left of the ticks is none
    assert r.timing["tree"] == 0.0
    assert r.to_json()["timing"]["motion"] == 3000.0
