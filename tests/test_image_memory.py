"""With images, plan_grasp remembers where its grasps failed (avoid_failed's default is on
with the image planner, off with the mesh planner): from an unchanged picture the GQ-CNNs
plan a failed grasp again, and before this the paper's trees could spend an episode's
whole step budget on one spot (issue 21: heap 185 of the image-pipeline heaps, 30 failed
suctions on one segment)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from backends.pybullet.backend import PybulletBackend
from bt_search.language.loader import load_tree_text
from bt_search.run.episode import run_episode
from bt_search.study.datasets import load_heaps

ROOT = Path(__file__).resolve().parents[1]
HEAPS = ROOT / "results" / "image_pipeline" / "heaps_test_15.jsonl.gz"


def _point(a):
    return np.asarray(getattr(a, "center", None) or a.point, dtype=float)


def _run(perception: str, avoid_failed=None):
    heap = load_heaps(HEAPS).heaps[185]
    text = (ROOT / "trees" / "largest_first_push.yaml").read_text()
    if avoid_failed is not None:  # the paper's tree, told what to do
        text = text.replace("- plan_grasp: {", f"- plan_grasp: {{avoid_failed: {avoid_failed}, ")
        assert "avoid_failed" in text
    tree = load_tree_text(text, overrides={"steps_per_object": 1})
    backend = PybulletBackend(object_set="convex", perception=perception)
    try:
        return run_episode(tree, backend, heap, 1373313246)
    finally:
        backend.close()


def _repeats(result) -> int:
    """Grasps planned within 1 cm of an earlier failed grasp of the same primitive."""
    failed: list[tuple[str, np.ndarray]] = []
    n = 0
    for s in result.steps:
        if s.primitive == "push":
            continue
        p = _point(s.action)
        n += any(k == s.primitive and np.linalg.norm(p - q) < 0.01 for k, q in failed)
        if s.outcome != "lifted":
            failed.append((s.primitive, p))
    return n


@pytest.mark.parametrize("avoid", [None, "false"])
def test_image_grasps_do_not_return_to_a_failed_spot_unless_told(avoid):
    result = _run("image", avoid)
    failed = [s for s in result.steps if s.primitive != "push" and s.outcome != "lifted"]
    assert failed, "the heap was chosen because its image grasps fail"
    if avoid is None:  # the default: memory with the image planner
        assert _repeats(result) == 0
    else:  # the paper's memoryless trees: the same spot again and again
        assert _repeats(result) >= 3
