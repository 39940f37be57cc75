"""Worlds a search tree acts on, found by name.

``get_backend("pybullet", **kwargs)`` builds one. Built-in backends are listed in
``BUILTIN``; others register under the entry-point group ``bt_search.backends`` (the
value is ``module:attribute`` of a class or factory taking keyword arguments).
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any

import primitives  # noqa: F401  first, so CPU kernels are pinned before numpy loads

ENTRY_POINT_GROUP = "bt_search.backends"
BUILTIN: dict[str, str] = {
    "pybullet": "backends.pybullet:PybulletBackend",
    "yumi": "backends.yumi:YumiBackend",
}


def _load(target: str) -> Callable[..., Any]:
    module, _, attr = target.partition(":")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def available_backends() -> dict[str, str]:
    """Backend names and where they live (``module:attribute``), built-ins first."""
    found = dict(BUILTIN)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        found.setdefault(ep.name, ep.value)
    return found


def get_backend(name: str, **kwargs: Any) -> Any:
    """A new backend called ``name``, constructed with ``kwargs``.

    Raises ValueError for an unknown name, with a did-you-mean suggestion.
    """
    known = available_backends()
    if name not in known:
        msg = f"unknown backend {name!r} (known: {', '.join(sorted(known))})"
        close = difflib.get_close_matches(str(name), list(known), n=1)
        if close:
            msg += f"; did you mean {close[0]!r}?"
        raise ValueError(msg)
    return _load(known[name])(**kwargs)


__all__ = ["ENTRY_POINT_GROUP", "available_backends", "get_backend"]
