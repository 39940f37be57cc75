"""The image pipeline's ablation stages (docs/perception.md, Ablation stages): each runs a
real episode and uses what it claims. With ``masks="true"`` the tree segments the
simulator's visible masks with the true object ids and the learned segmenter and
recognizer are never asked; with ``masks="learned"`` the masks are the segmenter's
(ids 0..K-1); with the sensor noise off the images are the exact rendering, bit for bit,
and with it on they are not; in every stage the grasps are planned on the images, never
on meshes at true poses, and the tree sees no ground truth. The flags are refused
outside image-only perception, recorded in bench records and checked on a resume."""

from __future__ import annotations

import json

import numpy as np
import py_trees
import pytest
from conftest import TREES
from hand_heaps import two_boxes

import bt_search
import bt_search.run.planning as planning
from backends.pybullet.backend import PybulletBackend
from bt_search.cli import main
from bt_search.errors import SearchError
from bt_search.language.loader import load_tree
from bt_search.run.episode import run_episode
from bt_search.run.perception import Perception, resolve_recognize, resolve_segment
from bt_search.study.bench import recorded_options
from bt_search.study.datasets import dataset_meta
from bt_search.study.results import RESULTS, read_results
from primitives.types import GivenSegmentation, ObjectMask, Observation

MIN_AREA = 30  # segment's default min_area, as the paper's trees leave it


class Watched:
    """A stage's backend with, for every observation the tree gets, the exact rendering
    and its ground truth at that moment kept aside (for the test, not the tree)."""

    def __init__(self, sim: PybulletBackend) -> None:
        self.sim = sim
        self.seen: list[tuple[Observation, Observation]] = []  # (the tree's, the truth)

    def __getattr__(self, name: str):
        return getattr(self.sim, name)

    def observe(self) -> Observation:
        truth = self.sim.observe_with_truth(noisy=False)  # draws nothing: the stage's own
        obs = self.sim.observe()
        self.seen.append((obs, truth))
        return obs


def _forbidden(*args, **kwargs):
    raise AssertionError("mesh grasp planning (ground-truth poses) was used")


@pytest.mark.parametrize(
    ("masks", "noise"),
    [("true", True), ("true", False), ("learned", True), ("learned", False)],
    ids=["true-masks", "true-masks-exact", "learned-masks", "learned-masks-exact"],
)
def test_each_stage_uses_what_it_claims(masks, noise, monkeypatch, grasp_cache):
    monkeypatch.setattr(planning, "plan_parallel_jaw", _forbidden)
    monkeypatch.setattr(planning, "plan_suction", _forbidden)
    asked: list[str] = []  # the learned perception models the episode asked for
    model = Perception._model
    monkeypatch.setattr(
        Perception,
        "_model",
        lambda self, kind, loader: asked.append(kind) or model(self, kind, loader),
    )
    ticks: list[tuple] = []

    def on_tick(bt, status) -> None:
        get = py_trees.blackboard.Blackboard.get
        ticks.append((get("/observation"), get("/masks"), get("/target_id")))

    sim = PybulletBackend(perception="image", split="test", masks=masks, sensor_noise=noise)
    backend = Watched(sim)
    try:
        heap = sim.generate_heap(5, 11)
        tree = load_tree(TREES / "largest_first_push.yaml", {"steps_per_object": 1})
        planner = planning.GraspPlanner(cache_dir=grasp_cache)
        result = run_episode(tree, backend, heap, 11, planner=planner, on_tick=on_tick)
    finally:
        sim.close()
    assert result.n_actions >= 1 and backend.seen
    truths = {id(obs): truth for obs, truth in backend.seen}
    for obs, truth in backend.seen:
        assert obs.ground_truth is None  # no poses, meshes or amodal masks reach the tree
        exact = np.array_equal(obs.depth, truth.depth) and np.array_equal(obs.rgb, truth.rgb)
        assert exact == (not noise)
        assert (obs.given is not None) == (masks == "true")
    compared = 0
    for obs, seg, target in ticks:
        truth = truths[id(obs)].ground_truth
        if masks == "true":  # the simulator's visible masks, true ids, the min_area rule
            visible = [o for o in truth.objects if o.modal.sum() >= MIN_AREA]
            assert [m.id for m in seg] == [o.id for o in visible]
            assert all(np.array_equal(m.mask, o.modal) for m, o in zip(seg, visible, strict=True))
            shown = truth.target_id in {o.id for o in visible}
            assert target == (truth.target_id if shown else None)
        else:  # the segmenter's labels
            assert [m.id for m in seg] == list(range(len(seg)))
        compared += 1
    assert compared >= 1
    if masks == "true":
        assert "segmenter" not in asked and "recognizer" not in asked
    else:
        assert {"segmenter", "recognizer"} <= set(asked)


def test_noise_off_views_are_the_noisy_views_without_noise():
    """The target's reference views: at the same poses, the colour noise the only change."""
    noisy = PybulletBackend(perception="image", split="test")
    exact = PybulletBackend(perception="image", split="test", sensor_noise=False)
    try:
        heap = noisy.generate_heap(4, 2)
        exact.reset(heap)
        a, b = noisy.observe().target_views, exact.observe().target_views
        again = exact.observe()  # nothing drawn: the next look is the same exact image
        assert np.array_equal(again.depth, exact.observe_with_truth(noisy=False).depth)
    finally:
        noisy.close()
        exact.close()
    assert len(a) == len(b) == 5
    assert all(np.array_equal(u.mask, v.mask) for u, v in zip(a, b, strict=True))
    assert not all(np.array_equal(u.rgb, v.rgb) for u, v in zip(a, b, strict=True))


