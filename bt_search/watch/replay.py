"""The replay page: one self-contained HTML file that replays a trace (docs/traces.md).

``write_replay(TRACE_DIR, OUT_HTML)`` writes a page that works from ``file://`` with no
server and no network: the CSS and the (hand-written, dependency-free) JavaScript are
inline, every image is a base64 data URI, and the trace itself is an inline
``<script type="application/json">``. The skeleton, the CSS and the script are files of
their own, package data in ``bt_search/watch/page/`` (``replay.html``, ``replay.css``,
``replay.js``, read with :mod:`importlib.resources`, so they ship in the wheel): the
skeleton's ``@TITLE@``, ``@CSS@``, ``@JS@`` and ``@DATA@`` are filled in one pass.

The page shows the tree as a collapsible outline coloured by each node's status at the
selected tick, a timeline slider (arrow keys, Home/End), the bin picture of that tick
(masks, ids, the target and its hidden silhouette drawn by
:func:`bt_search.watch.pictures.draw_observation`; the planned action drawn over it as the
pictures draw it, projected through the look's camera model (:func:`action_marks`; a
version 1 trace has none: its object is marked); the object id under the mouse as a
tooltip), the look's depth image as a second view of the bin (the depth the tree saw,
as 8 bits over its range, :func:`~bt_search.watch.pictures.depth_8bit`, which the script
tints and outlines with the label image in the colours of
:func:`~bt_search.watch.pictures.mask_colour`, as ``draw_depth`` does), the image
planner's top grasp candidates with their qualities where the trace has them
(:func:`candidate_marks`), the blackboard summary and a small plot of v_t and reward over
the episode. ``#tick=N`` in the URL selects tick N, ``&view=depth`` the depth view.

With image-only perception (the look's labels are the tree's segmentation) the ids are
mask ids: the page names them ``mask N`` and draws them over either view itself.

Every tree node element carries ``data-node-id`` and ``data-status`` (the status at the
selected tick), so a test can read the statuses from the DOM.

The live view (:mod:`bt_search.watch.live`) serves the same page with no ticks and a
``live`` entry in its data: the script then polls that URL for new ticks (:func:`tick_entry`
records) and merges them in.
"""

from __future__ import annotations

import base64
import functools
import html
import json
import re
from importlib import resources
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np

from bt_search.watch.pictures import MASK_BGR, action_pixels, depth_8bit, draw_observation
from bt_search.watch.trace import NO_LABEL, Trace, load_trace

SCALE = 2  # the picture is the camera image upscaled this much
PAGE_FILES = ("replay.html", "replay.css", "replay.js")  # in bt_search/watch/page/
_PLACEHOLDER = re.compile(r"@(TITLE|CSS|JS|DATA)@")


@functools.cache
def page_file(name: str) -> str:
    """The text of one of :data:`PAGE_FILES`, the page's skeleton, CSS and script, read
    from the package (a source tree, an editable install or a wheel alike)."""
    return (resources.files(__package__) / "page" / name).read_text(encoding="utf-8")


def _png_uri(img: np.ndarray) -> str:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError("could not encode a PNG")
    return "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def _look(trace: Trace, tick: int, obs: dict) -> dict:
    """One look's picture (a data URI), its depth as an 8-bit PNG data URI with its range
    in metres (:func:`~bt_search.watch.pictures.depth_8bit`; the script draws the depth
    view from it and the labels), its label image (base64 raw bytes, row-major), its
    target and what its ids are: ``"mask"`` (the tree's segmentation, image-only
    perception: the page labels them) or ``"object"`` (ground truth, labelled in the
    picture)."""
    rgb = trace.image(tick, "colour")
    labels = trace.image(tick, "labels")
    amodal = trace.image(tick, "target_amodal")
    target_id = obs.get("target_id")
    objects = []
    if labels is not None:
        ids = sorted(int(i) for i in np.unique(labels) if i != NO_LABEL)
        if target_id is not None and target_id not in ids and amodal is not None:
            ids.append(int(target_id))  # fully hidden: only its silhouette
        for oid in ids:
            modal = labels == oid
            whole = amodal > 0 if oid == target_id and amodal is not None else modal
            objects.append(SimpleNamespace(id=oid, modal=modal, amodal=whole))
    gt = SimpleNamespace(target_id=target_id, objects=objects) if labels is not None else None
    named = "mask" if obs.get("labels_from") == "segmentation" else "object"
    picture = draw_observation(
        SimpleNamespace(rgb=rgb, ground_truth=gt),
        target_id=target_id,
        scale=SCALE,
        labels=named == "object",
    )
    h, w = rgb.shape[:2]
    look = {"image": _png_uri(picture), "width": w, "height": h, "labels": None, "ids": named}
    look["target_id"] = target_id
    depth = trace.image(tick, "depth")
    if depth is not None:  # 8 bits over the look's depth range; the page tints it by mask
        depth8, span = depth_8bit(depth)
        look["depth"], look["depth_range"] = _png_uri(depth8), span
    if labels is not None:
        look["labels"] = base64.b64encode(labels.astype(np.uint8).tobytes()).decode("ascii")
        centres = {}
        for o in objects:
            vs, us = np.nonzero(o.modal if o.modal.any() else o.amodal)
            if len(us):  # the visible pixel nearest the centroid: on the object
                k = int(np.argmin((us - us.mean()) ** 2 + (vs - vs.mean()) ** 2))
                centres[str(o.id)] = [int(us[k]), int(vs[k])]
        look["centres"] = centres
    return look


