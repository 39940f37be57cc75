"""The results file of a bench, ``OUT/results.jsonl``: one JSON line per finished episode.

A line is an episode's result (``EpisodeResult.to_json()``) or an error line
(``"error": ...``), each with the keys of its work item (``tree_file``, ``heap_file``,
``index``): the resume key. Shared by the bench, which appends to it and resumes from
it, and the report, which is built from it alone.

Two kinds of damage are told apart. A last line cut off without its newline is what a
run killed mid-write leaves; the bench drops it before it appends (and says so). Any
other line that is not a result line (bad JSON, not an object, no ``tree_file``) is
*corrupt*: reading the file stops with :class:`CorruptResultsError`, naming the file and the
line, and the file is left as it is, unless the caller asks to skip such lines
(``skip_corrupt``, the ``--skip-corrupt`` flag of ``bt-search bench``); skipped lines
stay in the file, byte for byte, whatever is later appended or rewritten.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from bt_search.errors import UsageError

__all__ = [
    "RESULTS",
    "CorruptResultsError",
    "ResultsScan",
    "drop_results",
    "item_key",
    "read_results",
    "result_keys",
    "scan_results",
    "split_results",
]

RESULTS = "results.jsonl"


class CorruptResultsError(UsageError):
    """A results file with a corrupt line that the caller did not ask to skip."""


@dataclass
class ResultsScan:
    """What :func:`scan_results` found in a results file.

    ``records`` are the result and error lines in file order, ``lines`` their 1-based
    line numbers; ``corrupt`` lists ``(line, why)`` for every corrupt line; ``cut_tail``
    is the number of the last line when it has no newline (None when the file ends
    cleanly) and ``cut_tail_whole`` whether that line is nevertheless a whole record.
    """

    path: Path
    records: list[dict] = field(default_factory=list)
    lines: list[int] = field(default_factory=list)
    corrupt: list[tuple[int, str]] = field(default_factory=list)
    cut_tail: int | None = None
    cut_tail_whole: bool = False

    def where(self, line: int) -> str:
        return f"{self.path}:{line}"

    def corrupt_message(self) -> str:
        """One line naming the first corrupt line (and how many more there are)."""
        line, why = self.corrupt[0]
        more = ""
        if len(self.corrupt) > 1:
            rest = ", ".join(str(n) for n, _ in self.corrupt[1:6])
            rest += "..." if len(self.corrupt) > 6 else ""
            more = f" (and {len(self.corrupt) - 1} more: line {rest})"
        return (
            f"{self.where(line)}: a corrupt line, {why}{more}; the file is left as it is: mend or"
            " delete the line, or give --skip-corrupt to go on without it"
        )


def _parse(chunk: bytes) -> tuple[dict | None, str]:
    """(the record, "") or (None, why the line is not a result line)."""
    try:
        rec = json.loads(chunk)
    except UnicodeDecodeError:
        return None, "not UTF-8 text"
    except ValueError as e:
        return None, f"not JSON (column {getattr(e, 'colno', '?')}: {getattr(e, 'msg', e)})"
    if not isinstance(rec, dict):
        return None, f"not a JSON object (a {type(rec).__name__})"
    for k in ("tree_file", "heap_file", "index"):
        if k not in rec:
            return None, f"not a result line (no '{k}')"
    if not isinstance(rec["index"], int) or isinstance(rec["index"], bool):
        return None, "not a result line ('index' is not an integer)"
    return rec, ""


def _lf_lines(raw: bytes) -> list[bytes]:
    """The file's lines, each with its newline (the last may lack one)."""
    parts = raw.split(b"\n")
    out = [p + b"\n" for p in parts[:-1]]
    if parts[-1]:
        out.append(parts[-1])
    return out


def scan_results(path: Path) -> ResultsScan:
    """Read ``path`` line by line without changing it (an absent file is empty)."""
    path = Path(path)
    scan = ResultsScan(path)
    if not path.exists():
        return scan
    lines = _lf_lines(path.read_bytes())
    for n, chunk in enumerate(lines, start=1):
        last_cut = n == len(lines) and not chunk.endswith(b"\n")
        if not chunk.strip():
            continue
        rec, why = _parse(chunk)
        if last_cut:
            scan.cut_tail, scan.cut_tail_whole = n, rec is not None
        if rec is not None:
            scan.records.append(rec)
            scan.lines.append(n)
        elif not last_cut:
            scan.corrupt.append((n, why))
    return scan


def read_results(path: Path, repair: bool = False, skip_corrupt: bool = False) -> list[dict]:
    """Every result and error line of ``path``, in file order.

    A corrupt line raises :class:`CorruptResultsError` (one line: file, line, why), leaving the
    file untouched, unless ``skip_corrupt``: then it is left out here and stays in the
    file. A last line cut off mid-write is left out; with ``repair`` it is also removed
    from the file (a whole last record without its newline gets one), so later appends
    start on a clean line.
    """
    scan = scan_results(path)
    if scan.corrupt and not skip_corrupt:
        raise CorruptResultsError(scan.corrupt_message())
    if repair and scan.cut_tail is not None:
        repair_tail(scan)
    return scan.records


def repair_tail(scan: ResultsScan) -> None:
    """End the file on a whole line: drop a cut-off last line, or give a whole last
    record its newline. Every other byte stays as it is."""
    path = scan.path
    lines = _lf_lines(path.read_bytes())
    if lines and not lines[-1].endswith(b"\n"):
        if scan.cut_tail_whole:
            lines[-1] += b"\n"
        else:
            lines.pop()
    _rewrite_raw(path, lines)


def _rewrite_raw(path: Path, lines: list[bytes]) -> None:
    """Replace ``path`` by ``lines`` (bytes, each with its newline), atomically (a crash
    keeps the old file)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.writelines(lines)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def drop_results(path: Path, keys: set[tuple[str, str, int]]) -> None:
    """Rewrite ``path`` without its records of ``keys`` (the error lines of episodes about
    to be retried, so that the retry's record replaces them: one line per episode). Every
    other line, a skipped corrupt one included, is kept byte for byte."""
    kept = []
    for chunk in _lf_lines(Path(path).read_bytes()):
        rec, _ = _parse(chunk) if chunk.strip() else (None, "")
        if rec is not None and item_key(rec) in keys:
            continue
        kept.append(chunk if chunk.endswith(b"\n") else chunk + b"\n")
    _rewrite_raw(Path(path), kept)


def result_keys(item: dict) -> dict:
    """The fields of a work item that every result line of it repeats."""
    return {k: item[k] for k in ("tree_file", "heap_file", "index")}


def item_key(record: dict) -> tuple[str, str, int]:
    """The resume key of a work item or a result line."""
    return (record["tree_file"], record["heap_file"], int(record["index"]))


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
