"""How much better could the jaw GQ-CNN choose? Its chosen grasp against the candidates it
rejected, each executed in the simulator.

    .venv/bin/python benchmarks/jaw_ceiling.py [--count 50] [--seed 8] [--others 15] [--json FILE]
    .venv/bin/python benchmarks/jaw_ceiling.py --show FILE [FILE ...]   # saved runs, pooled

On ``count`` fresh training-split heaps (4-20 objects, the loop's object set, the sensor
model), for the 6 largest segments of the learned segmenter, the shipped jaw policy
(``models/`` or ``BT_SEARCH_MODELS``) plans as in an episode's first look; its chosen grasp
and ``others`` other candidates of the same plan that passed the collision checks (drawn
with the seed, without replacement) are each executed from the heap at rest (success = an
object lifted out, as in an image-mode episode). Prints:

- the chosen grasps' lift rate against their mean calibrated quality;
- the **ceiling**: the share of segments where at least one of the executed candidates
  lifted (a scorer that always picked the best of them would lift that often);
- the network's ranking within a segment (ROC AUC of its score among that segment's
  executed candidates, averaged over segments with both outcomes);
- why grasps failed (the simulator's message: contacts that cannot hold the object, the
  gripper hitting the grasped object itself or another, something between the jaws);
- lift and failure rates by the jaw's free margin on each side of the segment (the
  opening minus the segment's width along the jaw axis, halved), by the jaw centre's
  height relative to the segment's top, by the depth below the top, and by how much of
  the segment's object is visible (its visible fraction, from the simulator: a
  diagnostic may read it; runs saved before it have no such column);
- the within-segment ROC AUC of the same candidates scored on their symmetric crops
  (``GQCNNPolicy.predict(..., symmetric=True)``; runs saved before it have no such column).

Measured 2026-12-24 (AMD EPYC, 2 cores, the shipped round-2 networks, ``--seed 8`` and
``--seed 9`` at 50 heaps; ``--json`` output in
results/image_pipeline/concave/jaw_ceiling_s8.json.gz, ..._s9.json.gz): see
results/image_pipeline/README.md ("How much better the jaws could choose").
Not a test: about 3 minutes a seed.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import primitives  # noqa: E402,F401  first: pins the CPU kernels before numpy loads

# isort: split

import numpy as np  # noqa: E402

from benchmarks.rows import read_json, write_json  # noqa: E402
from bt_search.learning.grasps import first_look_plans  # noqa: E402
from primitives.learned.checkpoint import default_path  # noqa: E402
from primitives.learned.gqcnn import load_gqcnn  # noqa: E402
from primitives.learned.gqcnn.network import jaw_inputs, mask_inputs, stacked  # noqa: E402
from primitives.learned.gqcnn.sampler import MaskGeometry, run_width  # noqa: E402

CAUSES = ("lifted", "cannot hold", "hits the grasped object", "hits another", "other")


def cause(message: str, object_id: int) -> str:
    """The outcome class of one executed jaw grasp, from the simulator's message."""
    if "lifted out" in message:
        return "lifted"
    if "cannot hold" in message:
        return "cannot hold"
    if "gripper hits" in message:
        return (
            "hits the grasped object" if f"hits object {object_id} " in message else "hits another"
        )
    return "other"


def samples(count: int, seed: int, others: int) -> list[dict]:
    policy = load_gqcnn(default_path("gqcnn-pj"), "gqcnn-pj")
    rows: list[dict] = []
    for i, b, img, mid, mask, obj in first_look_plans(policy, count, seed):
        _, cand, q, _ = policy.last
        best = int(np.argsort(-q, kind="stable")[0])
        pool = np.setdiff1d(np.flatnonzero(q >= 0), [best])
        rng = np.random.default_rng([seed, i, mid])
        picks = [best, *(int(k) for k in rng.choice(pool, min(others, len(pool)), False))]
        c = cand.take(np.array(picks))
        widths = run_width(img, MaskGeometry(mask), c)
        crops, scal = jaw_inputs(img, c)  # the same candidates scored on their symmetric crops
        if policy.channels == 2:
            crops = stacked(crops, mask_inputs(img, c, mask))
        q_sym = policy.predict(crops, scal, symmetric=True)
        # heights above the floor of the jaw centre and of the segment's top under it
        centre_z = img.point(c.u, c.v, c.depth)[:, 2] - img.floor_z
        top_z = img.point(c.u, c.v, c.top)[:, 2] - img.floor_z
        for n, k in enumerate(picks):
            b.reset(b.heap)
            b.start(policy.grasp_of(k))
            r = b.poll()
            msg = r.message if r is not None else ""
            rows.append(
                {
                    "seed": seed,
                    "heap": i,
                    "mask": int(mid),
                    "chosen": n == 0,
                    "quality": float(q[k]),
                    "quality_symmetric": float(q_sym[n]),
                    "lifted": r is not None and r.lifted is not None,
                    "cause": cause(msg, int(obj.id)),
                    "message": msg,
                    "margin": float((cand.opening[k] - widths[n]) / 2),
                    "below_top": float(cand.depth[k] - cand.top[k]),
                    "relative_height": float(centre_z[n] / max(top_z[n], 1e-3)),
                    "visible": round(float(obj.visible_fraction), 4),
                    "model": obj.model,
                }
            )
    return rows


def _auc(pos: list[float], neg: list[float]) -> float:
    p, n = np.asarray(pos)[:, None], np.asarray(neg)[None, :]
    return float(np.mean((p > n) + 0.5 * (p == n)))


