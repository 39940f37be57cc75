"""The benchmark: every tree on every heap, in parallel, resumable, with a report at the end.

Work items are ``(tree file, heap source, index)``. A heap source is a dataset file
(``bt_search.study.datasets.load_heaps``) or a generated set ``(size, count)`` whose heap ``i``
comes from ``backend.generate_heap(size, heap_seed(seed, i))``. Work is handed out a heap
at a time (a *unit*: every tree still to run on one heap), so a generated heap is made
once, not once per tree. Each worker process owns one backend and one grasp planner and
loads each tree once; an episode runs with the heap's own seed, so a result depends only
on (tree, overrides, heap), never on which worker ran it or in what order.

The parent appends one JSON line per finished episode to ``OUT/results.jsonl`` (flushed
and fsynced), so a killed run loses only the heaps in flight; running the same command
again skips every key already there. An episode that raises is written as an error line
(``"error": ...``), listed in the report and retried by the next run, whose record then
replaces the error line (one line per episode); it never stops the run. A worker that
dies mid-episode leaves error lines (``"worker failed: ..."``) for the heaps it had.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import resource
import sys
import time
import traceback
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bt_search.study.results import (
    RESULTS,
    drop_results,
    item_key,
    read_results,
    result_keys,
    split_results,
)
from bt_search.study.workers import ONE_THREAD, one_thread_env
from primitives.determinism import environment, pinned_environment

BACKEND = "pybullet"


@dataclass(frozen=True)
class HeapSource:
    """Where a bench's heaps come from: a dataset file, or ``count`` generated heaps of ``size``."""

    key: str  # the "heap_file" value of every result from this source
    count: int
    path: str | None = None
    size: int | None = None
    seed: int = 0

    @staticmethod
    def generated(size: int, count: int, seed: int) -> HeapSource:
        return HeapSource(f"generated:{size}:{count}:{seed}", count, size=size, seed=seed)


def _heap_seed(dataset_seed: int, index: int) -> int:
    from bt_search.study.datasets import heap_seed

    return heap_seed(dataset_seed, index)


def resolve_sources(heap_sources: Iterable[Any], seed: int) -> list[HeapSource]:
    """Dataset files (str/Path) and ``(size, count)`` pairs as :class:`HeapSource` objects.

    Dataset files are read here (``DatasetError`` propagates) to learn how many heaps
    they hold; generated sizes are checked against the backend's bin (UsageError).
    """
    from bt_search.errors import UsageError

    out: list[HeapSource] = []
    sizes: list[int] = []
    checker = None
    for src in heap_sources:
        if isinstance(src, HeapSource):
            out.append(src)
        elif isinstance(src, str | Path):
            from bt_search.study.datasets import check_heaps, load_heaps

            dataset = load_heaps(src)
            if checker is None:
                from backends import get_backend

                checker = get_backend(BACKEND)
            try:
                check_heaps(dataset, checker)  # a bad model or pose: before any episode
            except Exception:
                checker.close()
                raise
            out.append(HeapSource(str(src), len(dataset.heaps), path=str(src)))
        else:
            size, count = src
            if count < 1:
                raise UsageError(f"--count must be at least 1, got {count}")
            sizes.append(int(size))
            out.append(HeapSource.generated(int(size), int(count), seed))
    if checker is not None:
        checker.close()
    if sizes:
        from backends.pybullet.backend import DEFAULT_BIN
        from backends.pybullet.heaps import max_heap_size

        limit = max_heap_size(DEFAULT_BIN.inner_size)
        for n in sizes:
            if n < 1:
                raise UsageError(f"heap size must be at least 1, got {n}")
            if n > limit:
                raise UsageError(f"heap size {n} is larger than the bin holds (max {limit})")
    if not out:
        raise UsageError("no heaps: give --heaps FILE... or --heap-size N... --count K")
    return out


def work_items(trees: Sequence[str], sources: Sequence[HeapSource]) -> list[dict]:
    """Every (tree, heap) pair as a picklable work item, in a fixed order."""
    items = []
    for tree in trees:
        for src in sources:
            for i in range(src.count):
                items.append(
                    {
                        "tree_file": tree,
                        "heap_file": src.key,
                        "index": i,
                        "path": src.path,
                        "size": src.size,
                        "seed": src.seed,
                    }
                )
    return items


