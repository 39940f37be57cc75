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

__all__ = ["RESULTS", "item_key", "read_results", "result_keys", "split_results"]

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
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "w") as fh:
            for rec in lines:
                fh.write(json.dumps(rec) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    return lines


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
