"""Time the image-only pipeline per timestep: segmentation, recognition, grasp planning.

    .venv/bin/python benchmarks/bench_perception.py [--count 10] [--heap-size 15] [--seed 0]
                                                    [--tree trees/largest_first_push.yaml]
                                                    [--objects convex]

Runs ``count`` episodes of the tree with ``--perception image`` on test-split heaps and,
for every timestep (every tick that looked at the bin), the seconds spent segmenting,
recognising the target, and planning grasps and pushes, as the tree asked for them (a
timestep plans on as many objects as the tree walks before one qualifies). Prints the
median and 90th percentile of each part and of their sum, with the environment stamp.
Not a test: the target (issue 12) is a median sum of at most 0.5 s on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

# isort: off
import primitives  # noqa: E402,F401  first: pins the CPU kernels
import numpy as np  # noqa: E402
import py_trees  # noqa: E402

# isort: on

from backends.pybullet.backend import PybulletBackend  # noqa: E402
from bt_search.language.loader import load_tree  # noqa: E402
from bt_search.run.episode import run_episode  # noqa: E402
from bt_search.run.perception import Perception  # noqa: E402
from bt_search.run.planning import GraspPlanner  # noqa: E402
from bt_search.study.datasets import heap_seed  # noqa: E402
from primitives.cache import cache_dir  # noqa: E402
from primitives.determinism import describe, environment  # noqa: E402


class TimedPerception(Perception):
    """The perception service, timing segmentation and recognition separately."""

    def __init__(self) -> None:
        super().__init__()
        self.seconds = {"segmentation": 0.0, "recognition": 0.0}

    def segment(self, obs, method, min_area):
        t0 = time.perf_counter()
        try:
            return super().segment(obs, method, min_area)
        finally:
            self.seconds["segmentation"] += time.perf_counter() - t0

    def scores(self, obs, masks, method):
        t0 = time.perf_counter()
        try:
            return super().scores(obs, masks, method)
        finally:
            self.seconds["recognition"] += time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=10)
    ap.add_argument("--heap-size", type=int, default=15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tree", default=str(ROOT / "trees" / "largest_first_push.yaml"))
    ap.add_argument("--objects", default=None, help="the object set (default: the bin's, concave)")
    args = ap.parse_args()
    tree = load_tree(args.tree)
    backend = PybulletBackend(perception="image", split="test", object_set=args.objects)
    planner = GraspPlanner(cache_dir=cache_dir())
    perception = TimedPerception()
    rows: list[dict[str, float]] = []
    outcomes = []
    t_all = time.perf_counter()
    try:
        for i in range(args.count):
            heap = backend.generate_heap(args.heap_size, heap_seed(args.seed, i))
            # the counters run on across episodes: each episode's first look is timed from here
            last = {
                "obs": None,
                "seg": perception.seconds["segmentation"],
                "rec": perception.seconds["recognition"],
                "plan": planner.timers["planning"],
            }

            def on_tick(bt, status, last=last) -> None:
                obs = py_trees.blackboard.Blackboard.get("/observation")
                seg = perception.seconds["segmentation"]
                rec = perception.seconds["recognition"]
                plan = planner.timers["planning"]
                if obs is not None and obs is not last["obs"]:
                    rows.append(
                        {
                            "segmentation": seg - last["seg"],
                            "recognition": rec - last["rec"],
                            "planning": plan - last["plan"],
                        }
                    )
                    last.update(obs=obs, seg=seg, rec=rec, plan=plan)

            result = run_episode(
                tree, backend, heap, heap.seed, planner=planner, on_tick=on_tick,
                services={"perception": perception},
            )  # fmt: skip
            outcomes.append((result.success, result.n_actions))
    finally:
        backend.close()
    wall = time.perf_counter() - t_all
    parts = ["segmentation", "recognition", "planning"]
    table = {p: np.array([r[p] for r in rows]) for p in parts}
    table["total"] = sum(table[p] for p in parts)
    print(f"{len(rows)} timesteps of {args.count} episodes ({Path(args.tree).stem}, "
          f"{args.heap_size} test-split objects), {wall:.1f} s wall")  # fmt: skip
    print(f"{'part':14s} {'median s':>9s} {'p90 s':>8s} {'mean s':>8s}")
    for k, v in table.items():
        print(f"{k:14s} {np.median(v):9.3f} {np.percentile(v, 90):8.3f} {v.mean():8.3f}")
    wins = sum(s for s, _ in outcomes)
    print(f"episodes: {wins}/{len(outcomes)} succeeded")
    print(f"environment: {describe(environment())}")
    print(json.dumps({k: round(float(np.median(v)), 4) for k, v in table.items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
