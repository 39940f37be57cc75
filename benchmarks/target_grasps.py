"""How much of the target is visible when a tree grasps it, and how that grasp ends.

    .venv/bin/python benchmarks/target_grasps.py [--tree trees/largest_first_push.yaml]
        [--heaps results/image_pipeline/concave/heaps_train_15.jsonl.gz] [--count 50]
        [--perception image] [--json FILE]

Runs ``tree`` on the first ``count`` heaps of ``heaps`` (each with its own seed, as a
bench does) and, for every grasp an episode executes on the target, records the target's
visible fraction in the look the grasp was planned from (the simulator's: a diagnostic
may read it; the tree never does), the grasp's primitive, planned quality and outcome.
Prints the lift rate per primitive by visible fraction, beside the mean planned quality,
and the target objects that took the most grasps.

The question it answers: with images the jaws' grasps on the target lift far less often
than with ground truth (34% of 322 against 72% of 138, Largest-First + Pushing on the 200
test heaps); is it because the target is grasped while still covered?
Not a test: about a second an image episode.
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import primitives  # noqa: E402,F401  first: pins the CPU kernels before numpy loads

# isort: split

import numpy as np  # noqa: E402

from benchmarks.rows import write_json  # noqa: E402
from bt_search.cli.common import make_backend  # noqa: E402
from bt_search.language.loader import load_tree  # noqa: E402
from bt_search.run.episode import run_episode  # noqa: E402
from bt_search.run.planning import GraspPlanner  # noqa: E402
from bt_search.study.datasets import load_heaps  # noqa: E402

EDGES = (0.0, 0.25, 0.5, 0.75, 0.9, 1.01)


class _Looks:
    """Wraps a backend: the target's visible fraction in the latest look, kept for each
    action started after it."""

    def __init__(self, backend) -> None:
        self.backend = backend
        self.visible: float | None = None
        self.at_start: list[float | None] = []
        observe, start = backend.observe, backend.start
        with_truth = backend.observe_with_truth  # what an image look is made from

        def keep(obs) -> None:
            gt = obs.ground_truth
            if gt is not None:
                target = gt.by_id(gt.target_id) if gt.target_id is not None else None
                self.visible = None if target is None else float(target.visible_fraction)

        def observed_with_truth(*a, **k):
            obs = with_truth(*a, **k)
            keep(obs)
            return obs

        def observed(*a, **k):
            obs = observe(*a, **k)
            keep(obs)  # ground-truth perception (an image look has none: kept above)
            return obs

        def started(action, *a, **k):
            self.at_start.append(self.visible)
            return start(action, *a, **k)

        backend.observe, backend.start = observed, started
        backend.observe_with_truth = observed_with_truth


def samples(tree_file: str, heaps_file: str, count: int, perception: str) -> list[dict]:
    heaps = load_heaps(heaps_file)
    objects = (heaps.meta.get("object_set") or {}).get("name")
    backend = make_backend("pybullet", perception=perception, object_set=objects)
    looks = _Looks(backend)
    tree = load_tree(tree_file)
    planner = GraspPlanner()
    rows = []
    try:
        for i, heap in enumerate(heaps.heaps[:count]):
            looks.at_start = []
            result = run_episode(tree, backend, heap, heap.seed, planner=planner)
            for step, visible in zip(result.steps, looks.at_start, strict=False):
                if step.target and step.primitive != "push":
                    rows.append(
                        {
                            "heap": i,
                            "primitive": step.primitive,
                            "quality": float(step.quality),
                            "lifted": step.outcome == "lifted",
                            "outcome": step.outcome,
                            "visible": visible,
                            "model": heap.models[heap.target],
                        }
                    )
            print(f"heap {i + 1}/{count}: {len(rows)} grasps on the target", file=sys.stderr)
    finally:
        backend.close()
    return rows


def report(rows: list[dict], top: int = 10) -> None:
    by = defaultdict(list)
    for r in rows:
        if r["visible"] is None:
            continue
        k = int(np.searchsorted(EDGES, r["visible"], side="right")) - 1
        by[(r["primitive"], k)].append(r)
    for primitive in ("parallel_jaw", "suction"):
        sel = [r for r in rows if r["primitive"] == primitive]
        if not sel:
            continue
        lift = np.mean([r["lifted"] for r in sel])
        print(f"{primitive}: {len(sel)} grasps on the target, {lift:.0%} lifted")
        for k, (lo, hi) in enumerate(zip(EDGES[:-1], EDGES[1:], strict=True)):
            s = by.get((primitive, k), [])
            if s:
                print(
                    f"  visible {lo:.2f}-{min(hi, 1.0):.2f}: n={len(s):4d} "
                    f"lifted {np.mean([r['lifted'] for r in s]):.0%} "
                    f"mean quality {np.mean([r['quality'] for r in s]):.2f}"
                )
        per_model = defaultdict(list)
        for r in sel:
            per_model[r["model"]].append(r["lifted"])
        most = sorted(per_model.items(), key=lambda kv: (-len(kv[1]), kv[0]))[:top]
        n_top = sum(len(v) for _, v in most)
        print(
            f"  the {len(most)} targets tried most ({len(per_model)} in all) took {n_top} of "
            f"them, lifting {np.mean([x for _, v in most for x in v]):.0%}:"
        )
        for model, lifted in most:
            print(f"    {model}: {len(lifted)} grasps, {np.mean(lifted):.0%} lifted")


def main(argv: list[str]) -> int:
    a = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    a.add_argument("--tree", default="trees/largest_first_push.yaml")
    a.add_argument("--heaps", default="results/image_pipeline/concave/heaps_train_15.jsonl.gz")
    a.add_argument("--count", type=int, default=50)
    a.add_argument("--perception", choices=("image", "ground_truth"), default="image")
    a.add_argument("--json", metavar="FILE", help="the rows (gzip if it ends in .gz)")
    args = a.parse_args(argv)
    rows = samples(args.tree, args.heaps, args.count, args.perception)
    report(rows)
    if args.json:
        write_json(args.json, {"args": vars(args), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
