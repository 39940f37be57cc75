"""``bt-search compare``: two trees heap by heap on the same heaps (docs/compare.md).

bt-search compare RUN_A RUN_B [--tree T [--tree T2]] [--json] [--resamples R] [--seed S]
    [--visible-at-most F]
bt-search compare RUN --tree T1 --tree T2 [--json] ...

A RUN is a bench's ``--out`` folder (its results.jsonl, else results.jsonl.gz) or a
results file. One run and two trees: tree T2 against T1 in that bench. Two runs: the same
tree in both (``--tree T``, or the only tree each holds), or tree T of RUN_A against tree
T2 of RUN_B. B is compared with A: differences are B - A, the ratio is B / A. Runs whose
heaps differ are refused (exit 2, one line saying what differs).
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from bt_search.cli.common import fraction_arg, int_arg, seed_arg
from bt_search.errors import UsageError


def sides(runs: list[str], trees: list[str]):
    """The two sides (A, B) that ``runs`` and ``--tree`` ``trees`` name; UsageError for
    any other number of runs or trees."""
    from bt_search.study.compare import load_run, pick_tree

    if len(runs) > 2:
        raise UsageError(f"compare takes one or two runs, got {len(runs)}: {' '.join(runs)}")
    if len(trees) > 2:
        raise UsageError(f"compare takes at most two --tree, got {len(trees)}")
    if len(runs) == 1:
        if len(trees) != 2:
            raise UsageError(f"one run ({runs[0]}) needs two trees to compare: --tree T1 --tree T2")
        records = load_run(runs[0])
        return pick_tree(records, runs[0], trees[0]), pick_tree(records, runs[0], trees[1])
    tree_a, tree_b = (trees * 2)[:2] if trees else (None, None)
    return (
        pick_tree(load_run(runs[0]), runs[0], tree_a),
        pick_tree(load_run(runs[1]), runs[1], tree_b),
    )


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f}%"


def _num(x: float | None, fmt: str = ".2f") -> str:
    return "–" if x is None else format(x, fmt)


def _ci(iv: list[float] | None, fmt: str = "+.2f", scale: float = 1.0) -> str:
    return "" if iv is None else f" [{iv[0] * scale:{fmt}}, {iv[1] * scale:{fmt}}]"


def _p(p: float | None) -> str:
    if p is None:
        return "–"
    return f"{p:.2g}" if p < 0.001 else f"{p:.3f}"


_WIDTHS = (28, 13, 13, 24)


def _row(cells: list[str]) -> str:
    """One line of the table: a name, then A, B and B - A right-aligned, then the test."""
    name, *rest = cells
    line = f"  {name:<{_WIDTHS[0]}}"
    for cell, width in zip(rest[:3], _WIDTHS[1:], strict=False):
        line += f"{cell:>{width}}"
    return (line + "  " + "".join(rest[3:])).rstrip()


def stats_text(s: dict[str, Any]) -> list[str]:
    """The table of one comparison (:func:`~bt_search.study.compare.paired_stats`)."""
    su, so, ac = s["success"], s["solved"], s["actions"]
    diff = "–" if su["difference"] is None else f"{100 * su['difference']:+.1f}"
    lines = [
        _row(["", "A", "B", "B - A [95% CI]", "test"]),
        _row(
            [
                "success",
                f"{_pct(su['a'])} ({su['a_count']})",
                f"{_pct(su['b'])} ({su['b_count']})",
                f"{diff}{_ci(su['interval'], '+.1f', 100)} pts",
                f"McNemar exact p = {_p(su['mcnemar_p'])}",
            ]
        ),
        _row(
            [
                "solved alone",
                str(so["only_a"]),
                str(so["only_b"]),
                f"both {so['both']}, neither {so['neither']}",
            ]
        ),
    ]
    if not ac["heaps"]:
        return [*lines, "  (no heap that both solved: no actions to compare)"]
    return [
        *lines,
        _row(
            [
                f"actions ({ac['heaps']} both solved)",
                _num(ac["mean_a"]),
                _num(ac["mean_b"]),
                f"{_num(ac['difference'], '+.2f')}{_ci(ac['difference_interval'])}",
                f"Wilcoxon signed-rank p = {_p(ac['wilcoxon_p'])}",
            ]
        ),
        _row(
            [
                "  ratio B / A",
                "",
                "",
                f"{_num(ac['ratio'], '.3f')}{_ci(ac['ratio_interval'], '.3f')}",
            ]
        ),
        _row(
            [
                "  heaps with fewer",
                str(ac["b_more"]),
                str(ac["b_fewer"]),
                f"as many on {ac['ties']}",
                f"sign test p = {_p(ac['sign_p'])}",
            ]
        ),
    ]


def comparison_text(result: dict[str, Any]) -> str:
    """What ``bt-search compare`` prints without ``--json``."""
    a, b, boot = result["a"], result["b"], result["bootstrap"]
    sizes = ", ".join(str(n) for n in result["heap_sizes"])
    lines = [
        f"A: {a['label']}  {a['tree_file']}",
        f"B: {b['label']}  {b['tree_file']}",
        f"{result['heaps']} heaps (N = {sizes}), each run by both"
        + (
            f", of {result['all_heaps']}: those whose target starts at most"
            f" {100 * result['visible_at_most']:g}% visible"
            if "visible_at_most" in result
            else ""
        ),
        "",
        *stats_text(result),
    ]
    for n, s in result["by_heap_size"].items():
        lines += ["", f"N = {n}: {s['heaps']} heaps", *stats_text(s)]
    lines += [
        "",
        f"{100 * boot['confidence']:.0f}% intervals: paired bootstrap, {boot['resamples']}"
        f" resamples of the heaps (seed {boot['seed']}); p values two-sided;",
        "Wilcoxon ranks zero differences, then drops them (Pratt); the sign test drops ties.",
    ]
    return "\n".join(lines) + "\n"


def cmd_compare(args: argparse.Namespace) -> int:
    """Compare two sides heap by heap and print the table (or JSON)."""
    from bt_search.study.compare import compare

    a, b = sides(list(args.runs), list(args.tree or []))
    result = compare(
        a, b, resamples=args.resamples, seed=args.seed, visible_at_most=args.visible_at_most
    )
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(comparison_text(result), end="")
    return 0


def add_compare_commands(sub: argparse._SubParsersAction) -> None:
    """Add ``compare`` to the ``bt-search`` subcommands."""
    c = sub.add_parser(
        "compare",
        help="compare two trees heap by heap on the same heaps (paired tests)",
        description="Compare B with A heap by heap: success of each with McNemar's exact "
        "test, how many heaps each alone solved, and over the heaps both solved the mean "
        "actions, their difference and ratio with paired bootstrap 95% intervals, the sign "
        "test and Wilcoxon's signed-rank test. One run with two --tree compares two trees "
        "of one bench; two runs compare the same tree (or tree 1 of RUN_A with tree 2 of "
        "RUN_B). Runs whose heaps differ are refused. See docs/compare.md.",
    )
    c.add_argument(
        "runs",
        nargs="+",
        metavar="RUN",
        help="a bench's --out folder (results.jsonl, else results.jsonl.gz) or a results file;"
        " one or two",
    )
    c.add_argument(
        "--tree",
        action="append",
        metavar="T",
        help="a tree by name, tree file or file stem; once (the same tree in both runs) or"
        " twice (A's tree, then B's)",
    )
    c.add_argument("--json", action="store_true", help="print one JSON object instead")
    c.add_argument(
        "--resamples",
        type=int_arg("--resamples", minimum=100),
        default=10_000,
        help="bootstrap resamples of the heaps (default 10000)",
    )
    c.add_argument("--seed", type=seed_arg, default=0, help="the bootstrap's seed (default 0)")
    c.add_argument(
        "--visible-at-most",
        type=fraction_arg("--visible-at-most"),
        default=None,
        metavar="F",
        help="only the heaps whose target starts at most F visible (0.1: the hard case of"
        " issue 22), after checking that both ran the same heaps",
    )
    c.set_defaults(func=cmd_compare)
