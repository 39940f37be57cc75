"""Benchmark report: the paper's tables and figures from ``results.jsonl``.

``summarize`` groups results by (tree, heap size) into rows: reliability (success rate),
efficiency (mean actions over successes ± standard error), action counts by primitive,
failure modes, per-primitive success of attempts and mean reward per action.
``tree_settings`` lists what each tree file ran with (its sha256, params, perception and
other backend options, object set, supervisor, checkpoints). ``write_report`` writes
``summary.json``, ``summary.md`` (those settings, then the Table I/II layout, with the
paper's Table I beside ours at N = 15), ``cumulative_success.png`` (Fig. 4B) and
``actions_vs_heap_size.png`` (Fig. 4A). Where several trees ran on the same heaps,
``paired`` compares each with a reference tree heap by heap (``bt_search.study.compare``):
a "Paired comparison" section of summary.md and ``paired`` in summary.json.
"""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

from bt_search.errors import UsageError
from bt_search.study.compare import RESAMPLES, Side, compare

PRIMITIVES = ("suction", "parallel_jaw", "push")
# outcome that counts as a successful attempt of each primitive
GOOD_OUTCOME = {"suction": "lifted", "parallel_jaw": "lifted", "push": "moved"}
PAPER_ORDER = (
    "random",
    "preempted_random",
    "preempted_random_push",
    "largest_first",
    "largest_first_push",
)
# Table I of the paper (simulation, N = 15, 1000 heaps): success rate, mean actions, SEM
PAPER_TABLE_I: dict[str, tuple[float, float, float]] = {
    "random": (0.888, 11.26, 0.15),
    "preempted_random": (0.897, 8.55, 0.16),
    "preempted_random_push": (0.943, 8.87, 0.15),
    "largest_first": (0.903, 6.35, 0.14),
    "largest_first_push": (0.933, 6.51, 0.14),
}
PAPER_N = 15


def _mean_sem(values: list[float]) -> tuple[float | None, float]:
    n = len(values)
    if n == 0:
        return None, 0.0
    mean = sum(values) / n
    if n < 2:
        return mean, 0.0
    var = sum((v - mean) ** 2 for v in values) / (n - 1)
    return mean, math.sqrt(var) / math.sqrt(n)


def _tree_order(name: str) -> tuple[int, str]:
    return (PAPER_ORDER.index(name) if name in PAPER_ORDER else len(PAPER_ORDER), name)


def summarize(results: list[dict]) -> dict[str, Any]:
    """``{"episodes", "rows"}``: one row per (tree, heap_size); error lines are left out.

    Row fields: ``tree``, ``heap_size``, ``episodes``, ``successes``, ``success_rate``
    (0..1), ``mean_actions`` and ``sem_actions`` (over successes; SEM = std (ddof 1) /
    sqrt(n), 0 for n < 2; mean None without successes), ``actions`` (counts by primitive
    over all episodes), ``failure_modes`` (counts), ``grasp_success`` (per primitive, the
    fraction of attempts that ``lifted``, for pushes ``moved``; None without attempts) and
    ``mean_reward`` (mean R_t over every action; None without actions).
    """
    groups: dict[tuple[str, int], list[dict]] = defaultdict(list)
    for r in results:
        if "error" in r:
            continue
        groups[(r["tree"], int(r["heap_size"]))].append(r)
    rows = []
    for tree, n in sorted(groups, key=lambda k: (_tree_order(k[0]), k[1])):
        eps = groups[(tree, n)]
        wins = [r for r in eps if r["success"]]
        mean, sem = _mean_sem([float(r["n_actions"]) for r in wins])
        actions: Counter[str] = Counter({p: 0 for p in PRIMITIVES})
        attempts: Counter[str] = Counter()
        good: Counter[str] = Counter()
        rewards: list[float] = []
        for r in eps:
            actions.update(r.get("actions", {}))
            for s in r.get("steps", []):
                prim = s["primitive"]
                attempts[prim] += 1
                good[prim] += s.get("outcome") == GOOD_OUTCOME.get(prim, "lifted")
                rewards.append(float(s.get("reward", 0.0)))
        failures = Counter(r["failure_mode"] or "unknown" for r in eps if not r["success"])
        rows.append(
            {
                "tree": tree,
                "heap_size": n,
                "episodes": len(eps),
                "successes": len(wins),
                "success_rate": len(wins) / len(eps),
                "mean_actions": mean,
                "sem_actions": sem,
                "actions": dict(actions),
                "failure_modes": dict(sorted(failures.items())),
                "grasp_success": {
                    p: (good[p] / attempts[p] if attempts[p] else None)
                    for p in sorted(set(PRIMITIVES) | set(attempts), key=_prim_order)
                },
                "mean_reward": sum(rewards) / len(rewards) if rewards else None,
            }
        )
    return {"episodes": sum(r["episodes"] for r in rows), "rows": rows}


