"""Paired comparison: two trees (or one tree in two benches) heap by heap on the same heaps.

Two policies run on the same heaps are compared heap by heap, which is much more
sensitive than comparing their two success rates or mean actions as if the heaps were
independent samples: most of the spread between episodes comes from the heap, and a paired
test removes it.

A *side* is one tree's records from one bench (:class:`Side`): one result per heap. A heap
is identified by :func:`heap_id`, ``(heap_size, seed, index)``: its size, the seed it was
generated from (``heap_seed(dataset seed, index)``, which every result line repeats as its
``seed``) and its index in its source. The heap file's name is not part of it, so a bench
over a heap file and one that generated the same heaps (the same size, count and seed)
pair. :func:`pair` refuses (:class:`~bt_search.errors.UsageError`, one line naming both
sides and what differs) when the two sides' heaps differ: other heaps, a heap twice, heaps
drawn from other object sets, or the same seed with another target (another split or
heap generator), and when a side has episodes that raised (their heap has no result).

:func:`paired_stats` is the comparison itself, on four arrays; :func:`compare` pairs and
compares two sides, over all their heaps and, when they hold several heap sizes, per size.
``B`` is compared with ``A``: differences are ``B - A``, the ratio is ``B / A``.

- success: each side's rate, the difference with a bootstrap interval, and McNemar's exact
  test: a two-sided binomial test (p = 1/2) on the discordant heaps, those only one solved;
- ``solved``: heaps both solved, only A, only B, neither;
- actions, over the heaps both solved: each side's mean, the mean difference and the ratio
  of means with bootstrap intervals, the sign test (a binomial test on the heaps where
  one took fewer actions; ties dropped) and Wilcoxon's signed-rank test with Pratt's
  treatment of zero differences (they are ranked, then their ranks dropped).

Intervals are percentile intervals of a paired bootstrap: heaps are resampled with
replacement (both sides' numbers of a heap together), ``resamples`` times, from a
generator seeded with ``seed``, so a comparison is the same on every run and whatever
the order of the records (:func:`paired_bootstrap`); 10000 resamples of a few thousand
heaps take well under a second.
"""

from __future__ import annotations

import gzip
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from backends.pybullet.objects import UNSTAMPED_OBJECT_SET
from bt_search.errors import UsageError
from bt_search.study.results import RESULTS, read_results, split_results

__all__ = [
    "CONFIDENCE",
    "RESAMPLES",
    "Side",
    "compare",
    "heap_id",
    "load_run",
    "pair",
    "paired_bootstrap",
    "paired_stats",
    "pick_tree",
    "results_path",
    "tree_names",
]

RESAMPLES = 10_000
"""Bootstrap resamples of the heaps, by default."""
CONFIDENCE = 0.95
"""The coverage of every interval."""
_CHUNK = 2_000_000
"""At most this many counts or indices are drawn at once (bounds the bootstrap's memory)."""
_CATEGORY_COST = 12
"""A multinomial category costs about this many heap indices to draw (measured)."""


@dataclass(frozen=True)
class Side:
    """One side of a comparison: one tree's result records from one bench.

    ``label`` names it in messages and tables (the run and the tree); ``records`` are
    results (no error lines), one per heap; ``errors`` the error lines of the same tree
    (episodes that raised and were not retried).
    """

    label: str
    tree: str
    tree_file: str
    records: tuple[dict, ...]
    errors: tuple[dict, ...] = ()


def heap_id(record: dict) -> tuple[int, int, int]:
    """What identifies the heap of a result line: ``(heap_size, seed, index)``."""
    return (int(record["heap_size"]), int(record["seed"]), int(record["index"]))


def _heap_name(record: dict) -> str:
    return f"{record['heap_file']} #{record['index']} (seed {record['seed']})"


