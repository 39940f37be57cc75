"""Each standard leaf's statuses, on a real simulated bin where the leaf looks at one."""

from __future__ import annotations

import numpy as np
import py_trees
import pytest
from conftest import tick

from backends.base import BackendStatus
from bt_search.language.registry import get_leaf
from primitives.types import Push

S = py_trees.common.Status
BB = py_trees.blackboard.Blackboard


@pytest.fixture(scope="module")
def backend(convex_backend):
    """The convex set's bin: the objects and statuses expected below were found on its
    heaps (generate_heap with the seeds given)."""
    return convex_backend


def make(name: str, backend=None, planner=None, **args):
    leaf = get_leaf(name)(**args)
    leaf.setup(backend=backend, planner=planner)
    return leaf


class FixedStatus:
    """A world that only answers status(): enough for the termination conditions."""

    def __init__(self, extracted: bool, in_bin: bool | None) -> None:
        self._s = BackendStatus(extracted, in_bin, 3)

    def status(self) -> BackendStatus:
        return self._s


def test_every_standard_leaf_is_registered():
    from bt_search.language.registry import registry

    names = set(registry())
    assert {
        "observe",
        "segment",
        "recognize_target",
        "rank_objects",
        "plan_grasp",
        "plan_push",
        "execute",
        "target_extracted",
        "target_visible",
        "target_uncovered",
        "target_in_bin",
        "within_step_limit",
        "push_streak_below",
    } <= names


def test_within_step_limit(episode_state):
    leaf = make("within_step_limit", per_object=2)
    assert tick(leaf) == S.SUCCESS
    episode_state.steps.extend([object()] * 9)  # 9 < 2 * 5
    assert tick(leaf) == S.SUCCESS
    episode_state.steps.append(object())  # 10 = 2N
    assert tick(leaf) == S.FAILURE
    assert leaf.feedback_message == "10/10 timesteps"
    fixed = make("within_step_limit", max=20)
    assert tick(fixed) == S.SUCCESS and fixed.feedback_message == "10/20 timesteps"
    default = make("within_step_limit")  # the paper's 2N
    assert tick(default) == S.FAILURE and default.feedback_message == "10/10 timesteps"
    episode_state.steps.pop()
    assert tick(default) == S.SUCCESS and default.feedback_message == "9/10 timesteps"


def test_push_streak_below(episode_state):
    leaf = make("push_streak_below", max=3)
    default = make("push_streak_below")  # the paper's 3
    for streak, want in [(0, S.SUCCESS), (2, S.SUCCESS), (3, S.FAILURE)]:
        episode_state.push_streak = streak
        assert tick(leaf) == want
        assert tick(default) == want
    assert default.feedback_message == "3 pushes in a row (limit)"
    episode_state.push_streak = 2
    assert tick(default) == S.SUCCESS and default.feedback_message == "2 pushes in a row"
    episode_state.push_streak = 1
    assert tick(default) == S.SUCCESS and default.feedback_message == "1 push in a row"


@pytest.mark.parametrize(
    ("extracted", "in_bin", "want_extracted", "want_in_bin"),
    [
        (False, True, S.FAILURE, S.SUCCESS),
        (True, False, S.SUCCESS, S.SUCCESS),
        (False, False, S.FAILURE, S.FAILURE),
        (False, None, S.FAILURE, S.SUCCESS),
    ],
)
def test_target_conditions(episode_state, extracted, in_bin, want_extracted, want_in_bin):
    world = FixedStatus(extracted, in_bin)
    assert tick(make("target_extracted", world)) == want_extracted
    leaf = make("target_in_bin", world)
    assert tick(leaf) == want_in_bin
    lost = want_in_bin == S.FAILURE
    assert leaf.feedback_message == ("target left the bin" if lost else "target in the bin")


