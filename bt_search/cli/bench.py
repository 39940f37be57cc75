"""``bt-search bench``: every tree on every heap, in parallel, with a report.

bt-search bench TREE... (--heaps FILE... | --heap-size N... --count K) [--seed S]
                [--objects SET] [--split SPLIT] [--perception P [--masks M] [--sensor-noise N]]
                [--workers W] [--ray ADDRESS] [--set K=V ...] [--trace-first K]
                [--supervisor script:RULE] [--skip-corrupt] --out DIR
bt-search bench --report DIR [--skip-corrupt]   # rebuild the report from DIR/results.jsonl

Heap files are run with the object set they were drawn from (``--objects`` must name it,
if given). Rerunning the same command resumes (the settings must match the records there). A corrupt
line in DIR/results.jsonl stops the command (exit 2, the line named, the file untouched);
``--skip-corrupt`` goes on without it.

Traced episodes (OUT/traces/*/) get a replay page each, linked from summary.md.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from bt_search.cli.common import (
    add_backend_options,
    backend_options,
    int_arg,
    objects_for_heaps,
    seed_arg,
)
from bt_search.errors import DatasetError, UsageError


def cmd_bench(args: argparse.Namespace) -> int:
    """Run a benchmark (or rebuild a report with ``--report DIR``)."""
    from bt_search.study.bench import run_bench
    from bt_search.study.report import rebuild_report
    from bt_search.study.results import RESULTS, read_results, split_results

    if args.report:
        if args.trees or args.heaps or args.heap_size or args.out:
            raise UsageError("--report DIR takes no trees, heaps or --out")
        md = rebuild_report(Path(args.report), skip_corrupt=args.skip_corrupt)
        link_traces(Path(args.report))
        print(f"wrote {md}")
        return 0
    if not args.trees:
        raise UsageError("no tree files given (bt-search bench TREE... --out DIR)")
    if args.out is None:
        raise UsageError("--out DIR is required")
    if args.heaps and args.heap_size:
        raise UsageError("give either --heaps FILE... or --heap-size N..., not both")
    if not args.heaps and not args.heap_size:
        raise UsageError("no heaps: give --heaps FILE... or --heap-size N... --count K")
    if args.heap_size and args.count is None:
        raise UsageError("--heap-size needs --count K")
    if args.heaps and args.count is not None:
        raise UsageError("--count goes with --heap-size, not --heaps")
    if args.count is not None and args.count < 1:
        raise UsageError(f"--count must be at least 1, got {args.count}")
    if args.supervisor is not None and not args.supervisor.startswith("script:"):
        raise UsageError(
            f"--supervisor {args.supervisor}: a bench takes script:RULE only (no person answers)"
        )
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}")
    sources = list(args.heaps) if args.heaps else [(n, args.count) for n in args.heap_size]
    # heap files without --objects: the set they were drawn from
    options = objects_for_heaps(args, list(args.heaps or []))
    try:
        out = run_bench(
            [Path(t) for t in args.trees],
            sources,
            Path(args.out),
            workers,
            args.set or [],
            args.seed,
            progress=True,
            ray_address=args.ray,
            backend_options=options,
            supervisor=args.supervisor,
            skip_corrupt=args.skip_corrupt,
        )
    except DatasetError as e:
        raise UsageError(str(e)) from None
    print((out / "summary.md").read_text(), end="")
    print(f"wrote {out}/results.jsonl, summary.json, summary.md, *.png")
    records = read_results(out / RESULTS, skip_corrupt=args.skip_corrupt)
    if args.trace_first:
        trace_first(args, out, records, options)
    link_traces(out)
    errors = split_results(records)[1]
    if errors:  # run_bench listed them; the results file keeps every finished record
        print(
            f"bench: {len(errors)} episode(s) raised (run the same command again to retry them)",
            file=sys.stderr,
        )
    return 1 if errors else 0


def _trace_items(args: argparse.Namespace, k: int) -> list[dict]:
    """The first ``k`` episodes of the bench in its work order (tree, source, index)."""
    from bt_search.study.bench import HeapSource
    from bt_search.study.datasets import heap_seed, load_heaps

    sources = []
    for src in args.heaps or []:
        sources.append((str(src), Path(src).name.split(".")[0], len(load_heaps(src).heaps), None))
    for n in args.heap_size or []:
        key = HeapSource.generated(n, args.count, args.seed).key
        sources.append((key, key.replace(":", "-"), args.count, n))
    items = []
    for tree in (str(Path(t)) for t in args.trees):  # as run_bench keys them
        for key, stem, count, size in sources:
            for i in range(count):
                if len(items) == k:
                    return items
                seed = heap_seed(args.seed, i) if size is not None else None
                items.append(
                    {"tree_file": tree, "heap_file": key, "index": i, "stem": stem}
                    | {"size": size, "seed": seed}
                )
    return items


def trace_first(
    args: argparse.Namespace, out: Path, records: list[dict], options: dict | None = None
) -> None:
    """Rerun the first ``--trace-first`` episodes with a trace each, into
    ``OUT/traces/<tree>-<heap file stem>-<index>/``; an episode is a function of its tree
    and heap, so the rerun is the bench's episode (a difference is reported). ``options``:
    the bench's backend options (default: the command line's)."""
    options = backend_options(args) if options is None else options
    from bt_search.cli.run import dataset_heap, run_one
    from bt_search.study.results import item_key

    by_key = {item_key(r): r for r in records if "error" not in r}
    for item in _trace_items(args, args.trace_first):
        name = f"{Path(item['tree_file']).stem}-{item['stem']}-{item['index']}"
        trace = out / "traces" / name
        if item["size"] is None:
            heap = dataset_heap(item["heap_file"], item["index"])
            size, seed = len(heap.models), heap.seed
        else:
            heap, size, seed = None, item["size"], item["seed"]
        ref = {"heap_file": item["heap_file"], "index": item["index"]}
        result, _, _ = run_one(
            item["tree_file"],
            size,
            seed,
            args.set or [],
            trace=trace,
            heap=heap,
            heap_ref=ref,
            backend_options=options,
            supervisor=args.supervisor,
        )
        bench = by_key.get(item_key(item))
        rerun = {k: v for k, v in result.to_json().items() if k != "timing"}
        if bench is None:
            print(f"bench: {name} has no result record to compare its trace with", file=sys.stderr)
        elif any(bench.get(k) != v for k, v in rerun.items()):
            print(f"bench: the traced rerun of {name} differs from its record", file=sys.stderr)
        print(f"trace: {trace}")


TRACED = "## Traced episodes"


def link_traces(out: Path) -> list[Path]:
    """Write a replay page ``OUT/traces/<name>.html`` for every ``OUT/traces/<name>/``
    trace and list them, linked, under "Traced episodes" at the end of ``summary.md``
    (replacing an earlier such list). The report itself (``study``) knows nothing of
    traces: the rooms ``study`` and ``watch`` stay apart, and this command joins them."""
    from bt_search.watch.replay import write_replay
    from bt_search.watch.trace import TRACE_FILE, load_trace

    traces = sorted(p.parent for p in (out / "traces").glob(f"*/{TRACE_FILE}"))
    md = out / "summary.md"
    if not traces or not md.exists():
        return []
    lines = [
        "",
        TRACED,
        "",
        "Replay pages (`bt-search replay`, one self-contained HTML file each) of the episodes"
        " that `--trace-first` traced:",
        "",
    ]
    pages = []
    for trace in traces:
        page = write_replay(trace, trace.with_suffix(".html"))
        pages.append(page)
        r = load_trace(trace).result
        what = "cut short" if r is None else ("SUCCESS" if r["success"] else "FAILURE")
        if r is not None:
            what += f" in {r['n_actions']} action{'s' if r['n_actions'] != 1 else ''}"
        lines.append(f"- [{trace.name}](traces/{page.name}): {what}")
    text = md.read_text()
    head = text.split("\n" + TRACED + "\n")[0].rstrip("\n") + "\n"
    md.write_text(head + "\n".join(lines) + "\n")
    print(f"replay pages: {', '.join(str(p) for p in pages)}")
    return pages


def add_bench_commands(sub: argparse._SubParsersAction) -> None:
    """Add ``bench`` to the ``bt-search`` subcommands."""
    b = sub.add_parser(
        "bench",
        help="run every tree on every heap (parallel, resumable) and write a report",
        description="Run every TREE on every heap; results.jsonl, summary.md/json and figures "
        "go to --out DIR. Rerunning the same command resumes; a resume whose trees, --set, "
        "--supervisor, backend options, object set or checkpoints differ from the records "
        "there is refused. --report DIR rebuilds the report from DIR/results.jsonl.",
    )
    b.add_argument("trees", nargs="*", metavar="TREE")
    b.add_argument("--heaps", nargs="+", metavar="FILE", help="heap dataset files")
    b.add_argument(
        "--heap-size", nargs="+", type=int_arg("heap size"), metavar="N", help="generate heaps"
    )
    b.add_argument("--count", type=int_arg("--count"), metavar="K", help="heaps per --heap-size")
    b.add_argument("--seed", type=seed_arg, default=0, metavar="S", help="seed of generated heaps")
    b.add_argument(
        "--workers",
        type=int_arg("--workers"),
        metavar="W",
        help="processes (default: one per core)",
    )
    b.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="run the episodes as Ray tasks: 'local' starts a Ray instance here with W CPUs,"
        " 'auto' or HOST:PORT joins a running cluster",
    )
    b.add_argument("--set", action="append", metavar="K=V", help="override a param")
    b.add_argument(
        "--supervisor",
        metavar="script:RULE",
        help="who answers human_select in every episode: a scripted clicker,"
        " script:largest_visible_target_first",
    )
    add_backend_options(b)
    b.add_argument("--out", metavar="DIR", help="results and report go here")
    b.add_argument(
        "--trace-first",
        type=int_arg("--trace-first", minimum=0),
        default=0,
        metavar="K",
        help="also trace the first K episodes (work order) into OUT/traces/",
    )
    b.add_argument("--report", metavar="DIR", help="rebuild DIR's report from results.jsonl")
    b.add_argument(
        "--skip-corrupt",
        action="store_true",
        help="go on without the corrupt lines of results.jsonl (they stay in the file, are"
        " named on stderr and in summary.md, and their episodes run again); without it a"
        " corrupt line stops the command",
    )
    b.set_defaults(func=cmd_bench)
