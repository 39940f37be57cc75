"""Occupancy prediction (issue 22 §1): the data's labels are the simulator's amodal masks,
the network gives a distribution, ``rank_objects: {order: occupancy}`` orders by the mass
a mask covers, ground-truth runs never read the target's amodal mask or pose (the
accessors raise while the occupancy leaves tick), and a missing checkpoint is one line.
A tiny network trained here on 2 scenes for 1 epoch stands in for models/occupancy.pt."""

from __future__ import annotations

# first: importing primitives pins the CPU kernels before numpy loads
import primitives  # noqa: F401

# isort: split

import json
from pathlib import Path

import numpy as np
import py_trees
import pytest
from conftest import TREES, tick
from hand_heaps import hand_heap
from hidden_truth import guard_hidden_truth, guard_while_ticking

from bt_search.errors import SearchError
from bt_search.language.loader import load_tree
from bt_search.language.registry import get_leaf
from bt_search.learning import occupancy as learn
from bt_search.run.episode import run_episode
from bt_search.run.perception import OccupancyEstimate, Perception
from primitives.learned import occupancy as occ
from primitives.types import ObjectMask, Observation

torch = pytest.importorskip("torch")

S = py_trees.common.Status
BB = py_trees.blackboard.Blackboard
TARGET, COVER, OTHER = "procedural/box_006", "procedural/box_007", "procedural/box_002"
TOP_OF_TARGET = 0.027  # box_006 lies flat on its 2.6 cm side, 1 mm above the floor


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """A tiny occupancy network: 2 training-split scenes in two data sets (two seeds, as
    parallel jobs make them), 1 epoch."""
    from primitives.learned.checkpoint import load

    root = tmp_path_factory.mktemp("occupancy")
    for name, seed in (("a", 0), ("b", 1)):
        summary = learn.make_data(root / name, 1, seed, "train")
        assert summary["scenes"] == 1 and summary["drawn"] >= 1
    out = root / "occupancy.pt"
    metrics = learn.train("occupancy", [root / "a", root / "b"], out, 1, "cpu", 0)
    assert metrics["epochs_done"] == 1 and metrics["scenes"] == 2 and out.exists()
    record = load(out, "occupancy")["meta"]["data"]
    assert record["count"] == 2 and [d["seed"] for d in record["sets"]] == [0, 1]
    return out


def covered_heap(backend, shift: float = 0.0):
    """The target (0) flat at the bin's centre under a larger box (1) shifted by ``shift``
    (m, along x: 0 hides it entirely), and another box (2) near a corner."""
    return hand_heap(
        backend,
        [(TARGET, (0.0, 0.0)), (COVER, (shift, 0.0), TOP_OF_TARGET), (OTHER, (-0.13, 0.09))],
        target=0,
    )


def test_labels_are_the_simulators_amodal_masks(convex_backend):
    """On a hand-built heap with the target half under a box, a scene's label is the
    simulator's amodal mask of the target, and that is the whole silhouette the target
    shows when alone at the same pose (not its visible part)."""
    b = convex_backend
    b.reset(covered_heap(b, shift=0.05))
    obs = b.observe_with_truth(noisy=False)
    target = obs.ground_truth.by_id(0)
    for source in learn.SOURCES:
        arrays = learn.scene_arrays(obs, source)
        assert np.array_equal(arrays["amodal"], target.amodal)
        assert arrays["visible"] == pytest.approx(target.visible_fraction)
        assert arrays["descriptor"].shape == (occ.DESCRIPTOR_SIZE,)
    assert 0.05 < target.visible_fraction < 0.95  # partly hidden: amodal is not modal
    alone = hand_heap(b, [(TARGET, (0.0, 0.0))], target=0)
    b.reset(alone)
    whole = b.observe_with_truth(noisy=False).ground_truth.by_id(0).modal
    assert np.array_equal(target.amodal, whole)


def test_the_descriptor_is_the_same_from_views_and_from_the_mesh(convex_backend):
    """Image-only runs describe the target by its reference views, ground-truth runs by its
    mesh: the two agree (and a box twice as long is told apart)."""
    b = convex_backend
    b.reset(covered_heap(b))
    obs = b.observe_with_truth()
    views = occ.descriptor_from_views(obs.target_views, obs.K, obs.T_world_camera, obs.bin)
    mesh = obs.ground_truth.by_id(0).mesh
    args = (obs.K, obs.T_world_camera, obs.bin, obs.depth.shape)
    from_mesh = occ.descriptor_from_mesh(mesh.vertices, mesh.faces, *args)
    np.testing.assert_allclose(views, from_mesh, rtol=0.25)
    longer = mesh.vertices * np.array([2.0, 1.0, 1.0])
    assert occ.descriptor_from_mesh(longer, mesh.faces, *args)[2] > 1.5 * from_mesh[2]