def test_perception_and_ranking_on_a_real_heap(backend, planner, episode_state):
    heap = backend.generate_heap(6, seed=3)
    backend.reset(heap)
    assert tick(make("observe", backend)) == S.SUCCESS
    obs = BB.get("/observation")
    assert obs.depth.shape == obs.rgb.shape[:2]
    assert tick(make("segment", backend, method="auto")) == S.SUCCESS
    masks = BB.get("/masks")
    assert masks and all(m.area >= 30 for m in masks)
    assert tick(make("recognize_target", backend, threshold=0.9)) == S.SUCCESS
    target = BB.get("/target_id")
    visible = {m.id for m in masks}
    assert target == (heap.target if heap.target in visible else None)
    assert tick(make("target_visible")) == (S.SUCCESS if target is not None else S.FAILURE)

    assert tick(make("rank_objects", order="largest_first", target_first=False)) == S.SUCCESS
    areas = {m.id: m.area for m in masks}
    ranked = BB.get("/priority")
    assert [areas[i] for i in ranked] == sorted(areas.values(), reverse=True)
    assert tick(make("rank_objects", order="random", target_first=True)) == S.SUCCESS
    ranked = BB.get("/priority")
    assert sorted(ranked) == sorted(visible)
    if target is not None:
        assert ranked[0] == target
    BB.set("/masks", ())
    assert tick(make("rank_objects")) == S.FAILURE


def test_plan_grasp_thresholds_and_execute(backend, planner, episode_state):
    heap = backend.generate_heap(5, seed=11)
    backend.reset(heap)
    for name, args in [
        ("observe", {}),
        ("segment", {}),
        ("recognize_target", {}),
        ("rank_objects", {}),
    ]:
        assert tick(make(name, backend, planner, **args)) == S.SUCCESS
    # an impossible threshold: nothing qualifies -> FAILURE naming the best quality seen
    strict = make("plan_grasp", backend, planner, threshold=1.01)
    assert tick(strict) == S.FAILURE
    msg = "no grasp reaches its threshold on 5 objects (best 1.00 on object 4)"
    assert strict.feedback_message == msg
    only_target = make("plan_grasp", backend, planner, threshold=1.01, objects="target")
    assert tick(only_target) == S.FAILURE
    msg = "no grasp reaches its threshold on 1 object (best 1.00 on object 4)"
    assert only_target.feedback_message == msg
    assert BB.get("/action") is None
    loose = make("plan_grasp", backend, planner, threshold=0.15, target_threshold=0.15)
    assert tick(loose) == S.SUCCESS
    action = BB.get("/action")
    assert (action.primitive, action.object_id) == ("suction", 4)  # the target, ranked first
    assert action.quality >= 0.15 and BB.get("/priority")[0] == 4 == heap.target
    n_before = backend.status().objects_in_bin
    execute = make("execute", backend, planner)
    assert tick(execute) == S.SUCCESS
    step = episode_state.steps[-1]
    assert step.primitive == action.primitive and step.object == action.object_id
    assert BB.get("/result").outcome == "lifted"
    assert execute.feedback_message == "suction on object 4: lifted (object 4 lifted out)"
    assert backend.status().objects_in_bin == n_before - 1
    assert backend.status().target_extracted
    assert episode_state.push_streak == 0
    # execute with nothing planned fails
    assert tick(make("execute", backend, planner)) == S.FAILURE


def test_plan_push_and_streak(backend, planner, episode_state):
    heap = backend.generate_heap(6, seed=5)
    backend.reset(heap)
    for name in ["observe", "segment", "recognize_target", "rank_objects"]:
        tick(make(name, backend, planner))
    seen = make("plan_push", backend, planner, center="visible")
    assert tick(seen) == S.SUCCESS and seen.feedback_message == "push object 0"
    leaf = make("plan_push", backend, planner)
    assert tick(leaf) == S.SUCCESS and leaf.feedback_message == "push object 0"
    push = BB.get("/action")
    assert isinstance(push, Push) and push.quality == 1.0 and push.object_id == 0
    assert tick(make("execute", backend, planner)) == S.SUCCESS
    assert episode_state.push_streak == 1
    assert episode_state.steps[-1].primitive == "push"


