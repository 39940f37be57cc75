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
again skips every key already there. A resume must run what the records there ran: the
same tree file (its sha256, subtrees included), params, supervisor, backend options,
object set (its stamp: name and digest) and checkpoints; any difference is refused
(UsageError, one line naming it), never mixed in. An episode that raises is written as
an error line (``"error": ...``), listed in the report and retried by the next run,
whose record then replaces the error line (one line per episode); it never stops the
run. A worker process that dies under a heap is replaced and the heap tried again on the
new one; a heap under which :data:`WORKER_TRIES` workers died is given up, with error
lines naming it (``"worker failed: WorkerDiedError: ..."``), and the rest of the bench
goes on.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import multiprocessing as mp
import os
import resource
import signal
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import wait as wait_ready
from pathlib import Path
from typing import Any

from bt_search.errors import UsageError
from bt_search.study.report import BACKEND_DEFAULTS, UNSTAMPED_OBJECT_SET
from bt_search.study.results import (
    RESULTS,
    CorruptResultsError,
    ResultsScan,
    drop_results,
    item_key,
    read_results,
    repair_tail,
    result_keys,
    scan_results,
    split_results,
)
from bt_search.study.workers import ONE_THREAD, one_thread_env
from primitives.determinism import environment, pinned_environment

BACKEND = "pybullet"
ABLATION_DEFAULTS = {"masks": "learned", "sensor_noise": True}
"""The image pipeline's ablation stages when none is given (``--masks``, ``--sensor-noise``):
the learned models on noisy images, what every ``--perception image`` record ran."""


def recorded_options(backend_options: dict | None) -> dict:
    """``backend_options`` as a result record keeps them: ``object_set`` left out for the
    convex set (:data:`UNSTAMPED_OBJECT_SET`), whose records name no set, as every record
    from before records named one did, so that those resume and compare the same; an
    ablation stage left out where it is the default (:data:`ABLATION_DEFAULTS`), so that
    ``--masks learned --sensor-noise on`` records what ``--perception image`` alone does."""
    return {
        k: v
        for k, v in (backend_options or {}).items()
        if not (k == "object_set" and v == UNSTAMPED_OBJECT_SET)
        and not (k in ABLATION_DEFAULTS and v == ABLATION_DEFAULTS[k])
    }


def recorded_stamp(backend: Any) -> dict | None:
    """The object-set stamp a record of ``backend``'s episodes carries: its
    ``object_set_stamp()``, None for the convex set (its records name none)."""
    if getattr(backend, "object_set_spec", None) == UNSTAMPED_OBJECT_SET:
        return None
    return backend.object_set_stamp()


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


