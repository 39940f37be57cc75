"""What every command group of ``bt-search`` shares: exit status, argument types, backends."""

from __future__ import annotations

import argparse
from pathlib import Path

from bt_search.errors import UsageError

__all__ = [
    "EXIT_USAGE",
    "TREES_DIR",
    "add_backend_options",
    "backend_options",
    "heap_size_arg",
    "int_arg",
    "make_backend",
    "seed_arg",
]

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


SPLITS = ("train", "test", "all")
PERCEPTIONS = ("ground_truth", "image")


def add_backend_options(q: argparse.ArgumentParser, perception: bool = True) -> None:
    """``--split`` (and ``--perception``) for commands that make a simulated bin."""
    q.add_argument(
        "--split",
        choices=SPLITS,
        default=None,
        help="which models heaps are drawn from: the object set's training or test split, or "
        "all (the default)",
    )
    if perception:
        q.add_argument(
            "--perception",
            choices=PERCEPTIONS,
            default=None,
            help="ground_truth (the default: the paper's simulation) or image: the tree sees "
            "only noisy images and the target's reference views, as on a robot",
        )


def backend_options(args: argparse.Namespace) -> dict:
    """The backend keyword arguments that ``add_backend_options`` collected (given ones)."""
    return {
        k: getattr(args, k) for k in ("split", "perception") if getattr(args, k, None) is not None
    }


def make_backend(name: str, heap_size: int | None = None, **options):
    """The backend called ``name`` (made with ``options``); UsageError if there is none, it
    takes no such options, or it cannot hold the heap."""
    from backends import get_backend

    try:
        backend = get_backend(name, **options)
    except TypeError as e:
        raise UsageError(f"backend {name!r} does not take {sorted(options)}: {e}") from None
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
