"""Throughput of ``bt-search bench`` against the number of worker processes.

    .venv/bin/python benchmarks/bench_scaling.py [--workers 1 2] [--heap-size 10] [--count 6]

Runs the same bench (Largest-First and Random on ``count`` generated heaps) once per
worker count, each into a fresh directory, and prints episodes/s (wall time includes
starting the worker processes) and the speed-up over the first worker count. Not a test.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bt_search.study.bench import run_bench  # noqa: E402

TREES = [ROOT / "trees" / "largest_first.yaml", ROOT / "trees" / "random.yaml"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--heap-size", type=int, default=10)
    ap.add_argument("--count", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    rates: list[tuple[int, int, float, float]] = []
    with tempfile.TemporaryDirectory(prefix="bench_scaling_") as tmp:
        for w in args.workers:
            out = Path(tmp) / f"w{w}"
            run_bench(TREES, [(args.heap_size, args.count)], out, w, [], args.seed, progress=False)
            doc = json.loads((out / "summary.json").read_text())
            rates.append((w, doc["episodes"], doc["wall_s"], doc["episodes"] / doc["wall_s"]))
    base = rates[0][3]
    print(f"{len(TREES)} trees x {args.count} heaps of {args.heap_size} objects")
    print(f"{'workers':>7} {'episodes':>8} {'wall s':>8} {'episodes/s':>10} {'speed-up':>8}")
    for w, n, wall, rate in rates:
        print(f"{w:>7} {n:>8} {wall:>8.2f} {rate:>10.2f} {rate / base:>7.2f}x")


if __name__ == "__main__":
    main()
