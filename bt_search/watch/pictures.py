"""Pictures of the bin: the colour image with masks and object ids, the target outlined
(its hidden silhouette dotted), actions drawn; the depth image as the tree saw it with its
masks tinted by id and the image planner's top grasp candidates (:func:`draw_depth`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from primitives.geometry import project_points
from primitives.types import Action, Observation

TARGET_BGR = (0, 215, 255)  # amber
ACTION_BGR = (60, 60, 255)  # red
TEXT_BGR = (255, 255, 255)
CANDIDATE_BGR = (255, 215, 0)  # cyan: a scored grasp candidate (the action is red)
# one colour per mask id (id modulo the list), far from the target's amber and the
# action's red; outlines are drawn in exactly these colours (no anti-aliasing)
MASK_BGR = (
    (230, 120, 40),
    (60, 200, 60),
    (200, 80, 200),
    (40, 160, 250),
    (200, 200, 60),
    (120, 60, 230),
    (60, 230, 200),
    (160, 160, 255),
    (250, 160, 120),
    (110, 230, 120),
    (230, 60, 140),
    (140, 110, 60),
)


def action_pixels(K: np.ndarray, T_world_camera: np.ndarray, action: Any) -> dict | None:
    """Where :func:`draw_action` draws ``action`` (an Action, or its trace JSON,
    ``bt_search.watch.trace.action_json``), in pixels (u, v) of the camera image, not
    scaled: ``{"kind": "parallel_jaw", "jaws": [p1, p2], "fingers": [[q1, q2], [q3, q4]]}``
    (the line between the jaw tips and a finger across each end), ``{"kind": "suction",
    "point": p}`` or ``{"kind": "push", "start": p1, "end": p2}``; None for another kind."""
    get = action.get if isinstance(action, dict) else lambda k: getattr(action, k)
    kind = get("primitive")

    def px(*points: Any) -> list[list[float]]:
        uv, _ = project_points(K, T_world_camera, np.asarray(points, dtype=float))
        return [[float(u), float(v)] for u, v in uv]

    if kind == "parallel_jaw":
        c, a = np.asarray(get("center"), float), np.asarray(get("axis"), float)
        half = a * float(get("width")) / 2
        perp = np.array([-a[1], a[0], 0.0]) * 0.008
        fingers = [px(end - perp, end + perp) for end in (c - half, c + half)]
        return {"kind": kind, "jaws": px(c - half, c + half), "fingers": fingers}
    if kind == "suction":
        return {"kind": kind, "point": px(get("point"))[0]}
    if kind == "push":
        start, end = px(get("start"), get("end"))
        return {"kind": kind, "start": start, "end": end}
    return None


def draw_action(img: np.ndarray, obs: Observation, action: Action, scale: float) -> None:
    """Draw a grasp (jaws), a suction point (cup) or a push (arrow) onto ``img`` in place."""
    marks = action_pixels(obs.K, obs.T_world_camera, action)

    def at(p: list[float]) -> tuple[int, int]:
        return int(round(p[0] * scale)), int(round(p[1] * scale))

    if marks is None:
        return
    if marks["kind"] == "parallel_jaw":
        cv2.line(img, *map(at, marks["jaws"]), ACTION_BGR, 2, cv2.LINE_AA)
        for finger in marks["fingers"]:
            cv2.line(img, *map(at, finger), ACTION_BGR, 3, cv2.LINE_AA)
    elif marks["kind"] == "suction":
        p = at(marks["point"])
        cv2.circle(img, p, int(5 * scale), ACTION_BGR, 2, cv2.LINE_AA)
        cv2.circle(img, p, 2, ACTION_BGR, -1)
    else:
        cv2.arrowedLine(
            img, at(marks["start"]), at(marks["end"]), ACTION_BGR, 2, cv2.LINE_AA, tipLength=0.15
        )


def draw_observation(
    obs: Observation,
    target_id: int | None = None,
    action: Action | None = None,
    caption: str = "",
    scale: float = 2.0,
    labels: bool = True,
    masks: tuple = (),
) -> np.ndarray:
    """The colour image (BGR, upscaled) with each visible object outlined (and labelled
    with its id) and the target outlined thick, its whole silhouette dotted (also when it
    is fully hidden, then shaded too); ``action`` on top; ``caption`` along the top edge.

    Without ground truth (image-only perception) the outlines are the tree's own
    segmentation, ``masks`` (ObjectMask), labelled with the mask ids, the recognised
    target (``target_id``) thick."""
    img = cv2.cvtColor(obs.rgb, cv2.COLOR_RGB2BGR)
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)

    def up(mask: np.ndarray) -> np.ndarray:
        m = mask.astype(np.uint8)
        return cv2.resize(m, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)

    names: list[tuple[int, np.ndarray]] = []
    if obs.ground_truth is not None:
        target_id = obs.ground_truth.target_id if target_id is None else target_id
        for o in obs.ground_truth.objects:
            is_target = o.id == target_id
            if o.modal.any():
                contours, _ = cv2.findContours(
                    up(o.modal), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
                )
                colour = TARGET_BGR if is_target else (235, 235, 235)
                cv2.drawContours(img, contours, -1, colour, 3 if is_target else 1, cv2.LINE_AA)
                names.append((o.id, o.modal))
            if is_target:
                a = up(o.amodal)
                if not o.modal.any():  # fully hidden: shade where it lies
                    inside = a.astype(bool)
                    img[inside] = (0.6 * img[inside] + 0.4 * np.array(TARGET_BGR)).astype(np.uint8)
                hidden, _ = cv2.findContours(a, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                _dashed(img, hidden, TARGET_BGR)
    elif masks:
        for m in masks:
            if not m.mask.any():
                continue
            is_target = m.id == target_id
            contours, _ = cv2.findContours(up(m.mask), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            colour = TARGET_BGR if is_target else (235, 235, 235)
            cv2.drawContours(img, contours, -1, colour, 3 if is_target else 1, cv2.LINE_AA)
            names.append((m.id, m.mask))
    if labels:
        for oid, modal in names:
            _label(img, str(oid), modal, scale)
    if action is not None:
        draw_action(img, obs, action, scale)
    if caption:
        cv2.rectangle(img, (0, 0), (img.shape[1], 22), (0, 0, 0), -1)
        cv2.putText(img, caption, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, TEXT_BGR, 1, cv2.LINE_AA)
    return img


def mask_colour(mask_id: int) -> tuple[int, int, int]:
    """The colour (BGR) :func:`draw_depth` tints and outlines mask ``mask_id`` in."""
    return MASK_BGR[int(mask_id) % len(MASK_BGR)]


def depth_range(depth: np.ndarray) -> tuple[float, float] | None:
    """(near, far) in metres that :func:`depth_picture` maps to light and dark: the 1st
    and 99th percentiles of the readings (finite, > 0), so one wrong reading does not wash
    out the heap; None without any reading."""
    d = np.asarray(depth, float)
    valid = d[np.isfinite(d) & (d > 0)]
    if len(valid) == 0:
        return None
    near, far = np.percentile(valid, [1, 99])
    return float(near), float(max(far, near + 1e-3))


def depth_8bit(depth: np.ndarray) -> tuple[np.ndarray, tuple[float, float] | None]:
    """The depth image (metres) as 8 bits over its :func:`depth_range` ``(near, far)``:
    ``1 + round(254 (far - d) / (far - near))``, clipped to 1..255 (255 nearest), 0 where
    there is no reading; and the range (None: no reading at all). What the replay page
    carries of a look's depth: a compact PNG that it tints with the masks itself."""
    d = np.asarray(depth, float)
    out = np.zeros(d.shape, np.uint8)
    span = depth_range(d)
    if span is not None:
        near, far = span
        valid = np.isfinite(d) & (d > 0)
        t = np.clip((far - d[valid]) / (far - near), 0.0, 1.0)
        out[valid] = (1 + np.round(254 * t)).astype(np.uint8)
    return out, span