def test_the_network_gives_a_distribution_over_the_bin(convex_backend):
    b = convex_backend
    b.reset(covered_heap(b))
    obs = b.observe_with_truth()
    model = occ.OccupancyModel(occ.make_network(8).eval(), {})
    d = occ.descriptor_from_views(obs.target_views, obs.K, obs.T_world_camera, obs.bin)
    args = (obs.depth, obs.K, obs.T_world_camera, obs.bin, d)
    with pytest.raises(ValueError, match="evidence"):
        model.predict(*args)
    dist = model.predict(*args, occ.observation_evidence(obs, "views"))
    assert dist.shape == obs.depth.shape and dist.dtype == np.float64
    assert dist.min() >= 0.0 and dist.sum() == pytest.approx(1.0, abs=1e-9)
    inside = occ.network_input(obs.depth, obs.K, obs.T_world_camera, obs.bin)[0][2] > 0
    assert dist[~inside].sum() == 0.0 and (dist[inside] > 0).all()
    half = occ.mass_region(dist, 0.5)
    assert dist[half].sum() >= 0.5 > dist[half].sum() - dist[half].max()


def test_the_evidence_is_where_the_target_shows(convex_backend):
    """Half under a box, the target's colour in the image (image-only runs) marks its
    visible part and little else; with ground truth the plane is its visible mask; and
    the scene's data keeps the plane of the source it was seen with."""
    b = convex_backend
    b.reset(covered_heap(b, shift=0.05))
    obs = b.observe_with_truth()
    target = obs.ground_truth.by_id(0)
    modal = np.asarray(target.modal, bool)
    ev = occ.observation_evidence(obs, "views")
    assert ev.shape == modal.shape and ev.dtype == np.float32
    assert ev.min() >= 0.0 and ev.max() <= 1.0
    assert ev[modal].mean() > 0.5  # the visible part looks like the target
    others = [np.asarray(o.modal, bool) for o in obs.ground_truth.objects if o.id != 0]
    for m in others:
        assert ev[m].mean() < 0.2 * ev[modal].mean()
    assert ev[modal].sum() > 0.8 * ev.sum()
    assert np.array_equal(occ.observation_evidence(obs, "mesh"), modal.astype(np.float32))
    for source in learn.SOURCES:
        arrays = learn.scene_arrays(obs, source)
        want = occ.observation_evidence(obs, source).astype(np.float16)
        assert np.array_equal(arrays["evidence"], want)
    # no reference views, or none with a mask: no evidence
    blank = occ.colour_evidence(obs.rgb, np.ones(modal.shape, bool), ())
    assert not blank.any()


def _mask(shape, rows: slice, cols: slice) -> np.ndarray:
    m = np.zeros(shape, bool)
    m[rows, cols] = True
    return m


def test_rank_objects_orders_by_the_mass_each_mask_covers(episode_state):
    """Most covered mass first, ties by area (larger first), the target first if asked."""
    shape = (20, 40)
    obs = Observation(np.zeros((*shape, 3), np.uint8), np.ones(shape, np.float32), np.eye(3),
                      np.eye(4))  # fmt: skip
    dist = np.zeros(shape)
    dist[0:10, 0:10] = 0.2 / 100  # object 4: area 100, mass 0.2
    dist[10:15, 0:10] = 0.5 / 50  # object 7: area 50, mass 0.5
    dist[0:8, 20:30] = 0.2 / 80  # object 2: area 80, mass 0.2 (a tie with 4, smaller)
    dist[10:20, 20:30] = 0.1 / 100  # object 9, the target: mass 0.1
    masks = tuple(
        ObjectMask.from_mask(i, _mask(shape, r, c))
        for i, r, c in [
            (2, slice(0, 8), slice(20, 30)),
            (4, slice(0, 10), slice(0, 10)),
            (7, slice(10, 15), slice(0, 10)),
            (9, slice(10, 20), slice(20, 30)),
        ]
    )
    BB.set("/observation", obs)
    BB.set("/masks", masks)
    BB.set("/target_id", 9)
    BB.set("/occupancy", OccupancyEstimate(obs, dist, np.zeros(occ.DESCRIPTOR_SIZE)))
    leaf = get_leaf("rank_objects")(order="occupancy", target_first=True)
    assert tick(leaf) == S.SUCCESS and BB.get("/priority") == (9, 7, 4, 2)
    leaf = get_leaf("rank_objects")(order="occupancy", target_first=False)
    assert tick(leaf) == S.SUCCESS and BB.get("/priority") == (7, 4, 2, 9)


