"""``bt-search``: validate, list, render and run search trees; heap datasets; benchmarks.

One module per command group: ``trees`` (validate, leaves, render), ``run`` (run, demo),
``heaps`` (heaps generate, heaps show), ``bench``, ``compare`` (two trees heap by heap),
``replay``, ``learning`` (data, train, eval); ``common`` holds what they share.

Every user error (a broken tree, a bad argument, an impossible request) is one line on
stderr and exit status 2; never a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys

from backends.yumi.errors import RobotError
from bt_search.cli.bench import add_bench_commands
from bt_search.cli.common import EXIT_USAGE
from bt_search.cli.compare import add_compare_commands
from bt_search.cli.heaps import add_heaps_commands
from bt_search.cli.learning import add_learning_commands
from bt_search.cli.objects import add_objects_commands
from bt_search.cli.replay import add_replay_commands
from bt_search.cli.run import add_run_commands
from bt_search.cli.trees import add_tree_commands
from bt_search.cli.yumi import EXIT_ROBOT, add_yumi_commands, report_robot_error
from bt_search.errors import SearchError, TreeError, UsageError

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="bt-search", description="Mechanical Search policies as YAML behaviour trees."
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_tree_commands(sub)
    add_run_commands(sub)
    add_heaps_commands(sub)
    add_bench_commands(sub)
    add_compare_commands(sub)
    add_replay_commands(sub)
    add_learning_commands(sub)
    add_objects_commands(sub)
    add_yumi_commands(sub)
    return p


def interrupted_message(args: argparse.Namespace, argv: list[str]) -> str:
    """What Ctrl-C prints: for a bench, where the finished episodes are and the command
    that resumes it (the same command, the same --out)."""
    out = getattr(args, "out", None)
    if args.command == "bench" and out and not getattr(args, "report", None):
        import shlex

        return (
            f"bt-search: interrupted; the finished episodes are kept in {out}/results.jsonl:"
            " to resume, run the same command again with the same --out: "
            + shlex.join(["bt-search", *argv])
        )
    return "bt-search: interrupted"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except TreeError as e:
        print(e, file=sys.stderr)
        return EXIT_USAGE
    except (UsageError, SearchError) as e:
        print(f"bt-search: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except RobotError as e:  # backends.yumi: unsafe motion, a controller or camera fault
        report_robot_error(args, e)
        print(f"bt-search: robot: {e}", file=sys.stderr)
        return EXIT_ROBOT
    except KeyboardInterrupt:
        print(interrupted_message(args, argv), file=sys.stderr)
        return 130
    except BrokenPipeError:  # `bt-search leaves | head`
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
