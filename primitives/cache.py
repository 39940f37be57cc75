"""Where precomputed data is kept between runs (grasp sets, object models)."""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """The cache directory: ``BT_SEARCH_CACHE`` if set, else ``$XDG_CACHE_HOME/bt_search``
    (``~/.cache/bt_search``). Everything in it can be deleted; it is rebuilt on use."""
    env = os.environ.get("BT_SEARCH_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "bt_search"
