"""``bt-search replay``: a trace as one self-contained HTML page (docs/traces.md#replay)."""

from __future__ import annotations

import argparse
from pathlib import Path

from bt_search.errors import UsageError


def cmd_replay(args: argparse.Namespace) -> int:
    """Write the replay page of the trace in ``args.trace``."""
    from bt_search.watch.replay import write_replay

    trace = Path(args.trace)
    if not (trace / "trace.jsonl").exists() and not trace.is_file():
        raise UsageError(
            f"{trace}: no trace.jsonl (write one with `bt-search run ... --trace DIR`)"
        )
    out = (
        Path(args.output)
        if args.output
        else (trace if trace.is_dir() else trace.parent) / "episode.html"
    )
    try:
        write_replay(trace, out)
    except ValueError as e:
        raise UsageError(str(e)) from None
    print(f"wrote {out}")
    return 0


def add_replay_commands(sub: argparse._SubParsersAction) -> None:
    """Add ``replay`` to the ``bt-search`` subcommands."""
    r = sub.add_parser(
        "replay",
        help="write a trace's replay page (one self-contained HTML file)",
        description="Write one HTML file that replays the trace in DIR: the tree coloured by "
        "status at each tick, a timeline, the bin, the blackboard, v_t and reward. It needs "
        "no server and no network; #tick=N in its URL selects tick N.",
    )
    r.add_argument("trace", metavar="DIR", help="a trace folder (bt-search run ... --trace DIR)")
    r.add_argument("-o", "--output", metavar="HTML", help="the page (default: DIR/episode.html)")
    r.set_defaults(func=cmd_replay)