def test_occluders_first_puts_what_lies_on_the_target_first(backend, episode_state):
    from bt_search.leaves.ranking import occluder_scores
    from primitives.types import ObjectMask

    # a synthetic view: the target (far, depth 0.75) with a box lying across its right end
    depth = np.full((60, 80), 0.76, np.float32)
    target = np.zeros((60, 80), bool)
    target[20:40, 10:50] = True
    depth[target] = 0.75
    on_top = np.zeros_like(target)
    on_top[15:45, 48:60] = True  # overlaps the target's end, nearer the camera
    depth[on_top] = 0.72
    target &= ~on_top
    beside = np.zeros_like(target)
    beside[50:58, 10:30] = True  # far from the target
    depth[beside] = 0.73
    masks = [ObjectMask.from_mask(i, m) for i, m in enumerate([target, on_top, beside])]
    scores = occluder_scores(masks, target, depth)
    assert scores.get(1, 0) > 0 and 2 not in scores and 0 not in scores


def test_object_filters_of_the_planners(backend, planner, episode_state):
    heap = backend.generate_heap(5, seed=11)
    backend.reset(heap)
    for name in ["observe", "segment", "recognize_target", "rank_objects"]:
        tick(make(name, backend, planner))
    target = BB.get("/target_id")
    assert target == 4
    others = make("plan_grasp", backend, planner, threshold=0.0, objects="others")
    assert tick(others) == S.SUCCESS and BB.get("/action").object_id == 3
    only = make("plan_grasp", backend, planner, threshold=0.0, objects="target")
    assert tick(only) == S.SUCCESS and BB.get("/action").object_id == target
    BB.set("/target_id", None)  # the target not recognised: nothing to grasp
    assert tick(only) == S.FAILURE


def test_skip_failed_passes_over_the_object_whose_grasp_just_failed(
    backend, planner, episode_state
):
    from bt_search.run.state import StepRecord

    heap = backend.generate_heap(5, seed=11)
    backend.reset(heap)
    for name in ["observe", "segment", "recognize_target", "rank_objects"]:
        tick(make(name, backend, planner))
    assert tick(make("plan_grasp", backend, planner, threshold=0.0)) == S.SUCCESS
    first = BB.get("/action").object_id
    failed = StepRecord("suction", first, 0.5, "nothing", 0.0, False)
    episode_state.steps.append(failed)
    memoryless = make("plan_grasp", backend, planner, threshold=0.0)
    assert tick(memoryless) == S.SUCCESS and BB.get("/action").object_id == first
    skipping = make("plan_grasp", backend, planner, threshold=0.0, skip_failed=True)
    assert (first, tick(skipping), BB.get("/action").object_id) == (4, S.SUCCESS, 3)
    # only a failure counts: after a lift (or a push) the object may be chosen again
    episode_state.steps[-1] = StepRecord("suction", first, 0.5, "lifted", 1.0, False)
    again = make("plan_grasp", backend, planner, threshold=0.0, skip_failed=True)
    assert tick(again) == S.SUCCESS and BB.get("/action").object_id == first


def test_avoid_failed_plans_elsewhere_on_the_object(backend, planner, episode_state):
    from bt_search.run.state import StepRecord

    heap = backend.generate_heap(5, seed=11)
    backend.reset(heap)
    for name in ["observe", "segment", "recognize_target", "rank_objects"]:
        tick(make(name, backend, planner))
    assert tick(make("plan_grasp", backend, planner, threshold=0.0)) == S.SUCCESS
    g = BB.get("/action")
    where = np.array(getattr(g, "center", None) or g.point)
    episode_state.steps.append(
        StepRecord(g.primitive, g.object_id, g.quality, "nothing", 0.0, False, action=g)
    )
    avoiding = make("plan_grasp", backend, planner, threshold=0.0, avoid_failed=True)
    assert tick(avoiding) == S.SUCCESS
    g2 = BB.get("/action")
    assert (g2.primitive, g2.object_id) == (g.primitive, g.object_id) == ("suction", 4)
    where2 = np.array(getattr(g2, "center", None) or g2.point)
    assert np.linalg.norm(where2 - where) > 0.01
    # a lift is not a failure: nothing is avoided after it
    episode_state.steps[-1] = StepRecord(
        g.primitive, g.object_id, g.quality, "lifted", 1.0, False, action=g
    )
    again = make("plan_grasp", backend, planner, threshold=0.0, avoid_failed=True)
    assert tick(again) == S.SUCCESS and BB.get("/action") == g