@pytest.mark.parametrize(
    ("options", "says"),
    [
        ({"masks": "true"}, "masks='true' is an ablation stage of image-only perception"),
        ({"sensor_noise": False}, "sensor_noise=False is an ablation stage"),
        ({"perception": "image", "masks": "oracle"}, "unknown masks 'oracle'"),
        ({"perception": "image", "sensor_noise": "off"}, "sensor_noise must be True or False"),
    ],
)
def test_a_stage_outside_image_perception_is_refused(options, says):
    with pytest.raises(ValueError, match=says) as e:
        PybulletBackend(**options)
    assert "\n" not in str(e.value)


def _obs(ground_truth=None, given=None) -> Observation:
    z = np.zeros((4, 4), np.float32)
    return Observation(
        np.zeros((4, 4, 3), np.uint8), z, np.eye(3), np.eye(4), ground_truth=ground_truth,
        given=given,
    )  # fmt: skip


def test_auto_takes_given_masks_and_ground_truth_wins():
    mask = np.zeros((4, 4), bool)
    mask[:2] = True
    given = GivenSegmentation(masks=(ObjectMask.from_mask(7, mask),), target_id=7)
    obs = _obs(given=given)
    assert (resolve_segment("auto", obs), resolve_recognize("auto", obs)) == ("given", "given")
    assert resolve_segment("auto", _obs()) == "learned"
    assert resolve_recognize("auto", _obs()) == "siamese"
    from primitives.types import GroundTruth

    both = _obs(ground_truth=GroundTruth(objects=(), target_id=None), given=given)
    assert (resolve_segment("auto", both), resolve_recognize("auto", both)) == (
        "ground_truth",
        "ground_truth",
    )
    p = Perception()
    (m,) = p.segment(obs, "given", min_area=8)
    assert (m.id, m.area) == (7, 8) and p.scores(obs, (m,), "given") == [1.0]
    assert p.segment(obs, "given", min_area=9) == ()  # the min_area rule of ground truth
    for call in (lambda: p.segment(_obs(), "given", 8), lambda: p.scores(_obs(), (), "given")):
        with pytest.raises(SearchError, match="needs the ablation's true masks") as e:
            call()
        assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    "flags",
    [
        ["--masks", "true"],
        ["--sensor-noise", "off"],
        ["--perception", "ground_truth", "--masks", "learned"],
    ],
)
@pytest.mark.parametrize("command", ["run", "bench", "demo"])
def test_the_stage_flags_need_image_perception(command, flags, capsys, tmp_path):
    tree = str(TREES / "largest_first.yaml")
    argv = {
        "run": ["run", tree, "--heap-size", "3"],
        "bench": ["bench", tree, "--heap-size", "3", "--count", "1", "--out", str(tmp_path)],
        "demo": ["demo", "--heap-size", "3", "--out", str(tmp_path / "demo")],
    }[command]
    capsys.readouterr()
    assert main(argv + flags) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert f"{flags[-2]} {flags[-1]} is an ablation stage" in err and "--perception image" in err
    assert not any(tmp_path.iterdir())  # nothing ran


def test_default_stages_are_left_out_of_records():
    image = {"perception": "image", "object_set": "concave"}
    assert recorded_options({**image, "masks": "learned", "sensor_noise": True}) == image
    stage = {**image, "masks": "true", "sensor_noise": False}
    assert recorded_options(stage) == stage


def test_a_bench_records_its_stage_and_a_resume_with_another_is_refused(backend, tmp_path, capsys):
    heaps = bt_search.save_heaps(
        tmp_path / "two.jsonl", [two_boxes(backend, seed=5)], dataset_meta(backend, 2, 0)
    )
    out = tmp_path / "out"
    argv = ["bench", str(TREES / "largest_first.yaml"), "--heaps", str(heaps), "--workers", "1"]
    argv += ["--out", str(out), "--perception", "image", "--masks", "true"]
    assert main([*argv, "--sensor-noise", "off"]) == 0
    (record,) = read_results(out / RESULTS)
    assert record["backend_options"] == {
        "perception": "image",
        "masks": "true",
        "sensor_noise": False,
        "object_set": "concave",
    }
    (entry,) = json.loads((out / "summary.json").read_text())["trees"]
    assert entry["backend_options"] == record["backend_options"]
    before = (out / RESULTS).read_bytes()
    capsys.readouterr()
    assert main(argv) == 2  # the noisy stage into the exact stage's records
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "ran there with --perception image --masks true --sensor-noise off;" in err
    assert "this command gives --perception image --masks true: use another --out" in err
    assert (out / RESULTS).read_bytes() == before
    # the same stage named with its default spelled out resumes (nothing left to run)
    assert main([*argv, "--sensor-noise", "off", "--masks", "true"]) == 0
    assert (out / RESULTS).read_bytes() == before
    # and the run command passes the stage to the same episode
    capsys.readouterr()
    run = ["run", str(TREES / "largest_first.yaml"), "--heaps", str(heaps), "--index", "0"]
    assert (
        main([*run, "--perception", "image", "--masks", "true", "--sensor-noise", "off", "--json"])
        == 0
    )
    ran = json.loads(capsys.readouterr().out)
    assert ran["backend_options"] == record["backend_options"]

    def steps(r: dict) -> list[tuple]:
        return [(s["primitive"], s["quality"], s["outcome"]) for s in r["steps"]]

    assert steps(ran) == steps(record)
