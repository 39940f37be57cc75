"""Words in the leaves' messages: ``1 object``, ``3 objects``, and what an id names.

An id in a message is an object's (``object 5``) only where the tree's masks are the
heap's objects (ground truth); with image-only perception it is a mask's (``mask 2``, or
``mask 2 (object 5)`` once the backend says which object an action acted on). The rule
and the wording live in :mod:`bt_search.run.state` (``masks_are_objects``,
``object_words``), so the step records, the terminal and the traces say the same.
"""

from __future__ import annotations

from bt_search.run.state import acted_ids, masks_are_objects, object_words

__all__ = ["counted", "id_noun", "named"]


def counted(n: int, noun: str, plural: str | None = None) -> str:
    """``n`` and ``noun``, the plural (``noun + "s"`` unless given) for any n but 1."""
    return f"{n} {noun if n == 1 else plural or noun + 's'}"


def id_noun(obs: object) -> str:
    """What the ids of look ``obs`` are: ``object`` (ground truth) or ``mask``."""
    return "object" if masks_are_objects(obs) else "mask"


def named(obs: object, chosen: int, touched: int | None = None) -> str:
    """Id ``chosen`` of look ``obs`` in words: ``object 5`` with ground truth; with
    image-only perception ``mask 2``, or ``mask 2 (object 5)`` given the object the
    backend says the action touched."""
    return object_words(*acted_ids(obs, chosen, touched))
