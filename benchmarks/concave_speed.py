"""What the concave object set costs against the convex one, on the same seeds.

    .venv/bin/python benchmarks/concave_speed.py [--size 15] [--count 20] [--seed 0]
        [--trees largest_first_push random] [--sets convex concave] [--profile]
        [--repeat] [--json FILE]

For each heap seed (``heap_seed(seed, i)``, as ``heaps generate`` draws them) a heap of
``size`` is generated from every set in turn (one backend per set, all in this process,
interleaved heap by heap so that the load of a shared machine falls on every set alike),
then every tree is run on it with the heap's seed. Prints per set: this process's CPU
seconds per heap generation, per episode and per action (wall seconds too: on a shared
machine they count other work); the share of the episode's wall time in the backend's
timers (physics, rendering) and in grasp planning; timesteps per settle and per action;
convex parts and triangles per object; the time of building models and grasp sets that
were not cached (kept apart: a study pays it once per model). Then the full study (1000
heaps each of N=10, 15, 20; the five paper trees and singulate_first on them; 2 workers)
extrapolated for each set two ways: the committed convex study's phases
(results/paper_study_convex/timing.log, its last complete run) scaled by the measured
concave/convex ratio of that phase, and directly (this run's seconds, N=``size``
standing for every N and the mean of the measured trees for all six, over the 2-worker
speed-up of results/paper_study_convex/SCALING).

Every heap and episode is hashed bit for bit (the heap's poses, each step's record and
exact action, the poses the episode ends in): ``--json`` writes the hashes, so two runs
(before and after a change meant only to make things faster) can be compared.
``--repeat`` generates and runs every concave heap a second time and checks the hashes are
the same. ``--profile`` prints each set's 25 most expensive functions (own time).
Not a test; ``--count 20`` of 15 with two trees takes about 2 minutes.

Measured (``--count 20``, 2 rounds before and after the speed-ups of ``World.parts_world``
and ``Camera.add_silhouette``, alternating; every hash identical in all four runs):

                                    convex        concave
    heap generation, CPU s          0.16-0.19     0.26-0.34
    episode, CPU s                  0.20-0.25     0.33-0.43
    actions an episode (success)    6.9 (98%)     10.0 (78%)
    an action, CPU s                0.029-0.037   0.033-0.043
    physics/rendering/planning      50/24/17%     53/23/15%
    timesteps an action, a settle   45, 31.5      42, 26.6
    a timestep in episodes, ms      0.31-0.42     0.40-0.56
    parts, triangles an object      1, 110        6.0, 234

The full study scaled from timing.log (38.2 min on the convex set): 63-66 min on the
concave set (heaps 6.7-7.3, episodes 56-59), the same before and after; the time a
machine's load adds moves both sets alike, so the ratio (1.7x) is the figure to trust.
Measured since, on an idle machine (2026-12-24, results/paper_study/timing.log): 48.8 min
(heaps 5.9, the five trees' episodes 42.9); this script's direct estimate that day was
50.2 min from 6 heaps.
A cold cache adds the concave set's 2079 models (~0.2 s each to build) and their grasp
sets (~0.05 s each), once. See ``PhysicsConfig`` (backends/pybullet/world.py) for what was
tried on the physics and why none of it is on.
"""

from __future__ import annotations

import argparse
import cProfile
import hashlib
import io
import json
import pstats
import re
import sys
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import primitives  # noqa: E402,F401  first: pins the CPU kernels before numpy loads

# isort: split

import numpy as np  # noqa: E402

from backends.pybullet import PybulletBackend  # noqa: E402
from backends.pybullet.objects import object_set  # noqa: E402
from bt_search.language.loader import load_tree  # noqa: E402
from bt_search.run.episode import run_episode  # noqa: E402
from bt_search.run.planning import GraspPlanner  # noqa: E402
from bt_search.study.datasets import heap_seed  # noqa: E402
from primitives.cache import cache_dir  # noqa: E402

STUDY = ROOT / "results" / "paper_study_convex"
STUDY_TREES = 6
STUDY_HEAPS = 1000
STUDY_SIZES = (10, 15, 20)


def _sha(obj: object) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


def _poses_hash(backend: PybulletBackend) -> str:
    w = backend.world
    rows = [[oid, *w.pose(oid)[0].tolist(), *w.pose(oid)[1].tolist()] for oid in sorted(w.bodies)]
    return _sha(rows)


