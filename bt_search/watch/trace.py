"""Episode traces: every tick's node statuses, blackboard summary, images and action.

A trace is an observer of the tree, never a part of it (STYLE.md, "Traces as loggers"):
:class:`TickRecorder` is a py_trees visitor that sees each node right after it ticked
(so it knows which nodes ticked, which leaf wrote the planned action, and the action
itself before ``execute`` clears it), and :class:`TraceWriter` writes one JSON line per
tick from ``run_episode``'s ``on_tick`` hook. Nothing here writes to the blackboard or
calls the backend, so an episode's result is the same with and without a trace.

The format (``docs/traces.md``): ``DIR/trace.jsonl``, a header line (format, version,
the tree as a node list, seed, heap, environment), one ``tick`` line per tick and an
``end`` line with the episode's result; images in ``DIR/images/``. With the image
planner (``--perception image``, a robot) a tick also carries ``candidates``: the top
scored grasps of each plan it made (:func:`candidates_json`); a ground-truth trace has none.
"""

from __future__ import annotations

import contextlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import py_trees

from bt_search.run.state import acted_ids
from primitives.determinism import environment

FORMAT = "bt_search-trace"
VERSION = 2  # 2: each observation carries its camera model (K, T_world_camera)
READABLE = (1, 2)  # the versions load_trace reads
TRACE_FILE = "trace.jsonl"
NOT_TICKED = "not ticked"
NO_LABEL = 255  # label PNG value of pixels that show no object

Behaviour = py_trees.behaviour.Behaviour


def _bb(key: str) -> Any:
    try:
        return py_trees.blackboard.Blackboard.get("/" + key)
    except KeyError:
        return None


# -- the tree as a node list ----------------------------------------------------------------
def _where(src: Any, base: Path | None) -> str:
    file = src.file
    if base is not None and file is not None:
        with contextlib.suppress(ValueError):  # a file outside base keeps its path
            file = str(Path(file).resolve().relative_to(base.resolve()))
    return f"{file}:{src.line}:{src.col}"


def node_ids(root: Behaviour, base: str | Path | None = None) -> dict[Any, str]:
    """A stable id for every node (keyed by the behaviour's py_trees uuid).

    The id is the node's source location ``FILE:LINE:COL`` where the loader recorded one
    (``FILE`` relative to ``base``, the tree file's folder, so the id does not depend on
    the directory the run started in), else ``PARENT_ID/INDEX:NAME`` (the path from the
    root). A location used twice (a subtree file included twice) gets ``#2``, ``#3``...
    in tree order.
    """
    ids: dict[Any, str] = {}
    seen: dict[str, int] = {}

    def walk(node: Behaviour, path: str) -> None:
        src = getattr(node, "bt_source", None)
        nid = _where(src, base) if src is not None and getattr(src, "line", None) else path
        seen[nid] = seen.get(nid, 0) + 1
        if seen[nid] > 1:
            nid = f"{nid}#{seen[nid]}"
        ids[node.id] = nid
        for i, child in enumerate(node.children):
            walk(child, f"{nid}/{i}:{child.name}")

    walk(root, f"0:{root.name}")
    return ids


def tree_nodes(root: Behaviour, base: str | Path | None = None) -> list[dict]:
    """The tree in pre-order: id, name, type (YAML node type), class, parent id."""
    ids = node_ids(root, base)
    out: list[dict] = []

    def walk(node: Behaviour, parent: str | None) -> None:
        out.append(
            {
                "id": ids[node.id],
                "name": node.name,
                "type": getattr(node, "bt_type", None),
                "class": type(node).__name__,
                "parent": parent,
                "children": [ids[c.id] for c in node.children],
            }
        )
        for c in node.children:
            walk(c, ids[node.id])

    walk(root, None)
    return out


# -- JSON summaries -------------------------------------------------------------------------
def _num(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray | tuple | list):
        return [_num(v) for v in x]
    return x


def _id(i: Any) -> int | None:
    return None if i is None else int(i)


