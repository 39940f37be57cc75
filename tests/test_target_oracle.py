"""benchmarks/target_oracle.py: which object a segment shows, and the oracle's plans on a
real look (the mesh planner's on the target's segment, the image policy's elsewhere)."""

from __future__ import annotations

import runpy
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from backends.pybullet.backend import PybulletBackend
from bt_search.run.planning import GraspPlanner

ROOT = Path(__file__).resolve().parents[1]
oracle = runpy.run_path(str(ROOT / "benchmarks" / "target_oracle.py"), run_name="oracle")


def _truth(*masks):
    return SimpleNamespace(
        objects=tuple(SimpleNamespace(id=i, modal=m) for i, m in enumerate(masks)), target_id=0
    )


def test_a_segment_shows_the_object_with_most_of_its_pixels_if_it_has_a_quarter():
    a, b, c = (np.zeros((4, 10), bool) for _ in range(3))
    a[:, :3], b[:, 3:8], c[:, 8:] = True, True, True
    truth = _truth(a, b, c)
    whole = np.ones((4, 10), bool)
    assert oracle["true_object"](whole, truth).id == 1  # b has 20 of its 40 pixels
    assert oracle["true_object"](a, truth).id == 0
    thin = np.zeros((4, 10), bool)
    thin[:, 2:4] = True  # 4 pixels of a, 4 of b: the first with the most
    assert oracle["true_object"](thin, truth).id == 0
    mostly_floor = np.zeros((40, 10), bool)
    mostly_floor[:, 0] = True  # 4 of its 40 pixels are a's: under a quarter
    truth_tall = _truth(*(np.pad(m, ((0, 36), (0, 0))) for m in (a, b, c)))
    assert oracle["true_object"](mostly_floor, truth_tall) is None
    assert oracle["true_object"](np.zeros((4, 10), bool), truth) is None


def test_the_oracle_plans_the_targets_grasps_with_the_mesh_planner(grasp_cache):
    backend = PybulletBackend(perception="image", masks="true", split="test")
    try:
        looks = oracle["ExactLooks"](backend)
        backend.reset(backend.generate_heap(6, 4))  # its target: suction, no jaw grasp
        obs = backend.observe()
        truth = looks.latest
        assert obs.ground_truth is None and truth.ground_truth is not None
        target = obs.given.target_id
        mesh = GraspPlanner(cache_dir=grasp_cache)
        plans = {}
        for mode in ("mesh", "better"):
            planner = oracle["TargetOracle"](looks, mode, mesh=mesh, cache_dir=grasp_cache)
            planner.observe_masks(obs, obs.given.masks)
            plans[mode] = {
                (oid, p): planner.grasp(obs, oid, p, "image")
                for oid in (m.id for m in obs.given.masks)
                for p in ("suction", "parallel_jaw")
            }
        image = GraspPlanner(cache_dir=grasp_cache)
        image.observe_masks(obs, obs.given.masks)
    finally:
        backend.close()
    shown = {m.id: oracle["true_object"](m.mask, truth.ground_truth) for m in obs.given.masks}
    assert shown[target] is not None and shown[target].id == target  # the target shows
    has = {
        p: mesh.grasp(truth, target, p, "mesh")[0] is not None for p in ("suction", "parallel_jaw")
    }
    assert has == {"suction": True, "parallel_jaw": False}  # both of the oracle's cases
    for mode, planned in plans.items():
        for (oid, policy), (grasp, why) in planned.items():
            plain, _ = image.grasp(obs, oid, policy, "image")
            truth_grasp = None
            if shown[oid] is not None and shown[oid].id == target:
                truth_grasp, _ = mesh.grasp(truth, target, policy, "mesh")
                if truth_grasp is not None:  # the mesh planner's, on the segment's id
                    assert (grasp.quality, grasp.object_id) == (truth_grasp.quality, oid)
                    continue
                if mode == "mesh":  # none, as ground truth would refuse
                    assert grasp is None and why.startswith("the mesh planner has none")
                    continue
            # every other segment, and better's target without a mesh grasp: the image plan
            assert (grasp is None) == (plain is None)
            if grasp is not None:
                assert grasp.quality == plain.quality