# -- reading runs ------------------------------------------------------------------------
def results_path(run: str | Path) -> Path:
    """The results file of ``run``: a bench's output folder (its ``results.jsonl``, else
    ``results.jsonl.gz``, as committed) or a results file itself. UsageError if none."""
    path = Path(run)
    if path.is_dir():
        for name in (RESULTS, RESULTS + ".gz"):
            if (path / name).is_file():
                return path / name
        raise UsageError(
            f"{path}: no {RESULTS} or {RESULTS}.gz (give a bench's --out folder or a results file)"
        )
    if not path.is_file():
        raise UsageError(f"{path}: no such file or folder (give a bench's --out folder)")
    return path


def load_run(run: str | Path) -> list[dict]:
    """Every result and error line of ``run`` (see :func:`results_path`), in file order.

    A plain file is read with :func:`~bt_search.study.results.read_results` (a corrupt
    line is a one-line error; a cut-off last line is left out); a ``.gz`` file, which only
    a copy of a finished bench is, must be whole: any line that is not a result line is
    a one-line error naming it.
    """
    path = results_path(run)
    if not path.name.endswith(".gz"):
        return read_results(path)
    try:
        with gzip.open(path, "rt", encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except (OSError, EOFError, UnicodeDecodeError) as e:
        raise UsageError(f"{path}: not a readable gzip file of results ({e})") from None
    out = []
    for n, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except ValueError as e:
            raise UsageError(f"{path}:{n}: not JSON ({e})") from None
        if not isinstance(rec, dict) or any(k not in rec for k in ("tree_file", "heap_file")):
            raise UsageError(f"{path}:{n}: not a result line")
        out.append(rec)
    return out


def tree_names(records: Iterable[dict]) -> dict[str, str]:
    """``{tree_file: tree name}`` of the result lines, in the order of each file's first
    line (an error line, which has no name, is named after its file)."""
    out: dict[str, str] = {}
    named: set[str] = set()
    for r in records:
        f = r["tree_file"]
        if "tree" in r and f not in named:
            out[f] = r["tree"]
            named.add(f)
        else:
            out.setdefault(f, Path(f).stem)
    return out


def pick_tree(records: list[dict], run: str, tree: str | None) -> Side:
    """The side of tree ``tree`` in the lines ``records`` of ``run``: the tree whose name,
    tree file or file stem is ``tree``, or (None) the only tree there is. UsageError when
    there is no such tree, several match, or ``tree`` is None and the run holds several."""
    names = tree_names(records)
    if not names:
        raise UsageError(f"{run}: no results")
    if tree is None:
        if len(names) > 1:
            raise UsageError(
                f"{run} holds {len(names)} trees ({', '.join(names.values())}): name one with"
                " --tree T"
            )
        (tree_file,) = names
    else:
        found = [f for f, n in names.items() if tree in (n, f, Path(f).stem)]
        if not found:
            raise UsageError(f"{run} has no tree {tree!r} (it has: {', '.join(names.values())})")
        if len(found) > 1:
            raise UsageError(
                f"--tree {tree} matches {len(found)} tree files in {run} ({', '.join(found)}):"
                " give the tree file"
            )
        (tree_file,) = found
    results, errors = split_results([r for r in records if r["tree_file"] == tree_file])
    name = names[tree_file]
    return Side(f"{run} ({name})", name, tree_file, tuple(results), tuple(errors))


# -- pairing -----------------------------------------------------------------------------
def _by_heap(side: Side) -> dict[tuple[int, int, int], dict]:
    if side.errors:
        e = side.errors[0]
        raise UsageError(
            f"{side.label}: {len(side.errors)} episode(s) raised and have no result (first:"
            f" {e['heap_file']} #{e['index']}): rerun its bench (the same command) to retry"
            " them before comparing"
        )
    out: dict[tuple[int, int, int], dict] = {}
    for r in side.records:
        k = heap_id(r)
        if k in out:
            raise UsageError(
                f"{side.label} ran heap {_heap_name(r)} twice (also as"
                f" {_heap_name(out[k])}): compare runs with each heap once"
            )
        out[k] = r
    return out


def _file_order(record: dict) -> tuple[str, int]:
    return (record["heap_file"], int(record["index"]))


def _heaps(n: int) -> str:
    return f"{n} heap" + ("" if n == 1 else "s")


def _sources(records: Iterable[dict]) -> str:
    files = list(dict.fromkeys(r["heap_file"] for r in records))
    return ", ".join(files[:3]) + (f" and {len(files) - 3} more" if len(files) > 3 else "")


def _object_set(record: dict) -> tuple[str, str | None]:
    stamp = record.get("object_set") or {"name": UNSTAMPED_OBJECT_SET}
    return stamp["name"], stamp.get("digest")


def pair(a: Side, b: Side) -> list[tuple[dict, dict]]:
    """The records of ``a`` and ``b`` heap by heap, ``(record of a, record of b)`` in the
    order of ``a``'s records. UsageError, one line naming both sides and what differs,
    unless both ran exactly the same heaps, each once, without errors."""
    ha, hb = _by_heap(a), _by_heap(b)
    if not ha and not hb:
        raise UsageError(f"{a.label} and {b.label} have no results to compare")
    only_a = sorted((r for k, r in ha.items() if k not in hb), key=_file_order)
    only_b = sorted((r for k, r in hb.items() if k not in ha), key=_file_order)
    if only_a or only_b:
        parts = []
        for mine, this, other in ((only_a, a, b), (only_b, b, a)):
            if mine:
                parts.append(
                    f"{_heaps(len(mine))} of {this.label} {'is' if len(mine) == 1 else 'are'}"
                    f" not in {other.label} (first: {_heap_name(mine[0])})"
                )
        raise UsageError(
            f"the heaps differ: {a.label} has {_heaps(len(ha))} ({_sources(ha.values())}),"
            f" {b.label} has {len(hb)} ({_sources(hb.values())}); " + "; ".join(parts)
        )
    pairs = [(ra, hb[k]) for k, ra in ha.items()]
    for ra, rb in pairs:
        sa, sb = _object_set(ra), _object_set(rb)
        if sa != sb:
            raise UsageError(
                f"the heaps differ: {a.label} drew them from object set {sa[0]!r}"
                f" ({sa[1] or 'no digest'}), {b.label} from {sb[0]!r} ({sb[1] or 'no digest'})"
            )
        ta, tb = ra.get("target"), rb.get("target")
        if ta is not None and tb is not None and ta != tb:
            raise UsageError(
                f"the heaps differ: heap {_heap_name(ra)} of {a.label} has target {ta},"
                f" heap {_heap_name(rb)} of {b.label} target {tb} (the same seed: another"
                " split, object set or heap generator?)"
            )
    return pairs


# -- statistics --------------------------------------------------------------------------
def paired_bootstrap(
    a: Sequence[float], b: Sequence[float], resamples: int = RESAMPLES, seed: int = 0
) -> np.ndarray:
    """Resampled ``(sum of a, sum of b)`` of ``resamples`` paired bootstrap samples (each
    ``len(a)`` heaps drawn with replacement, a heap's two values together): an array of
    shape (resamples, 2), from ``numpy.random.default_rng(seed)``.

    Where the distinct (a, b) pairs are few (success, or action counts of similar trees), a
    resample is drawn as multinomial counts over them; otherwise as heap indices (each
    costs about ten times less than a category). Both are the same distribution, and
    neither depends on the order of the heaps (they are sorted first).
    """
    values = np.column_stack([np.asarray(a, float), np.asarray(b, float)])
    n = len(values)
    if n == 0:
        raise ValueError("no values to resample")
    rng = np.random.default_rng(seed)
    pairs, counts = np.unique(values, axis=0, return_counts=True)
    if len(pairs) * _CATEGORY_COST < n:
        chunk = max(1, _CHUNK // len(pairs))
        p = counts / counts.sum()
        draw = [
            rng.multinomial(n, p, size=min(chunk, resamples - start)) @ pairs
            for start in range(0, resamples, chunk)
        ]
        return np.concatenate(draw)
    ordered = np.repeat(pairs, counts, axis=0)  # the heaps' values, sorted
    xa, xb = np.ascontiguousarray(ordered[:, 0]), np.ascontiguousarray(ordered[:, 1])
    chunk = max(1, _CHUNK // n)
    out = []
    for start in range(0, resamples, chunk):
        idx = rng.integers(0, n, size=(min(chunk, resamples - start), n), dtype=np.int32)
        out.append(np.column_stack([xa[idx].sum(axis=1), xb[idx].sum(axis=1)]))
    return np.concatenate(out)


def _interval(values: np.ndarray) -> list[float] | None:
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return None
    lo, hi = np.percentile(values, [50 * (1 - CONFIDENCE), 50 * (1 + CONFIDENCE)])
    return [float(lo), float(hi)]


def _binom_p(k: int, n: int) -> float:
    """Two-sided exact binomial p of ``k`` of ``n`` at p = 1/2 (1.0 for n = 0)."""
    from scipy.stats import binomtest

    return float(binomtest(k, n, 0.5).pvalue) if n else 1.0


def _wilcoxon_p(d: np.ndarray) -> float | None:
    """Wilcoxon signed-rank p of the differences ``d``, zeros by Pratt's method (1.0 when
    every difference is zero; None without differences)."""
    from scipy.stats import wilcoxon

    if len(d) == 0:
        return None
    if not np.any(d):
        return 1.0
    return float(wilcoxon(d, zero_method="pratt").pvalue)


def paired_stats(
    success_a: Sequence[bool],
    success_b: Sequence[bool],
    actions_a: Sequence[float],
    actions_b: Sequence[float],
    resamples: int = RESAMPLES,
    seed: int = 0,
) -> dict[str, Any]:
    """The paired comparison of B with A over heaps ``i``: ``success_*[i]`` whether each
    solved heap ``i``, ``actions_*[i]`` its number of actions (read where both solved it).

    Returns ``{"heaps", "success", "solved", "actions", "bootstrap"}``:

    - ``success``: ``a``, ``b`` (rates, 0..1), ``a_count``, ``b_count``, ``difference``
      (``b - a``) with its ``interval``, and ``mcnemar_p`` (exact, two-sided);
    - ``solved``: ``both``, ``only_a``, ``only_b``, ``neither`` (heap counts);
    - ``actions`` (over the ``heaps`` both solved; None where undefined): ``mean_a``,
      ``mean_b``, ``difference`` (mean of ``b - a``) and ``difference_interval``,
      ``ratio`` (``mean_b / mean_a``) and ``ratio_interval``, ``b_fewer``, ``b_more``,
      ``ties`` and the sign test's ``sign_p``, ``wilcoxon_p`` (``wilcoxon_zero_method``
      ``pratt``);
    - ``bootstrap``: ``resamples``, ``seed``, ``confidence`` and ``method``.
    """
    sa, sb = np.asarray(success_a, bool), np.asarray(success_b, bool)
    aa, ab = np.asarray(actions_a, float), np.asarray(actions_b, float)
    n = len(sa)
    if not (len(sb) == len(aa) == len(ab) == n):
        raise ValueError("the four arrays must have one value per heap each")
    both, only_a, only_b = int(np.sum(sa & sb)), int(np.sum(sa & ~sb)), int(np.sum(~sa & sb))
    success: dict[str, Any] = {
        "a": float(sa.mean()) if n else None,
        "b": float(sb.mean()) if n else None,
        "a_count": int(sa.sum()),
        "b_count": int(sb.sum()),
        "difference": float(sb.mean() - sa.mean()) if n else None,
        "interval": None,
        "mcnemar_p": _binom_p(only_b, only_a + only_b),
    }
    if n:
        sums = paired_bootstrap(sa, sb, resamples, seed)
        success["interval"] = _interval((sums[:, 1] - sums[:, 0]) / n)
    x, y = aa[sa & sb], ab[sa & sb]
    d = y - x
    actions: dict[str, Any] = {
        "heaps": both,
        "mean_a": float(x.mean()) if both else None,
        "mean_b": float(y.mean()) if both else None,
        "difference": float(d.mean()) if both else None,
        "difference_interval": None,
        "ratio": float(y.mean() / x.mean()) if both and x.mean() > 0 else None,
        "ratio_interval": None,
        "b_fewer": int(np.sum(d < 0)),
        "b_more": int(np.sum(d > 0)),
        "ties": int(np.sum(d == 0)),
        "sign_p": _binom_p(int(np.sum(d < 0)), int(np.sum(d != 0))) if both else None,
        "wilcoxon_p": _wilcoxon_p(d),
        "wilcoxon_zero_method": "pratt",
    }
    if both:
        sums = paired_bootstrap(x, y, resamples, seed)
        actions["difference_interval"] = _interval((sums[:, 1] - sums[:, 0]) / both)
        if actions["ratio"] is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                actions["ratio_interval"] = _interval(sums[:, 1] / sums[:, 0])
    return {
        "heaps": n,
        "success": success,
        "solved": {
            "both": both,
            "only_a": only_a,
            "only_b": only_b,
            "neither": n - both - only_a - only_b,
        },
        "actions": actions,
        "bootstrap": {
            "resamples": resamples,
            "seed": seed,
            "confidence": CONFIDENCE,
            "method": "percentile, heaps resampled in pairs",
        },
    }


def _stats_of(pairs: list[tuple[dict, dict]], resamples: int, seed: int) -> dict[str, Any]:
    return paired_stats(
        [bool(ra["success"]) for ra, _ in pairs],
        [bool(rb["success"]) for _, rb in pairs],
        [float(ra["n_actions"]) for ra, _ in pairs],
        [float(rb["n_actions"]) for _, rb in pairs],
        resamples,
        seed,
    )


def _side_json(side: Side) -> dict[str, str]:
    return {"label": side.label, "tree": side.tree, "tree_file": side.tree_file}


def hidden_pairs(pairs: list[tuple[dict, dict]], at_most: float, label: str) -> list:
    """The ``pairs`` whose target starts at most ``at_most`` visible (the records'
    ``target_visible_fraction``: the target's visible share of its silhouette in the first
    look). UsageError, one line, where a record does not say."""
    out = []
    for ra, rb in pairs:
        f = ra.get("target_visible_fraction")
        if f is None:
            raise UsageError(
                f"--visible-at-most: heap {_heap_name(ra)} of {label} records no"
                " target_visible_fraction (a bench made before it was recorded)"
            )
        if float(f) <= at_most:
            out.append((ra, rb))
    return out


def compare(
    a: Side,
    b: Side,
    resamples: int = RESAMPLES,
    seed: int = 0,
    visible_at_most: float | None = None,
) -> dict[str, Any]:
    """The paired comparison of side ``b`` with side ``a`` (:func:`pair`, then
    :func:`paired_stats`): ``{"a", "b"}`` (label, tree, tree_file), ``heap_sizes``, the
    statistics over all heaps, and ``by_heap_size`` (``{N: statistics}``) when the heaps
    have several sizes (else empty). UsageError when their heaps differ. With
    ``visible_at_most``, only the heaps whose target starts at most that visible
    (:func:`hidden_pairs`; the hard case), after checking that all heaps are the same;
    ``all_heaps`` then counts them all."""
    pairs = pair(a, b)
    extra: dict[str, Any] = {}
    if visible_at_most is not None:
        extra = {"visible_at_most": visible_at_most, "all_heaps": len(pairs)}
        pairs = hidden_pairs(pairs, visible_at_most, a.label)
        if not pairs:
            raise UsageError(
                f"--visible-at-most {visible_at_most:g}: the target of none of the"
                f" {extra['all_heaps']} heaps starts that hidden"
            )
    sizes = sorted({int(ra["heap_size"]) for ra, _ in pairs})
    out: dict[str, Any] = {"a": _side_json(a), "b": _side_json(b), "heap_sizes": sizes, **extra}
    out.update(_stats_of(pairs, resamples, seed))
    out["by_heap_size"] = (
        {
            str(n): _stats_of([p for p in pairs if int(p[0]["heap_size"]) == n], resamples, seed)
            for n in sizes
        }
        if len(sizes) > 1
        else {}
    )
    return out
