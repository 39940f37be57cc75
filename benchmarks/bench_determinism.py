"""What bit-identical results cost, and whether they hold under other CPU settings.

    .venv/bin/python benchmarks/bench_determinism.py [--size 15] [--count 10] [--rounds 2]

Runs the same seeded work (``heaps generate``, then ``bench`` of the six study trees on
those heaps with one worker and an empty grasp cache, so grasp sets are computed too) in
fresh processes: pinned (the default) and native (``BT_SEARCH_NATIVE_CPU=1``), ``rounds``
times each, alternating, and prints CPU seconds per phase and the episode worker time by
part. Then it reruns the work pinned under the settings in which machines differ (numpy
limited to AVX2 or to its baseline, OpenBLAS forced to another core type) and prints
whether heaps, grasp sets and episode records are identical to the first pinned run.
Not a test (``tests/test_determinism.py`` is the fast check).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

# the environment as given, before the pin below adds to it: the runs' processes start
# from it, so a native run is not handed this process's pinned torch and thread settings
GIVEN_ENV = dict(os.environ)
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import primitives  # noqa: E402,F401  first: this process compares arrays pinned too

# isort: split

import numpy as np  # noqa: E402

BT = [str(Path(sys.executable).parent / "bt-search")]
TREES = [
    str(ROOT / "trees" / f"{t}.yaml")
    for t in (
        "random",
        "preempted_random",
        "largest_first",
        "preempted_random_push",
        "largest_first_push",
        "singulate_first",
    )
]
VOLATILE = {"timing", "wall_s", "worker", "pid", "worker_rss_mb", "heap_file", "heap_s"}
VOLATILE |= {"tree_file", "environment"}
# settings in which machines differ: numpy's dispatch ceiling, OpenBLAS's core type
MACHINES = {
    "AVX2 machine": {"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"},
    "baseline machine": {
        "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR",
        "OPENBLAS_CORETYPE": "Nehalem",
    },
    "Haswell BLAS": {"OPENBLAS_CORETYPE": "Haswell"},
}


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run(cmd: list[str], env: dict[str, str]) -> float:
    """Run ``cmd``; returns the CPU seconds it and its children used."""
    c0 = _cpu_s()
    subprocess.run(
        cmd, env=env, cwd=ROOT, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    return _cpu_s() - c0


def work(out: Path, size: int, count: int, extra: dict[str, str]) -> dict:
    """Heaps + six trees into ``out``; returns CPU seconds per phase and the records."""
    env = {**GIVEN_ENV, "BT_SEARCH_CACHE": str(out / "cache"), **extra}
    for key in ("NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE"):
        if key not in extra:
            env.pop(key, None)
    heaps = out / "heaps.jsonl"
    gen = [*BT, "heaps", "generate", "--size", str(size), "--count", str(count)]
    t_heaps = _run([*gen, "--seed", "7", "--workers", "1", "--out", str(heaps)], env)
    bench = [*BT, "bench", *TREES, "--heaps", str(heaps), "--workers", "1"]
    t_bench = _run([*bench, "--out", str(out / "bench")], env)
    records = [json.loads(x) for x in (out / "bench" / "results.jsonl").read_text().splitlines()]
    grasps = {}
    for f in sorted((out / "cache").glob("*.npz")):
        with np.load(f) as z:
            grasps[f.name.split(".")[0] + f.name.split(".")[1]] = {k: z[k].tobytes() for k in z}
    heap_lines = [json.loads(x) for x in heaps.read_text().splitlines()]
    return {
        "heaps_cpu": t_heaps,
        "bench_cpu": t_bench,
        "records": records,
        "heaps": [{k: v for k, v in h.items() if k != "environment"} for h in heap_lines],
        "grasps": grasps,
    }


def _same(a: dict, b: dict) -> str:
    ra = {(r["tree"], r["index"]): {k: v for k, v in r.items() if k not in VOLATILE} for r in a}
    rb = {(r["tree"], r["index"]): {k: v for k, v in r.items() if k not in VOLATILE} for r in b}
    return f"{sum(ra[k] == rb.get(k) for k in ra)} of {len(ra)}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=15)
    ap.add_argument("--count", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="determinism_") as tmp:
        runs: dict[str, list[dict]] = {"pinned": [], "native": []}
        for r in range(args.rounds):
            for mode in ("pinned", "native"):
                extra = {"BT_SEARCH_NATIVE_CPU": "1"} if mode == "native" else {}
                t0 = time.perf_counter()
                res = work(Path(tmp) / f"{mode}{r}", args.size, args.count, extra)
                res["wall"] = time.perf_counter() - t0
                runs[mode].append(res)
        print(f"{args.count} heaps of {args.size}, six trees, one worker, {args.rounds} rounds")
        for mode, rs in runs.items():
            parts: Counter = Counter()
            for res in rs:
                for rec in res["records"]:
                    parts.update(rec["timing"])
            n = len(rs)
            split = ", ".join(
                f"{k} {parts[k] / n:.1f}"
                for k in ("physics", "rendering", "planning", "perception", "reset", "tree")
            )
            print(
                f"  {mode:>6}: heaps {sum(r['heaps_cpu'] for r in rs) / n:.1f} CPU-s, "
                f"bench {sum(r['bench_cpu'] for r in rs) / n:.1f} CPU-s "
                f"(episode worker time: {split})"
            )
        p = sum(r["heaps_cpu"] + r["bench_cpu"] for r in runs["pinned"])
        q = sum(r["heaps_cpu"] + r["bench_cpu"] for r in runs["native"])
        print(f"  pinned / native CPU time: {p / q:.3f}")
        base = runs["pinned"][0]
        native = _same(base["records"], runs["native"][0]["records"])
        print(f"  native vs pinned episodes identical: {native}")
        for name, extra in MACHINES.items():
            res = work(Path(tmp) / name.replace(" ", "_"), args.size, args.count, extra)
            same_g = sum(base["grasps"][k] == res["grasps"].get(k) for k in base["grasps"])
            same_h = sum(a == b for a, b in zip(base["heaps"], res["heaps"], strict=True))
            print(
                f"  pinned under {name} ({' '.join(f'{k}={v}' for k, v in extra.items())}): "
                f"heaps {same_h} of "
                f"{len(base['heaps'])}, grasp sets {same_g} of {len(base['grasps'])}, "
                f"episodes {_same(base['records'], res['records'])} identical"
            )


if __name__ == "__main__":
    main()
