"""``bt-search heaps generate`` and ``bt-search heaps show``: heap datasets on the command line.

See :mod:`bt_search.study.datasets` for the file format.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from bt_search.cli import common
from bt_search.cli.common import EXIT_USAGE, heap_size_arg, int_arg, make_backend, seed_arg
from bt_search.errors import DatasetError, UsageError
from bt_search.study.datasets import (
    HeapDataset,
    check_heaps,
    dataset_meta,
    drawn_from,
    generate_heaps,
    heap_seed,
    load_heaps,
    objects_spec,
    save_heaps,
)
from primitives.determinism import describe


class _HeapsError(Exception):
    """A user error in a ``heaps`` command: one line on stderr, exit status 2."""


def _usage_error(message: str) -> Exception:
    return _HeapsError(message)


def _reported(func: Any) -> Any:
    """Run a command, turning user errors into ``bt-search: error: ...`` and status 2
    (the heaps commands' own errors and unreadable datasets as well as ``UsageError``)."""

    def run(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except (_HeapsError, UsageError, DatasetError) as e:
            print(f"bt-search: error: {e}", file=sys.stderr)
            return EXIT_USAGE

    run.__doc__ = func.__doc__
    return run


def _load(file: str) -> tuple[HeapDataset, Any]:
    """The dataset in ``file``, every heap checked against its backend's models and world,
    and that backend (yours to close), made with the object set the heaps were drawn from."""
    try:
        ds = load_heaps(file)
        name = str(ds.meta.get("backend", "pybullet"))
        options = {}
        if name == "pybullet":
            options = common.with_objects({}, objects_spec(file, ds.meta))
        backend = make_backend(name, **options)
        try:
            return check_heaps(ds, backend), backend
        except BaseException:
            backend.close()
            raise
    except DatasetError as e:
        raise _usage_error(str(e)) from None


def _fractions(heaps: list[Any]) -> list[float]:
    return [h.target_visible_fraction for h in heaps if h.target_visible_fraction is not None]


def cmd_heaps_generate(args: argparse.Namespace) -> int:
    """Generate ``--count`` heaps and save them to ``--out``."""
    backend = make_backend(args.backend, args.size, **common.backend_options(args))
    t0 = time.perf_counter()
    try:
        heaps = generate_heaps(
            backend, args.size, args.count, args.seed, progress=True, workers=args.workers
        )
        meta = dataset_meta(backend, args.size, args.seed)
    except ValueError as e:
        raise _usage_error(str(e)) from None
    finally:
        backend.close()
    try:
        out = save_heaps(args.out, heaps, meta)
    except OSError as e:
        raise _usage_error(f"{args.out}: cannot write ({e.strerror or e})") from None
    seconds = time.perf_counter() - t0
    fr = _fractions(heaps)
    median = f"{np.median(fr):.2f}" if fr else "n/a"
    print(f"wrote {out}")
    print(
        f"{len(heaps)} heaps of {args.size} objects (seed {args.seed}): "
        f"median target visible fraction {median}, {seconds:.1f} s"
    )
    stamp = meta.get("object_set")
    if stamp:
        print(f"drawn from object set {stamp['name']} (digest {stamp['digest']})")
    return 0


def _summary(ds: HeapDataset, file: str) -> None:
    m = ds.meta
    heaps = ds.heaps
    sizes = sorted({len(h) for h in heaps})
    print(f"{file}: {m['format']} version {m['version']}")
    extra = ", ".join(
        f"{k} {m[k]}" for k in ("backend", "split", "object_set_size", "created_with") if k in m
    )
    if extra:
        print(f"  {extra}")
    stamp = drawn_from(m)
    digest = (
        f" (digest {stamp['digest']})"
        if stamp.get("digest")
        else " (the file has no stamp: it was written before heap files named their set)"
    )
    print(f"  object set {stamp['name']}{digest}")
    print(f"  made with {describe(m.get('environment'))}")
    size_text = ", ".join(map(str, sizes)) if sizes else str(m.get("heap_size"))
    print(f"  {len(heaps)} heaps of {size_text} objects")
    if heaps:
        seed = m.get("seed")
        derived = isinstance(seed, int) and seed >= 0
        derived = derived and all(h.seed == heap_seed(seed, i) for i, h in enumerate(heaps))
        if derived:
            print(f"  seeds: dataset seed {seed}; heap i has seed heap_seed({seed}, i)")
        else:
            print(f"  seeds: dataset seed {seed}; heap seeds as recorded (not all derived)")
    fr = _fractions(heaps)
    if fr:
        q1, med, q3 = np.quantile(fr, [0.25, 0.5, 0.75])
        hidden = sum(1 for f in fr if f == 0.0) / len(fr)
        print(
            f"  target visible fraction: median {med:.2f}, quartiles {q1:.2f} .. {q3:.2f}; "
            f"fully hidden {100 * hidden:.0f}%"
        )
    common = Counter(key for h in heaps for key in h.models).most_common(5)
    if common:
        n_models = len({key for h in heaps for key in h.models})
        shown = ", ".join(f"{k} ({n})" for k, n in common)
        print(f"  {n_models} distinct models; most common: {shown}")


def _show_heap(ds: HeapDataset, file: str, index: int, out: Path | None, backend: Any) -> None:
    heap = ds.heaps[index]
    vis = heap.target_visible_fraction
    vis_text = f", {100 * vis:.0f}% visible" if vis is not None else ""
    print(f"{file}: heap {index} of {len(ds)} (seed {heap.seed}), {len(heap)} objects")
    print(f"  target: object {heap.target} ({heap.models[heap.target]}){vis_text}")
    for i, key in enumerate(heap.models):
        x, y, z = heap.poses[i, :3]
        v = f"{100 * heap.visible_fraction[i]:3.0f}% visible" if heap.visible_fraction else ""
        mark = "  [target]" if i == heap.target else ""
        print(f"  {i:3d}  {key:28s} {v}  at ({x:+.3f}, {y:+.3f}, {z:.3f}) m{mark}")
    if out is None:
        return
    from bt_search.watch.pictures import draw_observation, write_png

    try:
        backend.reset(heap)
        obs = backend.observe()
    except ValueError as e:
        raise _usage_error(f"{file}: heap {index}: {e}") from None
    caption = f"heap {index}: target {heap.target}{vis_text}"
    try:
        write_png(out, draw_observation(obs, caption=caption))
    except OSError as e:
        why = f"cannot write {out} ({e.strerror})" if e.strerror else str(e)
        raise _usage_error(f"--out: {why}") from None
    print(f"picture: {out}")


def _picture_path(raw: str, index: int) -> Path:
    """Where ``--out RAW`` draws heap ``index``: ``heap_INDEX.png`` in the current directory
    (no value), inside RAW (an existing directory, a name ending in ``/``, or a new name
    without a suffix: made), or RAW itself (a ``.png`` name). Anything else, and a path
    through a file, is a one-line usage error, before anything is drawn."""
    name = f"heap_{index}.png"
    if raw == "":
        return Path(name)
    path = Path(raw)
    as_dir = path.is_dir() or raw.endswith(("/", os.sep)) or (not path.exists() and not path.suffix)
    if as_dir and path.exists() and not path.is_dir():
        raise _usage_error(f"--out {raw}: is a file, not a directory")
    out = path / name if as_dir else path
    if not as_dir and path.suffix.lower() != ".png":
        raise _usage_error(
            f"--out {raw}: a heap is drawn as PNG: give a file name ending in .png or a directory"
        )
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise _usage_error(f"--out {raw}: {parent} is a file, not a directory")
            if not os.access(parent, os.W_OK):
                raise _usage_error(f"--out {raw}: cannot write in {parent} (permission denied)")
            break
    return out


def cmd_heaps_show(args: argparse.Namespace) -> int:
    """Summarise a dataset, or show (and draw) one of its heaps."""
    if args.index is None and args.out is not None:
        raise _usage_error("--out draws one heap: give its INDEX")
    ds, backend = _load(args.file)
    try:
        if args.index is None:
            _summary(ds, args.file)
            return 0
        if not 0 <= args.index < len(ds):
            last = f" (0 .. {len(ds) - 1})" if len(ds) else ""
            raise _usage_error(
                f"heap index {args.index} is out of range: {args.file} has {len(ds)} heaps{last}"
            )
        out = None if args.out is None else _picture_path(args.out, args.index)
        _show_heap(ds, args.file, args.index, out, backend)
        return 0
    finally:
        backend.close()


def add_heaps_commands(sub: Any) -> None:
    """Add ``heaps generate`` and ``heaps show`` to the ``bt-search`` subcommands ``sub``."""
    _count = int_arg("count", minimum=1)
    _index = int_arg("heap index")

    h = sub.add_parser("heaps", help="generate and inspect heap datasets")
    hs = h.add_subparsers(dest="heaps_command", required=True, metavar="COMMAND")

    g = hs.add_parser("generate", help="generate K heaps of N objects into one file")
    g.add_argument("--size", type=heap_size_arg, default=15, metavar="N", help="objects per heap")
    g.add_argument("--count", type=_count, required=True, metavar="K", help="number of heaps")
    g.add_argument("--seed", type=seed_arg, default=0, metavar="S", help="dataset seed")
    g.add_argument("--out", required=True, metavar="FILE", help="JSON Lines file (.gz: compressed)")
    g.add_argument("--backend", default="pybullet")
    common.add_backend_options(g, perception=False)
    g.add_argument(
        "--workers",
        type=int_arg("workers", minimum=1),
        default=os.cpu_count() or 1,
        metavar="W",
        help="processes generating heaps (default: one per core)",
    )
    g.set_defaults(func=_reported(cmd_heaps_generate))

    s = hs.add_parser("show", help="summarise a dataset, or show one heap (INDEX)")
    s.add_argument("file", metavar="FILE")
    s.add_argument("index", type=_index, nargs="?", metavar="INDEX")
    s.add_argument(
        "--out",
        nargs="?",
        const="",
        metavar="PNG|DIR",
        help="draw heap INDEX into a .png file, or as heap_INDEX.png into a directory "
        "(default: heap_INDEX.png in the current directory)",
    )
    s.set_defaults(func=_reported(cmd_heaps_show))
