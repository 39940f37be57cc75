"""``bt-search run`` and ``bt-search demo``: one episode, its result and pictures."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from backends.yumi.errors import DryRunDone
from bt_search.cli.common import (
    TREES_DIR,
    add_backend_options,
    backend_options,
    heap_size_arg,
    int_arg,
    make_backend,
    objects_for_heaps,
    seed_arg,
)
from bt_search.cli.yumi import add_robot_options, robot_options
from bt_search.errors import UsageError
from primitives.cache import cache_dir
from primitives.determinism import environment


def run_one(
    file: str | Path,
    heap_size: int,
    seed: int,
    overrides: list[str],
    backend_name: str = "pybullet",
    out: Path | None = None,
    capture_tree: bool = False,
    trace: Path | None = None,
    heap: object = None,
    heap_ref: dict | None = None,
    watch: str | None = None,
    port: int = 0,
    hold: float = 0.0,
    supervisor: str | None = None,
    host: str = "127.0.0.1",
    backend_options: dict | None = None,
    heap_meta: dict | None = None,
):
    """Load, generate the heap (or take ``heap``), run; returns (result, final tree text,
    the loaded tree).

    ``out``: pictures and result.json go there; ``trace``: the episode's trace
    (``docs/traces.md``) goes there. ``heap_ref`` names a dataset's heap in the trace.
    ``watch``: ``"page"`` serves the live view on 127.0.0.1:``port`` (0: any free port)
    from the trace (a temporary folder without ``trace``) and keeps serving ``hold``
    seconds after the episode; ``"text"`` redraws the tree in the terminal every tick.
    ``supervisor`` (``human_select``): ``page`` (the live page's choice panel, served on
    ``host``), ``terminal`` (stdin) or ``script:RULE``. ``backend_options``: keyword
    arguments of the backend (``perception``, ``split``, ``object_set``). ``heap_meta``:
    the header of ``heap_ref``'s file, whose heap is checked against the backend (its
    object set, models and poses) before the episode.
    """
    if supervisor == "page" and watch != "page":
        watch = "page"
    if watch == "page" and trace is None:
        import tempfile

        with tempfile.TemporaryDirectory(prefix="bt_search-live-") as tmp:
            return run_one(
                file, heap_size, seed, overrides, backend_name, out, capture_tree,
                Path(tmp), heap, heap_ref, watch, port, hold, supervisor, host, backend_options,
                heap_meta,
            )  # fmt: skip
    import py_trees

    from bt_search.language.loader import load_tree
    from bt_search.language.params import parse_overrides
    from bt_search.language.render import ascii_tree
    from bt_search.run.episode import run_episode
    from bt_search.run.planning import GraspPlanner
    from bt_search.run.supervisor import ScriptedSupervisor, TerminalSupervisor
    from bt_search.watch.live import LiveServer, TextWatch
    from bt_search.watch.pictures import contact_sheet, draw_depth, draw_observation, write_png
    from bt_search.watch.trace import TickRecorder, TraceWriter

    tree = load_tree(file, parse_overrides(overrides))
    if supervisor is None and watch == "page":
        asks = any(getattr(b, "leaf_name", None) == "human_select" for b in tree.root.iterate())
        supervisor = "page" if asks else None  # the page's choice panel, for human_select
    backend = make_backend(backend_name, heap_size, **(backend_options or {}))
    if heap is not None and heap_ref is not None and heap_meta is not None:
        try:
            check_dataset_heap(backend, heap, heap_ref, heap_meta)
        except UsageError:
            backend.close()
            raise
    writer = None
    server = None
    text_watch = TextWatch() if watch == "text" else None
    sup = None
    if supervisor == "terminal":
        sup = TerminalSupervisor(sys.stdin, sys.stderr)
    elif supervisor is not None and supervisor.startswith("script:"):
        try:
            sup = ScriptedSupervisor(supervisor.split(":", 1)[1])
        except ValueError as e:
            raise UsageError(f"--supervisor: {e}") from None
    elif supervisor == "page":
        from bt_search.run.supervisor import Supervisor

        sup = Supervisor(name="page")
    try:
        if heap is None:
            heap = backend.generate_heap(heap_size, seed)
        planner = GraspPlanner(cache_dir=cache_dir())
        if trace is not None:
            writer = TraceWriter(
                trace, tree, seed, heap, heap_ref=heap_ref, backend=backend, planner=planner
            )
        recorder = writer.recorder if writer is not None else TickRecorder()
        if watch == "page":
            server = LiveServer(trace, port, supervisor=sup if supervisor == "page" else None,
                                host=host)  # fmt: skip
            print(f"live view: {server.url}", file=sys.stderr, flush=True)
        frames: list = []
        first: dict = {}
        chosen: dict = {"by": None}
        texts: dict[str, str] = {"tree": "", "previous": ""}

        def on_tick(bt, status) -> None:
            if sup is not None and sup.current() is not None:
                time.sleep(0.05)  # the tree waits for the person: tick at 20 Hz, not flat out
            if writer is not None:
                writer.on_tick(bt, status)
            if text_watch is not None:
                text_watch.on_tick(bt, status)
            if recorder.chooser is not None:
                chosen["by"] = recorder.chooser.name
            episode = py_trees.blackboard.Blackboard.get("/episode")
            obs = py_trees.blackboard.Blackboard.get("/observation")
            if "obs" not in first:
                first["obs"], first["seen"] = obs, _tree_view()
            if out is not None and first["obs"] is obs:  # its candidates, as they are planned
                first["candidates"] = planner.candidates(obs)
            if out is not None and len(episode.steps) > len(frames):
                frames.append(
                    (obs, episode.steps[-1], chosen["by"], _tree_view(), planner.candidates(obs))
                )
            if capture_tree:
                text = ascii_tree(bt.root, show_status=True)
                if status == py_trees.common.Status.SUCCESS and texts["previous"]:
                    # the final tick only checks target_extracted: show the timestep before it
                    head = "\n".join(text.splitlines()[:2])
                    text = f"{texts['previous']}\nnext tick (the episode ends):\n{head}"
                texts["previous"], texts["tree"] = text, text

        result = run_episode(
            tree, backend, heap, seed, planner=planner, on_tick=on_tick, visitors=(recorder,),
            services={"supervisor": sup} if sup is not None else None,
            # waits are bounded by the leaf; a robot's actions by its controller's timeouts
            max_ticks=10**7 if sup is not None or getattr(backend, "paced", False) else None,
        )  # fmt: skip
        if writer is not None:
            writer.finish(result)
        if server is not None and hold > 0:
            print(
                f"live view: serving {hold:g} s more (Ctrl-C ends it)", file=sys.stderr, flush=True
            )
            try:
                time.sleep(hold)
            except KeyboardInterrupt:
                print("live view: stopped", file=sys.stderr, flush=True)
        if out is not None:
            after = backend.observe()  # the backend is left in the episode's final state
            before = first.get("obs") or after
            write_png(
                out / "before.png",
                draw_observation(
                    before,
                    caption="before: target outlined"
                    if before.ground_truth is not None
                    else "before: the tree's segmentation, the recognised target outlined",
                    **_seen(before, first.get("seen")),
                ),
            )
            if before.ground_truth is None:  # image-only: the depth the tree saw, its masks
                write_png(
                    out / "before_depth.png",
                    draw_depth(
                        before,
                        candidates=first.get("candidates"),
                        caption="before: the depth the tree saw, its masks, grasp candidates",
                        **_seen(before, first.get("seen")),
                    ),
                )
            images = []
            for i, (obs, step, by, seen, cands) in enumerate(frames, 1):
                on = step.object if step.mask is None else step.on  # ground truth: "on 3"
                cap = (
                    f"{i}: {step.primitive} on {on} q={step.quality:.2f}"
                    + (f" ({by})" if by else "")
                    + f" -> {step.outcome}"
                )
                img = draw_observation(obs, action=step.action, caption=cap, **_seen(obs, seen))
                write_png(out / "steps" / f"step_{i:02d}.png", img)
                images.append(img)
                if obs.ground_truth is None:
                    depth = draw_depth(
                        obs, action=step.action, candidates=cands, caption=cap, **_seen(obs, seen)
                    )
                    write_png(out / "steps" / f"step_{i:02d}_depth.png", depth)
            verdict = "SUCCESS" if result.success else f"FAILURE ({result.failure_mode})"
            write_png(out / "after.png", draw_observation(after, caption=f"after: {verdict}"))
            if images:
                write_png(out / "episode.png", contact_sheet(images))
            record = {**result.to_json(), **provenance(backend_options, tree)}
            (out / "result.json").write_text(json.dumps(record, indent=2) + "\n")
        return result, texts["tree"], tree
    finally:
        if server is not None:
            server.stop()
        if writer is not None:
            writer.close()
        backend.close()


def _tree_view() -> tuple:
    """(masks, target_id): what the tree segmented and recognised at this tick."""
    import py_trees

    get = py_trees.blackboard.Blackboard.get
    return get("/masks"), get("/target_id")


def _seen(obs, view: tuple | None) -> dict:
    """draw_observation's ``masks`` and ``target_id`` for an observation without ground
    truth: the tree's ``view`` (:func:`_tree_view`)."""
    if obs.ground_truth is not None or view is None:
        return {}
    masks, target = view
    return {"masks": masks or (), "target_id": target}


