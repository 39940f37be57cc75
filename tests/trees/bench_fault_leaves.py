"""Leaves that hurt the process they run in, on one heap (by its seed), for the tests of
the bench's faults (tests/test_bench_faults.py, via tests/trees/bench_faults.yaml): a
worker process that dies on a heap every time or once, and a heap that holds its worker
until the test interrupts the bench."""

from __future__ import annotations

import os
import time

import py_trees

from bt_search import Arg, Leaf


class BenchExitOnHeap(Leaf, leaf_name="bench_exit_on_heap"):
    """Ends its process at once (``os._exit(3)``, as a segfault or the OOM killer would)
    on the heap whose seed is ``seed``: every time, or with ``flag`` only while that file
    exists (it removes the file first, so the next worker to run the heap lives)."""

    ARGS = (
        Arg("seed", int, -1, "the heap seed on which to die"),
        Arg("flag", str, "", "die only while this file exists, removing it"),
    )

    def update(self) -> py_trees.common.Status:
        if self.backend.heap.seed == self.args["seed"]:
            flag = self.args["flag"]
            if not flag:
                os._exit(3)
            if os.path.exists(flag):
                os.remove(flag)
                os._exit(3)
        return py_trees.common.Status.SUCCESS


class BenchBlockOnHeap(Leaf, leaf_name="bench_block_on_heap"):
    """Holds the episode (it sleeps in its update) while the file ``flag`` exists, on the
    heap whose seed is ``seed``: a bench that is still running when the test stops it."""

    ARGS = (
        Arg("seed", int, -1, "the heap seed on which to wait"),
        Arg("flag", str, "", "wait while this file exists"),
    )

    def update(self) -> py_trees.common.Status:
        flag = self.args["flag"]
        while self.backend.heap.seed == self.args["seed"] and flag and os.path.exists(flag):
            time.sleep(0.05)
        return py_trees.common.Status.SUCCESS