def work_units(items: Sequence[dict]) -> list[list[dict]]:
    """``items`` grouped by heap (source, index), in order of each heap's first item."""
    units: dict[tuple[str, int], list[dict]] = {}
    for it in items:
        units.setdefault((it["heap_file"], int(it["index"])), []).append(it)
    return list(units.values())


# -- worker side ----------------------------------------------------------------------------
_WORKER: dict[str, Any] = {}


def _init_worker(overrides: list[str], backend_options: dict | None = None) -> None:
    """Per process: one backend (made with ``backend_options``), one grasp planner, trees
    and datasets loaded on first use."""
    import logging
    import warnings

    from backends import get_backend
    from bt_search.run.planning import GraspPlanner
    from primitives.cache import cache_dir

    warnings.simplefilter("ignore")
    logging.disable(logging.WARNING)
    ident = mp.current_process()._identity
    _WORKER.update(
        backend=get_backend(BACKEND, **(backend_options or {})),
        backend_options=dict(backend_options or {}),
        planner=GraspPlanner(cache_dir=cache_dir()),
        overrides=list(overrides),
        trees={},
        datasets={},
        worker=ident[0] if ident else os.getpid(),
    )


def _models() -> dict:
    """The checkpoints this worker's image-only episodes use (digests, read once)."""
    if "models" not in _WORKER:
        from primitives.learned.checkpoint import digests

        _WORKER["models"] = digests()
    return _WORKER["models"]


def _heap_for(item: dict):
    if item["path"] is not None:
        datasets = _WORKER["datasets"]
        if item["path"] not in datasets:
            from bt_search.study.datasets import load_heaps

            datasets[item["path"]] = load_heaps(item["path"]).heaps
        return datasets[item["path"]][item["index"]]
    return _WORKER["backend"].generate_heap(item["size"], _heap_seed(item["seed"], item["index"]))


def run_unit(items: list[dict]) -> list[dict]:
    """Run every item of one unit (one heap) in this worker; errors become error records.

    The heap is loaded or generated once; the first record of a generated heap carries
    the generation time as ``heap_s``.
    """
    from bt_search.language.loader import load_tree
    from bt_search.language.params import parse_overrides
    from bt_search.run.episode import run_episode
    from bt_search.run.supervisor import scripted_supervisor

    t0 = time.perf_counter()
    heap, heap_error = None, None
    try:
        heap = _heap_for(items[0])
    except Exception as e:  # noqa: BLE001 - recorded for every item of the unit
        heap_error = (f"{type(e).__name__}: {e}", traceback.format_exc(limit=8))
    heap_s = time.perf_counter() - t0
    records = []
    for n, item in enumerate(items):
        t1 = time.perf_counter()
        keys = result_keys(item)
        try:
            if heap_error is not None:
                record = {**keys, "error": heap_error[0], "traceback": heap_error[1]}
            else:
                trees = _WORKER["trees"]
                if item["tree_file"] not in trees:
                    trees[item["tree_file"]] = load_tree(
                        item["tree_file"], parse_overrides(_WORKER["overrides"])
                    )
                spec = item.get("supervisor")
                result = run_episode(
                    trees[item["tree_file"]],
                    _WORKER["backend"],
                    heap,
                    heap.seed,
                    planner=_WORKER["planner"],
                    services={"supervisor": scripted_supervisor(spec)} if spec else None,
                    max_ticks=10**7 if spec else None,  # as run_one: the leaf bounds its waits
                )
                record = {**result.to_json(), **keys}
                if _WORKER["backend_options"]:
                    record["backend_options"] = _WORKER["backend_options"]
                    if _WORKER["backend_options"].get("perception") == "image":
                        record["models"] = _models()
        except Exception as e:  # noqa: BLE001 - recorded, reported at the end
            record = {
                **keys,
                "error": f"{type(e).__name__}: {e}",
                "traceback": traceback.format_exc(limit=8),
            }
        record["environment"] = environment()
        record["worker"] = _WORKER.get("worker")
        record["pid"] = os.getpid()
        record["wall_s"] = round(time.perf_counter() - t1, 4)
        if n == 0 and item["path"] is None:
            record["heap_s"] = round(heap_s, 4)
        # peak resident memory of this worker so far (Linux reports KiB); the report shows
        # it at each worker's first and last episode
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        record["worker_rss_mb"] = round(rss, 1)
        records.append(record)
    return records