def resolve_sources(
    heap_sources: Iterable[Any], seed: int, checker: Any = None
) -> list[HeapSource]:
    """Dataset files (str/Path) and ``(size, count)`` pairs as :class:`HeapSource` objects.

    Dataset files are read here (``DatasetError`` propagates) to learn how many heaps
    they hold, and checked against ``checker`` (a backend made as the workers' are: a
    file drawn from another object set, an unknown model or a bad pose is refused before
    any episode; without one, a default backend, made and closed here); generated sizes
    are checked against the backend's bin (UsageError).
    """
    from bt_search.errors import UsageError

    out: list[HeapSource] = []
    sizes: list[int] = []
    own = checker is None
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
                if own:
                    checker.close()
                raise
            out.append(HeapSource(str(src), len(dataset.heaps), path=str(src)))
        else:
            size, count = src
            if count < 1:
                raise UsageError(f"--count must be at least 1, got {count}")
            sizes.append(int(size))
            out.append(HeapSource.generated(int(size), int(count), seed))
    if own and checker is not None:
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
    backend = get_backend(BACKEND, **(backend_options or {}))
    _WORKER.update(
        backend=backend,
        backend_options=recorded_options(backend_options),
        # the set's stamp, on every record of a bench with another set than the convex one
        object_set=recorded_stamp(backend),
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


def tree_models(tree: Any) -> dict[str, str | None]:
    """Digests of the checkpoints a loaded tree's leaves load by their own arguments
    (``Leaf.checkpoints``: the occupancy network, the action selector), by kind: what a
    ground-truth record of it names in ``models`` (empty for the paper's trees)."""
    from primitives.learned.checkpoint import default_path, file_digest

    out: dict[str, str | None] = {}
    for b in tree.root.iterate():
        wanted = getattr(b, "checkpoints", None)
        for kind, path in (wanted() if callable(wanted) else {}).items():
            out[kind] = file_digest(path if path else default_path(kind))
    return dict(sorted(out.items()))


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
                # what a resume must match (run_bench checks it): the tree file's bytes
                # and who answered human_select (None for a tree that never asks)
                record["tree_sha256"] = item.get("tree_sha256")
                record["supervisor"] = spec
                image = (_WORKER["backend_options"] or {}).get("perception") == "image"
                if _WORKER["backend_options"]:
                    record["backend_options"] = _WORKER["backend_options"]
                    if image:
                        record["models"] = _models()
                if not image and item.get("tree_models"):  # what the tree's leaves load
                    record["models"] = item["tree_models"]
                if _WORKER.get("object_set") is not None:
                    record["object_set"] = _WORKER["object_set"]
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
WORKER_TRIES = 3
"""A heap is tried on at most this many worker processes: one that kills its worker
(a segfault, the OOM killer, ``os._exit``) every time is given up after the third death,
as error lines of its own; a heap whose worker died once or twice runs again on a new one."""


class WorkerDiedError(Exception):
    """The worker processes running one heap died :data:`WORKER_TRIES` times."""


def _lost(unit: list[dict], why: str) -> Iterator[dict]:
    """Error records for every item of a unit whose worker died."""
    for item in unit:
        yield {**result_keys(item), "error": why}


def _heap_name(unit: list[dict]) -> str:
    return f"heap #{unit[0]['index']} of {unit[0]['heap_file']}"


def _exit_reason(code: int | None) -> str:
    """How a worker process ended, in words: ``exit code 3``, ``killed by SIGKILL``."""
    if code is None:
        return "no exit code"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def _worker_main(conn: Any, overrides: list[str], backend_options: dict) -> None:
    """A worker process: set up (``_init_worker``), then run the units the parent sends
    on ``conn`` (None: stop), answering each with its records."""
    try:
        _init_worker(overrides, backend_options)
    except Exception as e:  # noqa: BLE001 - the parent records it for the heaps
        conn.send(("init_failed", f"{type(e).__name__}: {e}"))
        return
    except KeyboardInterrupt:
        return
    try:
        conn.send(("ready", None))  # a death from here on is the heap's, not the set-up's
        while (unit := conn.recv()) is not None:
            conn.send(("done", run_unit(unit)))
    except (KeyboardInterrupt, EOFError, BrokenPipeError):
        return  # Ctrl-C reaches the workers too: the parent says how to resume


class _Worker:
    """One worker process, its end of the pipe, and the unit it is running (or None)."""

    def __init__(self, ctx: Any, overrides: list[str], backend_options: dict) -> None:
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_worker_main, args=(child, overrides, backend_options), name="bench worker"
        )
        self.proc.start()
        child.close()
        self.unit: int | None = None
        self.ready = False  # set up (backend, planner): it said so

    def give(self, index: int, unit: list[dict]) -> None:
        self.unit = index
        with contextlib.suppress(OSError):  # it died before it got the work: seen on wait
            self.conn.send(unit)

    def answer(self) -> tuple[str, Any] | None:
        """Its message once it has one, None while it is still working; ("died", reason)
        when the process is gone without an answer."""
        if self.conn.poll():
            try:
                return self.conn.recv()
            except (EOFError, OSError):
                pass
        elif self.proc.is_alive():
            return None
        self.proc.join()
        return ("died", _exit_reason(self.proc.exitcode))

    def stop(self) -> None:
        if self.proc.is_alive() and self.unit is None:
            with contextlib.suppress(OSError):
                self.conn.send(None)
            self.proc.join(timeout=10)
        if self.proc.is_alive():  # interrupted mid-heap: that heap is lost, as documented
            self.proc.terminate()
            self.proc.join(timeout=10)
        self.conn.close()