def provenance(options: dict | None, tree=None) -> dict:
    """What a result record says of where it came from: the environment stamp, the backend
    options given (as a bench record has them: the convex set left out), and the
    checkpoints' digests: with image-only perception all of them, else those the loaded
    ``tree``'s own leaves load (none for the paper's trees), as a bench records them."""
    from bt_search.study.bench import recorded_options, tree_models

    out: dict = {"environment": environment()}
    options = recorded_options(options)
    image = bool(options) and options.get("perception") == "image"
    if options:
        out["backend_options"] = dict(options)
    if image:
        from primitives.learned.checkpoint import digests

        out["models"] = digests()
    elif tree is not None:
        used = tree_models(tree)
        if used:
            out["models"] = used
    return out


def dataset_heap(path: str | Path, index: int, with_meta: bool = False):
    """Heap ``index`` of dataset file ``path`` (UsageError if it has none); with
    ``with_meta``, (heap, the file's header)."""
    from bt_search.errors import DatasetError
    from bt_search.study.datasets import load_heaps

    try:
        ds = load_heaps(path)
    except DatasetError as e:
        raise UsageError(str(e)) from None
    heaps = ds.heaps
    if not 0 <= index < len(heaps):
        raise UsageError(f"--index {index}: {path} holds heaps 0 to {len(heaps) - 1}")
    return (heaps[index], ds.meta) if with_meta else heaps[index]