def tick_entry(trace: Trace, rec: dict, looks: dict[str, dict]) -> dict:
    """What the page's script reads of one tick record; adds its look to ``looks`` if new."""
    obs = rec.get("observation")
    look = None
    if obs is not None:
        look = str(obs["index"])
        if look not in looks:
            looks[look] = _look(trace, rec["tick"], obs)
    keys = ("tick", "status", "nodes", "blackboard", "action", "quality")
    keys += ("chooser", "outcome", "step", "timing")
    marks = {"look": look, "marks": action_marks(rec), "candidates": candidate_marks(rec)}
    return {k: rec.get(k) for k in keys} | marks


def candidate_marks(rec: dict) -> list[dict] | None:
    """The grasp candidates the image planner scored in this tick (the record's
    ``candidates``) projected into its look: per plan ``{"mask", "policy", "grasps":
    [{"quality", "marks"}]}``, ``marks`` as :func:`action_marks` gives an action's; None
    where there are none (a ground-truth trace) or no camera model. The page shows, at a
    tick, each plan's latest candidates on that tick's look so far."""
    camera = (rec.get("observation") or {}).get("camera")
    plans = rec.get("candidates")
    if camera is None or not plans:
        return None
    K, T = np.asarray(camera["K"]), np.asarray(camera["T_world_camera"])
    return [
        {
            "mask": plan["mask"],
            "policy": plan["policy"],
            "grasps": [
                {
                    "quality": g["quality"],
                    "marks": action_pixels(K, T, {**g, "primitive": plan["policy"]}),
                }
                for g in plan["grasps"]
            ],
        }
        for plan in plans
    ]


def action_marks(rec: dict) -> dict | None:
    """The tick's planned (or just executed) action projected into its look, as
    :func:`bt_search.watch.pictures.action_pixels` gives it (pixels of the camera image);
    None without an action, or without a camera model (a version 1 trace)."""
    camera = (rec.get("observation") or {}).get("camera")
    outcome = rec.get("outcome") or {}
    action = rec.get("action") or outcome.get("action")
    if camera is None or action is None:
        return None
    return action_pixels(np.asarray(camera["K"]), np.asarray(camera["T_world_camera"]), action)


def result_part(result: dict | None) -> dict:
    """The page's ``steps`` and ``result`` of an episode's result JSON (None: not ended)."""
    result = result or {}
    return {
        "steps": result.get("steps", []),
        "result": {k: v for k, v in result.items() if k not in ("steps", "params")} or None,
    }


def page_data(trace: Trace) -> dict:
    """What the page's script reads: the tree, the ticks, one picture per look, the steps."""
    looks: dict[str, dict] = {}
    ticks = [tick_entry(trace, rec, looks) for rec in trace.ticks]
    return {
        "tree": trace.header["tree"],
        "seed": trace.header.get("seed"),
        "heap_ref": trace.header.get("heap_ref"),
        "ticks": ticks,
        "looks": looks,
        **result_part(trace.result),
        "scale": SCALE,
        "palette": [list(c[::-1]) for c in MASK_BGR],  # RGB: the depth view's mask colours
    }


def replay_html(trace: Trace, live: dict | None = None) -> str:
    """The page as one string. ``live`` (the live view, :mod:`bt_search.watch.live`):
    ``{"url": ..., "interval_ms": ...}``, the JSON endpoint the page polls for new ticks."""
    data = page_data(trace) | ({"live": live} if live else {})
    # in JSON "<" only occurs inside strings, where \u003c reads back as the same "<": so
    # no string (a node's message, a tree's name) can end the script ("</script>") or
    # turn its end into text ("<!--<script>")
    text = json.dumps(data, separators=(",", ":")).replace("<", "\\u003c")
    what = "live view" if live else "episode replay"
    title = html.escape(f"{trace.header['tree']['name']}: {what}")
    parts = dict(TITLE=title, CSS=page_file("replay.css"), JS=page_file("replay.js"), DATA=text)
    # one pass: what is put in (a tree's name, the trace) is never searched for placeholders
    return _PLACEHOLDER.sub(lambda m: parts[m.group(1)], page_file("replay.html"))


def write_replay(trace_dir: str | Path, out: str | Path) -> Path:
    """Write the replay page of the trace in ``trace_dir`` to ``out``; returns ``out``."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(replay_html(load_trace(trace_dir)), encoding="utf-8")
    return out