def _pool_results(
    units: list[list[dict]],
    workers: int,
    overrides: list[str],
    backend_options: dict,
    notify: Callable[[str], None] = lambda text: None,
    tries: int = WORKER_TRIES,
) -> Iterator[dict]:
    """Run the units on ``workers`` processes of our own, a unit at a time each, so that a
    worker that dies is known with the unit it was running: it is replaced, and its unit
    runs again on the new worker (the others' work goes on), up to ``tries`` deaths. A
    worker that dies or fails before it is set up is not its unit's fault: the unit waits
    for the next worker, and after ``tries`` such failures in a row the units left are
    error lines (``worker failed: could not start a worker: ...``)."""
    ctx = mp.get_context("spawn")  # children read os.environ at start (forkserver may not)
    todo = deque(range(len(units)))
    deaths: dict[int, list[str]] = {}
    pool: list[_Worker] = []
    start_failures = 0  # in a row
    with one_thread_env():  # the env each worker (replacements too) starts with
        try:
            while True:
                busy = [w for w in pool if w.unit is not None]
                while todo and len(busy) < workers:
                    w = next((w for w in pool if w.unit is None), None)
                    if w is None:
                        w = _Worker(ctx, overrides, backend_options)
                        pool.append(w)
                    i = todo.popleft()
                    w.give(i, units[i])
                    busy.append(w)
                if not busy:
                    return
                wait_ready([w.conn for w in busy] + [w.proc.sentinel for w in busy])
                for w in busy:
                    msg = w.answer()
                    if msg is None:
                        continue
                    kind, what = msg
                    if kind == "ready":
                        w.ready, start_failures = True, 0
                        continue
                    u, w.unit = w.unit, None
                    assert u is not None
                    unit = units[u]
                    if kind == "done":
                        for rec in what:
                            if u in deaths:
                                rec["worker_deaths"] = len(deaths[u])
                            yield rec
                        continue
                    pool.remove(w)
                    w.stop()
                    if kind == "init_failed" or not w.ready:
                        start_failures += 1
                        why = f"could not start a worker process ({what})"
                        notify(f"bench: {why}")
                        if start_failures < tries:
                            todo.appendleft(u)  # not the heap's fault: the next worker runs it
                            continue
                        for v in [u, *todo]:  # every new worker fails the same way
                            yield from _lost(units[v], f"worker failed: {why}")
                        todo.clear()
                        continue
                    deaths.setdefault(u, []).append(what)
                    n = len(deaths[u])
                    if n < tries:
                        notify(
                            f"bench: the worker running {_heap_name(unit)} died ({what});"
                            f" trying it on a new worker ({n + 1} of {tries})"
                        )
                        todo.appendleft(u)
                        continue
                    e = WorkerDiedError(
                        f"{_heap_name(unit)} killed its worker process {n} times"
                        f" ({', '.join(deaths[u])}); its episodes are given up"
                    )
                    notify(f"bench: {e}")
                    yield from _lost(unit, f"worker failed: {type(e).__name__}: {e}")
        finally:
            for w in pool:
                w.stop()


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


# -- what a resume must match ---------------------------------------------------------------
def tree_digest(tree: Any) -> str:
    """sha256 (first 16 hex digits) of a loaded tree's file and of every subtree file it
    includes: the ``tree_sha256`` of its records. An edit of any of them (a comment too)
    makes a resume of those records refuse to run."""
    main = Path(tree.path).resolve()
    files = {main}
    for b in tree.root.iterate():
        loc = getattr(b, "bt_source", None)
        name = getattr(loc, "file", None)
        if name and Path(name).is_file():
            files.add(Path(name).resolve())
    h = hashlib.sha256()
    for f in [main, *sorted(files - {main})]:
        h.update(f.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:16]


def _show(value: Any) -> str:
    return value if isinstance(value, str) and value else json.dumps(value)


