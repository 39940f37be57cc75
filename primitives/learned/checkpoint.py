"""Model checkpoints: one file per trained network, with what made it.

A checkpoint is a ``torch.save`` of a plain dict (loadable with ``weights_only=True``)::

    {"format": "bt_search-model", "version": 1, "kind": "segmenter",
     "config": {...network hyper-parameters...}, "state_dict": {...},
     "meta": {"command": "...", "metrics": {...}, "environment": {...}, ...}}

The shipped checkpoints live in ``models/`` at the top of the repository
(``BT_SEARCH_MODELS`` names another folder); :func:`default_path` finds them.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

FORMAT = "bt_search-model"
VERSION = 1
MODELS_DIR = Path(__file__).resolve().parents[2] / "models"
KINDS = ("segmenter", "recognizer", "gqcnn-pj", "gqcnn-suction", "occupancy", "selector")
FILES = {
    "segmenter": "segmenter.pt",
    "recognizer": "recognizer.pt",
    "gqcnn-pj": "gqcnn_pj.pt",
    "gqcnn-suction": "gqcnn_suction.pt",
    "occupancy": "occupancy.pt",
    "selector": "selector.pt",
}
RECORDED_WHEN_PRESENT = ("occupancy", "selector")
"""Kinds :func:`digests` names only where their checkpoint exists: models added after
results were first recorded (an image-only record names its checkpoints, and a bench
resume compares those names), so records made before them keep matching while the
model is not shipped."""


CEM_ENV = "BT_SEARCH_CEM"
"""Environment variable that sets every loaded GQ-CNN policy's CEM size, ``INITIALxROUNDS``
(for example ``256x3``), over the one its checkpoint records (primitives.learned.gqcnn)."""
CEM_RECORD = "gqcnn-cem"
"""The name under which :func:`digests` records a CEM size :data:`CEM_ENV` set."""


class CheckpointError(Exception):
    """A checkpoint that is missing, unreadable, or of another kind: one line, with its path."""


def models_dir() -> Path:
    return Path(os.environ.get("BT_SEARCH_MODELS") or MODELS_DIR)


def default_path(kind: str) -> Path:
    """Where the checkpoint of ``kind`` is looked for by default."""
    if kind not in FILES:
        raise ValueError(f"unknown model kind {kind!r} (known: {', '.join(KINDS)})")
    return models_dir() / FILES[kind]


def file_digest(path: str | Path) -> str | None:
    """sha256 (first 16 hex digits) of a checkpoint file, None if it does not exist."""
    import hashlib

    path = Path(path)
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16] if path.exists() else None


def digests() -> dict[str, str | None]:
    """sha256 (first 16 hex digits) of each default checkpoint file, None where missing:
    what a result made with the learned pipeline records of its models. The kinds of
    :data:`RECORDED_WHEN_PRESENT` appear only where their file exists."""

    out: dict[str, str | None] = {}
    for kind in KINDS:
        path = default_path(kind)
        if not path.exists() and kind in RECORDED_WHEN_PRESENT:
            continue
        out[kind] = file_digest(path)
    cem = os.environ.get(CEM_ENV, "").strip()
    if cem:  # the GQ-CNNs' CEM size set over their checkpoints'
        out[CEM_RECORD] = cem.lower()
    return out


def save(path: str | Path, kind: str, config: dict, state_dict: dict, meta: dict) -> Path:
    """Write a checkpoint atomically (a temporary file, then a rename)."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    blob = {
        "format": FORMAT,
        "version": VERSION,
        "kind": kind,
        "config": dict(config),
        "state_dict": {k: v.detach().cpu() for k, v in state_dict.items()},
        "meta": dict(meta),
    }
    torch.save(blob, tmp)
    os.replace(tmp, path)
    return path


def load(path: str | Path, kind: str) -> dict[str, Any]:
    """The checkpoint dict at ``path``; CheckpointError if it is missing, corrupt, or not
    a ``kind``."""
    import torch

    path = Path(path)
    train = f"bt-search train {kind} --data DIR --out {path}"
    if not path.exists():
        raise CheckpointError(f"{path}: no such model checkpoint (make one with: {train})")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same user error
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{path}: not a readable model checkpoint ({first})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a bt_search model checkpoint")
    if blob.get("version") != VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format version {blob.get('version')!r}, this build reads {VERSION}"
        )
    if blob.get("kind") != kind:
        raise CheckpointError(f"{path}: holds a {blob.get('kind')!r} model, not a {kind!r}")
    for key in ("config", "state_dict", "meta"):
        if not isinstance(blob.get(key), dict):
            raise CheckpointError(f"{path}: checkpoint has no {key}")
    return blob


def build(path: str | Path, kind: str, factory) -> tuple[Any, dict]:
    """Load ``path`` and make its network: ``factory(**config)`` with the weights loaded,
    in eval mode; returns (network, meta). CheckpointError if the weights do not fit."""
    blob = load(path, kind)
    try:
        net = factory(**blob["config"])
        net.load_state_dict(blob["state_dict"])
    except (TypeError, RuntimeError) as e:
        first = str(e).strip().splitlines()[0]
        raise CheckpointError(f"{path}: weights do not fit the {kind} network ({first})") from None
    net.eval()
    return net, blob["meta"]
