"""Grasp selection: the first qualifying grasp on the priority list (paper, Sec. IV)."""

from __future__ import annotations

import py_trees

from bt_search.language.args import Arg
from bt_search.language.leaf import Leaf
from bt_search.leaves.words import counted, id_noun, named
from bt_search.run.planning import GRASP_POLICIES, PLANNERS, resolve_planner
from bt_search.run.state import masks_are_objects

OBJECT_FILTERS = ("all", "target", "others")


def select_objects(priority: tuple[int, ...], target: int | None, which: str) -> list[int]:
    """The priority list, or only the recognised target, or all but it."""
    if which == "target":
        return [i for i in priority if i == target]
    if which == "others":
        return [i for i in priority if i != target]
    return list(priority)


Status = py_trees.common.Status

# the grasp policies a leaf asks (plan_grasp, human_select)
POLICIES_ARG = Arg(
    "policies",
    list[str],
    list(GRASP_POLICIES),
    "grasp policies to ask, in order",
    choices=GRASP_POLICIES,
)


def failed_grasp(step) -> bool:
    """Whether an executed step was a grasp that did not lift its object."""
    return step.primitive != "push" and step.outcome != "lifted"


def action_place(action) -> tuple[float, float, float] | None:
    """The world point an action acted at: a jaw grasp's centre, a suction grasp's contact
    or where a push's tool stopped (None for an action without one)."""
    for name in ("center", "point", "end"):
        point = getattr(action, name, None)
        if point is not None:
            return point
    return None


def failed_grasp_points(
    steps, object_id: int, obs
) -> dict[str, tuple[tuple[float, float, float], ...]]:
    """Where the failed grasps among ``steps`` on ``object_id`` were (world points, by
    primitive): jaw centres and suction contacts as commanded. Where ids are a
    segmenter's (image-only perception) they name other segments in other looks, so
    every failed grasp of the episode counts: a place is a place."""
    by_id = masks_are_objects(obs)
    out: dict[str, list] = {}
    for s in steps:
        if (by_id and s.chosen != object_id) or not failed_grasp(s):
            continue
        point = action_place(s.action)
        if point is not None:
            out.setdefault(s.primitive, []).append(tuple(map(float, point)))
    return {k: tuple(v) for k, v in out.items()}


class PlanGrasp(Leaf, leaf_name="plan_grasp"):
    """Walk the priority list; on each object take the better of the grasp policies.

    The first grasp whose quality reaches t(o) is chosen: ``target_threshold`` for the
    recognised target (t_thresh), ``threshold`` for every other object (t_thresh without
    pushing, t_high with). With ``skip_failed`` an object whose grasp failed in the
    previous timestep is passed over once (the paper's policies have no memory and plan
    the same failing grasp again); with ``avoid_failed`` no grasp is planned within 1 cm of
    one that failed on the same object earlier in the episode. ``avoid_failed`` is on by
    default where the image planner plans and off with the mesh planner: the paper's
    simulated policies have no memory, and their mesh grasps rarely fail, but from an
    unchanged picture the GQ-CNNs plan a failed grasp again, and such a retry lifted 10%
    of the time against 72% for other image grasps (issue 21: 22% of the image pipeline's
    grasps were retries, up to the step limit). SUCCESS: ``action`` holds
    the grasp. FAILURE: no object on the list has a qualifying grasp (failure mode
    ``no_action``); the message says why.
    """

    ARGS = (
        POLICIES_ARG,
        Arg("threshold", float, 0.15, "t(o) for objects other than the target", minimum=0.0),
        Arg(
            "target_threshold", float, None, "t(o) for the target (default: threshold)", minimum=0.0
        ),
        Arg(
            "planner",
            str,
            "auto",
            "mesh: precomputed grasps (sim); image: GQ-CNN (robot)",
            choices=PLANNERS,
        ),
        Arg(
            "objects",
            str,
            "all",
            "which entries of the priority list to consider: all, only the target, all but it",
            choices=OBJECT_FILTERS,
        ),
        Arg(
            "skip_failed",
            bool,
            False,
            "pass over an object whose grasp failed in the previous timestep",
        ),
        Arg(
            "avoid_failed",
            bool | None,
            None,
            "do not plan a grasp again within 1 cm of one that failed on the object; "
            "default: on with the image planner, off with the mesh planner",
        ),
    )
    READS = ("episode", "observation", "priority", "target_id")
    WRITES = ("action",)
    FAILURE_MODE = "no_action"

    def update(self) -> Status:
        obs = self.bb.observation
        planner = self.services["planner"]
        target = self.bb.target_id
        t_other = self.args["threshold"]
        t_target = self.args["target_threshold"]
        t_target = t_other if t_target is None else t_target
        policies = tuple(self.args["policies"])
        best_seen: tuple[float, int] | None = None
        candidates = select_objects(self.bb.priority, target, self.args["objects"])
        skipped = self._just_failed() if self.args["skip_failed"] else None
        avoid_failed = self.args["avoid_failed"]
        if avoid_failed is None:  # see the class docstring: memory where images are planned on
            avoid_failed = resolve_planner(self.args["planner"], obs) == "image"
        for object_id in candidates:
            if object_id == skipped:
                continue
            avoid = (
                failed_grasp_points(self.bb.episode.steps, object_id, obs) if avoid_failed else None
            )
            grasp, _ = planner.best_grasp(obs, object_id, policies, self.args["planner"], avoid)
            if grasp is None:
                continue
            t = t_target if object_id == target else t_other
            if grasp.quality >= t:
                self.bb.action = grasp
                q = grasp.quality
                self.feedback_message = (
                    f"{grasp.primitive} on {named(obs, object_id)} quality {q:.2f} >= {t:.2f}"
                )
                return Status.SUCCESS
            if best_seen is None or grasp.quality > best_seen[0]:
                best_seen = (grasp.quality, object_id)
        self.bb.action = None
        n, noun = len(candidates), id_noun(obs)
        if best_seen is None:
            on = counted(n, noun) if n == 1 else f"any of {n} {noun}s"
            self.feedback_message = f"no collision-free grasp on {on}"
        else:
            self.feedback_message = (
                f"no grasp reaches its threshold on {counted(n, noun)} "
                f"(best {best_seen[0]:.2f} on {named(obs, best_seen[1])})"
            )
        if skipped in candidates:
            self.feedback_message += f" ({named(obs, skipped)} passed over: its grasp just failed)"
        return Status.FAILURE

    def _just_failed(self) -> int | None:
        """The object of the previous timestep's grasp if it did not lift anything."""
        steps = self.bb.episode.steps
        if steps and failed_grasp(steps[-1]):
            return steps[-1].chosen
        return None