def test_target_uncovered_only_when_nothing_lies_on_the_target(episode_state):
    from primitives.types import ObjectMask, Observation

    depth = np.full((60, 80), 0.76, np.float32)
    target = np.zeros((60, 80), bool)
    target[20:40, 10:50] = True
    depth[target] = 0.75
    on_top = np.zeros_like(target)
    on_top[15:45, 48:60] = True  # across the target's right end, nearer the camera
    beside = np.zeros_like(target)
    beside[50:58, 10:30] = True  # elsewhere, also high
    depth[beside] = 0.70
    obs = Observation(
        rgb=np.zeros((60, 80, 3), np.uint8), depth=depth, K=np.eye(3), T_world_camera=np.eye(4)
    )
    BB.set("/observation", obs)
    BB.set("/target_id", 0)
    leaf = make("target_uncovered")
    covered = depth.copy()
    covered[on_top] = 0.72
    BB.set("/observation", Observation(obs.rgb, covered, obs.K, obs.T_world_camera))
    BB.set(
        "/masks",
        tuple(ObjectMask.from_mask(i, m) for i, m in enumerate([target & ~on_top, on_top, beside])),
    )
    assert tick(leaf) == S.FAILURE and "1" in leaf.feedback_message
    # the same object lying lower than the target (the target rests on it) does not cover it
    below = depth.copy()
    below[on_top] = 0.78
    BB.set("/observation", Observation(obs.rgb, below, obs.K, obs.T_world_camera))
    BB.set(
        "/masks", tuple(ObjectMask.from_mask(i, m) for i, m in enumerate([target, on_top, beside]))
    )
    assert tick(leaf) == S.SUCCESS
    BB.set("/target_id", None)  # not seen: nothing to say about what covers it
    assert tick(leaf) == S.FAILURE


class _SlowBackend:
    """An action that never completes by itself, and records being told to stop."""

    def __init__(self) -> None:
        self.cancelled = 0

    def start(self, action) -> None:
        self.action = action

    def poll(self):
        return None

    def cancel(self) -> None:
        self.cancelled += 1


def test_execute_stopped_mid_action_cancels_it(planner, episode_state):
    from primitives.types import SuctionGrasp

    backend = _SlowBackend()
    execute = make("execute", backend, planner)
    py_trees.blackboard.Blackboard.set("/action", SuctionGrasp(3, (0.0, 0.0, 0.02), quality=0.5))
    py_trees.blackboard.Blackboard.set("/target_id", None)
    assert tick(execute) == S.RUNNING and backend.cancelled == 0
    execute.stop(S.INVALID)  # a higher-priority branch took over, or the episode ended
    assert backend.cancelled == 1
    execute.stop(S.INVALID)  # nothing running any more: nothing to cancel
    assert backend.cancelled == 1


def test_counts_in_messages_agree_with_their_number(backend, planner, episode_state):
    backend.reset(backend.generate_heap(1, seed=0))
    look = make("observe", backend)
    assert tick(look) == S.SUCCESS and look.feedback_message == "step 0: 1 object in the bin"
    seg = make("segment", backend)
    assert tick(seg) == S.SUCCESS and seg.feedback_message == "1 visible object"
    assert tick(make("rank_objects", backend)) == S.SUCCESS
    # a grasp planner that finds no collision-free grasp: it may use no policy at all
    none = make("plan_grasp", backend, planner, policies=[])
    assert tick(none) == S.FAILURE
    assert none.feedback_message == "no collision-free grasp on 1 object"
    backend.reset(backend.generate_heap(3, seed=0))
    assert tick(look) == S.SUCCESS and look.feedback_message == "step 0: 3 objects in the bin"
    tick(seg)
    assert tick(make("rank_objects", backend)) == S.SUCCESS
    n = len(BB.get("/priority"))
    assert tick(none) == S.FAILURE
    assert none.feedback_message == f"no collision-free grasp on any of {n} objects"
