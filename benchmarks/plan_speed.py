"""How long one GQ-CNN plan takes, with the policy's trial switches off and on.

    .venv/bin/python benchmarks/plan_speed.py [--scenes 15] [--seed 5]

On ``scenes`` fresh test-split heaps (4-20 objects), every learned segment of the first
look is planned by both shipped GQ-CNN policies, as shipped and then with each switch of
``primitives.learned.gqcnn.policy`` on (``SYMMETRIC_SCORING``, ``JAW_FLOOR_STOP``), twice
in turn in one process (the same looks, the same machine state), and prints the mean time
of a plan. Measured 2026-12-25 (AMD EPYC, 2 cores, otherwise idle; three runs): 22 ms as
shipped, 40 ms with the symmetric scoring (once 29 ms), 25 ms with the floor stop
(results/image_pipeline/README.md). Not a test: a minute.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import primitives  # noqa: E402,F401  first: pins the CPU kernels before numpy loads

# isort: split

import bt_search.learning.data as ds  # noqa: E402
import primitives.learned.gqcnn.policy as policy  # noqa: E402
from bt_search.learning.grasps import plan_masks  # noqa: E402
from primitives.learned.checkpoint import default_path  # noqa: E402
from primitives.learned.gqcnn import DepthImage, load_gqcnn  # noqa: E402

SWITCHES = ("SYMMETRIC_SCORING", "JAW_FLOOR_STOP")


def main(argv: list[str]) -> int:
    a = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    a.add_argument("--scenes", type=int, default=15)
    a.add_argument("--seed", type=int, default=5)
    args = a.parse_args(argv)
    policies = [load_gqcnn(default_path(k), k) for k in ("gqcnn-pj", "gqcnn-suction")]
    looks = []
    for _, _, obs in ds.scenes(args.scenes, args.seed, "test"):
        img = DepthImage.of(obs.depth, obs.K, obs.T_world_camera, obs.bin.floor_z)
        looks.append((img, obs, plan_masks(obs, "learned")))
    shipped = {name: getattr(policy, name) for name in SWITCHES}
    variants = [("as shipped", {})] + [(f"{name} on", {name: True}) for name in SWITCHES]
    try:
        for _ in range(2):
            for label, on in variants:
                for name in SWITCHES:
                    setattr(policy, name, on.get(name, shipped[name]))
                t0, n = time.perf_counter(), 0
                for img, obs, masks in looks:
                    for mid, mask in masks:
                        for p in policies:
                            p.plan(img, obs.K, obs.T_world_camera, mask, mid, obs.bin.floor_z)
                            n += 1
                ms = (time.perf_counter() - t0) / max(n, 1) * 1000
                print(f"{label:24s} {ms:6.1f} ms a plan ({n} plans)")
    finally:
        for name, value in shipped.items():
            setattr(policy, name, value)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