def _bins(rows: list[dict], key: str, edges: list[float]) -> list[dict]:
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        s = [r for r in rows if key in r and lo <= r[key] < hi]  # (older runs lack some)
        if s:
            c = Counter(r["cause"] for r in s)
            out.append(
                {
                    "from": lo,
                    "to": hi,
                    "n": len(s),
                    **{k: round(c[k] / len(s), 3) for k in CAUSES},
                    "mean_quality": round(float(np.mean([r["quality"] for r in s])), 3),
                }
            )
    return out


def report(rows: list[dict]) -> dict:
    segs: dict[tuple, list[dict]] = {}
    for r in rows:
        segs.setdefault((r.get("seed"), r["heap"], r["mask"]), []).append(r)
    chosen = [s[0] for s in segs.values()]
    aucs, aucs_sym = [], []
    for s in segs.values():
        pos = [r["quality"] for r in s if r["lifted"]]
        neg = [r["quality"] for r in s if not r["lifted"]]
        if pos and neg:
            aucs.append(_auc(pos, neg))
            if all("quality_symmetric" in r for r in s):  # (older runs lack it)
                pos = [r["quality_symmetric"] for r in s if r["lifted"]]
                neg = [r["quality_symmetric"] for r in s if not r["lifted"]]
                aucs_sym.append(_auc(pos, neg))
    rest = [r for s in segs.values() for r in s[1:]]
    out = {
        "segments": len(segs),
        "grasps": len(rows),
        "chosen_lift_rate": round(float(np.mean([r["lifted"] for r in chosen])), 3),
        "chosen_mean_quality": round(float(np.mean([r["quality"] for r in chosen])), 3),
        "others_lift_rate": round(float(np.mean([r["lifted"] for r in rest])), 3) if rest else None,
        "ceiling": round(float(np.mean([any(r["lifted"] for r in s) for s in segs.values()])), 3),
        "within_segment_auc": round(float(np.mean(aucs)), 3) if aucs else None,
        "segments_with_both_outcomes": len(aucs),
        "within_segment_auc_symmetric": round(float(np.mean(aucs_sym)), 3) if aucs_sym else None,
        "chosen_causes": dict(Counter(r["cause"] for r in chosen)),
        "all_causes": dict(Counter(r["cause"] for r in rows)),
    }
    for name, sel in (("chosen", chosen), ("all", rows)):
        out[f"by_margin_{name}"] = _bins(
            sel, "margin", [0, 0.002, 0.004, 0.006, 0.008, 0.0099, 0.03]
        )
        out[f"by_relative_height_{name}"] = _bins(
            sel, "relative_height", [0, 0.4, 0.6, 0.8, 0.9, 1.01]
        )
        out[f"by_below_top_{name}"] = _bins(sel, "below_top", [0, 0.008, 0.012, 0.016, 0.02, 0.031])
        out[f"by_visible_{name}"] = _bins(sel, "visible", [0, 0.5, 0.7, 0.85, 0.95, 1.01])
    return out


def show(out: dict) -> None:
    print(f"{out['segments']} segments, {out['grasps']} executed jaw grasps")
    print(
        f"chosen: {out['chosen_lift_rate']:.0%} lifted at mean quality "
        f"{out['chosen_mean_quality']:.2f}; the others: {out['others_lift_rate']:.0%}"
    )
    print(f"ceiling (some executed candidate of the segment lifted): {out['ceiling']:.0%}")
    print(
        f"within-segment ROC AUC of the score: {out['within_segment_auc']:.3f} "
        f"({out['segments_with_both_outcomes']} segments)"
    )
    if out.get("within_segment_auc_symmetric") is not None:
        print(
            "the same, scored on the symmetric crops (policy.SYMMETRIC_SCORING): "
            f"{out['within_segment_auc_symmetric']:.3f}"
        )
    print(f"chosen, why: {out['chosen_causes']}")
    for key in ("by_margin", "by_relative_height", "by_below_top", "by_visible"):
        if not out.get(f"{key}_all"):  # a column the saved runs do not have
            continue
        print(f"\n{key.replace('_', ' ')}: all candidates; the chosen ones")
        chosen = {c["from"]: c for c in out[f"{key}_chosen"]}
        for r in out[f"{key}_all"]:
            line = (
                f"  {r['from']:.3f}-{r['to']:.3f} n={r['n']:4d} lifted {r['lifted']:.0%} "
                f"q {r['mean_quality']:.2f} (cannot hold {r['cannot hold']:.0%}, hits the "
                f"grasped object {r['hits the grasped object']:.0%}, "
                f"another {r['hits another']:.0%})"
            )
            if (c := chosen.get(r["from"])) is not None:
                line += (
                    f" | chosen n={c['n']:3d} lifted {c['lifted']:.0%} q {c['mean_quality']:.2f}"
                )
            print(line)


def main(argv: list[str]) -> int:
    a = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    a.add_argument("--count", type=int, default=50)
    a.add_argument("--seed", type=int, default=8)
    a.add_argument("--others", type=int, default=15)
    a.add_argument("--json", metavar="FILE", help="rows and report (gzip if it ends in .gz)")
    a.add_argument(
        "--show", metavar="FILE", nargs="+", help="print the report of saved --json files, pooled"
    )
    args = a.parse_args(argv)
    if args.show:
        rows = []
        for n, name in enumerate(args.show):
            p = Path(name)
            rows += [{"seed": n, **r} for r in read_json(p)["rows"]]
        show(report(rows))
        return 0
    rows = samples(args.count, args.seed, args.others)
    out = report(rows)
    show(out)
    if args.json:
        write_json(args.json, {"rows": rows, "report": out}, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