def _options_text(options: dict) -> str:
    """Backend options as the flags that give them: ``--perception image --split test``,
    ``--sensor-noise off`` (the object set aside: :func:`check_resume_objects` compares it)."""
    options = {k: v for k, v in options.items() if k != "object_set"}
    if not options:
        return "the default backend options (ground-truth perception, all models)"

    def flag(k: str, v: Any) -> str:
        shown = ("on" if v else "off") if isinstance(v, bool) else _show(v)
        return f"--{k.replace('_', '-')} {shown}"

    # --perception first, its stages after it, as a command line reads
    order = sorted(options, key=lambda k: (k != "perception", k))
    return " ".join(flag(k, options[k]) for k in order)


def _effective(options: dict) -> dict:
    """The options in effect: ``--split all`` is the same bench as no --split, and
    ``--masks learned`` or ``--sensor-noise on`` as neither. The object set is left out:
    two ways of naming one set (a folder by a relative and an absolute path) are one set,
    which its stamp says (:func:`check_resume_objects`)."""
    given = {k: v for k, v in options.items() if k != "object_set"}
    return {**BACKEND_DEFAULTS, **ABLATION_DEFAULTS, **given}


def _set_text(stamp: dict) -> str:
    digest = stamp.get("digest")
    return f"object set {stamp['name']!r}" + (f" (digest {digest})" if digest else "")


def check_resume_objects(scan: ResultsScan, stamp: dict | None) -> None:
    """Refuse (UsageError, one line naming the record's line and both sets) a resume
    whose object set is not the one the finished records ran with: ``stamp`` is this
    command's (``object_set_stamp()``; None: the convex set, which records do not stamp),
    a record's is its ``object_set`` (none: the convex set). Two sets with digests are
    the same when their digests are; a user's folder whose meshes changed is another set."""
    now = stamp if stamp is not None else {"name": UNSTAMPED_OBJECT_SET}
    for rec, line in zip(scan.records, scan.lines, strict=True):
        if "error" in rec:
            continue
        there = rec.get("object_set") or {"name": UNSTAMPED_OBJECT_SET}
        if there.get("digest") and now.get("digest"):
            same = there["digest"] == now["digest"]
        else:
            same = there.get("name") == now["name"]
        if not same:
            raise UsageError(
                f"{scan.where(line)}: {rec['tree_file']} ran there with {_set_text(there)};"
                f" this command gives {_set_text(now)}: pass the same --objects (with the same"
                " meshes), or use another --out"
            )


def _differences(there: dict, now: dict) -> tuple[str, str]:
    """``k=v`` lists of the entries that differ, as the records have them and as now."""
    keys = [k for k in sorted(set(there) | set(now)) if there.get(k, ...) != now.get(k, ...)]

    def side(d: dict) -> str:
        return ", ".join(f"{k}={_show(d[k])}" if k in d else f"no {k}" for k in keys)

    return side(there), side(now)


def _not_recorded(where: str, tree_file: str, what: str) -> UsageError:
    return UsageError(
        f"{where}: {tree_file}: this record does not say which {what} it ran with (an older"
        " bt_search wrote it), so a resume cannot be checked against it: use another --out"
    )


