"""Heap datasets: many heaps generated once, saved to one file, loaded for benchmarks.

File format (``FORMAT = "bt_search.heaps"``, ``VERSION = 1``): JSON Lines, UTF-8, one JSON
object per line, each line ending in ``\\n``.

- line 1, the header: ``{"format": "bt_search.heaps", "version": 1, "count": K,
  "heap_size": N, "seed": S, "backend": "pybullet", "created_with": "bt_search 0.1.0",
  "object_set_size": M, "object_set": {"name": "convex", "digest": "..."}, "split": "all",
  "environment": {...}, ...}`` (``environment``: where the heaps were made,
  :func:`primitives.determinism.environment`; ``object_set``: the set the heaps were drawn
  from, the backend's ``object_set_stamp()``; a file without it, as every file written
  before the stamp, was drawn from the ``convex`` set);
- lines 2..K+1, one heap each: :meth:`Heap.to_dict` plus ``"index"`` (0-based, in order).
  Floats are written with ``repr`` precision, so poses load back bit for bit.

Heap ``i`` of a dataset with seed ``S`` was generated from :func:`heap_seed` ``(S, i)``,
recorded in its ``"seed"``, so any one heap can be regenerated alone.

A file whose name ends in ``.gz`` is gzip-compressed (the same lines inside); any other
name is plain text. Files are written to a temporary file beside the target and renamed
into place, so a reader never sees half a dataset.
"""

from __future__ import annotations

import contextlib
import gzip
import json
import os
import sys
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from backends.pybullet.heaps import Heap
from backends.pybullet.objects import UNSTAMPED_OBJECT_SET
from bt_search.errors import DatasetError
from bt_search.study.workers import one_thread_env
from primitives.determinism import environment

FORMAT = "bt_search.heaps"
VERSION = 1

_HEAP_KEYS = ("index", "seed", "models", "poses", "target")


@dataclass
class HeapDataset:
    """Heaps loaded from ``path`` with the file's header (``format``, ``version``, ...)."""

    path: Path
    heaps: list[Heap]
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.heaps)

    def __getitem__(self, index: int) -> Heap:
        return self.heaps[index]

    def __iter__(self) -> Iterator[Heap]:
        return iter(self.heaps)


def heap_seed(dataset_seed: int, index: int) -> int:
    """The seed of heap ``index`` in a dataset with seed ``dataset_seed`` (a 32-bit int).

    Well mixed (numpy ``SeedSequence``), so neighbouring heaps and neighbouring datasets
    share no random stream.
    """
    if dataset_seed < 0 or index < 0:
        raise ValueError(f"seed and index must be >= 0, got {dataset_seed}, {index}")
    return int(np.random.SeedSequence([int(dataset_seed), int(index)]).generate_state(1)[0])


_GEN: dict[str, Any] = {}


def _gen_init(backend_name: str, options: dict) -> None:
    from backends import get_backend

    _GEN["backend"] = get_backend(backend_name, **options)


def _gen_one(job: tuple[int, int]) -> Heap:
    # a generation worker only sends heaps back: its backend need not be reset to each
    return _GEN["backend"].generate_heap(*job, reset=False)


