"""The supervisor service of ``human_select`` (docs/traces.md#human-supervisor).

A supervisor is passed to ``tree.setup(supervisor=...)`` like the planner. The leaf
posts a :class:`Question` with :meth:`Supervisor.ask` and polls for a :class:`Choice`
with :meth:`Supervisor.poll`, which never blocks: the answer arrives from another thread
(the live page's ``POST /choose``, a terminal reader) through :meth:`Supervisor.offer`,
or at once from a scripted clicker.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np

PRIMITIVES = ("grasp", "push", "give_up")


@dataclass(frozen=True)
class Choice:
    """An object id and a primitive (``grasp``, ``push``), or ``give_up`` (no object).

    ``region`` (u0, v0, u1, v1), pixels of the look: the rectangle the person drew, when
    the object was chosen by a region (:func:`object_in_region`) rather than a click."""

    object: int | None
    primitive: str
    region: tuple[int, int, int, int] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if self.primitive not in PRIMITIVES:
            raise ValueError(f"primitive must be one of {', '.join(PRIMITIVES)}")
        if self.primitive != "give_up" and not isinstance(self.object, int):
            raise ValueError(f"{self.primitive} needs an integer object id")


@dataclass(frozen=True)
class Question:
    """What the person sees: the visible objects (id -> visible area in pixels), the
    recognised target, the last executed step and the choice just rejected, if any.
    ``masks`` (id -> boolean image, the tree's visible masks) lets a drawn region be
    mapped to an object (:func:`object_in_region`); it is not sent to the page."""

    visible: dict[int, int]
    target_id: int | None
    last_step: tuple[int, str, str] | None = None  # object, primitive, outcome
    rejected: tuple[Choice, str] | None = None  # the choice and why
    step: int = 0
    masks: dict[int, np.ndarray] | None = field(default=None, compare=False, repr=False)

    def to_json(self) -> dict:
        return {
            "visible": sorted(self.visible),
            "areas": {str(k): v for k, v in self.visible.items()},
            "target_id": self.target_id,
            "last_step": list(self.last_step) if self.last_step else None,
            "rejected": (
                {
                    "object": self.rejected[0].object,
                    "primitive": self.rejected[0].primitive,
                    "why": self.rejected[1],
                }
                if self.rejected
                else None
            ),  # fmt: skip
            "step": self.step,
        }


def parse_region(value: object) -> tuple[int, int, int, int]:
    """``[u0, v0, u1, v1]``: two opposite corners of a rectangle in pixels of the look
    (any order); ValueError if it is not four numbers."""
    if not isinstance(value, list | tuple) or len(value) != 4:
        raise ValueError("region must be [u0, v0, u1, v1] (pixels of the look)")
    if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value):
        raise ValueError("region must be four numbers")
    if not all(np.isfinite(float(x)) for x in value):
        raise ValueError("region must be four finite numbers")
    u0, v0, u1, v1 = (int(np.floor(float(x))) for x in value)
    return min(u0, u1), min(v0, v1), max(u0, u1), max(v0, v1)


def object_in_region(
    masks: dict[int, np.ndarray], region: tuple[int, int, int, int]
) -> tuple[int | None, dict[int, int]]:
    """The visible object whose mask has the most pixels inside ``region`` (columns u0..u1,
    rows v0..v1, both ends included; :func:`parse_region`), ties to the smaller id, and
    every overlapping object's pixel count; None if the region overlaps no mask."""
    u0, v0, u1, v1 = region
    overlap: dict[int, int] = {}
    for oid, mask in masks.items():
        h, w = mask.shape[:2]
        rows = slice(max(0, v0), max(0, min(h, v1 + 1)))
        n = int(np.count_nonzero(mask[rows, max(0, u0) : max(0, min(w, u1 + 1))]))
        if n:
            overlap[int(oid)] = n
    if not overlap:
        return None, overlap
    return min(overlap, key=lambda i: (-overlap[i], i)), overlap


@dataclass
class Supervisor:
    """Answers arrive on a queue from any thread; :meth:`poll` takes one without waiting.

    Answers offered while no question is open are dropped (a late click does not steer
    the next timestep)."""

    name: str = "supervisor"
    question: Question | None = None
    rejected: tuple[Choice, str] | None = None  # set by the leaf, shown with the next question
    gave_up: bool = False  # set by the leaf: it asks no more
    _answers: queue.SimpleQueue = field(default_factory=queue.SimpleQueue, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def ask(self, question: Question) -> None:
        with self._lock:
            self.question = question

    def poll(self) -> Choice | None:
        try:
            choice = self._answers.get_nowait()
        except queue.Empty:
            return None
        with self._lock:
            self.question = None
        return choice

    def offer(self, choice: Choice) -> bool:
        """Hand in a choice; False if no question is open."""
        with self._lock:
            if self.question is None:
                return False
        self._answers.put(choice)
        return True

    def current(self) -> Question | None:
        with self._lock:
            return self.question


class ScriptedSupervisor(Supervisor):
    """``script:largest_visible_target_first``: a clicker that follows a visible rule.

    The target if it is visible, else the largest visible mask; grasp it, but push it if
    its grasp failed in the previous timestep. A rejected choice (no valid action) is
    not made again in the same timestep: the other primitive, then the next object by
    visible area. It answers as soon as it is asked."""

    RULES = ("largest_visible_target_first",)

    def __init__(self, rule: str = "largest_visible_target_first") -> None:
        if rule not in self.RULES:
            raise ValueError(f"unknown script {rule!r} (scripts: {', '.join(self.RULES)})")
        super().__init__(name=f"script:{rule}")
        self._tried: tuple[int, set[Choice]] = (-1, set())

    def ask(self, question: Question) -> None:
        super().ask(question)
        if self._tried[0] != question.step:
            self._tried = (question.step, set())
        if question.rejected is not None:
            self._tried[1].add(question.rejected[0])
        self.offer(self.decide(question, self._tried[1]))

    @staticmethod
    def decide(q: Question, tried: set[Choice] = frozenset()) -> Choice:
        others = sorted(
            (i for i in q.visible if i != q.target_id), key=lambda i: (-q.visible[i], i)
        )
        order = ([q.target_id] if q.target_id in q.visible else []) + others
        for oid in order:
            prims = ["grasp", "push"]
            if q.last_step is not None:
                obj, prim, outcome = q.last_step
                if obj == oid and prim != "push" and outcome != "lifted":
                    prims.reverse()
            for prim in prims:
                if Choice(oid, prim) not in tried:
                    return Choice(oid, prim)
        return Choice(None, "give_up")


def scripted_supervisor(spec: str) -> ScriptedSupervisor:
    """A fresh clicker for ``script:RULE`` (one an episode: it remembers the timestep's
    refused choices); ValueError for another spec or an unknown rule."""
    kind, _, rule = spec.partition(":")
    if kind != "script" or not rule:
        raise ValueError(f"{spec!r} is not script:RULE")
    return ScriptedSupervisor(rule)


def parse_choice(text: str) -> Choice:
    """``"ID grasp|push"`` (``g``/``p`` too; the primitive defaults to grasp) or
    ``q``/``give up``. ValueError if it is neither."""
    words = text.strip().lower().split()
    if not words:
        raise ValueError("empty answer")
    if words[0] in ("q", "quit", "give_up", "give"):
        return Choice(None, "give_up")
    try:
        oid = int(words[0])
    except ValueError:
        raise ValueError(f"{words[0]!r} is not an object id") from None
    prim = words[1] if len(words) > 1 else "grasp"
    prim = {"g": "grasp", "p": "push"}.get(prim, prim)
    if prim not in ("grasp", "push"):
        raise ValueError(f"{prim!r}: say grasp or push")
    return Choice(oid, prim)


class TerminalSupervisor(Supervisor):
    """``--supervisor terminal``: prints each question and reads ``ID grasp|push`` lines
    from ``stream`` (stdin) in a daemon reader thread, so the tree never blocks."""

    def __init__(self, stream: TextIO, out: TextIO) -> None:
        super().__init__(name="terminal")
        self.out = out
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def ask(self, question: Question) -> None:
        super().ask(question)
        q = question
        ids = ", ".join(f"{i}{' (target)' if i == q.target_id else ''}" for i in sorted(q.visible))
        if q.rejected is not None:
            print(f"supervisor: not possible: {q.rejected[1]}", file=self.out)
        print(f"supervisor: visible objects: {ids or 'none'}", file=self.out)
        print("supervisor: choose 'ID grasp' or 'ID push' (q gives up)", file=self.out, flush=True)

    def _read(self, stream: TextIO) -> None:
        for line in stream:
            if not line.strip():
                continue
            try:
                choice = parse_choice(line)
            except ValueError as e:
                print(f"supervisor: {e}", file=self.out, flush=True)
                continue
            self._answers.put(choice)  # typed ahead: answers the next question
        self._answers.put(Choice(None, "give_up"))  # end of input