def check_resume(
    scan: ResultsScan,
    expected: dict[str, dict],
    backend_options: dict,
    models: dict | None,
) -> None:
    """Refuse (UsageError, one line naming the record's line and the difference) a
    resume whose settings differ from the finished records already in the file.

    ``expected``: per tree file of this command, its ``tree_sha256``, ``params`` (as
    JSON), ``supervisor``, ``asks`` (whether it has human_select) and ``models`` (the
    digests of the checkpoints its leaves load: :func:`tree_models`, compared where
    ``models`` is None); those are compared with that tree's records.
    ``backend_options`` and ``models`` (checkpoint digests, None unless perception is
    image) hold for the whole directory: every record there
    must have them. Error lines are not compared (a resume replaces them).
    """
    for rec, line in zip(scan.records, scan.lines, strict=True):
        if "error" in rec:
            continue
        where, tree_file = scan.where(line), rec["tree_file"]
        exp = expected.get(tree_file)
        if exp is not None:
            if "tree_sha256" not in rec:
                raise _not_recorded(where, tree_file, "version of the tree file")
            if rec["tree_sha256"] != exp["tree_sha256"]:
                raise UsageError(
                    f"{where}: {tree_file} has changed since its records there were made (tree"
                    f" sha256 {rec['tree_sha256']} there, {exp['tree_sha256']} now): restore"
                    " it, or use another --out"
                )
            if "params" not in rec:
                raise _not_recorded(where, tree_file, "params")
            if rec["params"] != exp["params"]:
                there, now = _differences(rec["params"], exp["params"])
                raise UsageError(
                    f"{where}: {tree_file} ran there with {there}; this command gives {now}:"
                    " give the same --set, or use another --out"
                )
            used = exp.get("models") if models is None else None
            if used:  # a ground-truth run of a tree with learned leaves
                _check_models(rec, used, where, tree_file)
            if "supervisor" not in rec and exp["asks"]:
                raise _not_recorded(where, tree_file, "supervisor")
            if rec.get("supervisor") != exp["supervisor"]:
                there = rec.get("supervisor") or "no supervisor"
                now = exp["supervisor"] or "no supervisor"
                raise UsageError(
                    f"{where}: {tree_file} ran there with --supervisor {there}; this command"
                    f" gives {now}: give the same --supervisor, or use another --out"
                )
        options = rec.get("backend_options", {})
        if _effective(options) != _effective(backend_options):
            raise UsageError(
                f"{where}: {tree_file} ran there with {_options_text(options)}; this command"
                f" gives {_options_text(backend_options)}: use another --out"
            )
        if models is not None:
            _check_models(rec, models, where, tree_file)


