"""Where a tree's actions go: before the target is first acted on, and after it.

    .venv/bin/python benchmarks/action_phases.py RUN:TREE [RUN:TREE ...]

For each bench ``RUN`` (a directory with ``results.jsonl`` or its ``.gz``) and tree name
``TREE`` in it, over the episodes that extracted the target: the mean actions, how many
came before the first action on the target (the search for it), and after that, per
episode, the grasps that lifted and those that did not and the pushes, on the target and
on other objects. "On the target" is the record's step ``target`` (the simulator's word
for what the action touched). A Markdown table on stdout.

The measure issue 22's image target asks about: with images every tree reaches the
target in fewer actions than it spends after reaching it, so what is left to win lies in
the target's grasps and the clearing between them (results/beyond/selector_trial/).
"""

from __future__ import annotations

import sys
from collections import Counter

from bt_search.errors import UsageError
from bt_search.study.compare import load_run

KINDS = ("grasp_ok", "grasp_fail", "push")


def phases(records: list[dict], tree: str) -> tuple[int, dict]:
    """(successes, per-success means of ``actions``, ``before`` and ``(on target, kind)``)
    of ``tree``'s finished, successful records."""
    ok = [r for r in records if r.get("tree") == tree and "error" not in r and r.get("success")]
    c: Counter = Counter()
    for r in ok:
        steps = r["steps"]
        first = next((i for i, s in enumerate(steps) if s["target"]), len(steps))
        c["before"] += first
        c["actions"] += len(steps)
        for s in steps[first:]:
            if s["primitive"] == "push":
                kind = "push"
            else:
                kind = "grasp_ok" if s["outcome"] == "lifted" else "grasp_fail"
            c[(bool(s["target"]), kind)] += 1
    n = len(ok)
    return n, {k: v / n for k, v in c.items()} if n else {}


def main(argv: list[str]) -> int:
    if not argv or any(":" not in a for a in argv):
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    print(
        "| run | tree | successes | actions | before the target "
        "| after: on the target, lifted / failed / pushes "
        "| after: others, lifted / failed / pushes |"
    )
    print("|---|---|---:|---:|---:|---|---|")
    for arg in argv:
        run, tree = arg.rsplit(":", 1)
        try:
            n, m = phases(load_run(run), tree)
        except UsageError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if n == 0:
            print(f"error: {run}: no successful episode of tree {tree!r}", file=sys.stderr)
            return 2
        on = " / ".join(f"{m.get((True, k), 0.0):.2f}" for k in KINDS)
        off = " / ".join(f"{m.get((False, k), 0.0):.2f}" for k in KINDS)
        print(f"| {run} | {tree} | {n} | {m['actions']:.2f} | {m['before']:.2f} | {on} | {off} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
