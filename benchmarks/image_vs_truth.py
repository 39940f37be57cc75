"""Ground truth and image-only perception side by side, from two bench results.

    .venv/bin/python benchmarks/image_vs_truth.py [results/image_pipeline]

Reads ``DIR/ground_truth/results.jsonl`` and ``DIR/image/results.jsonl`` (the same trees
on the same heaps; ``results/image_pipeline/COMMAND`` makes them) and prints, per tree,
success and mean actions over successes (± standard error) for each, the difference in
success, how many heaps only one of them solved, and the image runs' failure modes, as a
Markdown table. Only heaps present in both are compared.
"""

from __future__ import annotations

import json
import math
import sys
from collections import Counter, defaultdict
from pathlib import Path


def _read(path: Path) -> dict[tuple[str, int], dict]:
    """Finished records by (tree, heap index); ``results.jsonl.gz`` if the file is not there
    (the committed results are compressed)."""
    import gzip

    if path.exists():
        text = path.read_text()
    else:
        with gzip.open(f"{path}.gz", "rt") as fh:
            text = fh.read()
    out = {}
    for line in text.splitlines():
        if line.strip():
            r = json.loads(line)
            if "error" not in r:
                out[(Path(r["tree_file"]).stem, int(r["index"]))] = r
    return out


def _mean_se(xs: list[float]) -> str:
    if not xs:
        return "-"
    m = sum(xs) / len(xs)
    if len(xs) < 2:
        return f"{m:.2f}"
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))
    return f"{m:.2f} ± {sd / math.sqrt(len(xs)):.2f}"


def main() -> int:
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("results/image_pipeline")
    gt = _read(root / "ground_truth" / "results.jsonl")
    img = _read(root / "image" / "results.jsonl")
    trees = defaultdict(list)
    for key in sorted(set(gt) & set(img)):
        trees[key[0]].append(key)
    print(
        "| tree | heaps | ground truth: success | mean actions | image: success | mean actions "
        "| difference | only GT / only image | image failures |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for tree, keys in trees.items():
        g = [gt[k] for k in keys]
        i = [img[k] for k in keys]
        gs = sum(r["success"] for r in g) / len(keys)
        is_ = sum(r["success"] for r in i) / len(keys)
        only_g = sum(a["success"] and not b["success"] for a, b in zip(g, i, strict=True))
        only_i = sum(b["success"] and not a["success"] for a, b in zip(g, i, strict=True))
        fails = Counter(r["failure_mode"] for r in i if not r["success"])
        print(
            f"| {tree} | {len(keys)} | {100 * gs:.1f}% | "
            f"{_mean_se([r['n_actions'] for r in g if r['success']])} | {100 * is_:.1f}% | "
            f"{_mean_se([r['n_actions'] for r in i if r['success']])} | "
            f"{100 * (is_ - gs):+.1f} | {only_g} / {only_i} | "
            + (", ".join(f"{k} {v}" for k, v in fails.most_common()) or "none")
            + " |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
