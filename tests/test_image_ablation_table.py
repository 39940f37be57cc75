"""benchmarks/image_ablation.py: the ablation's table from bench records (lift rates per
primitive, repeated failures, actions against ground truth on the heaps both solved)."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ablation = runpy.run_path(str(ROOT / "benchmarks" / "image_ablation.py"), run_name="ablation")


def _step(primitive, mask, outcome, quality=0.5, message=""):
    return {"primitive": primitive, "object": None, "mask": mask, "outcome": outcome,
            "quality": quality, "message": message}  # fmt: skip


def _record(index, success, steps, tree="largest_first_push"):
    return {"tree_file": f"trees/{tree}.yaml", "index": index, "success": success,
            "n_actions": len(steps), "failure_mode": None if success else "step_limit",
            "steps": steps}  # fmt: skip


def _write(path: Path, records):
    path.mkdir(parents=True)
    (path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))


def test_rows_count_lifts_repeats_and_the_ratio_to_ground_truth(tmp_path):
    _write(tmp_path / "ground_truth", [
        _record(0, True, [_step("suction", 1, "lifted")]),
        _record(1, True, [_step("suction", 2, "lifted"), _step("suction", 3, "lifted")]),
    ])  # fmt: skip
    no_seal = "no seal on object 4 at that point"
    _write(tmp_path / "learned_masks", [
        _record(0, True, [
            _step("suction", 2, "nothing", 0.2, no_seal),
            _step("suction", 2, "nothing", 0.2, no_seal),  # the same segment again
            _step("push", 2, "moved"),
            _step("parallel_jaw", 2, "nothing", 0.6, "the jaws closed on nothing"),
            _step("suction", 2, "lifted", 0.95),
        ]),
        _record(1, False, [_step("suction", 0, "nothing", 0.1, no_seal)]),
    ])  # fmt: skip
    runs = {s: ablation["read"](tmp_path / s / "results.jsonl") for s in ablation["STAGES"]}
    runs = {s: r for s, r in runs.items() if r}
    rows = {r["stage"]: r for r in ablation["stage_rows"](runs)}
    img = rows["learned_masks"]
    assert img["success"] == 0.5 and img["both_solved"] == 1
    assert img["actions_ratio_to_gt"] == 5.0  # 5 actions against 1 on heap 0
    assert img["lift"] == {"suction": 0.25, "parallel_jaw": 0.0}
    assert img["push_share"] == 1 / 6
    assert (img["failed_grasps"], img["repeated_failures"]) == (4, 1)
    why = ablation["reasons"](runs)["learned_masks"]["suction"]
    assert why == {"no seal on object at that point": 3, "lifted": 1}
    rel = ablation["reliability"](runs)["learned_masks"]["suction"]
    assert [b["n"] for b in rel] == [1, 2, 0, 0, 0, 1]
    assert rel[-1]["lift_rate"] == 1.0 and rel[1]["lift_rate"] == 0.0
