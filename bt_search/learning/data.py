"""What every data set shares: seeded scenes from the simulator, shard files, metadata.

A data set is a folder: ``meta.json`` (kind, count, seed, split, the object set's stamp,
the command and the environment stamp) and ``shard_NNN.npz`` files of arrays. Everything
in it is a function of the seed: :func:`scenes` draws scene ``i`` from ``(seed, i)`` alone.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from bt_search.errors import UsageError
from primitives.determinism import environment

META = "meta.json"
SCENE_SIZES = (4, 20)
"""Objects per heap of a training or evaluation scene (inclusive range)."""
MODELS_OBJECT_SET = "concave"
"""The object set the shipped models (``models/*.pt``) were trained on, and so the set the
learning commands draw their scenes from when nothing names another (``bt-search data``
without ``--objects``): the simulated bin's default, the concave set (issue 21 retrained
every model on it)."""
LEGACY_OBJECT_SET = "convex"
"""The set of a checkpoint or data set that records none: those made before they recorded
their set were all drawn from the convex set (the models shipped until issue 21, kept in
``results/image_pipeline/models``)."""


def scene_backend(split: str, **options):
    """A pybullet backend drawing heaps from ``split``, with its sensor model on
    (``object_set=``: the set the heaps are drawn from; default :data:`MODELS_OBJECT_SET`)."""
    from backends.pybullet.backend import PybulletBackend

    if options.get("object_set") is None:
        options["object_set"] = MODELS_OBJECT_SET
    return PybulletBackend(split=split, perception="image", **options)


def scenes(
    count: int,
    seed: int,
    split: str,
    sizes: tuple[int, int] = SCENE_SIZES,
    backend=None,
    objects=None,
) -> Iterator[tuple[int, object, object]]:
    """``count`` seeded heaps: (index, backend reset to the heap, observation with truth).

    Scene ``i`` is a heap of ``n`` objects (``n`` drawn in ``sizes``) from the seed
    ``(seed, i)``, observed through the sensor model, drawn from the object set
    ``objects`` (an ``ObjectSet`` or its name; default :data:`MODELS_OBJECT_SET`) unless a
    ``backend`` is given. The backend is yours to act on between scenes (it is reset to
    the next heap).
    """
    own = backend is None
    b = backend if backend is not None else scene_backend(split, object_set=objects)
    lo, hi = sizes
    hi = min(hi, b.max_heap_size)
    try:
        for i in range(count):
            rng = np.random.default_rng([int(seed), int(i), 0xDA7A])
            n = int(rng.integers(lo, hi + 1))
            heap_seed = int(rng.integers(0, 2**31 - 1))
            b.generate_heap(n, heap_seed)
            yield i, b, b.observe_with_truth()
    finally:
        if own:
            b.close()


def command_line() -> str:
    """The command that is running, as a user would type it (for provenance notes)."""
    return " ".join(["bt-search", *sys.argv[1:]])


def objects_stamp(objects=None) -> dict:
    """The stamp (``{"name", "digest"}``, as heap files have it) of the object set
    ``objects`` (an ``ObjectSet``; None: :data:`MODELS_OBJECT_SET`) a data set was drawn
    from."""
    from backends.pybullet.backend import object_set_stamp
    from backends.pybullet.objects import object_set

    return object_set_stamp(objects if objects is not None else object_set(MODELS_OBJECT_SET))


def drawn_from(meta: dict) -> dict:
    """The object-set stamp of a data set's ``meta``: its ``object_set``, or
    ``{"name": "convex"}`` for a data set made before data sets recorded it (they were all
    drawn from the convex set)."""
    stamp = meta.get("object_set")
    return stamp if isinstance(stamp, dict) and stamp.get("name") else {"name": LEGACY_OBJECT_SET}


def spec_of(stamp: dict) -> str:
    """What ``--objects`` (and ``object_set=``) takes to open the set of ``stamp`` again: a
    built-in set's name, or a user's folder or file by its path."""
    return str(stamp.get("path") or stamp["name"])


def trained_on(meta: dict) -> str:
    """:func:`spec_of` the object set a checkpoint's training data were drawn from
    (``meta["data"]["object_set"]``, which ``bt-search train`` records);
    :data:`LEGACY_OBJECT_SET` for a checkpoint that records none (made before checkpoints
    recorded it)."""
    stamp = (meta.get("data") or {}).get("object_set")
    if not isinstance(stamp, dict) or not stamp.get("name"):
        return LEGACY_OBJECT_SET
    return spec_of(stamp)


def write_meta(
    out: Path, kind: str, count: int, seed: int, split: str, objects=None, **extra
) -> None:
    """``meta.json`` of a data set drawn from the object set ``objects`` (None:
    :data:`MODELS_OBJECT_SET`), recorded as ``object_set`` (its stamp)."""
    meta = {
        "kind": kind,
        "count": int(count),
        "seed": int(seed),
        "split": split,
        "object_set": objects_stamp(objects),
        "command": command_line(),
        "environment": environment(),
        **extra,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / META).write_text(json.dumps(meta, indent=2) + "\n")


def read_meta(data: Path, kind: str) -> dict:
    """The meta of data set ``data``; UsageError if it is not a ``kind`` data set."""
    path = Path(data) / META
    if not path.exists():
        raise UsageError(f"{data}: not a data set (no {META}; make one with bt-search data)")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise UsageError(f"{path}:{e.lineno}: not valid JSON ({e.msg})") from None
    if meta.get("kind") != kind:
        raise UsageError(f"{data}: a {meta.get('kind')!r} data set, not {kind!r}")
    return meta


def write_shard(out: Path, index: int, arrays: dict[str, np.ndarray]) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"shard_{index:03d}.npz"
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)
    return path


def iter_shards(data: Path, keys: tuple[str, ...] | None = None) -> Iterator[dict[str, np.ndarray]]:
    """The shards of ``data`` in order, one dict of arrays each (only ``keys`` if given; a
    shard lacking one lacks it in its dict); UsageError if there are none or one is
    unreadable. For data sets too large to hold twice: read and reduce one at a time."""
    files = sorted(Path(data).glob("shard_*.npz"))
    files = [f for f in files if ".tmp" not in f.name]
    if not files:
        raise UsageError(f"{data}: no shard_*.npz files")
    for f in files:
        try:
            with np.load(f) as z:
                shard = {k: z[k] for k in z.files if keys is None or k in keys}
        except (OSError, ValueError) as e:
            raise UsageError(f"{f}: unreadable shard ({e})") from None
        yield shard


def read_shards(data: Path) -> dict[str, np.ndarray]:
    """Every shard of ``data`` concatenated, array by array (UsageError if none)."""
    parts: dict[str, list[np.ndarray]] = {}
    for shard in iter_shards(data):
        for k, v in shard.items():
            parts.setdefault(k, []).append(v)
    return {k: np.concatenate(v) for k, v in parts.items()}


def torch_setup(seed: int, device: str = "cpu", threads: int | None = None):
    """Seed torch, set its CPU threads, and return the device (UsageError if unavailable)."""
    import torch

    torch.manual_seed(int(seed))
    if threads is not None:
        torch.set_num_threads(int(threads))
    if device == "cuda" and not torch.cuda.is_available():
        raise UsageError("--device cuda: this torch has no CUDA device")
    return torch.device(device)
