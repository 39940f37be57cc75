"""The same seeded work gives the same bits whatever CPU the machine has.

Machines differ, for numpy and OpenBLAS, in the SIMD kernels they pick. Each case runs one
seeded workload (a heap of 6 generated, the grasp sets of its models computed from
scratch, a Largest-First + Pushing episode on it) in a fresh process under settings that
make numpy and OpenBLAS behave as on another machine: numpy limited to AVX2 or to its
baseline (``NPY_DISABLE_CPU_FEATURES``), OpenBLAS forced to another core type
(``OPENBLAS_CORETYPE``). Pinned (the default), every digest must be identical. The
control case shows the workload is sensitive to those settings: with the pin turned off
(``BT_SEARCH_NATIVE_CPU=1``), OpenBLAS's kernel choice changes the grasp sets.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from functools import cache

import pytest
from conftest import ROOT

WORKLOAD = r"""
import hashlib, json, sys
import bt_search  # first: it pins the CPU kernels before numpy loads
from backends import get_backend
from primitives.determinism import environment
from primitives.cache import computation_tag
from primitives.grasp_database import GraspDatabase

backend = get_backend("pybullet")
heap = backend.generate_heap(6, seed=11)
db = GraspDatabase(cache_dir=None)
h = hashlib.sha256()
for key in heap.models:
    mesh = backend.object_set.model(key).mesh
    for gs in (db.parallel_jaw(mesh), db.suction(mesh)):
        for value in vars(gs).values():
            h.update(value.tobytes() if hasattr(value, "tobytes") else repr(value).encode())
tree = bt_search.load_tree(sys.argv[1])
result = bt_search.run_episode(tree, backend, heap, seed=3).to_json()
result.pop("timing")
env = environment()
print(json.dumps({
    "heap": repr(heap.poses.tolist() if hasattr(heap.poses, "tolist") else heap.poses),
    "grasps": h.hexdigest(),
    "episode": result,
    "pinned": env["pinned"],
    "openblas": env["openblas_core"],
    "dispatch": env["cpu_dispatch"],
    "cache_tag": computation_tag([]),
}))
backend.close()
"""

# what another machine would pick: numpy's dispatch ceiling and OpenBLAS's core type
MACHINES = {
    "this machine": {},
    "AVX2, Haswell BLAS": {
        "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
        "OPENBLAS_CORETYPE": "Haswell",
    },
    "baseline, Nehalem BLAS": {
        "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR",
        "OPENBLAS_CORETYPE": "Nehalem",
    },
}


def fresh_env() -> dict[str, str]:
    """This process's environment without its CPU settings or the pin's opt-out, so a child
    process starts as on a machine where nobody set them (the parent's pin included)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NPY_", "OPENBLAS_"))}
    env.pop("BT_SEARCH_NATIVE_CPU", None)
    return env


@cache
def digest(machine: str, native: bool = False, core: str | None = None) -> dict:
    env = fresh_env()
    env.update(MACHINES[machine])
    if core is not None:
        env["OPENBLAS_CORETYPE"] = core
    if native:
        env["BT_SEARCH_NATIVE_CPU"] = "1"
    tree = str(ROOT / "trees" / "largest_first_push.yaml")
    out = subprocess.run(
        [sys.executable, "-c", WORKLOAD, tree],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("machine", [m for m in MACHINES if m != "this machine"])
def test_pinned_results_identical_under_other_cpu_settings(machine):
    here, there = digest("this machine"), digest(machine)
    assert here["pinned"] and there["pinned"]
    assert there["dispatch"] == []  # numpy runs its baseline kernels only
    assert set(there["openblas"].values()) <= {"Prescott", "Katmai"}
    assert there["heap"] == here["heap"]
    assert there["grasps"] == here["grasps"]
    assert there["episode"] == here["episode"]
    assert here["episode"]["n_actions"] >= 1
    assert there["cache_tag"] == here["cache_tag"]  # pinned runs share cached grasp sets


def test_unpinned_kernels_change_the_grasp_sets():
    """The control: without the pin, OpenBLAS's core type alone changes the numbers, so the
    identity above is the pin's doing, not a workload that never touches those kernels."""
    native = digest("this machine", native=True)
    generic = digest("this machine", native=True, core="Prescott")
    assert not native["pinned"]
    # a native process files its cached models and grasp sets apart from pinned ones
    assert native["cache_tag"] != digest("this machine")["cache_tag"]
    if native["openblas"] == generic["openblas"]:
        pytest.skip(f"this CPU's OpenBLAS already runs {native['openblas']}: nothing to vary")
    assert native["grasps"] != generic["grasps"]


def test_numpy_imported_first_is_reported_unpinned():
    code = (
        "import numpy, json\n"
        "import primitives\n"
        "from primitives.determinism import environment\n"
        "print(json.dumps(environment()))\n"
    )
    env = fresh_env()
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    stamp = json.loads(out.stdout)
    assert stamp["pinned"] is False
    assert stamp["cpu_dispatch"]  # numpy picked this CPU's kernels
    for key in ("python", "numpy", "scipy", "pybullet", "trimesh", "opencv", "torch"):
        assert stamp[key], key
    assert len(stamp["lock"]) == 16


def test_bench_records_carry_their_environment(tmp_path):
    from bt_search import run_bench

    out = run_bench([ROOT / "trees" / "largest_first.yaml"], [(3, 1)], tmp_path, 1, [], seed=2)
    (record,) = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
    env = record["environment"]
    assert env["pinned"] is True and env["cpu_dispatch"] == []
    assert env["numpy"] and env["pybullet"] and len(env["lock"]) == 16
    # a git checkout names its commit; a copy without .git (a tarball) says it cannot
    if (ROOT / ".git").exists():
        assert len(env["commit"]) == 40 and isinstance(env["dirty"], bool)
    else:
        assert env["commit"] is None and env["dirty"] is None