def _episode_hash(result: object, backend: PybulletBackend) -> str:
    steps = [[s.to_json(), repr(s.action), s.quality, s.v_t] for s in result.steps]
    return _sha([result.success, result.failure_mode, steps, _poses_hash(backend)])


class _ModelTimer:
    """Counts the time ``object_set.model`` spends on models not yet in memory (built, or
    read from the disk cache) so that it can be kept out of heap generation's time."""

    def __init__(self, objects: object) -> None:
        self.seconds = 0.0
        self.count = 0
        inner = objects.model

        def model(key: str) -> object:
            n0 = objects.n_loaded
            t0 = time.perf_counter()
            m = inner(key)
            if objects.n_loaded > n0:
                self.seconds += time.perf_counter() - t0
                self.count += 1
            return m

        objects.model = model  # type: ignore[method-assign]


class _SetRun:
    """One object set's backend, planner and tallies."""

    def __init__(self, name: str, profile: bool) -> None:
        self.name = name
        self.objects = object_set(name)
        self.models = _ModelTimer(self.objects)
        self.backend = PybulletBackend(object_set=self.objects)
        self.planner = GraspPlanner(cache_dir=cache_dir())
        self.profile = cProfile.Profile() if profile else None
        self.t: dict[str, float] = defaultdict(float)
        self.n: dict[str, float] = defaultdict(float)
        self.by_tree: dict[str, list[float]] = defaultdict(list)
        self.hashes: list[str] = []

    def _timed(self, fn, *args, **kw):  # noqa: ANN001, ANN202
        if self.profile is not None:
            self.profile.enable()
        try:
            return fn(*args, **kw)
        finally:
            if self.profile is not None:
                self.profile.disable()

    def heap(self, size: int, seed: int) -> object:
        b, w = self.backend, self.backend.world
        t0 = dict(b.timers)
        s0 = dict(w.stats)
        m0 = self.models.seconds
        start, cpu = time.perf_counter(), time.process_time()
        heap = self._timed(b.generate_heap, size, seed)
        wall = time.perf_counter() - start
        models = self.models.seconds - m0
        self.t["models"] += models
        self.t["heap"] += wall - models
        self.t["heap_cpu"] += (time.process_time() - cpu) * (1.0 - models / max(wall, 1e-9))
        self.t["heap_physics"] += b.timers["physics"] - t0["physics"] - models
        self.t["heap_rendering"] += b.timers["rendering"] - t0["rendering"]
        self.n["heaps"] += 1
        self.n["heap_steps"] += w.stats["steps"] - s0["steps"]
        self.n["heap_settles"] += w.stats["settles"] - s0["settles"]
        for key in heap.models:
            m = self.objects.model(key)
            self.n["objects"] += 1
            self.n["parts"] += len(m.convex_parts)
            self.n["triangles"] += len(m.mesh.faces)
        self.hashes.append(_sha(heap.to_dict()))
        # grasp sets of the heap's models (computed once per model, or read from the cache)
        start = time.perf_counter()
        for key in heap.models:
            mesh = self.objects.model(key).mesh
            self.planner.database.parallel_jaw(mesh)
            self.planner.database.suction(mesh)
        self.t["grasp_sets"] += time.perf_counter() - start
        return heap

    def episode(self, tree: object, heap: object) -> str:
        b, w = self.backend, self.backend.world
        s0 = dict(w.stats)
        start, cpu = time.perf_counter(), time.process_time()
        r = self._timed(run_episode, tree, b, heap, seed=heap.seed, planner=self.planner)
        wall = time.perf_counter() - start
        self.t["episode"] += wall
        self.t["episode_cpu"] += time.process_time() - cpu
        self.by_tree[tree.name].append(time.process_time() - cpu)
        for part in ("physics", "rendering", "planning", "perception"):
            self.t[f"ep_{part}"] += r.timing.get(part, r.timing.get(f"{part}_s", 0.0))
        self.n["episodes"] += 1
        self.n["actions"] += r.n_actions
        self.n["successes"] += r.success
        self.n["ep_steps"] += w.stats["steps"] - s0["steps"]
        self.n["ep_settles"] += w.stats["settles"] - s0["settles"]
        self.n["ep_settle_steps"] += w.stats["settle_steps"] - s0["settle_steps"]
        h = _episode_hash(r, b)
        self.hashes.append(h)
        return h

    def summary(self) -> dict[str, float]:
        t, n = self.t, self.n
        ep = max(n["episodes"], 1)
        return {
            "heap_s": t["heap_cpu"] / max(n["heaps"], 1),
            "heap_wall_s": t["heap"] / max(n["heaps"], 1),
            "heap_physics_share": t["heap_physics"] / max(t["heap"], 1e-9),
            "heap_rendering_share": t["heap_rendering"] / max(t["heap"], 1e-9),
            "heap_steps": n["heap_steps"] / max(n["heaps"], 1),
            "heap_ms_per_step": 1e3 * t["heap_physics"] / max(n["heap_steps"], 1),
            "episode_s": t["episode_cpu"] / ep,
            "episode_wall_s": t["episode"] / ep,
            "actions": n["actions"] / ep,
            "success": n["successes"] / ep,
            "action_s": t["episode_cpu"] / max(n["actions"], 1),
            "physics_share": t["ep_physics"] / max(t["episode"], 1e-9),
            "rendering_share": t["ep_rendering"] / max(t["episode"], 1e-9),
            "planning_share": t["ep_planning"] / max(t["episode"], 1e-9),
            "steps_per_action": n["ep_steps"] / max(n["actions"], 1),
            "steps_per_settle": n["ep_settle_steps"] / max(n["ep_settles"], 1),
            "ms_per_step": 1e3 * t["ep_physics"] / max(n["ep_steps"], 1),
            "parts_per_object": n["parts"] / max(n["objects"], 1),
            "triangles_per_object": n["triangles"] / max(n["objects"], 1),
            "models_built": self.models.count,
            "models_s_each": t["models"] / max(self.models.count, 1),
            "grasp_sets_s": t["grasp_sets"],
        }


