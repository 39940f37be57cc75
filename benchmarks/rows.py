"""The diagnostics' saved rows: one JSON document, gzip-compressed where the name ends in
``.gz`` (with mtime 0 and a final newline, so that a rerun writes the same bytes)."""

from __future__ import annotations

import gzip
import json
from pathlib import Path


def write_json(path: str | Path, doc: dict, indent: int | None = None) -> None:
    """Write ``doc`` to ``path`` (gzip if it ends in .gz)."""
    text = json.dumps(doc, indent=indent) + "\n"
    p = Path(path)
    if p.suffix == ".gz":
        with gzip.GzipFile(p, "wb", mtime=0) as f:
            f.write(text.encode())
    else:
        p.write_text(text)


def read_json(path: str | Path) -> dict:
    """What :func:`write_json` wrote."""
    p = Path(path)
    opener = gzip.open if p.suffix == ".gz" else open
    with opener(p, "rt") as f:
        return json.load(f)