@pytest.fixture()
def guarded(monkeypatch):
    """While an occupancy leaf ticks, reading any object's ``pose`` or ``amodal`` raises."""
    state = guard_hidden_truth(monkeypatch, "an occupancy leaf")
    guard_while_ticking(monkeypatch, state, get_leaf("predict_occupancy"))
    guard_while_ticking(
        monkeypatch,
        state,
        get_leaf("rank_objects"),
        when=lambda leaf: leaf.args["order"] == "occupancy",
    )
    return state


def test_the_guard_raises_inside_the_occupancy_leaves(guarded, convex_backend):
    """The guard below can fail: reading a pose or amodal mask while it is on raises."""
    b = convex_backend
    b.reset(covered_heap(b))
    o = b.observe().ground_truth.objects[0]
    assert o.pose.shape == (4, 4)  # readable outside the leaves (the mesh planner reads it)
    guarded["on"] = True
    with pytest.raises(AssertionError, match="read the pose"):
        _ = o.pose
    with pytest.raises(AssertionError, match="read the amodal"):
        _ = o.amodal
    guarded["on"] = False


def test_a_ground_truth_xray_episode_never_reads_the_targets_amodal_mask_or_pose(
    guarded, convex_backend, checkpoint, planner, monkeypatch
):
    """trees/beyond/xray.yaml with ground truth on a heap whose target starts hidden under a box:
    predict_occupancy and the occupancy ranking run (from the mesh's descriptor) with every
    pose and amodal accessor raising, and the episode ends normally."""
    b = convex_backend
    perception = Perception({"occupancy": checkpoint})
    seen = []
    original = Perception.occupancy

    def spy(self, obs):
        est = original(self, obs)
        seen.append(est.source)
        return est

    monkeypatch.setattr(Perception, "occupancy", spy)
    tree = load_tree(TREES / "beyond" / "xray.yaml")
    services = {"perception": perception}
    result = run_episode(tree, b, covered_heap(b), 3, planner=planner, services=services)
    assert guarded["ticks"] >= 2 and seen and set(seen) == {"mesh"}
    assert result.n_actions >= 1
    assert result.success or result.failure_mode is not None


def test_a_missing_checkpoint_is_a_one_line_error(convex_backend, tmp_path, episode_state):
    b = convex_backend
    b.reset(covered_heap(b))
    BB.set("/observation", b.observe())
    missing = tmp_path / "none.pt"
    leaf = get_leaf("predict_occupancy")()
    leaf.setup(backend=b, perception=Perception({"occupancy": missing}))
    with pytest.raises(SearchError) as e:
        tick(leaf)
    message = str(e.value)
    assert str(missing) in message and "no such model checkpoint" in message
    assert "bt-search train occupancy" in message and len(message.splitlines()) == 1


