"""Rerun the start of the paper's study and compare it with the committed one.

    .venv/bin/python benchmarks/bench_study_subset.py [--count 100] [--workers 2]
        [--study results/paper_study_convex]

For each N in {10, 15, 20}: the first ``count`` heaps of the study (the same seeds),
generated here and searched by all six trees of the study, into a temporary directory.
Prints the wall time of each phase, whether every episode reproduces the study's record
of it (results identical, timings aside), and the worker time of those episodes now
against their worker time in the study: the check for a change that should only make
things faster.

Records are promised identical only where their ``environment`` stamps allow it (both
pinned, the same lock and Python, neither made from a dirty tree:
``primitives.determinism.exact_match_promised``). Where that promise does not hold, the
script says why and judges statistically instead: per tree and N, success rate and
mean actions (over successes) within 3 standard errors of the study's on the same heaps.
``--study DIR`` is the study compared with: ``results/paper_study`` (the default: the
concave set) or ``results/paper_study_convex``; the heaps are drawn from the object set
its heap files name. Needs ``DIR/results.jsonl`` (``gunzip -k`` the .gz).
Not a test. ``--count 100`` takes about 10 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bt_search.study.bench import run_bench  # noqa: E402
from primitives.determinism import describe, environment, exact_match_promised  # noqa: E402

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
    "environment",
    "timing",
    "wall_s",
    "worker",
    "pid",
    "worker_rss_mb",
    "heap_file",
    "heap_s",
    "tree_file",
    "params",  # records carry their params since issue 15; the study's do not
    "tree_sha256",  # since issue 19, as the supervisor field and retried heaps' deaths
    "supervisor",
    "worker_deaths",
}


def _key(r: dict) -> tuple:
    return (r["tree"], r["heap_size"], r["index"])


def _clean(r: dict) -> dict:
    return {k: v for k, v in r.items() if k not in VOLATILE}


def _stats(records: list[dict]) -> tuple[float, float, float, float]:
    """(success rate, its standard error, mean actions over successes, its standard error)."""
    n = len(records)
    wins = [r["n_actions"] for r in records if r["success"]]
    p = len(wins) / n if n else 0.0
    se_p = math.sqrt(p * (1 - p) / n) if n else 0.0
    mean = sum(wins) / len(wins) if wins else 0.0
    var = sum((a - mean) ** 2 for a in wins) / (len(wins) - 1) if len(wins) > 1 else 0.0
    return p, se_p, mean, math.sqrt(var / len(wins)) if wins else 0.0


def statistical_verdict(now: list[dict], then: list[dict]) -> list[str]:
    """Per tree: whether success and mean actions agree within 3 standard errors."""
    lines = []
    for tree in sorted({r["tree"] for r in now}):
        a = _stats([r for r in now if r["tree"] == tree])
        b = _stats([r for r in then if r["tree"] == tree])
        dp, sp = abs(a[0] - b[0]), 3 * math.hypot(a[1], b[1])
        dm, sm = abs(a[2] - b[2]), 3 * math.hypot(a[3], b[3])
        ok = dp <= sp + 1e-12 and dm <= sm + 1e-12
        lines.append(
            f"   {tree}: success {100 * a[0]:.1f}% vs {100 * b[0]:.1f}% (|diff| "
            f"{100 * dp:.1f} <= {100 * sp:.1f}?), mean actions {a[2]:.2f} vs {b[2]:.2f} "
            f"(|diff| {dm:.2f} <= {sm:.2f}?): {'agree' if ok else 'DIFFER'}"
        )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=100)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--study", type=Path, default=STUDY, metavar="DIR")
    args = ap.parse_args()
    from bt_search.study.datasets import drawn_from, read_header

    study_file = args.study / "results.jsonl"
    heap_file = args.study / "heaps_n10.jsonl.gz"
    objects = drawn_from(read_header(heap_file))["name"] if heap_file.exists() else "convex"
    if not study_file.is_file():
        sys.exit(f"{study_file}: missing; gunzip -k {study_file}.gz first")
    study = {_key(r): r for r in map(json.loads, study_file.read_text().splitlines())}
    here = environment()
    print(f"now:   {describe(here)}")
    print(
        f"study: {describe(next(iter(study.values())).get('environment'))} ({args.study}, "
        f"object set {objects})"
    )
    with tempfile.TemporaryDirectory(prefix="study_subset_") as tmp:
        for n in (10, 15, 20):
            out = Path(tmp) / f"n{n}"
            t0 = time.perf_counter()
            run_bench(
                TREES,
                [(n, args.count)],
                out,
                args.workers,
                [],
                seed=n,
                progress=False,
                backend_options={"object_set": objects},
            )
            wall = time.perf_counter() - t0
            same = differ = 0
            now = then = heaps = 0.0
            split_now: Counter = Counter()
            split_then: Counter = Counter()
            why_not: Counter = Counter()
            new_records, old_records = [], []
            for line in (out / "results.jsonl").read_text().splitlines():
                r = json.loads(line)
                old = study[_key(r)]
                new_records.append(r)
                old_records.append(old)
                why = exact_match_promised(r.get("environment"), old.get("environment"))
                if why is not None:
                    why_not[why] += 1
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
            if why_not:
                reasons = "; ".join(f"{w} ({k} records)" for w, k in why_not.items())
                print(f"   exact reproduction is not promised here: {reasons}.")
                print("   Judged statistically instead (3 standard errors, the same heaps):")
                print("\n".join(statistical_verdict(new_records, old_records)))
            elif differ:
                print("   exact reproduction is promised here: every differing record is a change")


if __name__ == "__main__":
    main()