REFERENCE_TREE = "largest_first_push"
"""The tree the others are compared with, heap by heap, where it ran (the paper's best)."""


def paired(results: list[dict], resamples: int = RESAMPLES, seed: int = 0) -> list[dict]:
    """Per heap size where several trees ran, each tree compared with the reference heap by
    heap (:func:`bt_search.study.compare.compare`, B the tree, A the reference): the
    reference is REFERENCE_TREE where it ran at that size, else the first tree in the
    report's order. One entry per (heap size, tree): ``heap_size``, ``reference``,
    ``tree``, then the comparison's statistics (``heaps``, ``success``, ``solved``,
    ``actions``, ``bootstrap``), or ``not_compared``: why not (their heaps differ). Error
    lines are left out (a tree whose episode raised lacks that heap)."""
    groups: dict[tuple[int, str], list[dict]] = defaultdict(list)
    for r in results:
        if "error" not in r:
            groups[(int(r["heap_size"]), r["tree"])].append(r)
    out = []
    for n in sorted({k[0] for k in groups}):
        trees = sorted((t for m, t in groups if m == n), key=_tree_order)
        if len(trees) < 2:
            continue
        ref = REFERENCE_TREE if REFERENCE_TREE in trees else trees[0]
        sides = {
            t: Side(t, t, groups[(n, t)][0]["tree_file"], tuple(groups[(n, t)])) for t in trees
        }
        for t in trees:
            if t == ref:
                continue
            entry: dict[str, Any] = {"heap_size": n, "reference": ref, "tree": t}
            try:
                found = compare(sides[ref], sides[t], resamples=resamples, seed=seed)
            except UsageError as e:
                entry["not_compared"] = str(e)
            else:
                keep = ("heaps", "success", "solved", "actions", "bootstrap")
                entry.update({k: found[k] for k in keep})
            out.append(entry)
    return out


BACKEND_DEFAULTS = {"perception": "ground_truth", "split": "all"}
"""The simulated bin's options when a bench gives none."""
UNSTAMPED_OBJECT_SET = "convex"
"""The object set of a record that names none (``backends.pybullet.objects``'
UNSTAMPED_OBJECT_SET: records carry an ``object_set`` stamp for every set but the convex
one, whose records from before the stamp name none)."""


def tree_settings(results: list[dict]) -> list[dict]:
    """Per tree file (in the order of its first record), each distinct set of settings
    its records ran with: ``tree``, ``tree_file``, ``tree_sha256``, ``params``,
    ``perception`` (``ground_truth`` unless the backend options say otherwise),
    ``split``, ``backend_options``, ``object_set`` (the stamp ``{"name", "digest"}`` of
    the set the heaps were drawn from; ``{"name": "convex"}`` for records without one),
    ``supervisor``, ``models`` (checkpoint digests, None where no learned model ran) and
    ``episodes``. A bench makes one entry per tree file;
    more than one means a file put together from several runs. Fields an older
    bt_search did not record are None. Error lines are left out.
    """
    out: dict[tuple[str, str], dict] = {}
    for r in results:
        if "error" in r:
            continue
        found = {
            "tree_sha256": r.get("tree_sha256"),
            "params": r.get("params"),
            "backend_options": r.get("backend_options", {}),
            "object_set": r.get("object_set") or {"name": UNSTAMPED_OBJECT_SET},
            "supervisor": r.get("supervisor"),
            "models": r.get("models"),
        }
        # --split all is no other bench than no --split: group on the options in effect;
        # the object set by its stamp (one folder may have been named by two paths)
        options = {k: v for k, v in found["backend_options"].items() if k != "object_set"}
        same = {**found, "backend_options": {**BACKEND_DEFAULTS, **options}}
        key = (r["tree_file"], json.dumps(same, sort_keys=True))
        entry = out.get(key)
        if entry is None:
            options = found["backend_options"]
            entry = out[key] = {
                "tree": r.get("tree"),
                "tree_file": r["tree_file"],
                **found,
                "perception": options.get("perception", BACKEND_DEFAULTS["perception"]),
                "split": options.get("split", BACKEND_DEFAULTS["split"]),
                "episodes": 0,
            }
        entry["episodes"] += 1
    return list(out.values())


