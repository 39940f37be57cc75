"""How many actions would the image trees take if their grasps on the target were ground
truth's? The image pipeline in the loop, with the target's grasps (or every object's)
handed to the mesh planner. It diagnoses issue 22's target with images; it is not a
policy, since it reads the simulator.

    .venv/bin/python benchmarks/target_oracle.py TREE --out DIR [--mode mesh|better] [--every]
        [--heaps results/image_pipeline/concave/heaps_test_15.jsonl.gz] [--count 200]

Each episode runs as ``bt-search bench TREE --perception image`` runs it: the same seeds,
the same sensor noise, the learned segmenter and recognizer, the GQ-CNNs. Only the grasps
planned on a segment whose true object is the target change (with ``--every``, on any
segment). A segment's true object is the object with the most of its pixels in the
simulator, holding at least a quarter of them. There the plan is the mesh planner's, on
that object's mesh at its true pose, against the same look without the sensor's noise,
with the same excluded points of failed grasps. ``--mode mesh`` plans only that, and none
where the mesh planner has none, as ground truth would refuse. ``--mode better`` keeps the
image policy's plan where the mesh planner has none: what a GQ-CNN as good as the mesh
planner wherever the mesh planner can grasp would give. Every other grasp, push and
ranking is the image pipeline's.

Writes ``DIR/results.jsonl.gz`` in a bench's format (the records say ``oracle`` in their
``backend_options``), so that ``bt-search compare`` pairs it with the image bench of the
same heaps. About 7 minutes a tree on 200 heaps, one core.
"""

from __future__ import annotations

import argparse
import dataclasses
import gzip
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import primitives  # noqa: E402,F401  first: pins the CPU kernels before numpy loads

# isort: split

from benchmarks.matched_grasps import ExactLooks, mesh_planner  # noqa: E402
from bt_search.cli.common import make_backend  # noqa: E402
from bt_search.language.loader import load_tree  # noqa: E402
from bt_search.run.episode import run_episode  # noqa: E402
from bt_search.run.planning import GraspPlanner  # noqa: E402
from bt_search.study.datasets import load_heaps  # noqa: E402
from primitives.determinism import environment  # noqa: E402

MODES = ("mesh", "better")
SHARE = 0.25  # a segment is an object's where that object has the most of its pixels, and
# at least this share of them


def true_object(segment, truth):
    """The object of ``truth`` (a GroundTruth) that a segment's mask shows: the one with the
    most of its pixels, if it has at least ``SHARE`` of them; else None."""
    owner, most = None, 0
    for o in truth.objects:
        n = int((segment & o.modal).sum())
        if n > most:
            owner, most = o, n
    return owner if most >= SHARE * max(1, int(segment.sum())) else None


class TargetOracle(GraspPlanner):
    """The loop's image planner, but the true target's grasps are the mesh planner's."""

    def __init__(
        self,
        looks: ExactLooks,
        mode: str,
        every: bool = False,
        mesh: GraspPlanner | None = None,
        **planner_args,
    ) -> None:
        super().__init__(**planner_args)
        self.looks, self.mode, self.every = looks, mode, every
        self.mesh = mesh if mesh is not None else mesh_planner()
        self.counts = {"oracle": 0, "oracle_none": 0, "image": 0}

    def _image_grasp(self, obs, object_id, policy, exclude):
        truth = self.looks.latest
        gt = truth.ground_truth
        segment = self.mask(obs, object_id).mask
        owner = true_object(segment, gt)
        if owner is not None and (self.every or owner.id == gt.target_id):
            grasp, why = self.mesh.grasp(truth, owner.id, policy, "mesh", exclude)
            if grasp is not None:
                self.counts["oracle"] += 1
                return dataclasses.replace(grasp, object_id=object_id), why
            if self.mode == "mesh":
                self.counts["oracle_none"] += 1
                return None, f"the mesh planner has none ({why})"
        self.counts["image"] += 1
        return super()._image_grasp(obs, object_id, policy, exclude)


def run(tree_file: str, heaps_file: str, count: int, mode: str, every: bool, out: Path) -> None:
    heaps = load_heaps(heaps_file)
    objects = (heaps.meta.get("object_set") or {}).get("name")
    backend = make_backend("pybullet", perception="image", object_set=objects)
    looks = ExactLooks(backend)
    planner = TargetOracle(looks, mode, every)
    tree = load_tree(tree_file)
    label = f"{'every' if every else 'target'} grasps: {mode}"
    out.mkdir(parents=True, exist_ok=True)
    records = []
    try:
        for i, heap in enumerate(heaps.heaps[:count]):
            result = run_episode(tree, backend, heap, heap.seed, planner=planner)
            rec = {**result.to_json(), "tree_file": tree_file, "heap_file": heaps_file, "index": i}
            rec["backend_options"] = {
                "perception": "image",
                "object_set": objects,
                "oracle": label,
            }
            if heaps.meta.get("object_set"):
                rec["object_set"] = heaps.meta["object_set"]
            rec["environment"] = environment()
            records.append(rec)
            print(
                f"heap {i + 1}/{count}: "
                f"{'success' if result.success else result.failure_mode} in "
                f"{result.n_actions}; planned {planner.counts}",
                file=sys.stderr,
            )
    finally:
        backend.close()
        text = "".join(json.dumps(rec) + "\n" for rec in records).encode()
        (out / "results.jsonl.gz").write_bytes(gzip.compress(text, 9, mtime=0))
    ok = [r for r in records if r["success"]]
    print(
        f"{tree.name}, {label}: {len(ok)}/{len(records)} successes, "
        f"{sum(r['n_actions'] for r in ok) / max(1, len(ok)):.2f} actions a success; "
        f"plans {planner.counts}"
    )


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("tree")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--mode", choices=MODES, default="mesh")
    ap.add_argument("--heaps", default="results/image_pipeline/concave/heaps_test_15.jsonl.gz")
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--every", action="store_true", help="every object's grasps, not the target's")
    a = ap.parse_args(argv)
    run(a.tree, a.heaps, a.count, a.mode, a.every, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
