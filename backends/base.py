"""The Backend protocol: a world a search tree acts on (simulated bin or real robot)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

from primitives.types import Action, Observation

Outcome = Literal["lifted", "moved", "nothing", "collision", "dropped"]


@dataclass(frozen=True)
class ActionResult:
    """What one action did.

    outcome: ``lifted`` (the grasped object left the bin in the gripper), ``moved``
    (a push moved the object it was for), ``nothing`` (the action did not do what it was
    for: a failed grasp, or a push that left its object where it was, even if it nudged
    others), ``collision`` (the tool could not reach its pose), ``dropped`` (grasped, lost
    on the way out). ``removed``: ids of every object that left the bin during the action
    (the lifted one included). ``duration_s``: simulated or robot time of the action.
    ``message``: why, in words a person can read in a trace. ``touched``: the id of the
    object the action physically acted on, where the backend knows it (a simulation; with
    image-only perception an action names a mask, not an object). ``displacement``: how
    far (m) the action moved the object it was for, where the backend measures it (the
    simulation, for pushes: the centre of mass from before the push to after the heap
    settled; a robot may estimate it from depth images); None where it is not measured,
    so a backend written before this field needs no change.
    """

    action: Action
    outcome: Outcome
    removed: tuple[int, ...] = ()
    lifted: int | None = None
    duration_s: float = 0.0
    message: str = ""
    touched: int | None = None
    displacement: float | None = None


@dataclass(frozen=True)
class BackendStatus:
    """What the world says about the search: None where it cannot know (a real robot).

    ``target_id`` the true target's object id (a simulation knows it; the tree may not).
    """

    target_extracted: bool
    target_in_bin: bool | None
    objects_in_bin: int | None
    target_id: int | None = None


@runtime_checkable
class Backend(Protocol):
    """A world: reset to a heap, look, act (asynchronously), report status."""

    name: str

    def reset(self, heap: object) -> None: ...

    def observe(self) -> Observation: ...

    def start(self, action: Action) -> None:
        """Begin executing ``action``; returns at once."""
        ...

    def poll(self) -> ActionResult | None:
        """The result of the running action, or None while it still runs."""
        ...

    def status(self) -> BackendStatus: ...

    def close(self) -> None: ...

    # optional: ``cancel()`` stops the running action as soon as it safely can (a robot
    # finishes its current motion and sends nothing more); ``execute`` calls it when the
    # tree stops it mid-action. A backend whose actions complete inside ``start`` needs none.