def generate_heaps(
    backend: Any,
    size: int,
    count: int,
    seed: int,
    progress: bool = False,
    workers: int = 1,
) -> list[Heap]:
    """``count`` heaps of ``size`` objects; heap ``i`` from ``heap_seed(seed, i)``.

    ``backend`` is anything with ``generate_heap(n, seed)`` (it is left reset to the last
    heap). With ``workers`` > 1 the heaps are made in that many processes, each with its
    own backend of the same ``name``, ``split`` and object set (``object_set_spec``; the
    heaps are the same: each depends only on its seed; a set that no name opens, made in
    Python, is generated in this process). ``progress`` shows a tqdm bar on stderr.
    Raises ValueError for a bad size.
    """
    from tqdm import tqdm

    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    jobs = [(size, heap_seed(seed, i)) for i in range(count)]
    bar = dict(desc="heaps", unit="heap", file=sys.stderr, disable=not progress, total=count)
    if hasattr(backend, "object_set_spec") and backend.object_set_spec is None:
        workers = 1  # a set made in Python: another process could not open it again
    if workers <= 1 or count <= 1:
        return [backend.generate_heap(*job) for job in tqdm(jobs, **bar)]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    name = getattr(backend, "name", None)
    if not isinstance(name, str):
        raise ValueError("parallel heap generation needs a backend with a registered name")
    options = {"split": backend.split} if hasattr(backend, "split") else {}
    if hasattr(backend, "object_set_spec"):
        options["object_set"] = backend.object_set_spec  # the same set, opened again there
    first = backend.generate_heap(*jobs[0])  # a bad size fails here, before any process
    with (
        one_thread_env(),
        ProcessPoolExecutor(
            max_workers=min(workers, count - 1),
            mp_context=mp.get_context("spawn"),
            initializer=_gen_init,
            initargs=(name, options),
        ) as pool,
    ):
        bar["initial"] = 1
        return [first, *tqdm(pool.map(_gen_one, jobs[1:], chunksize=4), **bar)]


def dataset_meta(backend: Any, size: int, seed: int) -> dict[str, Any]:
    """Header fields describing heaps generated by ``backend`` (count is added on save)."""
    from bt_search import __version__

    meta: dict[str, Any] = {
        "heap_size": int(size),
        "seed": int(seed),
        "backend": getattr(backend, "name", type(backend).__name__),
        "created_with": f"bt_search {__version__}",
        "environment": environment(),
    }
    object_set = getattr(backend, "object_set", None)
    if object_set is not None:
        meta["object_set_size"] = len(object_set)
    stamp = getattr(backend, "object_set_stamp", None)
    if stamp is not None:
        meta["object_set"] = stamp()
    split = getattr(backend, "split", None)
    if split is not None:
        meta["split"] = split
    return meta


def _open(path: Path, mode: str) -> IO[str]:
    if path.name.endswith(".gz"):
        return gzip.open(path, mode + "t", encoding="utf-8")  # type: ignore[return-value]
    return open(path, mode, encoding="utf-8", newline="\n")  # noqa: SIM115


def save_heaps(path: str | Path, heaps: Iterable[Heap], meta: dict[str, Any]) -> Path:
    """Write ``heaps`` to ``path`` (see the module docstring), atomically; returns the path.

    ``meta`` goes into the header; ``format``, ``version`` and ``count`` are set here.
    Parent directories are created.
    """
    path = Path(path)
    heaps = list(heaps)
    header = {
        "format": FORMAT,
        "version": VERSION,
        **{k: v for k, v in meta.items() if k not in ("format", "version", "count")},
        "count": len(heaps),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [json.dumps(header, allow_nan=False)]
    lines += [json.dumps({"index": i, **h.to_dict()}, allow_nan=False) for i, h in enumerate(heaps)]
    data = ("\n".join(lines) + "\n").encode("utf-8")
    if path.name.endswith(".gz"):
        data = gzip.compress(data, mtime=0)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_name, 0o666 & ~umask)  # mkstemp makes it owner-only; a dataset is shared
        os.replace(tmp_name, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp_name)
        raise
    return path


def _parse_heap(path: Path, lineno: int, text: str, index: int, size: Any) -> Heap:
    def bad(message: str) -> DatasetError:
        return DatasetError(path, message, lineno)

    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise bad(f"bad JSON ({e.msg} at column {e.colno})") from None
    if not isinstance(d, dict):
        raise bad(f"a heap must be a JSON object, got {type(d).__name__}")
    for key in _HEAP_KEYS:
        if key not in d:
            raise bad(f"heap has no {key!r}")
    if d["index"] != index:
        raise bad(f"heap index {d['index']!r}, expected {index}")
    models = d["models"]
    if not isinstance(models, list) or not all(isinstance(m, str) for m in models):
        raise bad("'models' must be a list of model names")
    try:
        poses = np.asarray(d["poses"], dtype=np.float64)
    except (TypeError, ValueError):
        raise bad("'poses' must be a list of rows of 7 numbers") from None
    if poses.shape != (len(models), 7):
        raise bad(f"'poses' must have shape ({len(models)}, 7), got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise bad("'poses' has a value that is not a finite number")
    if isinstance(size, int) and len(models) != size:
        raise bad(f"heap has {len(models)} objects, the header says heap_size {size}")
    for key in ("seed", "target"):
        if not isinstance(d[key], int) or isinstance(d[key], bool):
            raise bad(f"{key!r} must be an integer, got {d[key]!r}")
    vis = d.get("visible_fraction", [])
    if not isinstance(vis, list) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in vis
    ):
        raise bad("'visible_fraction' must be a list of numbers")
    try:
        return Heap.from_dict(d)
    except (ValueError, TypeError, KeyError) as e:
        raise bad(str(e)) from None