def check_dataset_heap(backend: Any, heap: Any, heap_ref: dict, meta: dict) -> None:
    """UsageError, one line, if ``heap`` (``heap_ref``'s, of a file with header ``meta``)
    cannot be loaded into ``backend``: drawn from another object set, an unknown model, a
    pose that is no resting pose."""
    from bt_search.errors import DatasetError
    from bt_search.study.datasets import check_object_set

    path, index = heap_ref["heap_file"], heap_ref["index"]
    try:
        check_object_set(path, meta, backend)
        check = getattr(backend, "check_heap", None)
        if check is not None:
            check(heap)
    except DatasetError as e:
        raise UsageError(str(e)) from None
    except ValueError as e:
        raise UsageError(f"{path}: heap {index}: {e}") from None


TIMERS_SHOWN = ("physics", "rendering", "planning", "perception")


def _print_result(result, out: Path | None, robot: bool = False) -> None:
    """The result as lines a person reads. ``robot``: the bin is a real one (no heap was
    generated, so no heap seed to show; the backend's own timers, such as ``motion``)."""
    from bt_search.run.state import object_words

    counts = ", ".join(f"{v} {k}" for k, v in result.action_counts().items() if v)
    verdict = "SUCCESS" if result.success else f"FAILURE ({result.failure_mode})"
    vis = result.target_visible_fraction
    where = (
        f"the robot's bin ({result.heap_size} objects)"
        if robot
        else f"a {result.heap_size}-object heap (seed {result.seed})"
    )
    print(
        f"{result.tree} on {where}: "
        f"{verdict} in {result.n_actions} action{'' if result.n_actions == 1 else 's'}"
        + (f" ({counts})" if counts else "")
    )
    if vis is not None:
        print(f"target: object {result.target}, {100 * vis:.0f}% visible at the start")
    for i, s in enumerate(result.steps, 1):
        mark = " [target]" if s.target else ""
        print(
            f"  {i:2d}. {s.primitive:12s} {object_words(s.mask, s.object, 2)}{mark:9s} "
            f"q={s.quality:.2f} "
            f"v_t={s.v_t:.2f} R={s.reward:+.2f}  {s.outcome}"
        )
    if not result.success:
        print(f"failed: {result.failure_message}")
    t = result.timing
    shown = [k for k in TIMERS_SHOWN if k in t and not (robot and k == "physics")]
    shown += [k for k in t if k not in (*TIMERS_SHOWN, "total", "reset", "tree")]
    parts = [f"{k} {t[k]:.2f}" for k in shown] + [f"tree {t['tree']:.3f}"]
    print(f"time {t['total']:.2f} s ({', '.join(parts)})")
    if out is not None:
        depth = f", {out}/before_depth.png" if (out / "before_depth.png").exists() else ""
        print(
            f"pictures: {out}/before.png{depth}, {out}/after.png, {out}/episode.png, {out}/steps/"
        )