def action_json(action: Any, obs: Any = None, touched: int | None = None) -> dict | None:
    """A planned action as JSON: primitive, object, quality and its geometry (metres).

    ``object`` is the action's object id where the masks of look ``obs`` are the heap's
    objects (ground truth). Otherwise (image-only perception, a robot) the action names a
    mask: ``mask`` is its id and ``object`` the object it acted on, ``touched`` (from the
    action's result), null while it is not known (:func:`~bt_search.run.state.acted_ids`).
    """
    if action is None:
        return None
    mask, acted = acted_ids(obs, int(action.object_id), touched)
    out: dict[str, Any] = {
        "primitive": action.primitive,
        "object": _id(acted),
        **({} if mask is None else {"mask": mask}),
        "quality": float(action.quality),
    }
    for key in ("center", "axis", "approach", "width", "point", "start", "end"):
        if hasattr(action, key):
            out[key] = _num(getattr(action, key))
    return out


def _round(x: Any, digits: int = 6) -> Any:
    return np.round(np.asarray(x, float), digits).tolist()


def candidates_json(candidates: dict) -> list[dict]:
    """The image planner's scored candidates of one look (``{(mask id, policy): [Action,
    ...]}``, :meth:`bt_search.run.planning.GraspPlanner.candidates`) as JSON, in the order
    they were planned: ``{"mask": M, "policy": P, "grasps": [{"quality": q, <geometry>},
    ...]}`` per plan, best first, the geometry as :func:`action_json` gives it (world
    frame, metres), rounded to 1e-6."""
    out = []
    for (mask, policy), grasps in candidates.items():
        rows = []
        for g in grasps:
            row: dict[str, Any] = {"quality": round(float(g.quality), 6)}
            for key in ("center", "axis", "approach", "width", "point"):
                if hasattr(g, key):
                    row[key] = _round(getattr(g, key))
            rows.append(row)
        out.append({"mask": int(mask), "policy": str(policy), "grasps": rows})
    return out


def result_json(result: Any, obs: Any = None) -> dict | None:
    """An ``ActionResult`` as JSON (its action as :func:`action_json` in look ``obs``,
    the object it touched named)."""
    if result is None:
        return None
    return {
        "action": action_json(result.action, obs, getattr(result, "touched", None)),
        "outcome": result.outcome,
        "removed": [int(r) for r in result.removed],
        "lifted": None if result.lifted is None else int(result.lifted),
        "duration_s": float(result.duration_s),
        "message": result.message,
    }


def blackboard_summary() -> dict:
    """The blackboard as JSON: masks as id/area/centroid/score, no arrays."""
    masks = _bb("masks")
    episode = _bb("episode")
    priority = _bb("priority")
    target = _bb("target_id")
    obs = _bb("observation")
    out: dict[str, Any] = {
        "masks": None
        if masks is None
        else [
            {
                "id": int(m.id),
                "area": int(m.area),
                "centroid": [round(float(c), 2) for c in m.centroid],
                "score": round(float(m.score), 6),
            }
            for m in masks
        ],
        "target_id": None if target is None else int(target),
        "priority": None if priority is None else [int(p) for p in priority],
        "action": action_json(_bb("action"), obs),
        "result": result_json(_bb("result"), obs),
    }
    if episode is not None:
        out["episode"] = {
            "heap_size": int(episode.heap_size),
            "n_actions": int(episode.n_actions),
            "push_streak": int(episode.push_streak),
            "target_extracted": bool(episode.target_extracted),
            "target_lost": bool(episode.target_lost),
        }
    return out


def heap_json(heap: Any) -> dict | None:
    """What a heap is: seed, models, target, poses (rounded to 1e-9 m)."""
    if heap is None:
        return None
    out = {k: _num(getattr(heap, k)) for k in ("seed", "models", "target") if hasattr(heap, k)}
    if hasattr(heap, "poses"):
        out["poses"] = np.round(np.asarray(heap.poses, float), 9).tolist()
    return out


