"""The learned action selector (issue 22 §2): propose, score and choose one timestep's action.

The paper's selector walks a priority list and takes the first grasp above a threshold,
else the first valid push. ``choose_action`` instead lists every action it could take now
and lets a trained model score them (gqcnn's split: what proposes, what scores, what
chooses):

- **propose** (:func:`propose`): for each visible object (the tree's ``masks``), the grasp
  of each grasp policy (suction, parallel jaw) as the planning service plans it for
  ``plan_grasp`` (the same planner, memoised per look), and a push. A push is planned
  only when it is about to be chosen (its features do not depend on the plan; an invalid
  one is dropped and the next best is taken), so a timestep costs the grasps the trees
  would plan anyway and one or two pushes. With the image planner (GQ-CNNs, about 0.02 s
  a mask and policy) only the ``plan_top`` first objects of a cheap prior are planned for
  grasps: the recognised target, then the objects lying on it, then the largest.
- **features** (:func:`candidate_features`): one row per candidate, from what the tree
  sees: the depth image, the masks, the recognition and the episode's own steps (names in
  :data:`FEATURES`). Nothing of the simulator's hidden truth (no pose, no amodal mask, no
  target id the tree did not recognise), so a ground-truth run and a robot compute them
  alike; ``tests/test_selector.py`` makes those accessors raise while they are computed.
- **score and choose**: the network of ``primitives.learned.selector`` gives each row its
  value Q (fitted Q-iteration, ``bt_search.learning.selector``); the best candidate whose
  Q reaches ``threshold`` is the action. A service ``action_chooser`` (passed to
  ``tree.setup``, as the data command does with its exploring behaviour policies) ranks
  the candidates in place of the model; a service ``action_log`` receives every
  :class:`Decision`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import py_trees

from bt_search.errors import SearchError
from bt_search.language.args import Arg
from bt_search.language.leaf import Leaf
from bt_search.leaves.grasping import action_place, failed_grasp, failed_grasp_points
from bt_search.leaves.pushing import CENTER_ARG
from bt_search.leaves.ranking import occluder_scores
from bt_search.leaves.words import counted, named
from bt_search.run.planning import GRASP_POLICIES, PLANNERS, resolve_planner
from bt_search.run.state import masks_are_objects
from primitives.geometry import deproject_depth, project_points
from primitives.types import PRIMITIVES, Action, ObjectMask, Observation

Status = py_trees.common.Status

IMAGE_PLAN_TOP = 2
"""Objects whose grasps are planned per timestep with the image planner: the first of the
cheap prior (:func:`prior_order`). A GQ-CNN plan costs about 0.02 s a mask and policy; two
objects (four plans) keep the leaf within 0.05 s of what plan_grasp spends (it plans the
target and the largest until one qualifies: about 0.07 s a timestep with images)."""

CANDIDATE_FEATURES = (
    "suction",  # one-hot primitive
    "parallel_jaw",
    "push",
    "quality",  # planned grasp quality in [0, 1]; a push's is 1 (the paper's)
    "is_target",  # the object is the recognised target
    "target_score",  # its recognition score
    "area",  # visible area, thousands of pixels
    "area_share",  # its share of the visible heap's area
    "area_rank",  # rank by area over the visible objects (0 largest), / objects
    "occluder",  # pixels of it lying on the target's visible mask (occluder_scores), / 100
    "occluder_share",  # its share of all such pixels
    "top_height",  # its top above the bin floor, decimetres (from the depth image)
    "height_rank",  # rank by top height (0 highest), / objects
    "target_distance",  # pixels from its mask to the target's, / 100 (2 if no target seen)
    "wall_distance",  # its centre's distance to the nearest bin wall, decimetres
    "failed_here",  # grasps that failed on it earlier in the episode (images: by place)
    "pushed_here",  # pushes on it earlier in the episode (images: by place)
    "acted_last",  # the previous action was on it (images: by place)
)
STATE_FEATURES = (
    "target_visible",  # a target was recognised in this look
    "target_area",  # its visible area, thousands of pixels (0 if not seen)
    "target_share",  # its share of the visible heap's area
    "v_t",  # the best grasp quality on the target among the candidates (0 if none)
    "objects_visible",  # visible objects, / 10
    "timestep",  # actions made so far, / 10
    "actions_left",  # per_object x N - actions made, / 10
    "push_streak",  # pushes in a row so far
    "last_failed",  # the previous action was a grasp that lifted nothing
)
FEATURES = CANDIDATE_FEATURES + STATE_FEATURES
"""The names of a candidate's feature row, in order (a checkpoint records the names it was
trained on; the leaf refuses one trained on others)."""
NO_TARGET_DISTANCE = 2.0
"""``target_distance`` while no target is recognised (farther than any object can be)."""


@dataclass
class Candidate:
    """One action the selector could take now: ``primitive`` on ``object_id``.

    ``action`` the planned action (None for a push not yet planned: :func:`propose`);
    ``quality`` its planned quality (a push's is 1)."""

    primitive: str
    object_id: int
    quality: float
    action: Action | None = None


@dataclass
class Decision:
    """One timestep's choice, as the service ``action_log`` receives it.

    ``step``: actions made before it; ``candidates`` and their ``features`` (K,
    len(FEATURES)) float32 rows; ``scores`` the model's Q of each (None where a chooser
    ranked them); ``chosen`` the index of the candidate taken (None: none was);
    ``invalid`` indices of pushes found invalid when planned; ``seconds`` the leaf's wall
    time for this timestep."""

    step: int
    candidates: list[Candidate]
    features: np.ndarray = field(repr=False)
    scores: np.ndarray | None = field(default=None, repr=False)
    chosen: int | None = None
    invalid: tuple[int, ...] = ()
    seconds: float = 0.0


Chooser = Callable[[Decision], list[int]]
"""A ranking of a decision's candidates, best first (those left out are not worth doing)."""


def prior_order(masks: list[ObjectMask], target_id: int | None, depth: np.ndarray) -> list[int]:
    """The cheap prior over the visible objects: the recognised target, then the objects
    lying on it (:func:`~bt_search.leaves.ranking.occluder_scores`, most first), then the
    rest largest first (ties by id)."""
    target = next((m for m in masks if m.id == target_id), None)
    on_top = occluder_scores(masks, target.mask, depth) if target is not None else {}
    others = sorted(
        (m for m in masks if m.id != target_id), key=lambda m: (-on_top.get(m.id, 0), -m.area, m.id)
    )
    return ([target.id] if target is not None else []) + [m.id for m in others]


def propose(
    obs: Observation,
    masks: list[ObjectMask],
    target_id: int | None,
    planner,
    primitives: tuple[str, ...] = PRIMITIVES,
    method: str = "auto",
    plan_top: int | None = None,
    exclude: Callable[[int], dict] | None = None,
) -> list[Candidate]:
    """The candidates of one look: for each visible object in :func:`prior_order`, the
    planned grasp of each grasp policy in ``primitives`` (where one is found; only for
    the first ``plan_top`` objects, all if None) and, if ``push`` is among them, a push
    to be planned when chosen. ``exclude(object_id)``: policy -> points of failed grasps
    not to plan again (``plan_grasp``'s ``avoid_failed``)."""
    order = prior_order(masks, target_id, obs.depth)
    policies = [p for p in GRASP_POLICIES if p in primitives]
    planned = set(order if plan_top is None else order[:plan_top])
    out: list[Candidate] = []
    for oid in order:
        if oid in planned:
            avoid = exclude(oid) if exclude is not None else {}
            for policy in policies:
                action, _ = planner.grasp(obs, oid, policy, method, avoid.get(policy, ()))
                if action is not None:
                    out.append(Candidate(policy, oid, float(action.quality), action))
        if "push" in primitives:
            out.append(Candidate("push", oid, 1.0))
    return out


MEMORY_RADIUS_PX = 8
"""With images, how far (pixels) from an earlier action's place a mask may lie and still
be the object it acted on (a grasp's place is its jaw centre or suction contact, a push's
where its tool stopped)."""


def _steps_on_masks(obs: Observation, masks: list[ObjectMask], steps: list) -> list[int | None]:
    """The mask of this look that each earlier step acted on, or None. With ground truth
    mask ids are object ids and persist across looks: a step's chosen id (if it is still
    seen). With images a mask id names a segment of one look only, so a step is placed
    instead: the mask its action's place projects into (or the nearest within
    :data:`MEMORY_RADIUS_PX`), so that failed grasps and pushes stay counted on the
    object as a robot would track it from its own commands, without ground truth."""
    if masks_are_objects(obs):
        seen = {m.id for m in masks}
        return [s.chosen if s.chosen in seen else None for s in steps]
    if not steps or not masks:
        return [None] * len(steps)
    labels = np.full(obs.depth.shape, -1, np.int32)
    for m in masks:
        labels[m.mask] = m.id
    points = []
    for s in steps:
        point = action_place(s.action)
        if s.primitive != "push" and not failed_grasp(s):
            point = None  # it lifted what it grasped: nothing of it is left to see
        points.append(point if point is not None else (np.nan, np.nan, np.nan))
    uv, z = project_points(obs.K, obs.T_world_camera, np.asarray(points, dtype=float))
    H, W = labels.shape
    r = MEMORY_RADIUS_PX
    out: list[int | None] = []
    for (u, v), zz in zip(uv, z, strict=True):
        if not (np.isfinite(u) and np.isfinite(v) and zz > 0):
            out.append(None)
            continue
        ui, vi = int(round(u)), int(round(v))
        if 0 <= ui < W and 0 <= vi < H and labels[vi, ui] >= 0:
            out.append(int(labels[vi, ui]))
            continue
        v0, v1, u0, u1 = max(vi - r, 0), min(vi + r + 1, H), max(ui - r, 0), min(ui + r + 1, W)
        win = labels[v0:v1, u0:u1]
        if v0 >= v1 or u0 >= u1 or not (win >= 0).any():
            out.append(None)
            continue
        vv, uu = np.nonzero(win >= 0)
        d2 = (vv + v0 - vi) ** 2 + (uu + u0 - ui) ** 2
        k = int(np.argmin(d2))
        out.append(int(win[vv[k], uu[k]]) if d2[k] <= r * r else None)
    return out


def candidate_features(
    obs: Observation,
    masks: list[ObjectMask],
    target_id: int | None,
    candidates: list[Candidate],
    steps: list,
    heap_size: int,
    push_streak: int,
    per_object: int = 2,
) -> np.ndarray:
    """The (K, len(FEATURES)) float32 feature rows of ``candidates`` (see :data:`FEATURES`).

    Reads only what a camera and the tree give: ``obs``'s depth image, intrinsics, camera
    pose and bin geometry, the tree's ``masks`` (with their recognition scores) and its
    recognised ``target_id``, and the episode's executed ``steps``; never
    ``obs.ground_truth``. ``per_object`` x ``heap_size`` is the tree's step limit.
    """
    by_id = {m.id: m for m in masks}
    n = max(1, len(masks))
    total_area = float(sum(m.area for m in masks)) or 1.0
    floor_z = obs.bin.floor_z
    points = deproject_depth(obs.depth, obs.K, obs.T_world_camera).reshape(-1, 3)
    xmin, xmax, ymin, ymax = obs.bin.bounds

    target = by_id.get(target_id) if target_id is not None else None
    occluders = occluder_scores(masks, target.mask, obs.depth) if target is not None else {}
    occluded_total = float(sum(occluders.values())) or 1.0
    if target is not None:
        away = (~target.mask).astype(np.uint8)
        to_target = cv2.distanceTransform(away, cv2.DIST_L2, 3).ravel()

    per_mask: dict[int, dict[str, float]] = {}
    for m in masks:
        pixels = np.flatnonzero(m.mask)  # flat indices: cheaper than a boolean (H,W,3) index
        p = points[pixels]
        p = p[np.isfinite(p).all(axis=1)]
        if len(p):
            top = float(np.percentile(p[:, 2], 90)) - floor_z
            x, y = float(p[:, 0].mean()), float(p[:, 1].mean())
            wall = min(x - xmin, xmax - x, y - ymin, ymax - y)
        else:
            top, wall = 0.0, 0.0
        dist = NO_TARGET_DISTANCE
        if target is not None and len(pixels):
            dist = 0.0 if m.id == target.id else float(to_target[pixels].min()) / 100.0
        per_mask[m.id] = {"top": top, "wall": wall, "dist": dist}
    area_rank = {m.id: r for r, m in enumerate(sorted(masks, key=lambda m: (-m.area, m.id)))}
    height_rank = {
        i: r for r, i in enumerate(sorted(per_mask, key=lambda i: (-per_mask[i]["top"], i)))
    }

    # the episode's memory of each object: by id with ground truth, by place with images
    failed: dict[int, int] = {}
    pushed: dict[int, int] = {}
    on = _steps_on_masks(obs, masks, steps)
    for s, oid in zip(steps, on, strict=True):
        if oid is None:
            continue
        if s.primitive == "push":
            pushed[oid] = pushed.get(oid, 0) + 1
        elif failed_grasp(s):
            failed[oid] = failed.get(oid, 0) + 1
    last = steps[-1] if steps else None
    acted_last = on[-1] if on else None

    v_t = max(
        (c.quality for c in candidates if c.object_id == target_id and c.primitive != "push"),
        default=0.0,
    )
    t = len(steps)
    state = [
        1.0 if target is not None else 0.0,
        target.area / 1000.0 if target is not None else 0.0,
        target.area / total_area if target is not None else 0.0,
        v_t,
        len(masks) / 10.0,
        t / 10.0,
        (per_object * heap_size - t) / 10.0,
        float(push_streak),
        1.0 if last is not None and failed_grasp(last) else 0.0,
    ]
    rows = np.zeros((len(candidates), len(FEATURES)), np.float32)
    for k, c in enumerate(candidates):
        m = by_id[c.object_id]
        pm = per_mask[c.object_id]
        occ = occluders.get(c.object_id, 0)
        rows[k] = [
            c.primitive == "suction",
            c.primitive == "parallel_jaw",
            c.primitive == "push",
            c.quality,
            c.object_id == target_id and target is not None,
            m.score,
            m.area / 1000.0,
            m.area / total_area,
            area_rank[c.object_id] / n,
            occ / 100.0,
            occ / occluded_total,
            pm["top"] * 10.0,
            height_rank[c.object_id] / n,
            pm["dist"],
            pm["wall"] * 10.0,
            failed.get(c.object_id, 0),
            pushed.get(c.object_id, 0),
            c.object_id == acted_last,
            *state,
        ]
    return rows


_LOADED: dict[tuple, object] = {}
"""(checkpoint path, mtime, size) -> loaded selector: a process loads each file once."""


def load_model(path: str | Path | None):
    """The selector of checkpoint ``path`` (None: the shipped ``models/selector.pt``),
    loaded once per process; SearchError (one line naming the file) if it is missing,
    corrupt, or was trained on other features than :data:`FEATURES`."""
    from primitives.learned.checkpoint import CheckpointError, default_path
    from primitives.learned.selector import load_selector

    p = Path(path) if path else default_path("selector")
    try:
        st = p.stat()
        key = (str(p.resolve()), st.st_mtime_ns, st.st_size)
    except OSError:
        key = (str(p), None, None)
    if key not in _LOADED:
        try:
            model = load_selector(p)
        except CheckpointError as e:
            raise SearchError(str(e)) from None
        if model.features != FEATURES:
            raise SearchError(
                f"{p}: a selector trained on other features ({len(model.features)} of them, "
                f"this build computes {len(FEATURES)}): retrain it with bt-search train selector"
            )
        _LOADED[key] = model
    return _LOADED[key]


class ChooseAction(Leaf, leaf_name="choose_action"):
    """Score every candidate action of this timestep with the learned selector; take the best.

    The candidates are each visible object's grasps (both policies, as ``plan_grasp``
    plans them) and its push; each is described by features the tree sees (planned
    quality, area and its share of the heap, recognition, how much it lies on the target,
    height, distance to the target and to the walls, time left, the episode's failed
    grasps and pushes: docs/policies.md) and scored by the model in ``model``: its value
    Q, the chance, as fitted Q-iteration on our rollouts learned it, that acting on it
    leads to the target's extraction, discounted for every later action. The model is
    loaded in ``setup`` (a missing or corrupt file is a one-line error). A push is
    planned only when chosen; an invalid one gives way to the next best candidate.
    SUCCESS: ``action`` holds the chosen action. FAILURE (failure mode ``no_action``):
    nothing is visible, no candidate can be planned, or none has Q >= ``threshold``
    (grasps planned below ``min_quality`` are not taken; their features still count).
    """

    ARGS = (
        Arg(
            "model",
            str,
            None,
            "the selector checkpoint (null or empty: the shipped models/selector.pt, or "
            "selector.pt in the folder BT_SEARCH_MODELS names)",
        ),
        Arg(
            "threshold",
            float,
            0.0,
            "least value Q of a candidate worth doing (0: any candidate that can be planned)",
            minimum=0.0,
            maximum=1.0,
        ),
        Arg(
            "min_quality",
            float,
            0.0,
            "least planned quality of a grasp worth trying (with images a calibrated lift "
            "probability; 0: any grasp that can be planned; pushes are kept)",
            minimum=0.0,
            maximum=1.0,
        ),
        Arg(
            "primitives",
            list[str],
            list(PRIMITIVES),
            "the primitives to consider",
            choices=PRIMITIVES,
        ),
        Arg(
            "planner",
            str,
            "auto",
            "mesh: precomputed grasps (sim); image: GQ-CNN (robot)",
            choices=PLANNERS,
        ),
        Arg(
            "plan_top",
            int,
            None,
            "objects whose grasps are planned, first of the prior (target, objects on it, "
            f"largest); default: all with the mesh planner, {IMAGE_PLAN_TOP} with the image one",
            minimum=1,
        ),
        CENTER_ARG,
        Arg(
            "per_object",
            int,
            2,
            "the tree's step limit per object (within_step_limit), for the feature 'actions left'",
            minimum=1,
        ),
        Arg(
            "avoid_failed",
            bool | None,
            None,
            "do not plan a grasp again within 1 cm of one that failed on the object "
            "(plan_grasp's); default: on with the image planner, off with the mesh planner",
        ),
    )
    READS = ("episode", "observation", "masks", "target_id")
    WRITES = ("action",)
    FAILURE_MODE = "no_action"

    def checkpoints(self) -> dict[str, str | None]:
        return {"selector": str(self.args["model"]) if self.args["model"] else None}

    def setup(self, **kwargs) -> None:
        super().setup(**kwargs)
        self.model = None
        self.timings: list[float] = []
        if self.services.get("action_chooser") is None:
            self.model = load_model(self.args["model"])

    def update(self) -> Status:
        t0 = time.perf_counter()
        try:
            return self._choose(t0)
        finally:
            self.timings.append(time.perf_counter() - t0)

    def _choose(self, t0: float) -> Status:
        obs = self.bb.observation
        masks = list(self.bb.masks)
        target = self.bb.target_id
        episode = self.bb.episode
        self.bb.action = None
        if not masks:
            self.feedback_message = "no visible objects"
            return Status.FAILURE
        method = resolve_planner(self.args["planner"], obs)
        plan_top = self.args["plan_top"]
        if plan_top is None and method == "image":
            plan_top = IMAGE_PLAN_TOP
        avoid_failed = self.args["avoid_failed"]
        if avoid_failed is None:
            avoid_failed = method == "image"
        exclude = (
            (lambda oid: failed_grasp_points(episode.steps, oid, obs)) if avoid_failed else None
        )
        planner = self.services["planner"]
        primitives = tuple(self.args["primitives"])
        candidates = propose(obs, masks, target, planner, primitives, method, plan_top, exclude)
        feats = candidate_features(
            obs,
            masks,
            target,
            candidates,
            episode.steps,
            episode.heap_size,
            episode.push_streak,
            self.args["per_object"],
        )
        decision = Decision(episode.n_actions, candidates, feats)
        chooser = self.services.get("action_chooser")
        if chooser is not None:
            order = [int(i) for i in chooser(decision)]
        else:
            decision.scores = self.model.scores(feats)
            order = [
                int(i)
                for i in sorted(range(len(candidates)), key=lambda i: (-decision.scores[i], i))
                if decision.scores[i] >= self.args["threshold"]
            ]
        least = self.args["min_quality"]
        if least > 0:
            order = [
                i
                for i in order
                if candidates[i].primitive == "push" or candidates[i].quality >= least
            ]
        masks_by_id = {m.id: m for m in masks}
        invalid = []
        for i in order:
            c = candidates[i]
            if c.action is None:  # a push: planned now that it is chosen
                c.action, _ = planner.push(obs, masks_by_id[c.object_id], self.args["center"])
                if c.action is None:
                    invalid.append(i)
                    continue
            decision.chosen = i
            break
        decision.invalid = tuple(invalid)
        decision.seconds = time.perf_counter() - t0
        log = self.services.get("action_log")
        if log is not None:
            log(decision)
        if decision.chosen is None:
            self.feedback_message = self._why_none(decision, order)
            return Status.FAILURE
        c = candidates[decision.chosen]
        self.bb.action = c.action
        score = "" if decision.scores is None else f" Q {decision.scores[decision.chosen]:.2f}"
        self.feedback_message = (
            f"{c.primitive} on {named(obs, c.object_id)} quality {c.quality:.2f}{score} "
            f"(best of {counted(len(candidates), 'candidate')})"
        )
        return Status.SUCCESS

    def _why_none(self, decision: Decision, order: list[int]) -> str:
        n = len(decision.candidates)
        if n == 0:
            return "no action can be planned on any visible object"
        if decision.scores is not None and not order:
            best = float(np.max(decision.scores))
            t = self.args["threshold"]
            return f"no candidate worth doing: best Q {best:.2f} < threshold {t:.2f} ({n} ranked)"
        if decision.invalid and len(decision.invalid) == len(order):
            return f"no valid push and no grasp worth doing ({counted(n, 'candidate')})"
        return f"no candidate chosen ({counted(n, 'candidate')})"
