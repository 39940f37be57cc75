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


@dataclass
class StepRecord:
    """One executed action: what, on which object, how good, and what happened."""

    primitive: str
    object: int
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

    def to_json(self) -> dict:
        out = {
            "primitive": self.primitive,
            "object": self.object,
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