def _study_phases() -> tuple[dict[str, float], str] | None:
    """Heap generation and episode seconds of the last complete run in timing.log."""
    path = STUDY / "timing.log"
    if not path.is_file():
        return None
    blocks, cur = [], None
    for line in path.read_text().splitlines():
        if line.startswith("started"):
            cur = {"heading": line}
            blocks.append(cur)
        elif cur is not None and (m := re.match(r"(.*?) ([0-9.]+) s$", line)):
            cur[m.group(1)] = float(m.group(2))
    for b in reversed(blocks):
        heaps = [b.get(f"heaps N={n}") for n in STUDY_SIZES]
        five = b.get("bench, five paper trees, 15000 episodes")
        six = b.get("bench, singulate_first added, 3000 episodes")
        if None not in heaps and five is not None and six is not None:
            return {"heaps": sum(heaps), "episodes": five + six}, b["heading"]
    return None


def _speedup() -> float:
    """The 2-worker speed-up of results/paper_study_convex/SCALING (1.8 if unreadable)."""
    path = STUDY / "SCALING"
    if path.is_file():
        for line in path.read_text().splitlines():
            parts = line.split()
            if parts and parts[0] == "2" and parts[-1].endswith("x"):
                return float(parts[-1][:-1])
    return 1.8


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=15)
    ap.add_argument("--count", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trees", nargs="+", default=["largest_first_push", "random"])
    ap.add_argument("--sets", nargs="+", default=["convex", "concave"])
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--repeat", action="store_true")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    trees = [load_tree(ROOT / "trees" / f"{t}.yaml") for t in args.trees]
    runs = [_SetRun(name, args.profile) for name in args.sets]
    repeat = _SetRun("concave", False) if args.repeat and "concave" in args.sets else None
    mismatches = 0
    start = time.perf_counter()
    for i in range(args.count):
        seed = heap_seed(args.seed, i)
        for run in runs:
            heap = run.heap(args.size, seed)
            for tree in trees:
                run.episode(tree, heap)
        if repeat is not None:
            concave = next(r for r in runs if r.name == "concave")
            k = len(repeat.hashes)
            heap = repeat.heap(args.size, seed)
            for tree in trees:
                repeat.episode(tree, heap)
            pairs = zip(concave.hashes[k:], repeat.hashes[k:], strict=True)
            mismatches += sum(a != b for a, b in pairs)
        print(f"heap {i + 1}/{args.count} ({time.perf_counter() - start:.0f} s)", file=sys.stderr)

    sums = {run.name: run.summary() for run in runs}
    print(f"{args.count} heaps of {args.size}, trees: {', '.join(args.trees)}; seed {args.seed}")
    rows = [
        ("heap generation CPU s/heap", "heap_s", "{:.3f}"),
        ("  wall s/heap", "heap_wall_s", "{:.3f}"),
        ("  physics share", "heap_physics_share", "{:.0%}"),
        ("  rendering share", "heap_rendering_share", "{:.0%}"),
        ("  timesteps/heap", "heap_steps", "{:.0f}"),
        ("  ms/timestep", "heap_ms_per_step", "{:.3f}"),
        ("episode CPU s", "episode_s", "{:.3f}"),
        ("  wall s", "episode_wall_s", "{:.3f}"),
        ("actions/episode", "actions", "{:.2f}"),
        ("success", "success", "{:.0%}"),
        ("CPU s/action", "action_s", "{:.3f}"),
        ("  physics share", "physics_share", "{:.0%}"),
        ("  rendering share", "rendering_share", "{:.0%}"),
        ("  planning share", "planning_share", "{:.0%}"),
        ("  timesteps/action", "steps_per_action", "{:.0f}"),
        ("  timesteps/settle", "steps_per_settle", "{:.1f}"),
        ("  ms/timestep", "ms_per_step", "{:.3f}"),
        ("convex parts/object", "parts_per_object", "{:.2f}"),
        ("triangles/object", "triangles_per_object", "{:.0f}"),
        ("models not in memory", "models_built", "{:.0f}"),
        ("  s each (built or read)", "models_s_each", "{:.3f}"),
        ("grasp sets s (all heaps)", "grasp_sets_s", "{:.1f}"),
    ]
    names = [r.name for r in runs]
    print(f"{'':28}" + "".join(f"{n:>12}" for n in names))
    for label, key, fmt in rows:
        print(f"{label:28}" + "".join(f"{fmt.format(sums[n][key]):>12}" for n in names))
    for run in runs:
        per = ", ".join(f"{t} {np.mean(v):.3f} s" for t, v in run.by_tree.items())
        print(f"{run.name}: episode CPU s by tree: {per}")

    speedup = _speedup()
    phases = _study_phases()
    estimates: dict[str, dict[str, float]] = {}
    print(f"\nfull study on 2 workers (x{speedup:.2f} over one), minutes:")
    for n in names:
        s = sums[n]
        direct_heaps = len(STUDY_SIZES) * STUDY_HEAPS * s["heap_s"] / speedup
        direct_eps = len(STUDY_SIZES) * STUDY_HEAPS * STUDY_TREES * s["episode_s"] / speedup
        est = {"direct_heaps_s": direct_heaps, "direct_episodes_s": direct_eps}
        line = f"  {n:8} direct {(direct_heaps + direct_eps) / 60:6.1f}"
        line += f" (heaps {direct_heaps / 60:.1f}, episodes {direct_eps / 60:.1f})"
        if phases is not None and "convex" in sums:
            c = sums["convex"]
            h = phases[0]["heaps"] * s["heap_s"] / c["heap_s"]
            e = phases[0]["episodes"] * s["episode_s"] / c["episode_s"]
            est |= {"scaled_heaps_s": h, "scaled_episodes_s": e}
            line += f"; from timing.log {(h + e) / 60:6.1f}"
            line += f" (heaps {h / 60:.1f}, episodes {e / 60:.1f})"
        estimates[n] = est
        print(line)
    if phases is not None:
        print(f"  (timing.log: {phases[1]})")
    if repeat is not None:
        total = len(repeat.hashes)
        print(f"\nconcave repeated: {total - mismatches} of {total} heaps and episodes identical")

    if args.profile:
        for run in runs:
            out = io.StringIO()
            pstats.Stats(run.profile, stream=out).sort_stats("tottime").print_stats(25)
            print(f"\n---- profile: {run.name} ----")
            print("\n".join(out.getvalue().splitlines()[:45]))
    if args.json is not None:
        doc = {
            "args": {k: str(v) for k, v in vars(args).items()},
            "summary": sums,
            "estimates": estimates,
            "hashes": {r.name: r.hashes for r in runs},
            "repeat_mismatches": mismatches if repeat is not None else None,
        }
        args.json.write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