# -- the observer ---------------------------------------------------------------------------
class TickRecorder(py_trees.visitors.VisitorBase):
    """Per tick: the nodes that ticked (status, message), the planned action and the leaf
    that wrote it, and the action result written this tick. It only reads."""

    def __init__(self) -> None:
        super().__init__(full=False)  # visits only the nodes that ticked
        self.ticked: dict[Any, tuple[str, str]] = {}
        self.action: Any = None
        self.chooser: Behaviour | None = None
        self.result: Any = None
        self.t0 = 0.0
        self.before_tick: Any = None  # called first in each tick (a writer's timer baseline)
        self._last_action: Any = None
        self._last_result: Any = None

    def initialise(self) -> None:
        self.ticked = {}
        self.action, self.chooser, self.result = None, None, None
        self._last_action, self._last_result = _bb("action"), _bb("result")
        self.t0 = time.perf_counter()
        if self.before_tick is not None:
            self.before_tick()

    def run(self, behaviour: Behaviour) -> None:
        self.ticked[behaviour.id] = (behaviour.status.value, behaviour.feedback_message)
        action = _bb("action")
        if action is not None and action is not self._last_action:
            self.action, self.chooser = action, behaviour  # this leaf wrote it
        self._last_action = action
        result = _bb("result")
        if result is not None and result is not self._last_result:
            self.result = result
        self._last_result = result


def tick_statuses(root: Behaviour, recorder: TickRecorder) -> dict[Any, tuple[str, str]]:
    """Each node's (status, message) in the tick ``recorder`` just saw, keyed by the
    behaviour's py_trees uuid, in tree order: what the node returned when it ticked, or
    :data:`NOT_TICKED` (no message) if it did not tick in this tick, whatever py_trees
    last left it with. The trace, the replay and live pages and ``--watch text`` all
    read the statuses from here, so they say the same words."""
    return {n.id: recorder.ticked.get(n.id, (NOT_TICKED, "")) for n in root.iterate()}