def load_heaps(path: str | Path) -> HeapDataset:
    """Read a dataset written by :func:`save_heaps` (plain or ``.gz``).

    Raises :class:`DatasetError` (and nothing else) for a missing, empty, truncated or
    corrupt file, a file of another format, or another version.
    """
    path = Path(path)
    heaps: list[Heap] = []
    header: dict[str, Any] | None = None
    count = 0
    lineno = 0
    try:
        with _open(path, "r") as f:
            for lineno, line in enumerate(f, 1):  # noqa: B007 (lineno is used after the loop)
                complete = line.endswith("\n")
                text = line.rstrip("\n")
                if lineno == 1:
                    header = _parse_header(path, text)
                    count = header["count"]
                    continue
                if len(heaps) == count:
                    raise DatasetError(
                        path, f"more heaps than the header's count ({count})", lineno
                    )
                if not complete:
                    try:
                        json.loads(text)
                    except json.JSONDecodeError:
                        raise DatasetError(
                            path,
                            f"truncated: the last line is cut off (expected {count} heaps, "
                            f"found {len(heaps)} complete)",
                            lineno,
                        ) from None
                if not text.strip():
                    raise DatasetError(path, "blank line where a heap should be", lineno)
                heaps.append(_parse_heap(path, lineno, text, len(heaps), header["heap_size"]))
    except FileNotFoundError:
        raise DatasetError(path, "no such file") from None
    except IsADirectoryError:
        raise DatasetError(path, "is a directory, not a heap dataset") from None
    except UnicodeDecodeError:
        raise DatasetError(path, "not a heap dataset (not UTF-8 text)", lineno + 1) from None
    except (gzip.BadGzipFile, EOFError, OSError) as e:
        kind = "a damaged gzip file" if path.name.endswith(".gz") else "unreadable"
        raise DatasetError(path, f"{kind} ({e})") from None
    if header is None:
        raise DatasetError(path, "empty file (no header line)")
    if len(heaps) < count:
        raise DatasetError(
            path, f"truncated (expected {count} heaps, found {len(heaps)})", max(lineno, 1)
        )
    return HeapDataset(path=path, heaps=heaps, meta=header)


def drawn_from(meta: dict[str, Any]) -> dict[str, Any]:
    """The object-set stamp of a heap file's header ``meta``: ``{"name", "digest"}`` (and
    ``path`` for a user's set), or ``{"name": "convex"}`` for a file without one (every
    file written before the stamp was drawn from the convex set)."""
    stamp = meta.get("object_set")
    if isinstance(stamp, dict) and isinstance(stamp.get("name"), str):
        return stamp
    return {"name": UNSTAMPED_OBJECT_SET}


def _stamp_text(stamp: dict[str, Any]) -> str:
    digest = stamp.get("digest")
    how = f"digest {digest}" if digest else "a file without an object-set stamp"
    return f"{stamp['name']!r} ({how})"


def objects_spec(path: str | Path, meta: dict[str, Any]) -> str:
    """What ``--objects`` gives the set the heap file ``path`` (header ``meta``) was
    drawn from: a built-in set's name, or the absolute path of a user's folder or file.
    :class:`DatasetError` if that folder or file is gone."""
    stamp = drawn_from(meta)
    where = stamp.get("path")
    if where is None:
        return str(stamp["name"])
    if not Path(where).exists():
        raise DatasetError(
            path,
            f"its heaps were drawn from object set {_stamp_text(stamp)}, and {where} is gone:"
            " pass --objects with the folder of those meshes",
        )
    return str(where)