def _show(value: Any) -> str:
    return value if isinstance(value, str) and value else json.dumps(value)


def _settings_markdown(settings: list[dict]) -> list[str]:
    lines = [
        "## Trees and settings",
        "",
        "What each tree ran with; a resume into this directory must run the same"
        " (see docs/formats.md, Resuming). Perception names the other backend options and"
        " the object set (`--objects`, with its digest) unless they are ground-truth"
        " perception and all models of the convex set (what a record that names none ran"
        " with).",
        "",
        "| policy | tree file | tree sha256 | params | perception | supervisor | models"
        " | episodes |",
        "|---|---|---|---|---|---|---|---:|",
    ]
    for e in settings:
        params = (
            "not recorded"
            if e["params"] is None
            else (", ".join(f"{k}={_show(v)}" for k, v in e["params"].items()) or "–")
        )
        perception = e["perception"]
        extra = {
            k: v for k, v in e["backend_options"].items() if k not in ("perception", "object_set")
        }
        shown = [f"{k} {_show(v)}" for k, v in sorted(extra.items())]
        stamp = e.get("object_set") or {"name": UNSTAMPED_OBJECT_SET}
        if stamp["name"] != UNSTAMPED_OBJECT_SET or stamp.get("digest"):
            digest = f" `{stamp['digest']}`" if stamp.get("digest") else ""
            shown.append(f"objects {stamp['name']}{digest}")
        if shown:
            perception += f" ({', '.join(shown)})"
        models = "–" if not e["models"] else ", ".join(f"{k} `{v}`" for k, v in e["models"].items())
        sha = "not recorded" if e["tree_sha256"] is None else f"`{e['tree_sha256']}`"
        lines.append(
            f"| {e['tree']} | `{e['tree_file']}` | {sha} | {params} | {perception} |"
            f" {e['supervisor'] or '–'} | {models} | {e['episodes']} |"
        )
    files = [e["tree_file"] for e in settings]
    for f in dict.fromkeys(files):
        if files.count(f) > 1:
            lines += [
                "",
                f"**`{f}` has records made with {files.count(f)} different settings; the"
                " tables below count them together.**",
            ]
    return lines + [""]


def _prim_order(p: str) -> tuple[int, str]:
    return (PRIMITIVES.index(p) if p in PRIMITIVES else len(PRIMITIVES), p)


# -- Markdown ---------------------------------------------------------------------------
def _fmt_actions(mean: float | None, sem: float) -> str:
    return "–" if mean is None else f"{mean:.2f} ± {sem:.2f}"


def _signed_ci(
    x: float | None, iv: list[float] | None, scale: float = 1.0, fmt: str = "+.2f"
) -> str:
    """``x`` (times ``scale``) and its interval ``[lo, hi]`` in brackets; – for None."""
    if x is None:
        return "–"
    shown = f"{x * scale:{fmt}}"
    return shown if iv is None else f"{shown} [{iv[0] * scale:{fmt}}, {iv[1] * scale:{fmt}}]"


def _p_value(p: float | None) -> str:
    return "–" if p is None else (f"{p:.2g}" if p < 0.001 else f"{p:.3f}")


