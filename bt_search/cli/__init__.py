"""``bt-search``: validate, list, render and run search trees.

Every user error (a broken tree, a bad argument, an impossible request) is one line on
stderr and exit status 2; never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from bt_search.errors import TreeError, UsageError
from bt_search.state import SearchError
from primitives.cache import cache_dir

TREES_DIR = Path(__file__).resolve().parent.parent / "trees"
EXIT_USAGE = 2


def int_arg(what: str, minimum: int | None = None):
    """An argparse ``type`` for an integer named ``what`` (in its error messages)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be an integer, got {text!r}") from None
        if minimum is not None and value < minimum:
            raise argparse.ArgumentTypeError(f"{what} must be >= {minimum}, got {value}")
        return value

    return parse


_seed = int_arg("seed", minimum=0)
_heap_size = int_arg("heap size")  # its range is the backend's, checked with the backend


def _make_backend(name: str, heap_size: int | None = None):
    from backends import get_backend

    try:
        backend = get_backend(name)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if heap_size is not None:
        limit = getattr(backend, "max_heap_size", None)
        if heap_size < 1 or (limit is not None and heap_size > limit):
            backend.close()
            if heap_size < 1:
                raise UsageError(f"heap size must be at least 1, got {heap_size}")
            raise UsageError(f"heap size {heap_size} is larger than the bin holds (max {limit})")
    return backend


# -- commands -----------------------------------------------------------------------------
def cmd_validate(args: argparse.Namespace) -> int:
    from bt_search.loader import load_tree

    status = 0
    for f in args.files:
        try:
            tree = load_tree(f)
            print(f"{f}: ok ({tree.name})")
        except TreeError as e:
            print(e, file=sys.stderr)
            status = EXIT_USAGE
    return status


def cmd_leaves(args: argparse.Namespace) -> int:
    from bt_search.reference import leaves_reference

    print(leaves_reference())
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from bt_search.loader import load_tree, parse_overrides
    from bt_search.render import ascii_tree, dot_tree

    tree = load_tree(args.file, parse_overrides(args.set or []))
    print(ascii_tree(tree.root))
    if args.output:
        Path(args.output).write_text(dot_tree(tree.root))
        print(f"wrote {args.output}")
    return 0


def run_one(
    file: str | Path,
    heap_size: int,
    seed: int,
    overrides: list[str],
    backend_name: str = "pybullet",
    out: Path | None = None,
    capture_tree: bool = False,
):
    """Load, generate the heap, run; returns (result, final tree text, pictures dir)."""
    import py_trees

    from bt_search.episode import run_episode
    from bt_search.loader import load_tree, parse_overrides
    from bt_search.pictures import contact_sheet, draw_observation, write_png
    from bt_search.planning import GraspPlanner
    from bt_search.render import ascii_tree

    tree = load_tree(file, parse_overrides(overrides))
    backend = _make_backend(backend_name, heap_size)
    try:
        heap = backend.generate_heap(heap_size, seed)
        planner = GraspPlanner(cache_dir=cache_dir())
        frames: list = []
        first: dict = {}
        texts: dict[str, str] = {"tree": "", "previous": ""}

        def on_tick(bt, status) -> None:
            episode = py_trees.blackboard.Blackboard.get("/episode")
            obs = py_trees.blackboard.Blackboard.get("/observation")
            first.setdefault("obs", obs)
            if out is not None and len(episode.steps) > len(frames):
                frames.append((obs, episode.steps[-1]))
            if capture_tree:
                text = ascii_tree(bt.root, show_status=True)
                if status == py_trees.common.Status.SUCCESS and texts["previous"]:
                    # the final tick only checks target_extracted: show the timestep before it
                    head = "\n".join(text.splitlines()[:2])
                    text = f"{texts['previous']}\nnext tick (the episode ends):\n{head}"
                texts["previous"], texts["tree"] = text, text

        result = run_episode(tree, backend, heap, seed, planner=planner, on_tick=on_tick)
        if out is not None:
            after = backend.observe()  # the backend is left in the episode's final state
            before = first.get("obs") or after
            write_png(
                out / "before.png", draw_observation(before, caption="before: target outlined")
            )
            images = []
            for i, (obs, step) in enumerate(frames, 1):
                cap = (
                    f"{i}: {step.primitive} on {step.object} q={step.quality:.2f} -> {step.outcome}"
                )
                img = draw_observation(obs, action=step.action, caption=cap)
                write_png(out / "steps" / f"step_{i:02d}.png", img)
                images.append(img)
            verdict = "SUCCESS" if result.success else f"FAILURE ({result.failure_mode})"
            write_png(out / "after.png", draw_observation(after, caption=f"after: {verdict}"))
            if images:
                write_png(out / "episode.png", contact_sheet(images))
            (out / "result.json").write_text(json.dumps(result.to_json(), indent=2) + "\n")
        return result, texts["tree"]
    finally:
        backend.close()


