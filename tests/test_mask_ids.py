"""Mask ids and object ids are never mixed (issue 21, section 5).

With image-only perception the tree's masks have the segmenter's ids 0..K-1 of each look,
which are not the heap's object ids: a message, a step record and a trace name the mask
the tree chose as ``mask N`` and the object the action acted on (where the backend knows
it) as ``object M``. With ground truth both are one id and everything reads as it always
did. Real episodes on a small convex heap, with the shipped models.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import re

import pytest
from conftest import TREES

import bt_search.cli.run as run_cli
from backends.base import BackendStatus
from backends.pybullet.backend import PybulletBackend
from bt_search.cli import main
from bt_search.language.loader import load_tree
from bt_search.run.episode import run_episode
from bt_search.run.planning import GraspPlanner
from bt_search.run.state import StepRecord, object_words
from bt_search.watch.trace import load_trace

TREE = TREES / "largest_first_push.yaml"
# 5 convex objects, seed 16: two steps with the shipped models, on masks whose ids are not the
# ids of the objects acted on
HEAP = ["--heap-size", "5", "--seed", "16", "--objects", "convex"]
IMAGE = ["--perception", "image", "--split", "test"]
OLD_STEP_KEYS = [
    "primitive", "object", "target", "quality", "v_t", "reward", "outcome", "removed", "message",
]  # fmt: skip
OBJECT_ID = re.compile(r"\bobject (\d+)")
STEP_LINE = re.compile(r"^ +\d+\. (\w+) +(.+?)(?: \[target\])? +q=")
NOT_YET: set[str] = set()  # leaves that would still call a mask an object (none)


def _run(argv: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(argv) == 0
    return out.getvalue()


def _types(trace) -> dict[str, str]:
    return {n["id"]: n["type"] for n in trace.nodes}


@pytest.fixture(scope="module")
def image_run(tmp_path_factory):
    """``bt-search run --perception image`` with pictures and a trace; the backend's own
    ray test (``touched``) for every action as it starts, kept apart from what the episode
    reports: (stdout, result.json, trace, [(chosen mask, true object)])."""
    tmp = tmp_path_factory.mktemp("image")
    touched: list[tuple[int, int | None]] = []
    made = run_cli.make_backend

    def make_backend(*args, **kwargs):
        backend = made(*args, **kwargs)
        start = backend.start

        def recording_start(action):
            touched.append((action.object_id, backend.touched(action)))
            start(action)

        backend.start = recording_start
        return backend

    argv = ["run", str(TREE), *HEAP, *IMAGE, "--out", str(tmp / "out")]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(run_cli, "make_backend", make_backend)
        text = _run([*argv, "--trace", str(tmp / "trace")])
    record = json.loads((tmp / "out" / "result.json").read_text())
    return text, record, load_trace(tmp / "trace"), touched


def test_an_image_step_names_its_mask_and_its_object_apart(image_run):
    text, record, _, touched = image_run
    steps = record["steps"]
    assert len(steps) == len(touched) >= 1
    # the record: the mask the tree chose, and the object the backend's ray test finds
    assert [(s["mask"], s["object"]) for s in steps] == touched
    assert [list(s) for s in steps] == [[*OLD_STEP_KEYS[:2], "mask", *OLD_STEP_KEYS[2:]]] * len(
        steps
    )
    assert any(m != o for m, o in touched)  # the ids differ: the test can tell them apart
    # the terminal: one line per step, "mask M (object O)"
    lines = [m for m in map(STEP_LINE.match, text.splitlines()) if m]
    assert [(m.group(1), m.group(2)) for m in lines] == [
        (s["primitive"], f"mask {s['mask']:2d} (object {s['object']:2d})") for s in steps
    ]


def test_an_image_trace_names_masks_and_objects_apart(image_run):
    _, record, trace, touched = image_run
    types = _types(trace)
    acted = [t for t in trace.ticks if t["outcome"] is not None]
    assert len(acted) == len(record["steps"])
    for tick, step, (mask, obj) in zip(acted, record["steps"], touched, strict=True):
        # the action fields: the mask it was planned on, the object it acted on
        for action in (tick["action"], tick["outcome"]["action"]):
            assert (action["mask"], action["object"]) == (mask, obj), tick["tick"]
        said = {types[n]: v["message"] for n, v in tick["nodes"].items()}
        prim = step["primitive"]
        assert said["execute"] == (
            f"{prim} on mask {mask} (object {obj}): {step['outcome']} ({step['message']})"
        )
        chooser = types[tick["chooser"]["id"]]
        planned = f"push mask {mask}" if prim == "push" else f"{prim} on mask {mask} quality "
        assert said[chooser].startswith(planned), said[chooser]
    for tick in trace.ticks:
        for node, v in tick["nodes"].items():
            if types[node] in NOT_YET:
                continue
            msg = v["message"]
            if types[node] == "execute" and tick["outcome"] is not None:
                # "object O" only as the object acted on, and in the backend's own words
                # (true ids: "object 1 lifted out")
                obj = tick["outcome"]["action"]["object"]
                backend_words = tick["outcome"]["message"]
                msg = msg.replace(f"(object {obj})", "").replace(backend_words, "")
            assert not OBJECT_ID.search(msg), (tick["tick"], types[node], v["message"])


def test_recognize_target_names_the_mask(image_run):
    _, _, trace, _ = image_run
    types = _types(trace)
    said = [
        v["message"]
        for t in trace.ticks
        for n, v in t["nodes"].items()
        if types[n] == "recognize_target" and v["message"].startswith("target is")
    ]
    assert said and all(re.fullmatch(r"target is mask \d+", m) for m in said), said


class RobotLike:
    """The simulated bin as a robot reports it: the result names no touched object, the
    status knows only whether the target came out."""

    def __init__(self, sim: PybulletBackend) -> None:
        self._sim = sim

    def __getattr__(self, name: str):
        return getattr(self._sim, name)

    def poll(self):
        result = self._sim.poll()
        return None if result is None else dataclasses.replace(result, touched=None)

    def status(self) -> BackendStatus:
        return BackendStatus(self._sim.status().target_extracted, None, None)


def test_where_the_object_is_unknown_only_the_mask_is_named(grasp_cache):
    with PybulletBackend(perception="image", split="test", object_set="convex") as sim:
        heap = sim.generate_heap(5, 3)
        planner = GraspPlanner(cache_dir=grasp_cache)
        result = run_episode(load_tree(TREE), RobotLike(sim), heap, 3, planner=planner)
    assert result.steps
    for s in result.steps:
        assert s.object is None and s.mask == s.action.object_id
        assert s.to_json()["object"] is None and s.to_json()["mask"] == s.mask
        assert s.on == f"mask {s.mask}"


def test_a_ground_truth_step_reads_as_it_always_did(tmp_path, convex_backend):
    text = _run(["run", str(TREE), *HEAP, "--out", str(tmp_path / "o"), "--trace", str(tmp_path)])
    steps = json.loads((tmp_path / "o" / "result.json").read_text())["steps"]
    assert steps and all(list(s) == OLD_STEP_KEYS for s in steps)
    lines = [m for m in map(STEP_LINE.match, text.splitlines()) if m]
    assert [m.group(2) for m in lines] == [f"object {s['object']:2d}" for s in steps]
    trace = load_trace(tmp_path)
    types = _types(trace)
    acted = [t for t in trace.ticks if t["outcome"] is not None]
    for tick, step in zip(acted, steps, strict=True):
        said = {types[n]: v["message"] for n, v in tick["nodes"].items()}
        prim, obj = step["primitive"], step["object"]
        assert said["execute"] == f"{prim} on object {obj}: {step['outcome']} ({step['message']})"
        chooser = types[tick["chooser"]["id"]]
        planned = rf"push object {obj}|{prim} on object {obj} quality \d\.\d\d >= \d\.\d\d"
        assert re.fullmatch(planned, said[chooser]), said[chooser]
        for action in (tick["action"], tick["outcome"]["action"]):
            assert "mask" not in action and action["object"] == obj


def test_the_words_for_an_id():
    assert object_words(None, 5) == "object 5"
    assert object_words(2, 5) == "mask 2 (object 5)"
    assert object_words(2, None) == "mask 2"
    assert object_words(2, 5, 2) == "mask  2 (object  5)"
    truth = StepRecord("suction", 4, 0.5, "lifted", 0.0, True)
    image = dataclasses.replace(truth, object=1, mask=4)
    assert (truth.chosen, truth.on, "mask" in truth.to_json()) == (4, "object 4", False)
    assert (image.chosen, image.on) == (4, "mask 4 (object 1)")
    assert (image.to_json()["object"], image.to_json()["mask"]) == (1, 4)
