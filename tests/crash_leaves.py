"""A leaf that kills its process, for the test of a bench worker dying mid-episode
(tests/trees/die_mid_episode.yaml imports this module)."""

from __future__ import annotations

import os

import py_trees

from bt_search import Arg, Leaf


class ExitProcess(Leaf, leaf_name="exit_process"):
    """Ends the process at once (as a segfault or the OOM killer would), never returns."""

    def update(self) -> py_trees.common.Status:
        os._exit(3)


class RaiseOnHeap(Leaf, leaf_name="raise_on_heap"):
    """Raises RuntimeError while the file ``flag`` exists and the heap's seed is ``seed``;
    else SUCCESS: an episode that raises, until the test removes the flag."""

    ARGS = (
        Arg("seed", int, 0, "the heap seed on which to raise"),
        Arg("flag", str, "", "raise only while this file exists"),
    )

    def update(self) -> py_trees.common.Status:
        seed = self.backend.heap.seed
        if self.args["flag"] and os.path.exists(self.args["flag"]) and seed == self.args["seed"]:
            raise RuntimeError(f"raise_on_heap: heap seed {seed} while {self.args['flag']} exists")
        return py_trees.common.Status.SUCCESS
