"""Where the image pipeline loses its grasps: the ablation's stages side by side.

    .venv/bin/python benchmarks/image_ablation.py [results/image_pipeline/ablation] [--json]

Reads ``DIR/STAGE/results.jsonl`` (or ``.jsonl.gz``) for each stage that is there
(ground truth from ``DIR/../ground_truth`` where ``DIR`` has none; see
``results/image_pipeline/ablation/COMMAND``: the same trees on the same heaps with ground
truth, true masks, learned masks, and both on exact images) and prints Markdown tables:

1. per tree and stage: success, mean actions over the heaps both it and ground truth
   solved (with the ratio to ground truth's on those heaps), the fraction of suction and
   parallel-jaw attempts that lifted an object, the share of pushes among the actions,
   failed grasps and how many of them repeat the step before (the same primitive on the
   same segment, right after it failed: a tree without memory retries a plan that the
   unchanged scene gives again), and the failure modes;
2. why attempts failed: the backend's outcome messages, grouped (ids removed), per stage
   and primitive, as a share of that stage's attempts;
3. in-loop reliability: the executed grasps binned by the quality the planner predicted,
   with their lift rate (the reliability table of the full pipeline in the loop).

A grasp "lifts" when its outcome is ``lifted`` (some object left the bin; in image mode
that is the object the tool met, not necessarily the segment's majority object).
"""

from __future__ import annotations

import json
import math
import re
import runpy
import sys
from collections import Counter, defaultdict
from pathlib import Path

# the bench-record reader of the sibling script (both standard library only)
read_finished = runpy.run_path(str(Path(__file__).with_name("image_vs_truth.py")))["_read"]

STAGES = ("ground_truth", "true_masks", "true_masks_exact", "learned_masks", "learned_masks_exact")
BINS = (0.0, 0.15, 0.3, 0.5, 0.75, 0.9, 1.0001)
GRASPS = ("suction", "parallel_jaw")


def read(path: Path) -> dict[tuple[str, int], dict]:
    """Finished records by (tree, heap index), as ``image_vs_truth.py`` reads them; empty
    for a stage that did not run."""
    if not path.exists() and not Path(f"{path}.gz").exists():
        return {}
    return read_finished(path)


def why(message: str) -> str:
    """An outcome message without its ids and numbers: the failure's kind."""
    m = re.sub(r"\bobject \d+", "object", message)
    m = re.sub(r"\(.*?\)", "", m)
    m = re.sub(r"-?\d+(\.\d+)?( ?(m|cm|mm))?", "#", m)
    return m.split(";")[0].strip()


def mean_se(xs: list[float]) -> tuple[float, float]:
    m = sum(xs) / len(xs)
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else 0.0
    return m, sd / math.sqrt(len(xs))


def stage_rows(runs: dict[str, dict]) -> list[dict]:
    gt = runs.get("ground_truth", {})
    rows = []
    trees = sorted({t for recs in runs.values() for t, _ in recs})
    for tree in trees:
        for stage, recs in runs.items():
            mine = {i: r for (t, i), r in recs.items() if t == tree}
            if not mine:
                continue
            both = [
                i for i, r in mine.items() if r["success"] and gt.get((tree, i), {}).get("success")
            ]
            attempts = Counter()
            lifted = Counter()
            n_actions = 0
            pushes = 0
            failed = repeats = 0
            for r in mine.values():
                prev = None
                for s in r["steps"]:
                    n_actions += 1
                    if s["primitive"] == "push":
                        pushes += 1
                        prev = None
                        continue
                    attempts[s["primitive"]] += 1
                    lifted[s["primitive"]] += s["outcome"] == "lifted"
                    if s["outcome"] != "lifted":
                        failed += 1
                        here = (s["primitive"], s.get("mask", s["object"]))
                        repeats += prev == here
                        prev = here
                    else:
                        prev = None
            acts = [mine[i]["n_actions"] for i in both]
            gt_acts = [gt[(tree, i)]["n_actions"] for i in both]
            solved = [r["n_actions"] for r in mine.values() if r["success"]]
            m, se = mean_se(solved) if solved else (float("nan"), 0.0)
            rows.append(
                {
                    "tree": tree,
                    "stage": stage,
                    "heaps": len(mine),
                    "success": sum(r["success"] for r in mine.values()) / len(mine),
                    "mean_actions": m,
                    "sem_actions": se,
                    "both_solved": len(both),
                    "actions_ratio_to_gt": (sum(acts) / sum(gt_acts)) if gt_acts else None,
                    "lift": {k: (lifted[k] / attempts[k] if attempts[k] else None) for k in GRASPS},
                    "attempts": dict(attempts),
                    "push_share": pushes / n_actions if n_actions else 0.0,
                    "failed_grasps": failed,
                    "repeated_failures": repeats,
                    "failure_modes": dict(
                        Counter(r["failure_mode"] for r in mine.values() if not r["success"])
                    ),
                }
            )
    return rows


