"""Rerun the start of the paper's study and compare it with the committed one.

    .venv/bin/python benchmarks/bench_study_subset.py [--count 100] [--workers 2]

For each N in {10, 15, 20}: the first ``count`` heaps of the study (the same seeds),
generated here and searched by all six trees of the study, into a temporary directory.
Prints the wall time of each phase, whether every episode reproduces the study's record
of it (results identical, timings aside), and the worker time of those episodes now
against their worker time in the study: the check for a change that should only make
things faster. Needs ``results/paper_study/results.jsonl`` (``gunzip -k`` the .gz).
Not a test. ``--count 100`` takes about 10 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bt_search.study.bench import run_bench  # noqa: E402

STUDY = ROOT / "results" / "paper_study"
TREES = [
    ROOT / "trees" / f"{t}.yaml"
    for t in (
        "random",
        "preempted_random",
        "largest_first",
        "preempted_random_push",
        "largest_first_push",
        "singulate_first",
    )
]
VOLATILE = {
    "timing",
    "wall_s",
    "worker",
    "pid",
    "worker_rss_mb",
    "heap_file",
    "heap_s",
    "tree_file",
}


def _key(r: dict) -> tuple:
    return (r["tree"], r["heap_size"], r["index"])


def _clean(r: dict) -> dict:
    return {k: v for k, v in r.items() if k not in VOLATILE}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=100)
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args()
    study_file = STUDY / "results.jsonl"
    if not study_file.is_file():
        sys.exit(f"{study_file}: missing; gunzip -k {study_file}.gz first")
    study = {_key(r): r for r in map(json.loads, study_file.read_text().splitlines())}
    with tempfile.TemporaryDirectory(prefix="study_subset_") as tmp:
        for n in (10, 15, 20):
            out = Path(tmp) / f"n{n}"
            t0 = time.perf_counter()
            run_bench(TREES, [(n, args.count)], out, args.workers, [], seed=n, progress=False)
            wall = time.perf_counter() - t0
            same = differ = 0
            now = then = heaps = 0.0
            split_now: Counter = Counter()
            split_then: Counter = Counter()
            for line in (out / "results.jsonl").read_text().splitlines():
                r = json.loads(line)
                old = study[_key(r)]
                same += _clean(r) == _clean(old)
                differ += _clean(r) != _clean(old)
                now += r["wall_s"]
                then += old["wall_s"]
                heaps += r.get("heap_s", 0.0)
                split_now.update(r["timing"])
                split_then.update(old["timing"])
            print(
                f"N={n}: {args.count} heaps, {same + differ} episodes in {wall:.0f} s wall "
                f"(heap generation {heaps:.0f} worker-s); {same} reproduce the study, "
                f"{differ} differ; episode worker time {then:.0f} s in the study -> "
                f"{now:.0f} s now ({now / then:.2f}x)"
            )
            parts = ("physics", "rendering", "planning", "perception", "reset", "tree")
            print(
                "   " + ", ".join(f"{k} {split_then[k]:.0f} -> {split_now[k]:.0f}" for k in parts)
            )


if __name__ == "__main__":
    main()
