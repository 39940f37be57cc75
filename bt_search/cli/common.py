"""What every command group of ``bt-search`` shares: exit status, argument types, backends."""

from __future__ import annotations

import argparse
from pathlib import Path

from bt_search.errors import UsageError

__all__ = ["EXIT_USAGE", "TREES_DIR", "heap_size_arg", "int_arg", "make_backend", "seed_arg"]

TREES_DIR = Path(__file__).resolve().parents[2] / "trees"
EXIT_USAGE = 2


def int_arg(what: str, minimum: int | None = None):
    """An argparse ``type`` for an integer named ``what`` (in its error messages)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be an integer, got {text!r}") from None
        if minimum is not None and value < minimum:
            raise argparse.ArgumentTypeError(f"{what} must be >= {minimum}, got {value}")
        return value

    return parse


seed_arg = int_arg("seed", minimum=0)
heap_size_arg = int_arg("heap size")  # its range is the backend's, checked with the backend


def make_backend(name: str, heap_size: int | None = None):
    """The backend called ``name``; UsageError if there is none or it cannot hold the heap."""
    from backends import get_backend

    try:
        backend = get_backend(name)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if heap_size is not None:
        limit = getattr(backend, "max_heap_size", None)
        if heap_size < 1 or (limit is not None and heap_size > limit):
            backend.close()
            if heap_size < 1:
                raise UsageError(f"heap size must be at least 1, got {heap_size}")
            raise UsageError(f"heap size {heap_size} is larger than the bin holds (max {limit})")
    return backend