def _ray_task(
    unit: list[dict], overrides: list[str], run: str, backend_options: dict | None = None
) -> list[dict]:
    """One unit in a Ray worker process. Ray reuses its worker processes, also for the
    next bench of the same driver (other overrides, rewritten files): the trees and
    datasets a process has loaded serve only the bench ``run`` they were loaded for."""
    if not _WORKER or _WORKER["backend_options"] != dict(backend_options or {}):
        if _WORKER:
            _WORKER["backend"].close()
        _init_worker([], backend_options)
    if _WORKER.get("run") != run:
        _WORKER.update(run=run, overrides=list(overrides), trees={}, datasets={})
    return run_unit(unit)


# -- parent side ----------------------------------------------------------------------------
# one process per core: keep numeric libraries in each worker to one thread
def _lost(unit: list[dict], why: str) -> Iterator[dict]:
    """Error records for every item of a unit whose worker died."""
    for item in unit:
        yield {**result_keys(item), "error": why}


def _pool_results(
    units: list[list[dict]], workers: int, overrides: list[str], backend_options: dict
) -> Iterator[dict]:
    ctx = mp.get_context("spawn")  # children read os.environ at start (forkserver may not)
    with (
        one_thread_env(),
        ProcessPoolExecutor(
            max_workers=min(workers, len(units)),
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(overrides, backend_options),
        ) as pool,
    ):
        pending = {pool.submit(run_unit, unit): unit for unit in units}
        try:
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    unit = pending.pop(fut)
                    try:
                        yield from fut.result()
                    except Exception as e:  # a worker died (segfault, OOM): record, go on
                        yield from _lost(unit, f"worker failed: {type(e).__name__}: {e}")
        finally:
            for fut in pending:
                fut.cancel()


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """A ``HOST:PORT`` Ray address must accept a connection (ray.init would retry for
    minutes); ``auto`` and ``ray://`` addresses are left to Ray."""
    import socket

    from bt_search.errors import UsageError

    host, sep, port = address.rpartition(":")
    if address == "auto" or "://" in address or not sep or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise UsageError(
            f"--ray {address}: no Ray cluster answers there ({e.strerror or e}); start one with"
            " 'ray start --head' or use --ray local"
        ) from None


def _ray_results(
    units: list[list[dict]],
    address: str,
    workers: int,
    overrides: list[str],
    backend_options: dict,
) -> Iterator[dict]:
    """Run the units as Ray tasks, one CPU each. ``address`` ``local`` starts a private
    Ray instance on this machine with ``workers`` CPUs (shut down at the end); ``auto``
    or ``HOST:PORT`` joins a running cluster (``ray start --head``), whose nodes must
    have this repository and its environment at the same path (tree and heap files are
    read by path on the node that runs the task)."""
    from bt_search.errors import UsageError

    try:
        import ray
    except ImportError:
        raise UsageError("--ray needs the 'ray' package: pip install ray") from None
    # Ray's workers load numpy before our code can pin it: they get the pin at start
    env = {"env_vars": {**ONE_THREAD, **pinned_environment()}}
    started = not ray.is_initialized()
    try:
        if address == "local":
            ray.init(
                num_cpus=workers,
                include_dashboard=False,
                log_to_driver=False,
                runtime_env=env,
                ignore_reinit_error=True,
            )
        else:
            ray.init(address=address, runtime_env=env, ignore_reinit_error=True)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise UsageError(f"--ray {address}: cannot connect to a Ray cluster ({e})") from None
    try:
        task = ray.remote(num_cpus=1)(_ray_task)
        run = f"{os.getpid()}:{time.time_ns()}"
        pending = {task.remote(unit, overrides, run, backend_options): unit for unit in units}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            unit = pending.pop(done[0])
            try:
                yield from ray.get(done[0])
            except ray.exceptions.RayError as e:  # the task's worker died: record, go on
                yield from _lost(unit, f"ray task failed: {type(e).__name__}: {e}")
    finally:
        if started:
            ray.shutdown()