@dataclass
class TraceWriter:
    """Writes ``out/trace.jsonl`` and ``out/images/`` for one episode.

    Use: ``w = TraceWriter(out, tree, seed, heap)``; ``run_episode(...,
    visitors=[w.recorder], on_tick=w.on_tick)``; ``w.finish(result)``.
    ``backend``/``planner`` (optional) lend their timers to each tick's ``timing``.
    """

    out: Path
    tree: Any  # LoadedTree
    seed: int
    heap: Any = None
    heap_ref: dict | None = None  # {"heap_file": ..., "index": ...} for a dataset's heap
    backend: Any = None
    planner: Any = None
    recorder: TickRecorder = field(default_factory=TickRecorder)

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        (self.out / "images").mkdir(parents=True, exist_ok=True)
        base = Path(self.tree.path).parent
        self.ids = node_ids(self.tree.root, base)
        self._nodes = tree_nodes(self.tree.root, base)
        self._order = [n["id"] for n in self._nodes]
        self._obs: Any = None
        self._obs_files: dict | None = None
        self._n_obs = 0
        self._planned: tuple[Any, dict] = (None, {})  # (look, its candidates written so far)
        self._ticks = 0
        self._t_start = time.perf_counter()
        self._timers0: dict[str, float] = {}
        self.recorder.before_tick = self._baseline
        self._fh = open(self.out / TRACE_FILE, "w")  # noqa: SIM115 - closed by finish()
        header = {
            "kind": "header",
            "format": FORMAT,
            "version": VERSION,
            "tree": {
                "name": self.tree.name,
                "file": str(self.tree.path),
                "params": _num(dict(self.tree.params)),
                "nodes": self._nodes,
            },
            "seed": int(self.seed),
            "heap": heap_json(self.heap),
            "heap_ref": self.heap_ref,
            "images": {
                "colour": "RGB PNG",
                "depth": "16-bit PNG, millimetres (0: no reading)",
                "labels": f"8-bit PNG, object id per visible pixel, {NO_LABEL}: none",
                "target_amodal": "8-bit PNG, 255 inside the target's whole silhouette",
            },
            "environment": environment(),
        }
        self._write(header)

    def _timers(self) -> dict[str, float]:
        t: dict[str, float] = {}
        for k, v in dict(getattr(self.backend, "timers", {}) or {}).items():
            t[k] = float(v)
        if self.planner is not None:
            t["planning"] = float(self.planner.timers["planning"])
        episode = _bb("episode")
        if episode is not None:
            t["perception"] = float(episode.timers["perception"])
        return t

    def _baseline(self) -> None:
        self._timers0 = self._timers()

    def _write(self, record: dict) -> None:
        self._fh.write(json.dumps(record) + "\n")
        self._fh.flush()

    def _images(self, obs: Any) -> dict | None:
        """The observation's files, written once per new observation."""
        if obs is None:
            return None
        if obs is self._obs:
            return {**self._obs_files, "new": False}
        self._n_obs += 1
        stem = f"images/obs_{self._n_obs:03d}"
        files: dict[str, Any] = {"index": self._n_obs}
        files["camera"] = {
            "K": np.round(np.asarray(obs.K, float), 9).tolist(),
            "T_world_camera": np.round(np.asarray(obs.T_world_camera, float), 12).tolist(),
        }
        cv2.imwrite(str(self.out / f"{stem}_colour.png"), cv2.cvtColor(obs.rgb, cv2.COLOR_RGB2BGR))
        depth = np.nan_to_num(np.asarray(obs.depth, float) * 1000.0, nan=0.0, posinf=0.0)
        cv2.imwrite(str(self.out / f"{stem}_depth.png"), np.clip(depth, 0, 65535).astype(np.uint16))
        files.update(colour=f"{stem}_colour.png", depth=f"{stem}_depth.png")
        gt = obs.ground_truth
        if gt is not None:
            labels = np.full(obs.rgb.shape[:2], NO_LABEL, np.uint8)
            for o in gt.objects:
                labels[o.modal] = o.id
            cv2.imwrite(str(self.out / f"{stem}_labels.png"), labels)
            files["labels"] = f"{stem}_labels.png"
            files["target_id"] = gt.target_id
            if gt.target_id is not None and any(o.id == gt.target_id for o in gt.objects):
                amodal = gt.by_id(gt.target_id).amodal.astype(np.uint8) * 255
                cv2.imwrite(str(self.out / f"{stem}_target_amodal.png"), amodal)
                files["target_amodal"] = f"{stem}_target_amodal.png"
        else:  # image-only perception: the labels are the tree's own segmentation
            masks = _bb("masks") or ()
            if masks:
                labels = np.full(obs.rgb.shape[:2], NO_LABEL, np.uint8)
                for m in masks:
                    labels[m.mask] = m.id
                cv2.imwrite(str(self.out / f"{stem}_labels.png"), labels)
                files.update(labels=f"{stem}_labels.png", labels_from="segmentation")
                files["target_id"] = _bb("target_id")
        self._obs, self._obs_files = obs, files
        return {**files, "new": True}

    def _candidates(self, obs: Any) -> list[dict]:
        """The plans of look ``obs`` whose candidates are new since the last tick (a plan
        made in this tick; one planned again with other candidates)."""
        get = getattr(self.planner, "candidates", None)
        if obs is None or get is None:
            return []
        look, written = self._planned
        if look is not obs:
            written = {}
            self._planned = (obs, written)
        new = []
        for plan in candidates_json(get(obs)):
            key = (plan["mask"], plan["policy"])
            if written.get(key) != plan["grasps"]:
                written[key] = plan["grasps"]
                new.append(plan)
        return new

    def on_tick(self, bt: py_trees.trees.BehaviourTree, status: py_trees.common.Status) -> None:
        """``run_episode``'s ``on_tick``: one ``tick`` record (``candidates`` only where
        the image planner scored some in this tick)."""
        now = time.perf_counter()
        self._ticks += 1
        rec = self.recorder
        nodes = {}
        for uuid, (st, msg) in tick_statuses(bt.root, rec).items():
            nid = self.ids.get(uuid)
            if nid is not None:
                nodes[nid] = {"status": st, "message": msg}
        timers = self._timers()
        timing = {"tick_s": round(now - rec.t0, 6), "t_s": round(now - self._t_start, 6)}
        for k, v in timers.items():
            timing[k] = round(v - self._timers0.get(k, 0.0), 6)
        episode = _bb("episode")
        obs = _bb("observation")
        done = rec.result if rec.result is not None and rec.result.action is rec.action else None
        candidates = self._candidates(obs)
        self._write(
            {
                "kind": "tick",
                "tick": self._ticks,
                "status": status.value,
                "nodes": {k: nodes[k] for k in self._order if k in nodes},
                "blackboard": blackboard_summary(),
                "observation": self._images(obs),
                **({"candidates": candidates} if candidates else {}),
                "action": action_json(rec.action, obs, getattr(done, "touched", None)),
                "quality": None if rec.action is None else float(rec.action.quality),
                "chooser": None
                if rec.chooser is None
                else {"id": self.ids.get(rec.chooser.id), "name": rec.chooser.name},
                "outcome": result_json(rec.result, obs),
                "step": None if rec.result is None or episode is None else episode.n_actions,
                "timing": timing,
            }
        )

    def finish(self, result: Any) -> Path:
        """The ``end`` record (the episode's result JSON); closes the file."""
        self._write({"kind": "end", "ticks": self._ticks, "result": result.to_json()})
        self._fh.close()
        return self.out

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


