"""What one episode remembers between ticks: the blackboard key ``episode``.

The episode runner creates one ``EpisodeState`` per episode and leaves update it
(``execute`` records steps and the push streak; guards read it). It is plain data, so a
trace or a replay can serialise it.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from primitives.types import Action

FAILURE_MODES = ("no_action", "step_limit", "target_lost", "push_streak")


def masks_are_objects(obs: object) -> bool:
    """Whether the ids of this look's masks are the heap's object ids: where the
    observation carries ground truth, whose modal masks the tree segments with (the paper's
    simulation). Without it (``--perception image``, a robot) a mask id is the segmenter's
    0..K-1 of this look and says nothing of which object lies there. No look (None): ids
    are taken for object ids, as they were before image-only perception. The one place
    that decides; :func:`acted_ids` and every message that names an id go by it."""
    return obs is None or getattr(obs, "ground_truth", None) is not None


def acted_ids(
    obs: object, chosen: int, touched: int | None = None
) -> tuple[int | None, int | None]:
    """``(mask, object)`` of an action the tree chose on id ``chosen`` in look ``obs``:
    ``(None, chosen)`` where the masks are objects (:func:`masks_are_objects`); else
    ``(chosen, touched)``: the mask, and the object the backend says the action physically
    acted on (``ActionResult.touched``), None where it cannot tell (a robot, an action
    not yet made, nothing under the tool)."""
    if masks_are_objects(obs):
        return None, chosen
    return chosen, touched


def object_words(mask: int | None, object: int | None, width: int = 0) -> str:
    """How a message names what an action is on, from :func:`acted_ids`: ``object 5``
    (mask ids are object ids), ``mask 2 (object 5)`` (image-only perception in
    simulation), ``mask 2`` (the object is not known). A mask id is never called an
    object. ``width``: the least digits of each id, padded with spaces (a column)."""
    if mask is None:
        return f"object {object:{width}}"
    return f"mask {mask:{width}}" + ("" if object is None else f" (object {object:{width}})")


@dataclass
class StepRecord:
    """One executed action: what, on which object, how good, and what happened.

    ``object`` is the heap's object id the action acted on and ``mask`` is None where the
    tree's masks are the objects (ground truth). With image-only perception ``mask`` is
    the id of the mask the tree chose (the segmenter's, of that look) and ``object`` the
    object the backend says the action acted on, None where it cannot tell (a robot, or
    nothing under the tool): :func:`acted_ids`."""

    primitive: str
    object: int | None
    quality: float
    outcome: str
    v_t: float
    target: bool
    message: str = ""
    reward: float = 0.0
    action: Action | None = None
    removed: tuple[int, ...] = ()
    displacement: float | None = None
    """How far (m) the action moved the object it was for, where the backend measured it
    (a simulated push); written to the JSON only where it is known."""
    mask: int | None = None
    """The mask the tree chose, with image-only perception only (written to the JSON only
    then, so a ground-truth record is what it always was)."""

    @property
    def chosen(self) -> int | None:
        """The id the tree chose the action on, in the ids of its masks: the mask with
        image-only perception, else the object (what a later look's priority list and
        masks are compared with)."""
        return self.object if self.mask is None else self.mask

    @property
    def on(self) -> str:
        """What the action was on, in words (:func:`object_words`)."""
        return object_words(self.mask, self.object)

    def to_json(self) -> dict:
        out = {
            "primitive": self.primitive,
            "object": self.object,
            **({} if self.mask is None else {"mask": self.mask}),
            "target": self.target,
            "quality": round(self.quality, 6),
            "v_t": round(self.v_t, 6),
            "reward": round(self.reward, 6),
            "outcome": self.outcome,
            "removed": list(self.removed),
            "message": self.message,
        }
        if self.displacement is not None:
            out["displacement"] = round(self.displacement, 6)
        return out


@dataclass
class EpisodeState:
    """Per-episode memory shared by the leaves through the blackboard."""

    heap_size: int
    rng: np.random.Generator
    steps: list[StepRecord] = field(default_factory=list)
    push_streak: int = 0
    target_extracted: bool = False
    target_lost: bool = False
    timers: dict[str, float] = field(default_factory=lambda: defaultdict(float))

    @property
    def n_actions(self) -> int:
        return len(self.steps)

    @contextmanager
    def timed(self, what: str) -> Iterator[None]:
        """Add the wall time of the block to ``timers[what]`` (seconds)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timers[what] += time.perf_counter() - t0