def _check_models(rec: dict, models: dict, where: str, tree_file: str) -> None:
    """Refuse a resume whose checkpoints' digests ``models`` are not the record's."""
    if "models" not in rec:
        raise _not_recorded(where, tree_file, "checkpoints")
    if rec["models"] != models:
        there, now = _differences(rec["models"] or {}, models)
        raise UsageError(
            f"{where}: {tree_file} ran there with other checkpoints ({there}; now"
            f" {now}): use another --out, or BT_SEARCH_MODELS=DIR with the ones there"
        )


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
    skip_corrupt: bool = False,
) -> Path:
    """Run every tree on every heap into ``out_dir`` (results, report); returns ``out_dir``.

    ``heap_sources``: dataset files and/or ``(size, count)`` pairs (generated with
    ``heap_seed(seed, i)``). ``workers`` defaults to ``os.cpu_count()``. Already finished
    keys in ``out_dir/results.jsonl`` are skipped; keys with an error line are run again
    and their error lines replaced. Every tree is loaded here first, so a broken tree is a
    TreeError before any work starts. Episodes that raise are error lines, not exceptions:
    the caller reads them from the results (``bt-search bench`` then exits with status 1).
    ``backend_options``: keyword arguments of every worker's backend (``perception``,
    ``split``, ``object_set``: a set's name or a user's folder; none: the backend's
    default set), written into each record (:func:`recorded_options`: the convex set
    left out; with the set's stamp, ``object_set``, for any other set); a bad object
    set is a UsageError before any worker starts. ``supervisor`` (``script:RULE``): a fresh
    scripted clicker answers ``human_select`` in each episode of a tree that has it (and
    such a tree needs one). A resume whose trees, params, supervisor, backend options,
    object set or checkpoints differ from the records there is a UsageError
    (:func:`check_resume`, :func:`check_resume_objects`),
    before anything runs or the file changes. A corrupt line in the results file is a
    :class:`~bt_search.study.results.CorruptResultsError` error, the file untouched, unless
    ``skip_corrupt``: then it is left out (and left in the file) and its episode runs again.
    """
    from tqdm import tqdm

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
    expected: dict[str, dict] = {}
    for tree in trees:
        loaded = load_tree(tree, parsed)
        asks = any(getattr(b, "leaf_name", None) == "human_select" for b in loaded.root.iterate())
        if asks and supervisor is None:
            raise UsageError(f"{tree} has human_select: give --supervisor script:RULE")
        expected[str(tree)] = {
            "models": tree_models(loaded),  # compared where the perception is ground truth
            "tree_sha256": tree_digest(loaded),
            "params": json.loads(json.dumps(loaded.params)),  # as a record reads back
            "supervisor": supervisor if asks else None,  # a tree that never asks has none
            "asks": asks,
        }
    backend_options = dict(backend_options or {})
    parent = _parent_backend(backend_options)
    try:
        sources = resolve_sources(heap_sources, seed, checker=parent)
        stamp = recorded_stamp(parent)
    finally:
        parent.close()
    models = None
    if backend_options.get("perception") == "image":
        from primitives.learned.checkpoint import digests

        models = digests()

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results_path = out_dir / RESULTS
    scan = scan_results(results_path)
    if scan.corrupt and not skip_corrupt:
        raise CorruptResultsError(scan.corrupt_message())
    check_resume(scan, expected, backend_options, models)
    check_resume_objects(scan, stamp)
    for line, why in scan.corrupt:
        _note(f"bench: skipping {scan.where(line)}: a corrupt line, {why} (it stays in the file)")
    if scan.cut_tail is not None:
        if not scan.cut_tail_whole:
            _note(
                f"bench: {scan.where(scan.cut_tail)}: dropped the last line, cut off mid-write"
                " (a run stopped while writing it); its episode runs again"
            )
        repair_tail(scan)
    finished = scan.records
    done = {item_key(r) for r in finished if "error" not in r}
    items = work_items([str(t) for t in trees], sources)
    for it in items:
        # picklable: who answers human_select, and the tree file's digest and its leaves'
        # checkpoints' digests for the record
        it["supervisor"] = expected[it["tree_file"]]["supervisor"]
        it["tree_sha256"] = expected[it["tree_file"]]["tree_sha256"]
        it["tree_models"] = expected[it["tree_file"]]["models"]
    todo = [it for it in items if item_key(it) not in done]
    # episodes that raised last time run again; their error lines make way for the records
    retried = {item_key(r) for r in finished if "error" in r} & {item_key(it) for it in todo}
    if retried:
        drop_results(results_path, retried)

    t0 = time.perf_counter()
    new_errors = 0
    if todo:
        units = work_units(todo)
        bar = tqdm(
            total=len(items),
            initial=len(items) - len(todo),
            unit="ep",
            file=sys.stderr,
            disable=not progress,
            dynamic_ncols=True,
        )
        stream = (
            _ray_results(units, ray_address, workers, overrides, backend_options)
            if ray_address
            else _pool_results(units, workers, overrides, backend_options, notify=_bar_note(bar))
        )
        # closing: Ctrl-C while a record is being written stops the workers here and now
        with contextlib.closing(stream), open(results_path, "a") as fh, bar:
            for rec in stream:
                fh.write(json.dumps(rec) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
                if "error" in rec:
                    new_errors += 1
                    bar.set_postfix(errors=new_errors)
                bar.update(1)
    wall_s = time.perf_counter() - t0

    results, errors = split_results(read_results(results_path, skip_corrupt=skip_corrupt))
    skipped = [line for line, _ in scan.corrupt]
    write_report(
        out_dir, results + errors, wall_s, workers, run_episodes=len(todo), skipped_lines=skipped
    )
    if errors and progress:
        print(f"{len(errors)} episode(s) raised; see {out_dir}/summary.md:", file=sys.stderr)
        for e in errors[:10]:
            print(
                f"  {e['tree_file']} {e['heap_file']} #{e['index']}: {e['error']}", file=sys.stderr
            )
    return out_dir


def _parent_backend(backend_options: dict) -> Any:
    """A backend made as every worker's will be, in this process, before any starts: a bad
    object set is a UsageError here (one line naming its file), not a failure of each
    worker; what loading the set repaired is said once, here."""
    from backends import get_backend

    try:
        backend = get_backend(BACKEND, **backend_options)
    except ValueError as e:
        raise UsageError(str(e)) from None
    for note in getattr(backend, "notes", ()):
        _note(f"bt-search: note: {note}")
    return backend


def _bar_note(bar: Any) -> Callable[[str], None]:
    """A line on stderr that leaves the progress bar whole."""
    return lambda text: bar.write(text, file=sys.stderr)


def _note(text: str) -> None:
    """Something the user should know that is not an error (stderr, one line)."""
    print(text, file=sys.stderr)