# -- the reader -----------------------------------------------------------------------------
@dataclass
class Trace:
    """A trace read back: the header, the tick records, the result (None if cut short)."""

    path: Path
    header: dict
    ticks: list[dict]
    result: dict | None

    @property
    def nodes(self) -> list[dict]:
        return self.header["tree"]["nodes"]

    def camera(self, tick: int) -> tuple[np.ndarray, np.ndarray] | None:
        """``(K, T_world_camera)`` of tick ``tick``'s look (1-based), or None if that tick
        has no look or the trace is version 1 (which has no camera model)."""
        cam = (self.ticks[tick - 1].get("observation") or {}).get("camera")
        if cam is None:
            return None
        return np.asarray(cam["K"], float), np.asarray(cam["T_world_camera"], float)

    def candidates(self, tick: int) -> list[dict]:
        """The grasp candidates scored on tick ``tick``'s look (1-based) up to that tick:
        each plan's latest ``{"mask", "policy", "grasps"}`` (:func:`candidates_json`), in
        the order first planned; empty for a ground-truth trace (mesh plans score none)
        or a look not planned on yet."""
        index = (self.ticks[tick - 1].get("observation") or {}).get("index")
        plans: dict[tuple[int, str], dict] = {}
        for rec in self.ticks[:tick]:
            if index is not None and (rec.get("observation") or {}).get("index") == index:
                for plan in rec.get("candidates") or ():
                    plans[(plan["mask"], plan["policy"])] = plan
        return list(plans.values())

    def image(self, tick: int, which: str) -> np.ndarray | None:
        """Image ``which`` (colour RGB, depth in metres, labels, target_amodal) of tick
        ``tick`` (1-based), or None if that tick has none."""
        obs = self.ticks[tick - 1].get("observation") or {}
        if which not in obs:
            return None
        img = cv2.imread(str(self.path / obs[which]), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise OSError(f"cannot read {self.path / obs[which]}")
        if which == "colour":
            return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        if which == "depth":
            return img.astype(np.float32) / 1000.0
        return img


def load_trace(path: str | Path) -> Trace:
    """Read ``DIR/trace.jsonl`` (or the file itself); ValueError if it is not a trace."""
    path = Path(path)
    file = path / TRACE_FILE if path.is_dir() else path
    lines = [json.loads(s) for s in file.read_text().splitlines() if s.strip()]
    if not lines or lines[0].get("kind") != "header" or lines[0].get("format") != FORMAT:
        raise ValueError(f"{file}: not a {FORMAT} file")
    if lines[0].get("version") not in READABLE:
        v, ok = lines[0].get("version"), " or ".join(map(str, READABLE))
        raise ValueError(f"{file}: trace version {v}, expected {ok}")
    ticks = [r for r in lines[1:] if r.get("kind") == "tick"]
    end = [r for r in lines[1:] if r.get("kind") == "end"]
    return Trace(file.parent, lines[0], ticks, end[-1]["result"] if end else None)
