"""A leaf that kills its process, for the test of a bench worker dying mid-episode
(tests/trees/die_mid_episode.yaml imports this module)."""

from __future__ import annotations

import os

import py_trees

from bt_search import Leaf


class ExitProcess(Leaf, leaf_name="exit_process"):
    """Ends the process at once (as a segfault or the OOM killer would), never returns."""

    def update(self) -> py_trees.common.Status:
        os._exit(3)
