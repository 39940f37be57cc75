"""A user's leaf module (loaded through a tree's ``imports:``) with a blackboard key of its
own, for the test that such keys do not outlive their episode (tests/test_episodes.py)."""

from __future__ import annotations

import py_trees

from bt_search import Leaf

Status = py_trees.common.Status


class KeepNote(Leaf, leaf_name="lang_keep_note"):
    """Writes its own key ``lang_note`` on the first tick it finds it empty (RUNNING), and
    fails on the next, saying what it found there."""

    READS = ("lang_note",)
    WRITES = ("lang_note",)
    FAILURE_MODE = "note_found"

    def update(self) -> Status:
        found = self.bb.get("lang_note") if self.bb.exists("lang_note") else None
        if found is None:
            self.bb.set("lang_note", "written in this episode")
            return Status.RUNNING
        self.feedback_message = f"found {found!r}"
        return Status.FAILURE