def _paired_markdown(entries: list[dict]) -> list[str]:
    """The "Paired comparison" section (empty without entries)."""
    if not entries:
        return []
    boot = next((e["bootstrap"] for e in entries if "bootstrap" in e), None)
    lines = [
        "",
        "## Paired comparison",
        "",
        "Each policy against the reference (vs) on the same heaps, heap by heap, as"
        " `bt-search compare` does (docs/compare.md says how to read it). Success is the"
        " policy's, Δ success the policy's minus the reference's (points) with McNemar's exact"
        " p; only policy / only vs count the heaps one of them alone solved. Actions are over"
        " the heaps both solved: the reference's mean, the policy's, Δ actions (policy minus"
        " reference) and their ratio policy / reference, with the sign test's and Wilcoxon's"
        " signed-rank p (zero differences: Pratt).",
    ]
    if boot is not None:
        lines[-1] += (
            f" Intervals: {100 * boot['confidence']:.0f}% paired bootstrap over the heaps"
            f" ({boot['resamples']} resamples, seed {boot['seed']})."
        )
    compared = [e for e in entries if "not_compared" not in e]
    refused = [e for e in entries if "not_compared" in e]
    if compared:
        lines += [
            "",
            "| policy | vs | N | heaps | success | Δ success | McNemar p | only policy / only vs"
            " | both solved | vs actions | actions | Δ actions | ratio | sign p | Wilcoxon p |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
    for e in compared:
        su, so, ac = e["success"], e["solved"], e["actions"]
        lines.append(
            f"| {e['tree']} | {e['reference']} | {e['heap_size']} | {e['heaps']} |"
            f" {100 * su['b']:.1f}% | {_signed_ci(su['difference'], su['interval'], 100, '+.1f')}"
            f" | {_p_value(su['mcnemar_p'])} | {so['only_b']} / {so['only_a']} | {so['both']} |"
            f" {_signed_ci(ac['mean_a'], None, fmt='.2f')} |"
            f" {_signed_ci(ac['mean_b'], None, fmt='.2f')} |"
            f" {_signed_ci(ac['difference'], ac['difference_interval'])} |"
            f" {_signed_ci(ac['ratio'], ac['ratio_interval'], fmt='.3f')} |"
            f" {_p_value(ac['sign_p'])} | {_p_value(ac['wilcoxon_p'])} |"
        )
    if refused:
        lines += [""]
        lines += [
            f"- {e['tree']} at N = {e['heap_size']} is not compared with {e['reference']}:"
            f" {e['not_compared']}"
            for e in refused
        ]
    return lines


def _markdown(
    summary: dict,
    errors: list[dict],
    wall_s: float | None,
    workers: int | None,
    run_episodes: int | None = None,
    settings: list[dict] | None = None,
    skipped_lines: list[int] | None = None,
    paired_entries: list[dict] | None = None,
) -> str:
    rows = summary["rows"]
    lines = ["# Benchmark summary", ""]
    info = f"{summary['episodes']} episodes"
    if wall_s is not None:
        # a resumed bench timed only its own episodes, not the file's
        if run_episodes is not None and run_episodes != summary["episodes"]:
            info += f"; the last run did {run_episodes} of them"
        info += f" in {wall_s:.1f} s"
    if workers is not None:
        info += f" on {workers} worker{'s' if workers != 1 else ''}"
    if errors:
        info += f"; {len(errors)} episode(s) raised (not counted)"
    if skipped_lines:
        info += (
            f"; {len(skipped_lines)} corrupt line(s) of results.jsonl skipped (--skip-corrupt):"
            f" line {', '.join(str(n) for n in skipped_lines)}"
        )
    lines += [info + ".", ""]
    if settings:
        lines += _settings_markdown(settings)
    lines += [
        "## Reliability and efficiency (Table I)",
        "",
        "Mean actions are over successful episodes, ± the standard error of the mean. "
        f"The paper's column is its Table I (simulation, N = {PAPER_N}, 1000 heaps).",
        "",
        "| policy | N | episodes | success | mean actions | paper success | paper actions |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        paper = PAPER_TABLE_I.get(r["tree"]) if r["heap_size"] == PAPER_N else None
        ps, pa = ("", "") if paper is None else (f"{100 * paper[0]:.1f}%", _fmt_actions(*paper[1:]))
        lines.append(
            f"| {r['tree']} | {r['heap_size']} | {r['episodes']} | "
            f"{100 * r['success_rate']:.1f}% | {_fmt_actions(r['mean_actions'], r['sem_actions'])}"
            f" | {ps} | {pa} |"
        )
    lines += [
        "",
        "## Actions and failure modes (Table II)",
        "",
        "Action counts over all episodes; in brackets the fraction of attempts that lifted "
        "the object (grasps) or moved it (pushes).",
        "",
        "| policy | N | suction | parallel jaw | push | mean reward | failure modes |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        cells = []
        for p in PRIMITIVES:
            frac = r["grasp_success"].get(p)
            cells.append(f"{r['actions'].get(p, 0)}" + ("" if frac is None else f" ({frac:.0%})"))
        fm = ", ".join(f"{k} {v}" for k, v in r["failure_modes"].items()) or "–"
        mr = "–" if r["mean_reward"] is None else f"{r['mean_reward']:+.3f}"
        lines.append(f"| {r['tree']} | {r['heap_size']} | {' | '.join(cells)} | {mr} | {fm} |")
    lines += _paired_markdown(paired_entries or [])
    if errors:
        lines += ["", "## Episodes that raised", ""]
        for e in errors:
            lines.append(f"- `{e['tree_file']}` {e['heap_file']} #{e['index']}: {e['error']}")
    return "\n".join(lines) + "\n"


# -- figures ----------------------------------------------------------------------------
def _plot_cumulative(path: Path, results: list[dict], summary: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = sorted({r["heap_size"] for r in summary["rows"]}) or [0]
    fig, axes = plt.subplots(1, len(sizes), figsize=(5 * len(sizes), 4), squeeze=False)
    for ax, n in zip(axes[0], sizes, strict=True):
        for row in summary["rows"]:
            if row["heap_size"] != n:
                continue
            eps = [r for r in results if r["tree"] == row["tree"] and r["heap_size"] == n]
            wins = sorted(r["n_actions"] for r in eps if r["success"])
            kmax = max([2 * n, *wins, 1])
            ks = list(range(kmax + 1))
            ys = [sum(1 for w in wins if w <= k) / len(eps) for k in ks]
            ax.step(ks, ys, where="post", label=row["tree"])
        ax.set_xlabel("actions k")
        ax.set_ylabel("fraction of episodes successful within k actions")
        ax.set_title(f"N = {n}")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_vs_size(path: Path, summary: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    trees = sorted({r["tree"] for r in summary["rows"]}, key=_tree_order)
    drawn = 0
    for tree in trees:
        pts = [r for r in summary["rows"] if r["tree"] == tree and r["mean_actions"] is not None]
        if pts:
            drawn += 1
            ax.errorbar(
                [r["heap_size"] for r in pts],
                [r["mean_actions"] for r in pts],
                yerr=[r["sem_actions"] for r in pts],
                marker="o",
                capsize=3,
                label=tree,
            )
    ax.set_xlabel("heap size N")
    ax.set_ylabel("mean actions (successes) ± SEM")
    ax.grid(alpha=0.3)
    if drawn:  # a bench whose every episode failed has no mean actions to draw
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def worker_memory(results: list[dict]) -> dict[str, dict[str, float]]:
    """Per worker, its peak resident memory (MB) after its first and its last episode, in
    the order the results were written: a flat run has ``first`` close to ``last``."""
    out: dict[str, dict[str, float]] = {}
    for r in results:
        if r.get("worker_rss_mb") is None or r.get("worker") is None:
            continue
        name = str(r["worker"]) + (f" (pid {r['pid']})" if r.get("pid") is not None else "")
        w = out.setdefault(name, {"first": r["worker_rss_mb"], "episodes": 0})
        w["last"] = r["worker_rss_mb"]
        w["episodes"] += 1
    return out


SPLIT = ("reset", "physics", "rendering", "planning", "perception", "tree")
"""Parts of an episode's time (``timing`` in each result); the rest of its ``wall_s`` is
the worker's overhead (loading, the result's JSON)."""


def speed(results: list[dict]) -> dict[str, Any] | None:
    """Where the workers' time went, from the results' own timings.

    ``episode_s`` sums the episodes' wall times, ``heap_s`` the generation time of the
    heaps the bench generated (``heaps_generated`` of them); ``split`` is the share of
    worker time per part (SPLIT, then any other timer the records have, such as a robot
    backend's ``motion``; ``heap generation``, ``overhead``); ``episodes_per_core_s``
    is episodes per second of one worker (one worker per core), heap generation included.
    """
    timed = [r for r in results if "error" not in r and r.get("wall_s") is not None]
    if not timed:
        return None
    episode_s = sum(float(r["wall_s"]) for r in timed)
    heaps = [float(r["heap_s"]) for r in timed if r.get("heap_s") is not None]
    heap_s = sum(heaps)
    keys = list(SPLIT)  # then a backend's own timers (a robot's ``motion``), as recorded
    keys += sorted({k for r in timed for k in r.get("timing", {}) if k not in SPLIT} - {"total"})
    parts = {k: sum(float(r.get("timing", {}).get(k, 0.0)) for r in timed) for k in keys}
    parts["overhead"] = max(0.0, episode_s - sum(parts.values()))
    worker_s = episode_s + heap_s
    if heaps:
        parts["heap generation"] = heap_s
    return {
        "episodes": len(timed),
        "episode_s": round(episode_s, 3),
        "heaps_generated": len(heaps),
        "heap_s": round(heap_s, 3),
        "mean_episode_s": round(episode_s / len(timed), 4),
        "episodes_per_core_s": round(len(timed) / worker_s, 4) if worker_s > 0 else None,
        "split": {k: round(v / worker_s, 4) for k, v in parts.items()} if worker_s > 0 else {},
    }


def _speed_markdown(
    sp: dict[str, Any], wall_s: float | None, workers: int | None, run_episodes: int | None
) -> str:
    lines = ["", "## Speed", ""]
    rate = sp["episodes_per_core_s"]
    text = (
        f"{sp['episodes']} episodes took {sp['episode_s']:.0f} worker-seconds"
        f" ({sp['mean_episode_s']:.3f} s each)"
    )
    if sp["heaps_generated"]:
        text += f", plus {sp['heap_s']:.0f} s generating {sp['heaps_generated']} heaps"
    text += f": {rate:.2f} episodes per second per core." if rate else "."
    if wall_s and workers and run_episodes:
        text += (
            f" The last run did {run_episodes} of them in {wall_s:.0f} s on {workers}"
            f" worker{'s' if workers != 1 else ''} ({run_episodes / wall_s:.2f} episodes/s)."
        )
    lines += [text, "", "| part of worker time | share |", "|---|---:|"]
    lines += [f"| {k} | {100 * v:.1f}% |" for k, v in sp["split"].items()]
    return "\n".join(lines) + "\n"


def write_report(
    out_dir: Path,
    results: list[dict],
    wall_s: float | None,
    workers: int | None,
    run_episodes: int | None = None,
    skipped_lines: list[int] | None = None,
) -> Path:
    """Write summary.json, summary.md and the two figures into ``out_dir``; returns summary.md.

    ``results`` may include error lines (``"error"`` key): they are not counted, only listed.
    ``skipped_lines``: line numbers of corrupt lines of results.jsonl left out (both
    summaries name them).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    good = [r for r in results if "error" not in r]
    errors = [r for r in results if "error" in r]
    summary = summarize(good)
    memory = worker_memory(results)
    sp = speed(good)
    settings = tree_settings(good)
    pairs = paired(good)
    doc = {
        "episodes": summary["episodes"],
        "trees": settings,
        "speed": sp,
        "errors": len(errors),
        "worker_memory_mb": memory,
        "wall_s": None if wall_s is None else round(wall_s, 3),
        "workers": workers,
        "skipped_lines": list(skipped_lines or []),
        "rows": summary["rows"],
        "paired": pairs,
    }
    (out_dir / "summary.json").write_text(json.dumps(doc, indent=2) + "\n")
    md = out_dir / "summary.md"
    text = _markdown(summary, errors, wall_s, workers, run_episodes, settings, skipped_lines, pairs)
    if memory:
        lines = [
            f"- worker {w}: {m['first']:.0f} MB -> {m['last']:.0f} MB, {m['episodes']} episodes"
            for w, m in sorted(memory.items())
        ]
        head = "Peak resident memory per worker after its first and its last episode:"
        text += "\n## Memory\n\n" + head + "\n\n" + "\n".join(lines) + "\n"
    if sp is not None:
        text += _speed_markdown(sp, wall_s, workers, run_episodes)
    md.write_text(text)
    _plot_cumulative(out_dir / "cumulative_success.png", good, summary)
    _plot_vs_size(out_dir / "actions_vs_heap_size.png", summary)
    return md


def rebuild_report(out_dir: Path, skip_corrupt: bool = False) -> Path:
    """Rebuild the report from ``out_dir/results.jsonl`` alone (wall time and workers
    unknown). A corrupt line is a ``CorruptResultsError`` (the file untouched) unless
    ``skip_corrupt``: then it is left out, said on stderr and named in the summaries."""
    import sys

    from bt_search.study.results import (
        RESULTS,
        CorruptResultsError,
        scan_results,
        split_results,
    )

    path = Path(out_dir) / RESULTS
    if not path.exists():
        raise UsageError(f"{path}: no such file (run `bt-search bench ... --out {out_dir}` first)")
    scan = scan_results(path)
    if scan.corrupt and not skip_corrupt:
        raise CorruptResultsError(scan.corrupt_message())
    for line, why in scan.corrupt:
        print(f"bench: skipping {scan.where(line)}: a corrupt line, {why}", file=sys.stderr)
    results, errors = split_results(scan.records)
    skipped = [line for line, _ in scan.corrupt]
    return write_report(Path(out_dir), results + errors, None, None, skipped_lines=skipped)