def reasons(runs: dict[str, dict]) -> dict:
    out: dict = {}
    for stage, recs in runs.items():
        for k in GRASPS:
            c = Counter()
            for r in recs.values():
                for s in r["steps"]:
                    if s["primitive"] == k:
                        c["lifted" if s["outcome"] == "lifted" else why(s["message"])] += 1
            if c:
                out.setdefault(stage, {})[k] = dict(c.most_common())
    return out


def reliability(runs: dict[str, dict]) -> dict:
    out: dict = {}
    for stage, recs in runs.items():
        for k in GRASPS:
            q = defaultdict(list)
            for r in recs.values():
                for s in r["steps"]:
                    if s["primitive"] == k:
                        b = next(j for j in range(len(BINS) - 1) if s["quality"] < BINS[j + 1])
                        q[b].append((s["quality"], s["outcome"] == "lifted"))
            table = []
            for b in range(len(BINS) - 1):
                xs = q.get(b, [])
                table.append(
                    {
                        "bin": f"[{BINS[b]:.2f}, {min(BINS[b + 1], 1.0):.2f})",
                        "n": len(xs),
                        "mean_quality": sum(x[0] for x in xs) / len(xs) if xs else None,
                        "lift_rate": sum(x[1] for x in xs) / len(xs) if xs else None,
                    }
                )
            out.setdefault(stage, {})[k] = table
    return out


def pct(x) -> str:
    return "–" if x is None else f"{100 * x:.0f}%"


def main(argv: list[str]) -> int:
    args = [a for a in argv if not a.startswith("--")]
    root = Path(args[0]) if args else Path("results/image_pipeline/ablation")
    runs = {s: read(root / s / "results.jsonl") for s in STAGES}
    if not runs["ground_truth"]:  # a sub-study (before_memory/) compares with its parent's
        runs["ground_truth"] = read(root.parent / "ground_truth" / "results.jsonl")
    runs = {s: r for s, r in runs.items() if r}
    if not runs:
        print(f"{root}: no stage's results.jsonl found", file=sys.stderr)
        return 2
    rows = stage_rows(runs)
    why_ = reasons(runs)
    rel = reliability(runs)
    if "--json" in argv:
        print(json.dumps({"rows": rows, "reasons": why_, "reliability": rel}, indent=1))
        return 0
    print(
        "| tree | stage | heaps | success | mean actions | actions / GT (both solved) "
        "| suction lift | jaw lift | pushes | failed grasps (repeats) | failure modes |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        ratio = r["actions_ratio_to_gt"]
        fm = ", ".join(f"{k} {v}" for k, v in sorted(r["failure_modes"].items()))
        print(
            f"| {r['tree']} | {r['stage']} | {r['heaps']} | {100 * r['success']:.1f}% "
            f"| {r['mean_actions']:.2f} ± {r['sem_actions']:.2f} "
            f"| {'–' if ratio is None else f'{ratio:.2f}'} ({r['both_solved']}) "
            f"| {pct(r['lift']['suction'])} of {r['attempts'].get('suction', 0)} "
            f"| {pct(r['lift']['parallel_jaw'])} of {r['attempts'].get('parallel_jaw', 0)} "
            f"| {100 * r['push_share']:.1f}% "
            f"| {r['failed_grasps']} ({r['repeated_failures']}) | {fm} |"
        )
    print()
    print("Why grasps failed (all trees; share of the stage's attempts of that primitive):")
    print()
    for stage, per in why_.items():
        for k, c in per.items():
            n = sum(c.values())
            parts = "; ".join(f"{m} {100 * v / n:.0f}%" for m, v in list(c.items())[:6])
            print(f"- {stage}, {k} ({n}): {parts}")
    print()
    print("In-loop reliability (executed grasps, all trees): lift rate (n, mean predicted)")
    print()
    bins = [b["bin"] for b in next(iter(next(iter(rel.values())).values()))]
    print("| stage | primitive | " + " | ".join(bins) + " |")
    print("|---|---|" + "---:|" * len(bins))
    for stage, per in rel.items():
        for k, table in per.items():
            cells = [
                "–"
                if not b["n"]
                else f"{100 * b['lift_rate']:.0f}% ({b['n']}, {b['mean_quality']:.2f})"
                for b in table
            ]
            print(f"| {stage} | {k} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
