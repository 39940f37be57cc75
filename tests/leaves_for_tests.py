"""Leaves used only by the language tests, so they need none of the standard leaves.

Their names start with ``dummy_`` to stay clear of the standard leaves' names.
"""

from __future__ import annotations

import py_trees

from bt_search import Arg, Leaf

Status = py_trees.common.Status


class DummyStatus(Leaf, leaf_name="dummy_status"):
    """Returns a fixed status every tick."""

    ARGS = (
        Arg(
            "status",
            str,
            "success",
            "the status to return",
            choices=("success", "failure", "running"),
        ),
    )

    def update(self) -> Status:
        return {
            "success": Status.SUCCESS,
            "failure": Status.FAILURE,
            "running": Status.RUNNING,
        }[self.args["status"]]


class DummyConfig(Leaf, leaf_name="dummy_config"):
    """Has one argument of every kind the language validates; succeeds."""

    ARGS = (
        Arg("count", int, doc="a required integer", minimum=1),
        Arg("threshold", float, 0.5, "a number in [0, 1]", minimum=0.0, maximum=1.0),
        Arg("enabled", bool, False, "a flag"),
        Arg("label", str, "plain", "a string"),
        Arg(
            "policies",
            list[str],
            ["suction", "parallel_jaw"],
            "a list of choices",
            choices=("suction", "parallel_jaw"),
        ),
        Arg("weights", list[float], [1.0], "a list of numbers"),
        Arg("limit", int, None, "optional integer"),
        Arg("order", str, "largest_first", "one of", choices=("random", "largest_first")),
        Arg("extra", dict, {}, "a mapping"),
    )

    def update(self) -> Status:
        return Status.SUCCESS


class DummyWriter(Leaf, leaf_name="dummy_writer"):
    """Writes its value to the blackboard key ``dummy_value``; succeeds."""

    ARGS = (Arg("value", int, 1, "what to write"),)
    WRITES = ("dummy_value",)

    def update(self) -> Status:
        self.bb.dummy_value = self.args["value"]
        return Status.SUCCESS


class DummyReader(Leaf, leaf_name="dummy_reader"):
    """SUCCESS if ``dummy_value`` equals ``expect``; also records the backend it was given."""

    ARGS = (Arg("expect", int, 1, "the value expected"),)
    READS = ("dummy_value",)
    WRITES = ("dummy_value",)  # in both: allowed

    def update(self) -> Status:
        ok = self.bb.dummy_value == self.args["expect"]
        return Status.SUCCESS if ok else Status.FAILURE


class DummyExclusive(Leaf, leaf_name="dummy_exclusive"):
    """Takes ``low`` and ``high`` and insists low <= high (a check_args example)."""

    ARGS = (Arg("low", float, 0.0), Arg("high", float, 1.0))

    @classmethod
    def check_args(cls, args: dict[str, object], given: frozenset[str]) -> None:
        if args["low"] > args["high"]:  # type: ignore[operator]
            raise ValueError("'low' must not be above 'high'")

    def update(self) -> Status:
        return Status.SUCCESS