def check_object_set(path: str | Path, meta: dict[str, Any], backend: Any) -> None:
    """Raise :class:`DatasetError` (one line naming both sets) if the heap file ``path``
    (header ``meta``) was drawn from another object set than ``backend``'s
    (``backend.object_set_stamp()``; a backend without one is not checked). Two stamps
    with digests are the same set when their digests are (a user's folder may have
    moved); an unstamped file is the convex set's, whatever its digest."""
    stamp_of = getattr(backend, "object_set_stamp", None)
    if stamp_of is None:
        return
    drawn, now = drawn_from(meta), stamp_of()
    if drawn.get("digest") and now.get("digest"):
        same = drawn["digest"] == now["digest"]
    else:
        same = drawn["name"] == now["name"]
    if same:
        return
    if drawn["name"] == now["name"] or (drawn.get("path") and drawn.get("path") == now.get("path")):
        what = "its meshes or manifest" if drawn.get("path") else "the code that builds them"
        raise DatasetError(
            path,
            f"its heaps were drawn from object set {_stamp_text(drawn)}, whose models have"
            f" changed since ({what}): it is now {_stamp_text(now)}; restore them, or draw"
            " the heaps again",
        )
    raise DatasetError(
        path,
        f"its heaps were drawn from object set {_stamp_text(drawn)}, not {_stamp_text(now)}:"
        f" pass --objects {drawn['name']}",
    )


def check_heaps(dataset: HeapDataset, backend: Any) -> HeapDataset:
    """Raise :class:`DatasetError` naming the file, the line and the object if a heap of
    ``dataset`` cannot be loaded into ``backend``: drawn from another object set
    (:func:`check_object_set`), an unknown model, a pose that is no resting pose
    (``backend.check_heap``); returns ``dataset``. Run before any episode."""
    check_object_set(dataset.path, dataset.meta, backend)
    check = getattr(backend, "check_heap", None)
    if check is None:
        return dataset
    for i, heap in enumerate(dataset.heaps):
        try:
            check(heap)
        except ValueError as e:
            raise DatasetError(dataset.path, f"heap {i}: {e}", line=i + 2) from None
    return dataset


def read_header(path: str | Path) -> dict[str, Any]:
    """The header (line 1) of the heap file ``path``, without reading its heaps;
    :class:`DatasetError` as :func:`load_heaps` raises it for a file that is none."""
    path = Path(path)
    try:
        with _open(path, "r") as f:
            first = f.readline()
    except FileNotFoundError:
        raise DatasetError(path, "no such file") from None
    except IsADirectoryError:
        raise DatasetError(path, "is a directory, not a heap dataset") from None
    except UnicodeDecodeError:
        raise DatasetError(path, "not a heap dataset (not UTF-8 text)", 1) from None
    except (gzip.BadGzipFile, EOFError, OSError) as e:
        kind = "a damaged gzip file" if path.name.endswith(".gz") else "unreadable"
        raise DatasetError(path, f"{kind} ({e})") from None
    if not first:
        raise DatasetError(path, "empty file (no header line)")
    return _parse_header(path, first.rstrip("\n"))


def _parse_header(path: Path, text: str) -> dict[str, Any]:
    try:
        header = json.loads(text)
    except json.JSONDecodeError:
        raise DatasetError(
            path, f"not a heap dataset (line 1 is not a JSON {FORMAT!r} header)"
        ) from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        fmt = header.get("format") if isinstance(header, dict) else None
        raise DatasetError(path, f"not a heap dataset (format {fmt!r}, expected {FORMAT!r})", 1)
    version = header.get("version")
    if version != VERSION:
        raise DatasetError(
            path,
            f"version {version!r} is not supported by this bt_search (reads version {VERSION})",
        )
    count = header.get("count")
    if not isinstance(count, int) or isinstance(count, bool) or count < 0:
        raise DatasetError(path, f"header 'count' must be an integer >= 0, got {count!r}", 1)
    header.setdefault("heap_size", None)
    return header