def test_data_made_before_the_evidence_plane_is_refused_in_one_line(checkpoint, tmp_path, capsys):
    """A data set without the evidence plane (made by an earlier build) is a one-line
    usage error naming it, not a shape error inside torch."""
    import shutil

    from bt_search.cli import main
    from bt_search.learning import data as ds

    old = tmp_path / "old"
    shutil.copytree(checkpoint.parent / "a", old)
    arrays = ds.read_shards(old)
    del arrays["evidence"]
    ds.write_shard(old, 0, arrays)
    argv = ["train", "occupancy", "--data", str(old), "--out", str(tmp_path / "m.pt")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert f"{old}: an occupancy data set without the target evidence plane" in err
    assert "\n" not in err and not (tmp_path / "m.pt").exists()


def test_eval_reports_on_test_heaps(checkpoint, capsys):
    from bt_search.cli import main

    args = ["eval", "occupancy", "--count", "1", "--checkpoint", str(checkpoint), "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["split"] == "test" and out["scenes"] == 1
    for r in (out, out["ground_truth"]):
        assert 0.0 <= r["mass_inside"] <= 1.0 and 0.0 <= r["iou_mass50"] <= 1.0
        assert r["seconds_per_prediction"] > 0


def test_eval_on_a_heap_files_heaps(checkpoint, tmp_path, capsys):
    """``eval occupancy --heaps FILE`` scores the heaps a bench ran (their start), the
    first --count of them; another model, or a file that is no heap file, is one line."""
    from bt_search.cli import main

    heaps = tmp_path / "h.jsonl"
    gen = ["heaps", "generate", "--size", "4", "--count", "2", "--seed", "5", "--split", "test"]
    gen += ["--objects", "convex"]
    assert main([*gen, "--out", str(heaps)]) == 0
    capsys.readouterr()
    args = ["eval", "occupancy", "--heaps", str(heaps), "--checkpoint", str(checkpoint)]
    assert main([*args, "--count", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["heaps"] == str(heaps) and out["scenes"] == 1 and out["objects"] == "convex"
    assert "seed" not in out and 0.0 <= out["mass_inside"] <= 1.0
    assert main(["eval", "segmenter", "--heaps", str(heaps)]) == 2
    assert "--heaps is for occupancy" in capsys.readouterr().err
    bad = tmp_path / "bad.jsonl"
    bad.write_text("not a heap file\n")
    assert main(["eval", "occupancy", "--heaps", str(bad), "--checkpoint", str(checkpoint)]) == 2
    err = capsys.readouterr().err.strip()
    assert str(bad) in err and "\n" not in err


def test_the_shipped_network_finds_a_half_hidden_target(convex_backend):
    """models/occupancy.pt on a hand-built heap, the target all but hidden under a box (4%
    of it shows): with images and with ground truth most of the predicted mass lies
    inside the target's whole silhouette (a uniform guess over the heap puts a sixth
    there; the network 0.85 and 0.88 when written), and the box on it covers far more
    than the box in the corner (the first to remove)."""
    from primitives.learned.checkpoint import default_path

    b = convex_backend
    b.reset(covered_heap(b, shift=0.03))
    model = occ.load_occupancy(default_path("occupancy"))
    for source in learn.SOURCES:
        obs = b.observe_with_truth(noisy=source == "views")
        gt = obs.ground_truth
        if source == "views":
            d = occ.descriptor_from_views(obs.target_views, obs.K, obs.T_world_camera, obs.bin)
        else:
            m = gt.by_id(0).mesh
            args = (obs.K, obs.T_world_camera, obs.bin, obs.depth.shape)
            d = occ.descriptor_from_mesh(m.vertices, m.faces, *args)
        ev = occ.observation_evidence(obs, source)
        dist = model.predict(obs.depth, obs.K, obs.T_world_camera, obs.bin, d, ev)
        amodal = np.asarray(gt.by_id(0).amodal, bool)
        heap = np.zeros(amodal.shape, bool)
        for o in gt.objects:
            heap |= np.asarray(o.modal, bool)
        assert gt.by_id(0).visible_fraction <= learn.HIDDEN  # issue 22's hidden case
        assert amodal[heap].mean() < 0.3  # what a uniform guess over the heap would get
        assert dist[amodal].sum() > 0.6, source
        cover, other = (float(dist[np.asarray(gt.by_id(i).modal, bool)].sum()) for i in (1, 2))
        assert cover > 3 * other, source


def test_a_ground_truth_run_names_the_occupancy_checkpoint(tmp_path, capsys):
    """``bt-search run`` of xray.yaml with ground truth records the digest of the
    occupancy checkpoint its leaves loaded, in the JSON and in result.json; a paper tree
    records none."""
    from bt_search.cli import main
    from primitives.learned.checkpoint import default_path, file_digest

    want = {"occupancy": file_digest(default_path("occupancy"))}
    args = ["--heap-size", "4", "--seed", "3", "--objects", "convex", "--json"]
    xray = str(TREES / "beyond" / "xray.yaml")
    assert main(["run", xray, *args, "--out", str(tmp_path / "x")]) == 0
    assert json.loads(capsys.readouterr().out)["models"] == want
    assert json.loads((tmp_path / "x" / "result.json").read_text())["models"] == want
    assert main(["run", str(TREES / "largest_first.yaml"), *args]) == 0
    assert "models" not in json.loads(capsys.readouterr().out)


def test_digests_name_occupancy_only_where_its_checkpoint_is(tmp_path, monkeypatch, checkpoint):
    """Image-only records made before the occupancy model keep matching a resume: its
    digest is recorded only where its checkpoint exists."""
    from primitives.learned.checkpoint import digests

    monkeypatch.setenv("BT_SEARCH_MODELS", str(tmp_path))
    assert set(digests()) == {"segmenter", "recognizer", "gqcnn-pj", "gqcnn-suction"}
    (tmp_path / "occupancy.pt").write_bytes(checkpoint.read_bytes())
    assert digests()["occupancy"] is not None