def cmd_run(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else None
    trace = Path(args.trace) if args.trace else None
    heap, heap_ref, heap_meta = None, None, None
    heap_size, seed = args.heap_size, args.seed
    options = backend_options(args)
    if args.heaps is not None or args.index is not None:
        if args.heaps is None or args.index is None:
            raise UsageError("--heaps FILE and --index I go together")
        if heap_size is not None or seed is not None:
            raise UsageError("--heaps FILE --index I takes the heap's own size and seed")
        if args.backend == "pybullet":  # without --objects: the set the file names
            options = objects_for_heaps(args, [args.heaps])
        heap, heap_meta = dataset_heap(args.heaps, args.index, with_meta=True)
        heap_size, seed = len(heap.models), heap.seed
        heap_ref = {"heap_file": args.heaps, "index": args.index}
    if args.host != "127.0.0.1" and args.supervisor not in (None, "page"):
        raise UsageError("--host is for the live page (--watch, --supervisor page)")
    heap_size = 15 if heap_size is None else heap_size
    seed = 0 if seed is None else seed
    robot = robot_options(args)
    try:
        result, _, tree = run_one(
            args.file,
            heap_size,
            seed,
            args.set or [],
            args.backend,
            out,
            trace=trace,
            heap=heap,
            heap_ref=heap_ref,
            heap_meta=heap_meta,
            watch=args.watch,
            port=args.port,
            hold=args.watch_hold,
            supervisor=args.supervisor,
            host=args.host,
            backend_options={**options, **robot},
        )
    except DryRunDone as done:
        return _print_dry_run(args, done.plans, None)
    if robot.get("dry_run"):
        return _print_dry_run(args, [], result)
    if args.json:
        print(json.dumps({**result.to_json(), **provenance(options, tree)}))
    else:
        _print_result(result, out, robot=bool(robot))
        if trace is not None:
            print(f"trace: {trace}/trace.jsonl, {trace}/images/")
    return 0


def _print_dry_run(args: argparse.Namespace, plans: list, result) -> int:
    """How a dry run went: its plans (each was printed on stderr as it was made) and that
    nothing moved; ``result`` is the episode if the tree ended before its last plan."""
    made = [{"summary": p.describe().splitlines()[0], "requests": p.requests()} for p in plans]
    if result is not None:  # the tree ended before planning all the timesteps asked for
        made = [{"summary": f"{s.primitive} on {s.on} (q={s.quality:.2f})"} for s in result.steps]
        ended = "SUCCESS" if result.success else f"FAILURE ({result.failure_mode})"
        why = f"the tree ended after {len(made)} plan(s): {ended}: {result.failure_message}"
    else:
        why = f"{len(made)} plan(s) printed, as asked"
    if args.json:
        record = {
            "tree": str(args.file),
            "backend": args.backend,
            "dry_run": args.dry_run,
            "plans": made,
            "moved": False,
            "message": why,
        }
        print(json.dumps(record))
        return 0
    for i, m in enumerate(made, 1):
        print(f"  {i}. {m['summary']}")
    print(f"dry run of {args.file}: {why}; nothing was sent to the controller, nothing moved")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    out = Path(args.out)
    tree_file = TREES_DIR / "largest_first_push.yaml"
    shown = tree_file.relative_to(Path.cwd()) if tree_file.is_relative_to(Path.cwd()) else tree_file
    print(
        f"Largest-First + Pushing ({shown}) on a {args.heap_size}-object heap, seed {args.seed}\n"
    )
    result, final_tree, _ = run_one(
        tree_file,
        args.heap_size,
        args.seed,
        [],
        "pybullet",
        out,
        capture_tree=True,
        backend_options=backend_options(args),
    )
    print("The tree after its last tick:")
    print(final_tree)
    print()
    _print_result(result, out)
    return 0


def add_run_commands(sub: argparse._SubParsersAction) -> None:
    """Add ``run`` and ``demo`` to the ``bt-search`` subcommands."""

    def episode_args(q: argparse.ArgumentParser, default_out: str | None, default=True) -> None:
        q.add_argument(
            "--heap-size", type=heap_size_arg, default=15 if default else None, metavar="N"
        )
        q.add_argument("--seed", type=seed_arg, default=0 if default else None, metavar="S")
        q.add_argument(
            "--out",
            default=default_out,
            metavar="DIR",
            help="save result.json and pictures of the bin here",
        )

    run = sub.add_parser("run", help="run one episode")
    run.add_argument("file", metavar="FILE")
    episode_args(run, None, default=False)  # defaults 15 and 0, applied in cmd_run
    run.add_argument("--set", action="append", metavar="K=V", help="override a param")
    run.add_argument("--json", action="store_true", help="print the result as one JSON object")
    run.add_argument("--backend", default="pybullet")
    add_backend_options(run)
    add_robot_options(run)
    run.add_argument("--trace", metavar="DIR", help="write the episode's trace here")
    run.add_argument("--heaps", metavar="FILE", help="run a heap of this dataset (with --index)")
    run.add_argument(
        "--index", type=int_arg("--index"), metavar="I", help="the heap of --heaps to run"
    )
    run.add_argument(
        "--watch",
        nargs="?",
        const="page",
        choices=["page", "text"],
        help="page (the default): serve the live view on 127.0.0.1 and print its URL; "
        "text: redraw the tree with statuses in the terminal every tick",
    )
    run.add_argument(
        "--port", type=int_arg("--port", 0), default=0, help="the live view's port (0: any free)"
    )
    run.add_argument(
        "--watch-hold",
        type=float,
        default=0.0,
        metavar="S",
        help="keep serving the live view S seconds after the episode (Ctrl-C ends it)",
    )
    run.add_argument(
        "--supervisor",
        metavar="WHO",
        help="who answers human_select: page (the live page; the default with --watch), "
        "terminal (type 'ID grasp|push' on stdin), script:largest_visible_target_first",
    )
    run.add_argument(
        "--host",
        default="127.0.0.1",
        help="the live page's address (not 127.0.0.1: every request needs the token "
        "printed with the URL)",
    )
    run.set_defaults(func=cmd_run)

    d = sub.add_parser("demo", help="Largest-First + Pushing on a 15-object heap, with pictures")
    episode_args(d, "runs/demo")
    add_backend_options(d)
    d.set_defaults(func=cmd_demo)
