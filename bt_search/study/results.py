"""The results file of a bench, ``OUT/results.jsonl``: one JSON line per finished episode.

A line is an episode's result (``EpisodeResult.to_json()``) or an error line
(``"error": ...``), each with the keys of its work item (``tree_file``, ``heap_file``,
``index``): the resume key. Shared by the bench, which appends to it and resumes from
it, and the report, which is built from it alone.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

__all__ = ["RESULTS", "drop_results", "item_key", "read_results", "result_keys", "split_results"]

RESULTS = "results.jsonl"


def result_keys(item: dict) -> dict:
    """The fields of a work item that every result line of it repeats."""
    return {k: item[k] for k in ("tree_file", "heap_file", "index")}


def item_key(record: dict) -> tuple[str, str, int]:
    """The resume key of a work item or a result line."""
    return (record["tree_file"], record["heap_file"], int(record["index"]))


def read_results(path: Path, repair: bool = False) -> list[dict]:
    """Every complete JSON line of ``path`` (results and error lines), in file order.

    A truncated or unreadable line (a crash mid-write) is skipped; with ``repair`` the file
    is rewritten atomically without it, so later appends start on a clean line.
    """
    if not path.exists():
        return []
    raw = path.read_bytes()
    lines, bad = [], False
    for chunk in raw.split(b"\n"):
        if not chunk.strip():
            continue
        try:
            rec = json.loads(chunk)
            if not isinstance(rec, dict) or "tree_file" not in rec:
                raise ValueError
            lines.append(rec)
        except ValueError:
            bad = True
    if raw and not raw.endswith(b"\n"):
        bad = True
    if repair and bad:
        _rewrite(path, lines)
    return lines


def _rewrite(path: Path, records: list[dict]) -> None:
    """Replace ``path`` by ``records``, one line each, atomically (a crash keeps the old)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as fh:
        for rec in records:
            fh.write(json.dumps(rec) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def drop_results(path: Path, keys: set[tuple[str, str, int]]) -> None:
    """Rewrite ``path`` without its lines of ``keys`` (the error lines of episodes about to
    be retried, so that the retry's record replaces them: one line per episode)."""
    _rewrite(path, [r for r in read_results(path) if item_key(r) not in keys])


def split_results(lines: list[dict]) -> tuple[list[dict], list[dict]]:
    """(results, errors): one result per key (the first); errors only for keys without one."""
    results: dict[tuple, dict] = {}
    errors: dict[tuple, dict] = {}
    for rec in lines:
        k = item_key(rec)
        if "error" in rec:
            errors[k] = rec
        else:
            results.setdefault(k, rec)
    return list(results.values()), [e for k, e in errors.items() if k not in results]
