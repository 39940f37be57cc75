"""Do the image grasps lift less than ground truth's, or are they tried where ground truth
would not try at all? Each image grasp beside the mesh planner's verdict on the same object.

    .venv/bin/python benchmarks/matched_grasps.py [--tree trees/largest_first_push.yaml]
        [--heaps results/image_pipeline/concave/heaps_test_15.jsonl.gz] [--count 200]
        [--json FILE]
    .venv/bin/python benchmarks/matched_grasps.py --first-look 100 [--seed 41] [--json FILE]
    .venv/bin/python benchmarks/matched_grasps.py --alone MODEL,... [--poses 6] [--json FILE]
    .venv/bin/python benchmarks/matched_grasps.py --show FILE [--against GROUND_TRUTH_RUN]

In the loop (the default): runs ``tree`` with ``--perception image`` on the first
``count`` heaps of ``heaps`` (each with its own seed, as a bench does). Before each grasp
an episode executes, the object it acts on (the first one its approach meets in the
simulator, as the backend resolves a mask's grasp) is handed to the ground-truth mesh
planner, on the same look without the sensor's noise and with the same primitive: has it
a grasp there, and of what quality? The diagnostic reads the simulator; the episode never
sees it, and the episodes are those of the bench, step for step.

``--first-look N``: on ``N`` fresh test-split heaps (4-20 objects, from ``--seed``), every
segment of the learned segmenter's first look; for each primitive, the image policy's
grasp on the segment (from the noisy look) and the mesh planner's on the segment's object
(the same look without noise) are each executed from the heap at rest.

``--alone MODEL,...``: each model alone in the bin in ``--poses`` seeded resting poses,
both primitives' image grasp (on the object's true visible mask) and mesh grasp, each
executed.

Prints, per primitive, the image grasps' lift rate where the mesh planner has a grasp and
where it has none (and the mesh grasps' own rate on the first looks). Not a test: about 7
minutes in the loop (200 heaps), 2 in first looks (100 heaps).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import primitives  # noqa: E402,F401  first: pins the CPU kernels before numpy loads

# isort: split

import numpy as np  # noqa: E402

from benchmarks.rows import read_json, write_json  # noqa: E402
from bt_search.cli.common import make_backend  # noqa: E402
from bt_search.language.loader import load_tree  # noqa: E402
from bt_search.run.episode import run_episode  # noqa: E402
from bt_search.run.planning import GraspPlanner  # noqa: E402
from bt_search.study.datasets import load_heaps  # noqa: E402

PRIMITIVES = ("parallel_jaw", "suction")
KINDS = {"parallel_jaw": "gqcnn-pj", "suction": "gqcnn-suction"}


@functools.cache
def mesh_planner() -> GraspPlanner:
    """The one mesh planner of a run: its grasp database is kept across looks, scenes and
    poses (its plans are memoised per view)."""
    return GraspPlanner()


def mesh_verdict(obs, primitive: str, object_id: int | None) -> float | None:
    """The mesh planner's best ``primitive`` grasp quality on ``object_id`` in ``obs`` (a
    view with ground truth), or None where it finds none."""
    if object_id is None:
        return None
    grasp, _ = mesh_planner().grasp(obs, object_id, primitive, "mesh")
    return None if grasp is None else float(grasp.quality)


class ExactLooks:
    """Wraps an image-mode backend: keeps each look's ground truth with the exact depth the
    sensor model was handed (no second rendering: one would move the static visuals and
    so the physics, and the episodes would no longer be the bench's)."""

    def __init__(self, backend) -> None:
        self.latest = None
        self._depths: list = []
        sensor, with_truth = backend.sensor, backend.observe_with_truth
        looks = self

        class Recording:
            def apply(self, rgb, depth, K, rng):
                looks._depths.append(depth)
                return sensor.apply(rgb, depth, K, rng)

        def observed_with_truth(*a, **k):
            self._depths = []
            obs = with_truth(*a, **k)
            if self._depths:  # the first apply is the look's (the target views' follow)
                self.latest = dataclasses.replace(obs, depth=self._depths[0])
            return obs

        backend.sensor = Recording()
        backend.observe_with_truth = observed_with_truth


def in_loop(tree_file: str, heaps_file: str, count: int) -> list[dict]:
    heaps = load_heaps(heaps_file)
    objects = (heaps.meta.get("object_set") or {}).get("name")
    backend = make_backend("pybullet", perception="image", object_set=objects)
    looks = ExactLooks(backend)
    verdicts: list[tuple[int | None, float | None]] = []
    start = backend.start

    def started(action, *a, **k):
        if action.primitive in PRIMITIVES:
            oid = backend.touched(action)
            verdicts.append((oid, mesh_verdict(looks.latest, action.primitive, oid)))
        else:
            verdicts.append((None, None))
        return start(action, *a, **k)

    backend.start = started
    tree = load_tree(tree_file)
    planner = GraspPlanner()
    rows, episodes = [], []
    try:
        for i, heap in enumerate(heaps.heaps[:count]):
            verdicts.clear()
            result = run_episode(tree, backend, heap, heap.seed, planner=planner)
            episodes.append({"heap": i, "success": result.success, "actions": result.n_actions})
            for step, (oid, mesh) in zip(result.steps, verdicts, strict=False):
                if step.primitive in PRIMITIVES:
                    rows.append(
                        {
                            "heap": i,
                            "primitive": step.primitive,
                            "quality": float(step.quality),
                            "lifted": step.outcome == "lifted",
                            "object": oid,
                            "target": oid == heap.target,
                            "mesh": mesh,
                        }
                    )
            print(
                f"heap {i + 1}/{count}: {'success' if result.success else result.failure_mode}, "
                f"{len(rows)} grasps",
                file=sys.stderr,
            )
    finally:
        backend.close()
    return rows, episodes


def _executed(b, heap, image, mesh) -> dict:
    """The image grasp and the mesh grasp (either may be None) each executed from ``heap``
    at rest: ``quality`` and ``lifted`` of the image one (None without one), ``mesh``
    (its quality, None without one) and ``mesh_lifted``."""
    out: dict = {"quality": None, "lifted": None, "mesh": None}
    for name, g in (("image", image), ("mesh", mesh)):
        if g is None:
            continue
        b.reset(heap)
        b.start(g)
        r = b.poll()
        lifted = r is not None and r.lifted is not None
        if name == "image":
            out.update(quality=float(g.quality), lifted=lifted)
        else:
            out.update(mesh=float(g.quality), mesh_lifted=lifted)
    return out


def first_look(count: int, seed: int) -> list[dict]:
    import bt_search.learning.data as ds
    from bt_search.learning.grasps import plan_masks
    from primitives.learned.checkpoint import default_path
    from primitives.learned.gqcnn import DepthImage, load_gqcnn

    policies = {p: load_gqcnn(default_path(KINDS[p]), KINDS[p]) for p in PRIMITIVES}
    rows = []
    for i, b, obs in ds.scenes(count, seed, "test"):
        heap = b.heap
        img = DepthImage.of(obs.depth, obs.K, obs.T_world_camera, obs.bin.floor_z)
        objects = obs.ground_truth.objects
        exact = b.observe_with_truth(noisy=False)  # the mesh planner's view (each try resets)
        planner = mesh_planner()
        for mid, mask in plan_masks(obs, "learned"):
            obj = objects[int(np.argmax([int((o.modal & mask).sum()) for o in objects]))]
            for primitive, policy in policies.items():
                image, _ = policy.plan(
                    img, obs.K, obs.T_world_camera, mask, mid, obs.bin.floor_z, seed=i
                )
                if image is None:
                    continue
                mesh, _ = planner.grasp(exact, obj.id, primitive, "mesh")
                row = {"heap": i, "primitive": primitive, "object": int(obj.id)}
                rows.append({**row, **_executed(b, heap, image, mesh)})
        b.reset(heap)
        print(f"heap {i + 1}/{count}: {len(rows)} image grasps", file=sys.stderr)
    return rows, []


def alone(models: list[str], poses: int) -> tuple[list[dict], list]:
    """Each model alone in the bin, dropped in ``poses`` seeded orientations: both
    primitives' image grasp (noisy look, the object's true visible mask) and mesh grasp
    (the same look without noise), each executed from the object at rest."""
    import bt_search.learning.data as ds
    from backends.pybullet.heaps import random_quaternion
    from primitives.learned.checkpoint import default_path
    from primitives.learned.gqcnn import DepthImage, load_gqcnn

    policies = {p: load_gqcnn(default_path(KINDS[p]), KINDS[p]) for p in PRIMITIVES}
    b = ds.scene_backend("all")
    rows = []
    try:
        for model in models:
            for k in range(poses):
                rng = np.random.default_rng([k, 77])
                x, y = np.asarray(b.bin.center[:2]) + rng.normal(0.0, 0.02, 2)
                pose = np.r_[x, y, b.bin.floor_z + 0.06, random_quaternion(rng)]
                heap = b.make_heap([model], pose[None], seed=k)
                obs = b.observe_with_truth()
                exact = b.observe_with_truth(noisy=False)
                img = DepthImage.of(obs.depth, obs.K, obs.T_world_camera, obs.bin.floor_z)
                mask = obs.ground_truth.objects[0].modal
                planner = mesh_planner()
                for primitive, policy in policies.items():
                    image, _ = policy.plan(
                        img, obs.K, obs.T_world_camera, mask, 0, obs.bin.floor_z, seed=k
                    )
                    mesh, _ = planner.grasp(exact, 0, primitive, "mesh")
                    row = {"model": model, "pose": k, "primitive": primitive}
                    # a pose without an image grasp is kept for the mesh planner's count
                    rows.append({**row, **_executed(b, heap, image, mesh)})
            print(f"{model}: {poses} poses", file=sys.stderr)
    finally:
        b.close()
    return rows, []


def _rate(rows: list[dict], key: str = "lifted") -> str:
    if not rows:
        return "n=0"
    return (
        f"n={len(rows):4d} lift {np.mean([r[key] for r in rows]):.0%} "
        f"(planned {np.mean([r['quality'] for r in rows]):.2f})"
    )


def report(rows: list[dict]) -> None:
    if rows and "model" in rows[0]:
        for primitive in PRIMITIVES:
            sel = [r for r in rows if r["primitive"] == primitive]
            m = [r for r in sel if r["mesh"] is not None]
            print(
                f"{primitive}, alone: {len(sel)} poses; the mesh planner has a grasp in "
                f"{len(m)}, lifting {sum(r['mesh_lifted'] for r in m)}"
            )
        rows = [r for r in rows if r["lifted"] is not None]
    for primitive in PRIMITIVES:
        sel = [r for r in rows if r["primitive"] == primitive]
        if not sel:
            continue
        has = [r for r in sel if r["mesh"] is not None]
        none = [r for r in sel if r["mesh"] is None]
        print(f"{primitive}: {len(sel)} image grasps, {_rate(sel)}")
        print(f"  where ground truth's mesh planner has a grasp: {_rate(has)}")
        if has and "mesh_lifted" in has[0]:
            m = np.mean([r["mesh_lifted"] for r in has])
            print(f"    the mesh planner's own grasps there: lift {m:.0%}")
        for lo, hi in ((0.0, 0.5), (0.5, 0.8), (0.8, 1.01)):
            s = [r for r in has if lo <= r["mesh"] < hi]
            print(f"    its grasp's quality {lo:.1f}-{min(hi, 1.0):.1f}: {_rate(s)}")
        print(f"  where it has none:                         {_rate(none)}")
        for name, s in (("on the target", [r for r in sel if r.get("target")]),):
            if s:
                h = [r for r in s if r["mesh"] is not None]
                print(
                    f"  {name}: {_rate(s)}; mesh has a grasp: {_rate(h)}; "
                    f"none: {_rate([r for r in s if r['mesh'] is None])}"
                )


def against(saved: dict, run: str) -> None:
    """The in-loop run's mean actions against a bench ``run`` of the same tree on the same
    heaps (ground truth's), over the heaps both solved: as they are, and without the image
    grasps that failed on an object where the mesh planner had no grasp."""
    from bt_search.study.compare import load_run
    from bt_search.study.datasets import load_heaps

    tree = Path(saved["args"]["tree"]).stem
    seeds = [h.seed for h in load_heaps(saved["args"]["heaps"]).heaps]
    other = {r["seed"]: r for r in load_run(run) if r.get("tree") == tree and "seed" in r}
    failed = Counter(r["heap"] for r in saved["rows"] if r["mesh"] is None and not r["lifted"])
    both = [
        e
        for e in saved["episodes"]
        if e["success"] and other.get(seeds[e["heap"]], {}).get("success")
    ]
    if not both:
        print(f"no heap that both this run and {run} solved ({tree})")
        return
    mine = np.mean([e["actions"] for e in both])
    theirs = np.mean([other[seeds[e["heap"]]]["n_actions"] for e in both])
    less = np.mean([e["actions"] - failed[e["heap"]] for e in both])
    print(
        f"over the {len(both)} heaps both solved: {mine:.2f} actions against {theirs:.2f} "
        f"({mine / theirs:.3f}x); without the failed grasps where the mesh planner had "
        f"none, {less:.2f} ({less / theirs:.3f}x)"
    )


def main(argv: list[str]) -> int:
    a = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    a.add_argument("--tree", default="trees/largest_first_push.yaml")
    a.add_argument("--heaps", default="results/image_pipeline/concave/heaps_test_15.jsonl.gz")
    a.add_argument("--count", type=int, default=200)
    a.add_argument("--first-look", type=int, metavar="N", help="N fresh first looks instead")
    a.add_argument("--seed", type=int, default=41, help="of the first looks' heaps")
    a.add_argument("--alone", metavar="MODEL,...", help="these models, each alone in the bin")
    a.add_argument("--poses", type=int, default=6, help="with --alone: poses of each")
    a.add_argument("--json", metavar="FILE", help="the rows (gzip if it ends in .gz)")
    a.add_argument("--show", metavar="FILE", help="report a saved run")
    a.add_argument(
        "--against", metavar="RUN", help="with --show: a bench of the same tree and heaps"
    )
    args = a.parse_args(argv)
    if args.show:
        saved = read_json(args.show)
        report(saved["rows"])
        if args.against:
            against(saved, args.against)
        return 0
    if args.alone:
        rows, episodes = alone(args.alone.split(","), args.poses)
    elif args.first_look:
        rows, episodes = first_look(args.first_look, args.seed)
    else:
        rows, episodes = in_loop(args.tree, args.heaps, args.count)
    report(rows)
    if args.json:
        write_json(args.json, {"args": vars(args), "rows": rows, "episodes": episodes})
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