def depth_picture(depth: np.ndarray, scale: float = 2.0) -> np.ndarray:
    """The depth image (metres) as a grey BGR picture, upscaled: near is light, far dark
    over :func:`depth_range` (grey ``40 + 215 (v - 1) / 254`` of the 8 bits ``v`` of
    :func:`depth_8bit`, as the replay page draws it); black where there is no reading."""
    v = depth_8bit(depth)[0].astype(np.int32)
    grey = np.where(v > 0, 40 + (215 * (v - 1)) // 254, 0).astype(np.uint8)
    img = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    return cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def draw_candidates(
    img: np.ndarray, obs: Any, candidates: dict, scale: float, quality: bool = True
) -> None:
    """The image planner's scored candidates (``{(mask id, policy): [Action, ...]}``,
    :meth:`bt_search.run.planning.GraspPlanner.candidates`) onto ``img`` in place: a
    suction point as a small ring, a jaw grasp as the line between its jaw tips, each in
    cyan with its quality (two decimals) beside it."""
    for grasps in candidates.values():
        for g in grasps:
            marks = action_pixels(obs.K, obs.T_world_camera, g)
            if marks is None:
                continue
            if marks["kind"] == "parallel_jaw":
                (a, b) = [
                    (int(round(p[0] * scale)), int(round(p[1] * scale))) for p in marks["jaws"]
                ]
                cv2.line(img, a, b, CANDIDATE_BGR, 1, cv2.LINE_AA)
                at = ((a[0] + b[0]) // 2, (a[1] + b[1]) // 2)
            else:
                at = (int(round(marks["point"][0] * scale)), int(round(marks["point"][1] * scale)))
                cv2.circle(img, at, max(2, int(1.5 * scale)), CANDIDATE_BGR, 1, cv2.LINE_AA)
            if quality:
                text = f"{g.quality:.2f}"
                cv2.putText(img, text, (at[0] + 4, at[1] - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.3,
                            (0, 0, 0), 2, cv2.LINE_AA)  # fmt: skip
                cv2.putText(img, text, (at[0] + 4, at[1] - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.3,
                            CANDIDATE_BGR, 1, cv2.LINE_AA)  # fmt: skip


def draw_depth(
    obs: Any,
    masks: tuple = (),
    target_id: int | None = None,
    action: Action | None = None,
    candidates: dict | None = None,
    caption: str = "",
    scale: float = 2.0,
    labels: bool = True,
) -> np.ndarray:
    """The depth image of look ``obs`` as the tree saw it (:func:`depth_picture`; with
    ``--perception image`` the noisy one), upscaled, with each mask (``masks``: items with
    ``id`` and a boolean ``mask``, ObjectMask) tinted and outlined in its id's colour
    (:func:`mask_colour`) and labelled with its id (``labels``), the target
    (``target_id``) outlined thick in amber too; ``candidates`` (the image planner's top
    scored grasps, :func:`draw_candidates`) and ``action`` on top, ``caption`` along the
    top edge. ``obs`` needs ``depth`` (metres), ``K`` and ``T_world_camera`` (for the
    grasps)."""
    img = depth_picture(obs.depth, scale)

    def up(mask: np.ndarray) -> np.ndarray:
        m = mask.astype(np.uint8)
        return cv2.resize(m, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)

    shown = [m for m in masks if np.asarray(m.mask).any()]
    for m in shown:
        inside = up(m.mask).astype(bool)
        colour = np.array(mask_colour(m.id), float)
        img[inside] = (0.55 * img[inside] + 0.45 * colour).astype(np.uint8)
    for m in shown:
        contours, _ = cv2.findContours(up(m.mask), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        if m.id == target_id:
            cv2.drawContours(img, contours, -1, TARGET_BGR, 4, cv2.LINE_8)
        cv2.drawContours(img, contours, -1, mask_colour(m.id), 2, cv2.LINE_8)
    if labels:
        for m in shown:
            _label(img, str(m.id), m.mask, scale)
    if candidates:
        draw_candidates(img, obs, candidates, scale)
    if action is not None:
        draw_action(img, obs, action, scale)
    if caption:
        cv2.rectangle(img, (0, 0), (img.shape[1], 22), (0, 0, 0), -1)
        cv2.putText(img, caption, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, TEXT_BGR, 1, cv2.LINE_AA)
    return img


def _label(img: np.ndarray, text: str, modal: np.ndarray, scale: float) -> None:
    """``text`` on a dark box at the visible pixel nearest the mask's centroid."""
    vs, us = np.nonzero(modal)
    cu, cv = us.mean(), vs.mean()
    k = int(np.argmin((us - cu) ** 2 + (vs - cv) ** 2))
    x, y = int(us[k] * scale), int(vs[k] * scale)
    (w, h), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
    x0, y0 = max(0, x - w // 2 - 2), max(0, y - h // 2 - 2)
    cv2.rectangle(img, (x0, y0), (x0 + w + 4, y0 + h + 4), (30, 30, 30), -1)
    cv2.putText(
        img, text, (x0 + 2, y0 + h + 2), cv2.FONT_HERSHEY_SIMPLEX, 0.4, TEXT_BGR, 1, cv2.LINE_AA
    )


def _dashed(img: np.ndarray, contours: tuple, colour: tuple) -> None:
    """The target's whole (amodal) silhouette as a dotted line: where it hides."""
    for c in contours:
        for i, (x, y) in enumerate(c[:, 0, :]):
            if i % 4 == 0:
                cv2.circle(img, (int(x), int(y)), 1, colour, -1)


def contact_sheet(images: list[np.ndarray], columns: int = 4) -> np.ndarray:
    """Tile equally sized images into one picture, left to right, top to bottom."""
    h, w = images[0].shape[:2]
    rows = (len(images) + columns - 1) // columns
    sheet = np.zeros((rows * h, min(columns, len(images)) * w, 3), np.uint8)
    for i, im in enumerate(images):
        r, c = divmod(i, columns)
        sheet[r * h : (r + 1) * h, c * w : (c + 1) * w] = im
    return sheet


def write_png(path: Path, img: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")
    return path
