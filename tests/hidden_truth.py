"""The guard of the tests that prove a leaf never reads the simulator's hidden truth: while
``state["on"]``, reading an object's pose (but those of the ids in ``state["visible"]``) or
its amodal mask, or (``target_id=True``) the ground truth's target id, raises."""

from __future__ import annotations

from primitives.types import GroundTruth, ObjectState


def guard_hidden_truth(monkeypatch, who: str, target_id: bool = False) -> dict:
    """Install the raising accessors (``who`` names the reader in the error); returns the
    state that switches them: ``on``, ``visible`` (ids whose pose may be read) and
    ``ticks`` (counted by :func:`guard_while_ticking`)."""
    state = {"on": False, "visible": set(), "ticks": 0}

    def get_pose(self):
        if state["on"] and self.id not in state["visible"]:
            raise AssertionError(f"{who} read the pose of object {self.id}")
        return self.__dict__["pose"]

    def set_pose(self, value):
        self.__dict__["pose"] = value

    def get_amodal(self):
        if state["on"]:
            raise AssertionError(f"{who} read the amodal mask of object {self.id}")
        if "amodal" not in self.__dict__:
            self.__dict__["amodal"] = self.silhouette()
        return self.__dict__["amodal"]

    monkeypatch.setattr(ObjectState, "pose", property(get_pose, set_pose), raising=False)
    monkeypatch.setattr(ObjectState, "amodal", property(get_amodal))
    if target_id:

        def get_target(self):
            if state["on"]:
                raise AssertionError(f"{who} read the ground truth's target id")
            return self.__dict__["target_id"]

        def set_target(self, value):
            self.__dict__["target_id"] = value

        prop = property(get_target, set_target)
        monkeypatch.setattr(GroundTruth, "target_id", prop, raising=False)
    return state


def guard_while_ticking(monkeypatch, state: dict, cls, when=None, visible=None) -> None:
    """Switch the guard on while a ``cls`` leaf ticks (where ``when(leaf)``, default
    always), with ``visible(leaf)`` the ids whose pose it may read (default none)."""
    update = cls.update

    def guarded_update(self):
        if when is not None and not when(self):
            return update(self)
        state["on"], state["ticks"] = True, state["ticks"] + 1
        state["visible"] = set(visible(self)) if visible is not None else set()
        try:
            return update(self)
        finally:
            state["on"], state["visible"] = False, set()

    monkeypatch.setattr(cls, "update", guarded_update)
