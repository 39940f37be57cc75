"""Where precomputed data is kept between runs (grasp sets, object models)."""

from __future__ import annotations

import os
import re
import zlib
from collections.abc import Iterable
from pathlib import Path


def cache_dir() -> Path:
    """The cache directory: ``BT_SEARCH_CACHE`` if set, else ``$XDG_CACHE_HOME/bt_search``
    (``~/.cache/bt_search``). Everything in it can be deleted; it is rebuilt on use."""
    env = os.environ.get("BT_SEARCH_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "bt_search"


def computation_tag(
    sources: Iterable[Path], libraries: Iterable[str] = ("numpy", "scipy", "trimesh", "pybullet")
) -> str:
    """8 hex digits that change with the bytes of ``sources`` (the modules that compute a
    cached thing), the versions of ``libraries`` and the CPU kernels in use (pinned or
    native, ``primitives.determinism``): a cache entry made by other code, other libraries
    or other kernels is never read."""
    from importlib.metadata import PackageNotFoundError, version

    from primitives.determinism import kernel_tag

    crc = 0
    for path in sources:
        crc = zlib.crc32(Path(path).read_bytes(), crc)
    versions = []
    for dist in libraries:
        try:
            versions.append(version(dist))
        except PackageNotFoundError:
            versions.append(None)
    crc = zlib.crc32(repr((versions, kernel_tag())).encode(), crc)
    return f"{crc & 0xFFFFFFFF:08x}"


def file_stem(key: str) -> str:
    """A file-name-safe stem for the cache entry of ``key`` (a model key, say): its readable
    characters, then the crc32 of the whole key (so distinct keys never share a stem)."""
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", key).strip("._") or "mesh"
    return f"{s[:80]}-{zlib.crc32(key.encode('utf-8')) & 0xFFFFFFFF:08x}"