def run_bench(
    trees: list[Path],
    heap_sources: Sequence[Any],
    out_dir: Path,
    workers: int | None = None,
    overrides: list[str] | None = None,
    seed: int = 0,
    progress: bool = True,
    ray_address: str | None = None,
    backend_options: dict | None = None,
    supervisor: str | None = None,
) -> Path:
    """Run every tree on every heap into ``out_dir`` (results, report); returns ``out_dir``.

    ``heap_sources``: dataset files and/or ``(size, count)`` pairs (generated with
    ``heap_seed(seed, i)``). ``workers`` defaults to ``os.cpu_count()``. Already finished
    keys in ``out_dir/results.jsonl`` are skipped; keys with an error line are run again
    and their error lines replaced. Every tree is loaded here first, so a broken tree is a
    TreeError before any work starts. Episodes that raise are error lines, not exceptions:
    the caller reads them from the results (``bt-search bench`` then exits with status 1).
    ``backend_options``: keyword arguments of every worker's backend (``perception``,
    ``split``); they are written into each record, and a results file made with other
    options is refused. ``supervisor`` (``script:RULE``): a fresh scripted clicker answers
    ``human_select`` in each episode; a tree with ``human_select`` needs one.
    """
    from tqdm import tqdm

    from bt_search.errors import UsageError
    from bt_search.language.loader import load_tree
    from bt_search.language.params import parse_overrides
    from bt_search.study.report import write_report

    overrides = list(overrides or [])
    workers = (os.cpu_count() or 1) if workers is None else workers
    if not trees:
        raise UsageError("no tree files given")
    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}")
    if ray_address:
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise UsageError("--ray needs the 'ray' package: pip install ray")
        _check_reachable(ray_address)
    parsed = parse_overrides(overrides)
    if supervisor is not None:
        from bt_search.run.supervisor import scripted_supervisor

        try:
            scripted_supervisor(supervisor)
        except ValueError as e:
            raise UsageError(f"--supervisor: {e}") from None
    for tree in trees:
        root = load_tree(tree, parsed).root
        asks = any(getattr(b, "leaf_name", None) == "human_select" for b in root.iterate())
        if asks and supervisor is None:
            raise UsageError(f"{tree} has human_select: give --supervisor script:RULE")
    sources = resolve_sources(heap_sources, seed)

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results_path = out_dir / RESULTS
    finished = read_results(results_path, repair=True)
    backend_options = dict(backend_options or {})
    for r in finished:
        if "error" not in r and r.get("backend_options", {}) != backend_options:
            raise UsageError(
                f"{results_path} holds results made with backend options "
                f"{r.get('backend_options', {})}, not {backend_options}: use another --out"
            )
    done = {item_key(r) for r in finished if "error" not in r}
    items = work_items([str(t) for t in trees], sources)
    for it in items:
        it["supervisor"] = supervisor  # who answers human_select (a spec: picklable)
    todo = [it for it in items if item_key(it) not in done]
    # episodes that raised last time run again; their error lines make way for the records
    retried = {item_key(r) for r in finished if "error" in r} & {item_key(it) for it in todo}
    if retried:
        drop_results(results_path, retried)

    t0 = time.perf_counter()
    new_errors = 0
    if todo:
        units = work_units(todo)
        stream = (
            _ray_results(units, ray_address, workers, overrides, backend_options)
            if ray_address
            else _pool_results(units, workers, overrides, backend_options)
        )
        bar = tqdm(
            total=len(items),
            initial=len(items) - len(todo),
            unit="ep",
            file=sys.stderr,
            disable=not progress,
            dynamic_ncols=True,
        )
        with open(results_path, "a") as fh, bar:
            for rec in stream:
                fh.write(json.dumps(rec) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
                if "error" in rec:
                    new_errors += 1
                    bar.set_postfix(errors=new_errors)
                bar.update(1)
    wall_s = time.perf_counter() - t0

    results, errors = split_results(read_results(results_path))
    write_report(out_dir, results + errors, wall_s, workers, run_episodes=len(todo))
    if errors and progress:
        print(f"{len(errors)} episode(s) raised; see {out_dir}/summary.md:", file=sys.stderr)
        for e in errors[:10]:
            print(
                f"  {e['tree_file']} {e['heap_file']} #{e['index']}: {e['error']}", file=sys.stderr
            )
    return out_dir
