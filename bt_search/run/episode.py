"""Run one episode: tick a loaded tree against a backend until it succeeds or fails.

One tick of the root is one look at the world (DESIGN.md, "Episode semantics"); the
root's status is the episode's. The failing leaf names the failure mode: the last leaf
ticked in the final tick that returned FAILURE and declares a ``FAILURE_MODE``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import py_trees

from bt_search.language.leaf import Leaf
from bt_search.language.loader import LoadedTree
from bt_search.run.planning import GraspPlanner
from bt_search.run.state import EpisodeState, StepRecord

Status = py_trees.common.Status

BLACKBOARD_KEYS = ("episode", "observation", "masks", "target_id", "priority", "action", "result")


class FailureVisitor(py_trees.visitors.VisitorBase):
    """Remembers, per tick, the last ticked leaf that failed with a declared failure mode."""

    def __init__(self) -> None:
        super().__init__(full=False)
        self.failed: Leaf | None = None

    def initialise(self) -> None:
        self.failed = None

    def run(self, behaviour: py_trees.behaviour.Behaviour) -> None:
        if behaviour.status == Status.FAILURE and getattr(behaviour, "FAILURE_MODE", None):
            self.failed = behaviour


@dataclass
class EpisodeResult:
    """The outcome of one episode, as ``bt-search run --json`` prints it."""

    tree: str
    seed: int
    heap_size: int
    success: bool
    failure_mode: str | None
    failure_message: str
    steps: list[StepRecord]
    timing: dict[str, float]
    target: int | None = None
    target_visible_fraction: float | None = None
    ticks: int = 0
    params: dict = field(default_factory=dict)  # the tree's params as it ran (--set applied)
    extra: dict = field(default_factory=dict)

    @property
    def n_actions(self) -> int:
        return len(self.steps)

    def action_counts(self) -> dict[str, int]:
        counts = {"suction": 0, "parallel_jaw": 0, "push": 0}
        for s in self.steps:
            counts[s.primitive] = counts.get(s.primitive, 0) + 1
        return counts

    def to_json(self) -> dict:
        return {
            "tree": self.tree,
            "seed": self.seed,
            "params": self.params,
            "heap_size": self.heap_size,
            "success": self.success,
            "failure_mode": self.failure_mode,
            "failure_message": self.failure_message,
            "n_actions": self.n_actions,
            "actions": self.action_counts(),
            "target": self.target,
            "target_visible_fraction": self.target_visible_fraction,
            "steps": [s.to_json() for s in self.steps],
            "timing": {k: round(v, 4) for k, v in self.timing.items()},
            **self.extra,
        }


def _reset_blackboard(state: EpisodeState) -> None:
    """Empty py_trees' global blackboard and put a fresh episode on it.

    Every key goes, not only the standard ones: a user leaf's own keys (its ``WRITES``, or
    anything written behind the blackboard's back) must not reach the next episode, which
    then sees the blackboard a fresh process would. The standard keys start as None.
    """
    py_trees.blackboard.Blackboard.storage.clear()
    for key in BLACKBOARD_KEYS:
        py_trees.blackboard.Blackboard.set("/" + key, None)
    py_trees.blackboard.Blackboard.set("/episode", state)


LOOP_TIMERS = ("total", "reset", "planning", "perception", "tree")
"""The timing keys the episode loop measures itself; a backend timer of the same name is
reported as ``backend_<name>``."""


def _timing(
    t_start: float,
    t_ticks: float,
    t_end: float,
    backend_s: dict[str, float],
    planning: float,
    perception: float,
) -> dict[str, float]:
    """An episode's ``timing``: the loop's own timers and every timer of the backend.

    ``backend_s`` holds the seconds each backend timer grew by during the ticks
    (``physics`` and ``rendering`` always, then the backend's others in its order, such as
    a robot's ``motion``). ``tree`` is what remains of the ticks' wall time once every
    backend timer, planning and perception are taken out: the tree's own time (so a
    backend's timers must not overlap: each second in one of them).
    """
    timing = {"total": t_end - t_start, "reset": t_ticks - t_start}
    for key, seconds in backend_s.items():
        timing[f"backend_{key}" if key in LOOP_TIMERS else key] = seconds
    outside = sum(backend_s.values()) + planning + perception
    timing["planning"] = planning
    timing["perception"] = perception
    timing["tree"] = max(0.0, t_end - t_ticks - outside)
    return timing


def _rewards(steps: list[StepRecord], success: bool) -> None:
    """R_t = v_{t+1} - v_t; after the last action v is 1 if the target is out, else 0."""
    for t, step in enumerate(steps):
        v_next = steps[t + 1].v_t if t + 1 < len(steps) else (1.0 if success else 0.0)
        step.reward = v_next - step.v_t


def run_episode(
    tree: LoadedTree,
    backend: object,
    heap: object,
    seed: int,
    planner: GraspPlanner | None = None,
    max_ticks: int | None = None,
    on_tick: object = None,
    visitors: tuple = (),
    services: dict | None = None,
) -> EpisodeResult:
    """Reset ``backend`` to ``heap`` and tick ``tree`` until the root succeeds or fails.

    ``seed`` drives every random choice of the tree (random priority lists) and of the
    backend's execution noise, so the same heap and seed reproduce the episode exactly.
    ``max_ticks`` is a safety net for trees without a step guard (default 4N + 20 ticks;
    hitting it is failure mode ``step_limit``). ``on_tick(tree, status)`` is called
    after every tick (a live view or a trace hangs off it); ``visitors`` are extra
    py_trees visitors (observers: they must only read) added to the tree's own;
    ``services`` are more keyword arguments of ``setup`` (``supervisor`` for
    ``human_select``).
    """
    planner = planner or GraspPlanner()
    t_start = time.perf_counter()
    backend.reset(heap, seed=seed)
    n = len(heap.models)
    state = EpisodeState(heap_size=n, rng=np.random.default_rng([seed, 7]))
    _reset_blackboard(state)
    bt = py_trees.trees.BehaviourTree(tree.root)
    visitor = FailureVisitor()
    bt.visitors.append(visitor)
    bt.visitors.extend(visitors)
    bt.setup(backend=backend, planner=planner, **(services or {}))
    timers0 = dict(getattr(backend, "timers", {}))
    plan0 = planner.timers["planning"]
    t_ticks = time.perf_counter()
    max_ticks = max_ticks or 4 * n + 20
    status = Status.RUNNING
    ticks = 0
    try:
        while ticks < max_ticks:
            bt.tick()
            ticks += 1
            status = bt.root.status
            if on_tick is not None:
                on_tick(bt, status)
            if status in (Status.SUCCESS, Status.FAILURE):
                break
    except BaseException:
        bt.root.stop(Status.INVALID)  # a raising leaf (or Ctrl-C) still stops the action
        raise
    t_end = time.perf_counter()
    timers = getattr(backend, "timers", {})
    backend_s = {
        key: timers.get(key, 0.0) - timers0.get(key, 0.0)
        for key in dict.fromkeys(["physics", "rendering", *timers0, *timers])
    }
    planning = planner.timers["planning"] - plan0
    perception = state.timers["perception"]
    success = status == Status.SUCCESS
    failure_mode, message = None, ""
    if not success:
        if status == Status.RUNNING:
            failure_mode, message = "step_limit", f"still running after {ticks} ticks"
        elif visitor.failed is not None:
            failure_mode = visitor.failed.FAILURE_MODE
            message = f"{visitor.failed.name}: {visitor.failed.feedback_message}"
        else:
            failure_mode, message = "no_action", "the tree failed without a named failure mode"
    _rewards(state.steps, success)
    timing = _timing(t_start, t_ticks, t_end, backend_s, planning, perception)
    bt.root.stop(Status.INVALID)
    target = getattr(heap, "target", None)
    vis = getattr(heap, "visible_fraction", None)
    return EpisodeResult(
        tree=tree.name,
        params=dict(tree.params),
        seed=seed,
        heap_size=n,
        success=success,
        failure_mode=failure_mode,
        failure_message=message,
        steps=state.steps,
        timing=timing,
        target=target,
        target_visible_fraction=(float(vis[target]) if vis and target is not None else None),
        ticks=ticks,
    )
