"""Does the jaw GQ-CNN lack where the object's mass lies? Its score against two measures
of the grasp's distance from the centre of mass, on real rollouts.

    .venv/bin/python benchmarks/jaw_context.py [--count 30] [--seed 911] [--json FILE]

On ``count`` fresh training-split heaps (the loop's object set, the sensor model), for the
6 largest segments of the learned segmenter, the shipped jaw policy (``models/`` or
``BT_SEARCH_MODELS``) plans as in an episode; its chosen grasp and 3 other scored
candidates of the same plan (drawn with the seed) are each executed from the heap at rest
(success = an object lifted out, as in an image-mode episode). For each, two distances
between the jaw centre and the mass, perpendicular to the jaw axis in the horizontal
plane (where the gravity torque about the axis must be carried by the pads' torsional
friction): to the visible centroid of the segment (deprojected at the grasp's depth),
which a network could be given, and to the true centre of mass of the object the segment
mostly covers (an oracle). Prints the lift rate by quintile of each, and the mean
log-loss of logistic fits of the outcome on the calibrated score's logit alone and with
each distance added: where a distance adds nothing to the score, the network already
uses what it carries.

Measured 2026-12-24 (AMD EPYC, 2 cores, the shipped round-2 networks, the defaults: 424
executed grasps; ``--json`` output in results/image_pipeline/concave/jaw_context.json.gz):
see results/image_pipeline/README.md ("Why the jaws fail").
Not a test: about 3 minutes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import primitives  # noqa: E402,F401  first: pins the CPU kernels before numpy loads

# isort: split

import numpy as np  # noqa: E402

from bt_search.learning.grasps import first_look_plans, rollout  # noqa: E402
from primitives.learned.checkpoint import default_path  # noqa: E402
from primitives.learned.gqcnn import load_gqcnn  # noqa: E402


def samples(count: int, seed: int) -> list[dict]:
    policy = load_gqcnn(default_path("gqcnn-pj"), "gqcnn-pj")
    rows: list[dict] = []
    for i, b, img, mid, mask, obj in first_look_plans(policy, count, seed):
        _, cand, q, _ = policy.last
        order = np.argsort(-q, kind="stable")
        scored = order[: max(1, int((q >= 0).sum()))]
        rng = np.random.default_rng([seed, i, mid])
        picks = [int(order[0]), *(int(k) for k in rng.choice(scored, size=3))]
        vv, uu = np.nonzero(mask)
        for n, k in enumerate(picks):
            grasp = policy.grasp_of(k)
            centre, axis = np.asarray(grasp.center), np.asarray(grasp.axis)
            centroid = img.point(np.array([uu.mean()]), np.array([vv.mean()]),
                                 np.array([cand.depth[k]]))[0]  # fmt: skip
            rows.append(
                {
                    "heap": i,
                    "mask": int(mid),
                    "chosen": n == 0,
                    "quality": float(q[k]),
                    "lifted": bool(rollout(b, grasp, of_object=False)),
                    "to_centroid": _perpendicular(centroid - centre, axis),
                    "to_mass": _perpendicular(obj.pose[:3, 3] - centre, axis),
                    "model": obj.model,
                }
            )
    return rows


def _perpendicular(d: np.ndarray, axis: np.ndarray) -> float:
    """Horizontal length of ``d`` once its part along the jaw ``axis`` is removed (m)."""
    p = d - (d @ axis) * axis
    return float(np.hypot(p[0], p[1]))


def logloss(features: np.ndarray, y: np.ndarray) -> float:
    """Mean log-loss of the maximum-likelihood logistic fit of ``y`` on ``features``."""
    from scipy.optimize import minimize

    X = np.c_[features, np.ones(len(y))]

    def nll(w):
        z = X @ w
        return float(np.sum(np.logaddexp(0.0, z) - y * z))

    w = minimize(nll, np.zeros(X.shape[1]), method="BFGS").x
    return nll(w) / len(y)


def report(rows: list[dict]) -> dict:
    y = np.array([r["lifted"] for r in rows], float)
    q = np.clip([r["quality"] for r in rows], 1e-4, 1 - 1e-4)
    logit = np.log(q / (1 - q))
    out: dict = {"grasps": len(rows), "lift_rate": float(y.mean())}
    chosen = np.array([r["chosen"] for r in rows])
    out["chosen"] = {"n": int(chosen.sum()), "lift_rate": float(y[chosen].mean()),
                     "mean_quality": float(q[chosen].mean())}  # fmt: skip
    out["logloss"] = {"score": logloss(logit[:, None], y)}
    for name in ("to_centroid", "to_mass"):
        d = np.array([r[name] for r in rows])
        out["logloss"][f"score + {name}"] = logloss(np.c_[logit, d / 0.05], y)
        edges = np.quantile(d, np.linspace(0, 1, 6))
        out[name] = []
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            s = (d >= lo) & (d <= hi)
            out[name].append({
                "from_cm": round(100 * lo, 1), "to_cm": round(100 * hi, 1), "n": int(s.sum()),
                "lift_rate": round(float(y[s].mean()), 3),
                "mean_quality": round(float(q[s].mean()), 3),
            })  # fmt: skip
    return out


def main(argv: list[str]) -> int:
    a = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    a.add_argument("--count", type=int, default=30)
    a.add_argument("--seed", type=int, default=911)
    a.add_argument("--json", metavar="FILE")
    args = a.parse_args(argv)
    rows = samples(args.count, args.seed)
    out = report(rows)
    print(f"{out['grasps']} executed jaw grasps, {out['lift_rate']:.0%} lifted; chosen "
          f"{out['chosen']['n']}: {out['chosen']['lift_rate']:.0%} lifted at mean quality "
          f"{out['chosen']['mean_quality']:.2f}")  # fmt: skip
    for name in ("to_centroid", "to_mass"):
        print(f"\nlift rate by distance from the jaw centre {name.replace('_', ' ')}:")
        for r in out[name]:
            print(f"  {r['from_cm']:4.1f}-{r['to_cm']:4.1f} cm  n={r['n']:4d}  lifted "
                  f"{r['lift_rate']:.0%}  predicted {r['mean_quality']:.2f}")  # fmt: skip
    print("\nmean log-loss of logistic fits of the outcome:")
    for k, v in out["logloss"].items():
        print(f"  {k:24s} {v:.4f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "report": out}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