def _print_result(result, out: Path | None) -> None:
    counts = ", ".join(f"{v} {k}" for k, v in result.action_counts().items() if v)
    verdict = "SUCCESS" if result.success else f"FAILURE ({result.failure_mode})"
    vis = result.target_visible_fraction
    print(
        f"{result.tree} on a {result.heap_size}-object heap (seed {result.seed}): "
        f"{verdict} in {result.n_actions} action{'' if result.n_actions == 1 else 's'}"
        + (f" ({counts})" if counts else "")
    )
    if vis is not None:
        print(f"target: object {result.target}, {100 * vis:.0f}% visible at the start")
    for i, s in enumerate(result.steps, 1):
        mark = " [target]" if s.target else ""
        print(
            f"  {i:2d}. {s.primitive:12s} object {s.object:2d}{mark:9s} q={s.quality:.2f} "
            f"v_t={s.v_t:.2f} R={s.reward:+.2f}  {s.outcome}"
        )
    if not result.success:
        print(f"failed: {result.failure_message}")
    t = result.timing
    print(
        f"time {t['total']:.2f} s (physics {t['physics']:.2f}, rendering {t['rendering']:.2f}, "
        f"planning {t['planning']:.2f}, perception {t['perception']:.2f}, tree {t['tree']:.3f})"
    )
    if out is not None:
        print(f"pictures: {out}/before.png, {out}/after.png, {out}/episode.png, {out}/steps/")


def cmd_run(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else None
    result, _ = run_one(args.file, args.heap_size, args.seed, args.set or [], args.backend, out)
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        _print_result(result, out)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    out = Path(args.out)
    tree_file = TREES_DIR / "largest_first_push.yaml"
    shown = tree_file.relative_to(Path.cwd()) if tree_file.is_relative_to(Path.cwd()) else tree_file
    print(
        f"Largest-First + Pushing ({shown}) on a {args.heap_size}-object heap, seed {args.seed}\n"
    )
    result, final_tree = run_one(
        tree_file, args.heap_size, args.seed, [], "pybullet", out, capture_tree=True
    )
    print("The tree after its last tick:")
    print(final_tree)
    print()
    _print_result(result, out)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="bt-search", description="Mechanical Search policies as YAML behaviour trees."
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    v = sub.add_parser("validate", help="check tree files; errors as FILE:LINE:COL")
    v.add_argument("files", nargs="+", metavar="FILE")
    v.set_defaults(func=cmd_validate)

    lv = sub.add_parser("leaves", help="reference of every leaf and its arguments")
    lv.set_defaults(func=cmd_leaves)

    r = sub.add_parser("render", help="print a tree as text (-o tree.dot for Graphviz)")
    r.add_argument("file", metavar="FILE")
    r.add_argument("-o", "--output", metavar="OUT.dot")
    r.add_argument("--set", action="append", metavar="K=V", help="override a param")
    r.set_defaults(func=cmd_render)

    def episode_args(q: argparse.ArgumentParser, default_out: str | None) -> None:
        q.add_argument("--heap-size", type=_heap_size, default=15, metavar="N")
        q.add_argument("--seed", type=_seed, default=0, metavar="S")
        q.add_argument(
            "--out",
            default=default_out,
            metavar="DIR",
            help="save result.json and pictures of the bin here",
        )

    run = sub.add_parser("run", help="run one episode")
    run.add_argument("file", metavar="FILE")
    episode_args(run, None)
    run.add_argument("--set", action="append", metavar="K=V", help="override a param")
    run.add_argument("--json", action="store_true", help="print the result as one JSON object")
    run.add_argument("--backend", default="pybullet")
    run.set_defaults(func=cmd_run)

    d = sub.add_parser("demo", help="Largest-First + Pushing on a 15-object heap, with pictures")
    episode_args(d, "runs/demo")
    d.set_defaults(func=cmd_demo)

    from bt_search.cli_heaps import add_heaps_commands

    add_heaps_commands(sub)

    from bt_search.cli_bench import add_bench_commands

    add_bench_commands(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except TreeError as e:
        print(e, file=sys.stderr)
        return EXIT_USAGE
    except (UsageError, SearchError) as e:
        print(f"bt-search: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("bt-search: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `bt-search leaves | head`
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
