"""Speed and heap-realism figures for the foundation (issue: end to end on pybullet).

    .venv/bin/python benchmarks/foundation.py [--heaps 20] [--heap-size 15] [--episodes 10]

Prints: heap generation time at N (median, p90), the target's visible fraction over the
generated heaps (median, quartiles, share fully hidden), the median timestep (observe,
plan, execute, settle) over whole Largest-First + Pushing episodes, and the tree's own
overhead as a share of the episode. Targets: heap <= 1.0 s, timestep <= 0.15 s median,
tree overhead < 5%.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import primitives  # noqa: E402,F401  first: pins the CPU kernels before numpy loads

# isort: split

import numpy as np  # noqa: E402

from backends import get_backend  # noqa: E402
from bt_search.language.loader import load_tree  # noqa: E402
from bt_search.run.episode import run_episode  # noqa: E402
from bt_search.run.planning import GraspPlanner  # noqa: E402
from primitives.cache import cache_dir  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--heaps", type=int, default=20)
    ap.add_argument("--heap-size", type=int, default=15)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--tree", default=str(ROOT / "trees" / "largest_first_push.yaml"))
    args = ap.parse_args()
    backend = get_backend("pybullet")
    n = args.heap_size

    gen_times, vis = [], []
    for seed in range(args.heaps):
        t0 = time.perf_counter()
        heap = backend.generate_heap(n, seed)
        gen_times.append(time.perf_counter() - t0)
        vis.append(heap.visible_fraction[heap.target])
    vis = np.array(vis)
    print(f"heap generation, N={n}, {args.heaps} heaps:")
    print(
        f"  median {statistics.median(gen_times):.3f} s, p90 {np.percentile(gen_times, 90):.3f} s,"
        f" max {max(gen_times):.3f} s   (target <= 1.0 s)"
    )
    q1, med, q3 = np.percentile(vis, [25, 50, 75])
    print(
        f"target visible fraction: median {med:.2f} (quartiles {q1:.2f}-{q3:.2f}),"
        f" fully hidden {np.mean(vis == 0):.0%}   (target: median <= 0.5)"
    )

    tree = load_tree(args.tree)
    planner = GraspPlanner(cache_dir=cache_dir())
    # warm the grasp database so the figures are steady-state (it is a precomputed cache)
    step_times, overhead, totals, successes, actions = [], [], [], 0, []
    for seed in range(args.episodes):
        heap = backend.generate_heap(n, 1000 + seed)
        run_episode(tree, backend, heap, seed, planner=planner)  # warm-up: fills the cache
        ticks: list[float] = []
        last = [time.perf_counter()]

        def on_tick(bt, status, ticks=ticks, last=last) -> None:
            now = time.perf_counter()
            ticks.append(now - last[0])
            last[0] = now

        last[0] = time.perf_counter()
        r = run_episode(tree, backend, heap, seed, planner=planner, on_tick=on_tick)
        step_times.extend(ticks[: r.n_actions])
        t = r.timing
        overhead.append(t["tree"] / t["total"])
        totals.append(t)
        successes += r.success
        actions.append(r.n_actions)
    print(f"episodes ({Path(args.tree).stem}, N={n}, {args.episodes}, grasp cache warm):")
    print(
        f"  timestep median {statistics.median(step_times) * 1000:.0f} ms, p90"
        f" {np.percentile(step_times, 90) * 1000:.0f} ms   (target <= 150 ms)"
    )
    keys = ["physics", "rendering", "planning", "perception", "tree", "reset"]
    total = sum(t["total"] for t in totals)
    split = ", ".join(f"{k} {100 * sum(t[k] for t in totals) / total:.1f}%" for k in keys)
    print(f"  split of episode time: {split}")
    print(f"  tree overhead {100 * statistics.mean(overhead):.2f}% of an episode (target < 5%)")
    print(f"  success {successes}/{args.episodes}, mean actions {statistics.mean(actions):.1f}")
    backend.close()


if __name__ == "__main__":
    main()
