"""The learned action selector (issue 22 §2): ``choose_action`` scores every candidate of a
timestep with a model and performs the best. Its features never read the simulator's
hidden truth (the accessors raise while they are computed), its candidates are the trees'
own plans (the paper's rule over them is Largest-First + Pushing, step for step), a real
episode of trees/beyond/learned.yaml ends normally, the data set holds what the module doc says,
the choice follows the model's weights, and a missing checkpoint is one line, exit 2.
A tiny model trained here on 2 convex heaps stands in for models/selector.pt."""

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
from hidden_truth import guard_hidden_truth, guard_while_ticking

from bt_search.cli import main
from bt_search.language.loader import load_tree
from bt_search.language.registry import get_leaf
from bt_search.learning import selector as learn
from bt_search.leaves import selector as leaf_module
from bt_search.leaves.selector import FEATURES
from bt_search.run.episode import run_episode
from bt_search.run.state import FAILURE_MODES
from primitives.types import ObjectMask

torch = pytest.importorskip("torch")

S = py_trees.common.Status
BB = py_trees.blackboard.Blackboard
TREE = TREES / "beyond" / "learned.yaml"


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """Two logged episodes on training-split convex heaps of 5 or 6 objects."""
    out = tmp_path_factory.mktemp("selector") / "data"
    summary = learn.make_data(out, 2, 0, "train", objects="convex", sizes=(5, 6))
    assert summary["episodes"] == 2 and summary["decisions"] >= 2
    return out


@pytest.fixture(scope="module")
def checkpoint(data) -> Path:
    out = data.parent / "selector.pt"
    metrics = learn.train("selector", data, out, 1, "cpu", 0)
    assert metrics["transitions"] >= 2 and out.exists()
    return out


def test_the_data_hold_the_documented_fields(data):
    meta = json.loads((data / "meta.json").read_text())
    assert meta["kind"] == "selector" and meta["split"] == "train"
    assert meta["features"] == list(FEATURES) and meta["object_set"]["name"] == "convex"
    episodes = [json.loads(line) for line in (data / "episodes.jsonl").read_text().splitlines()]
    assert len(episodes) == 2
    for e in episodes:
        assert {"episode", "heap_seed", "heap_size", "behaviour", "epsilon", "success"} <= set(e)
        assert {"n_actions", "failure_mode", "actions", "decisions"} <= set(e)
        assert e["success"] or e["failure_mode"] in FAILURE_MODES
    a = np.load(data / "shard_000.npz")
    rows, decs = len(a["cand_decision"]), len(a["dec_id"])
    assert a["features"].shape == (rows, len(FEATURES)) and np.isfinite(a["features"]).all()
    for k in ("cand_primitive", "cand_object", "cand_quality", "cand_invalid"):
        assert a[k].shape == (rows,), k
    for k in ("dec_episode", "dec_step", "dec_chosen", "dec_executed", "dec_reward", "dec_v"):
        assert a[k].shape == (decs,), k
    assert set(a["cand_decision"]) == set(a["dec_id"]) == set(range(decs))
    exe = a["dec_executed"]
    # every executed action is one step of its episode, with the step's reward R_t
    assert exe.sum() == sum(e["n_actions"] for e in episodes) == a["ep_actions"].sum()
    assert np.isfinite(a["dec_reward"][exe]).all() and np.isnan(a["dec_reward"][~exe]).all()
    assert (a["dec_chosen"][exe] >= 0).all() and (a["dec_outcome"][exe] >= 0).all()
    # the rewards of an episode sum to its final v (1 on success) minus v_0
    for i, e in enumerate(episodes):
        mine = exe & (a["dec_episode"] == i)
        v0 = a["dec_v"][mine][np.argmin(a["dec_step"][mine])]
        assert a["dec_reward"][mine].sum() == pytest.approx(float(e["success"]) - v0, abs=1e-4)
        assert a["dec_last"][mine].sum() == 1


def test_the_data_are_a_function_of_the_seed(data, tmp_path):
    again = tmp_path / "again"
    learn.make_data(again, 2, 0, "train", objects="convex", sizes=(5, 6))
    a, b = np.load(data / "shard_000.npz"), np.load(again / "shard_000.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k


@pytest.fixture()
def guarded(monkeypatch):
    """Reading hidden truth raises while it is on: every object's pose and amodal mask,
    the ground truth's target id. While ``choose_action`` ticks, the poses of the visible
    objects may be read (the mesh planner plans a visible object's grasps at its pose),
    while the features are computed none."""
    state = guard_hidden_truth(monkeypatch, "the selector", target_id=True)
    state["features"] = 0
    features = leaf_module.candidate_features

    def guarded_features(*args, **kwargs):
        visible, state["visible"] = state["visible"], set()  # features: no pose at all
        state["features"] += 1
        try:
            return features(*args, **kwargs)
        finally:
            state["visible"] = visible

    monkeypatch.setattr(leaf_module, "candidate_features", guarded_features)
    guard_while_ticking(
        monkeypatch,
        state,
        get_leaf("choose_action"),
        visible=lambda leaf: {m.id for m in leaf.bb.masks},
    )
    return state


def test_the_guard_raises(guarded, convex_backend):
    """The guard can fail: with it on, a pose, an amodal mask and the target id raise."""
    b = convex_backend
    b.generate_heap(5, 11)
    gt = b.observe().ground_truth
    o = gt.objects[0]
    assert o.pose.shape == (4, 4) and gt.target_id is not None
    guarded["on"] = True
    for read, what in ((lambda: o.pose, "pose"), (lambda: o.amodal, "amodal")):
        with pytest.raises(AssertionError, match=what):
            read()
    with pytest.raises(AssertionError, match="target id"):
        _ = gt.target_id
    guarded["on"] = False


def test_a_ground_truth_episode_never_reads_hidden_truth(
    guarded, convex_backend, checkpoint, planner
):
    """trees/beyond/learned.yaml with ground truth on a heap whose target starts mostly hidden: the
    features are computed with every pose, amodal mask and the true target id raising (the
    leaf's planning may read only the visible objects' poses), and the episode ends with
    success or a known failure mode."""
    b = convex_backend
    heap = b.generate_heap(8, 4)
    assert heap.visible_fraction[heap.target] < 0.5
    tree = load_tree(TREE, {"model": str(checkpoint)})
    result = run_episode(tree, b, heap, 4, planner=planner)
    assert guarded["ticks"] >= 1 and guarded["features"] >= 1
    assert result.n_actions >= 1
    assert result.success or result.failure_mode in FAILURE_MODES, result.failure_message


def test_the_papers_rule_over_the_candidates_is_largest_first_push(convex_backend, planner):
    """The candidates are the trees' own plans: ranked by the paper's rule (the data's
    ``largest_first_push`` behaviour) they give trees/largest_first_push.yaml's episode,
    action for action."""
    b = convex_backend
    heap = b.generate_heap(8, 2)
    chooser = learn.RuleChooser("largest_first_push", np.random.default_rng(0))
    ours = run_episode(load_tree(TREE), b, heap, 2, planner, services={"action_chooser": chooser})
    paper = run_episode(load_tree(TREES / "largest_first_push.yaml"), b, heap, 2, planner)
    assert [(s.primitive, s.object, s.outcome) for s in ours.steps] == [
        (s.primitive, s.object, s.outcome) for s in paper.steps
    ]
    assert ours.success == paper.success and ours.n_actions >= 1


def _area_model(path: Path, sign: float, feature: str = "area") -> Path:
    """A fixed tiny selector whose Q grows with the candidate's visible area (sign +1) or
    falls with it (-1): one hidden unit reading ``area`` (or ``feature``)."""
    from primitives.learned.checkpoint import save
    from primitives.learned.selector import make_network

    net = make_network(len(FEATURES), (1,))
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.mlp[0].weight[0, FEATURES.index(feature)] = 1.0
        net.mlp[2].weight[0, 0] = sign
    config = {"n_features": len(FEATURES), "hidden": [1], "features": list(FEATURES)}
    return save(path, "selector", config, net.state_dict(), {"command": "test"})


def _look(b):
    """The first look at a convex heap of 6 (seed 3) and its true masks of 30 px or more."""
    b.generate_heap(6, 3)
    obs = b.observe()
    masks = tuple(
        m
        for m in (ObjectMask.from_mask(o.id, o.modal) for o in obs.ground_truth.objects)
        if m.area >= 30
    )
    return obs, masks


def test_the_choice_follows_the_models_weights(convex_backend, planner, episode_state, tmp_path):
    """The leaf takes the candidate its model ranks first: with Q rising with area, an
    action on the largest visible object; with Q falling, one on the smallest."""
    b = convex_backend
    obs, masks = _look(b)
    areas = {m.id: m.area for m in masks}
    assert len(set(areas.values())) == len(areas) >= 3
    chosen = {}
    for sign, name in ((1.0, "largest"), (-1.0, "smallest")):
        BB.set("/observation", obs)
        BB.set("/masks", masks)
        BB.set("/target_id", None)
        leaf = get_leaf("choose_action")(model=str(_area_model(tmp_path / f"{name}.pt", sign)))
        leaf.setup(backend=b, planner=planner)
        assert tick(leaf) == S.SUCCESS, leaf.feedback_message
        chosen[name] = BB.get("/action").object_id
    assert chosen["largest"] == max(areas, key=areas.get)
    assert chosen["smallest"] == min(areas, key=areas.get)


def test_min_quality_keeps_the_model_from_grasps_planned_below_it(
    convex_backend, planner, episode_state, tmp_path
):
    """A model that prefers the worst-planned grasp takes it; with ``min_quality`` above
    that grasp's quality the leaf takes the worst one at or above it instead, and with
    ``min_quality`` 1 it takes only a grasp of quality 1 or fails (``no_action``)."""
    b = convex_backend
    obs, masks = _look(b)
    worst = str(_area_model(tmp_path / "worst.pt", -1.0, "quality"))

    def choose(least: float):
        BB.set("/observation", obs)
        BB.set("/masks", masks)
        BB.set("/target_id", None)
        leaf = get_leaf("choose_action")(
            model=worst, min_quality=least, primitives=["suction", "parallel_jaw"]
        )
        leaf.setup(backend=b, planner=planner)
        return tick(leaf), BB.get("/action"), leaf

    status, lowest, _ = choose(0.0)
    assert status == S.SUCCESS
    status, above, _ = choose(lowest.quality + 1e-3)
    assert status == S.SUCCESS
    assert above.quality >= lowest.quality + 1e-3
    status, best, leaf = choose(1.0)  # only a grasp of quality 1, if any
    assert (status == S.FAILURE and best is None) or best.quality >= 1.0
    assert leaf.FAILURE_MODE == "no_action"


def test_the_discount_is_a_training_option(data, tmp_path, capsys):
    """train selector --gamma G: the Monte-Carlo targets are G^(actions after) x success, the
    checkpoint records G; --gamma is the selector's only, and in (0, 1]."""
    from primitives.learned.checkpoint import load

    tr = learn.Transitions(data)
    for g in (0.5, 0.9):
        y = tr.monte_carlo(g)
        for j in range(len(tr)):  # an executed action's target from the next one's
            n = tr.next[j]
            if not tr.last[j] and n >= 0:
                assert y[j] == pytest.approx(g * y[n])
            elif tr.last[j]:
                assert y[j] == tr.success[j]
    out = tmp_path / "g.pt"
    assert main(["train", "selector", "--data", str(data), "--gamma", "0.5", "--epochs", "1",
                 "--out", str(out)]) == 0  # fmt: skip
    capsys.readouterr()
    assert load(out, "selector")["meta"]["gamma"] == 0.5
    argv = ["train", "gqcnn-pj", "--data", str(data), "--gamma", "0.5", "--out", str(out)]
    assert main(argv) == 2
    assert "--gamma is for the selector" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "selector", "--data", str(data), "--gamma", "1.5", "--out", str(out)])
    assert "--gamma must be between 0 and 1" in capsys.readouterr().err


def test_the_composed_value_is_the_fixed_point_of_a_grasp_that_may_fail():
    """compose: Q = P L + (1 - P) gamma V with V the timestep's best Q, worked by hand; a
    push's P is 1, an invalid row has no part in V, and timesteps compose apart."""
    from primitives.learned.selector import compose

    # a push (L 0.4), a grasp that lifts half the time (L 0.9), one that never lifts
    lv, p, push = np.array([0.4, 0.9, 0.9]), np.array([0.2, 0.5, 0.0]), np.array([1, 0, 0])
    q, v = compose(lv, p, push, 0.5)
    # trying the grasp until it lifts: 0.45 / (1 - 0.5 x 0.5) = 0.6
    assert v.tolist() == pytest.approx([0.6])
    assert q.tolist() == pytest.approx([0.4, 0.6, 0.3])
    chance = np.where(push, 1, p)  # Q = P L + (1 - P) gamma max Q: the fixed point
    assert q == pytest.approx(chance * lv + (1 - chance) * 0.5 * q.max())
    q2, v2 = compose(lv, p, push, 0.5, valid=np.array([True, False, True]))
    assert v2.tolist() == pytest.approx([0.4]) and q2[2] == pytest.approx(0.2)
    both, vs = compose(np.r_[lv, lv], np.r_[p, p], np.r_[push, push], 0.5,
                       group=np.array([0, 0, 0, 1, 1, 1]),
                       valid=np.array([1, 1, 1, 1, 0, 1], bool))  # fmt: skip
    assert both.tolist() == pytest.approx([*q, *q2]) and vs.tolist() == pytest.approx([0.6, 0.4])


def test_a_composed_value_trains_and_the_leaf_chooses_by_it(
    data, convex_backend, planner, episode_state, tmp_path, capsys
):
    """train selector --value composed records its value and discount, and its scores are
    the composed Q of its network's L and the planned quality; the leaf with a composed
    model takes the candidate of the best composed Q. --value is the selector's only."""
    from primitives.learned.checkpoint import load, save
    from primitives.learned.selector import compose, load_selector

    out = tmp_path / "c.pt"
    argv = ["train", "selector", "--data", str(data), "--value", "composed", "--gamma", "0.6"]
    assert main([*argv, "--epochs", "1", "--out", str(out)]) == 0
    capsys.readouterr()
    blob = load(out, "selector")
    assert blob["config"]["value"] == "composed" and blob["config"]["gamma"] == 0.6

    def composed(model, x, gamma):
        with torch.inference_mode():
            lv = torch.sigmoid(model.net(torch.from_numpy(x))).double().numpy()
        col = FEATURES.index
        return compose(lv, x[:, col("quality")], x[:, col("push")] > 0.5, gamma)[0]

    model = load_selector(out)
    tr = learn.Transitions(data)
    d = tr.decision[0]
    x = tr.features[tr.first[d] : tr.first[d] + tr.count[d]]
    assert model.scores(x) == pytest.approx(composed(model, x, 0.6))

    area = load(_area_model(tmp_path / "area.pt", 1.0), "selector")
    config = {**area["config"], "value": "composed", "gamma": 0.7}
    path = save(tmp_path / "area_c.pt", "selector", config, area["state_dict"], {})
    obs, masks = _look(convex_backend)
    BB.set("/observation", obs)
    BB.set("/masks", masks)
    BB.set("/target_id", None)
    logged = []
    leaf = get_leaf("choose_action")(model=str(path))
    leaf.setup(backend=convex_backend, planner=planner, action_log=logged.append)
    assert tick(leaf) == S.SUCCESS, leaf.feedback_message
    (decision,) = logged
    q = composed(load_selector(path), decision.features, 0.7)
    assert decision.scores == pytest.approx(q) and decision.chosen == int(np.argmax(q))
    argv = ["train", "gqcnn-pj", "--data", str(data), "--value", "composed", "--out", str(out)]
    assert main(argv) == 2
    assert "--value is for the selector" in capsys.readouterr().err


def test_the_shipped_selector_plays_an_episode(tmp_path, capsys):
    """models/selector.pt ships (a training-split model): trees/beyond/learned.yaml runs a
    real episode in pybullet with it, without --set model=FILE."""
    from primitives.learned.checkpoint import default_path, load

    assert load(default_path("selector"), "selector")["meta"]["data"]["split"] == "train"
    args = ["run", str(TREE), "--heap-size", "5", "--seed", "2", "--objects", "convex"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    rec = json.loads((tmp_path / "result.json").read_text())
    assert rec["params"]["model"] == "" and rec["n_actions"] >= 1
    assert rec["success"] or rec["failure_mode"] in ("no_action", "step_limit", "target_lost")


@pytest.mark.parametrize("what", ["missing", "corrupt"])
def test_a_missing_or_corrupt_checkpoint_is_one_line_exit_2(what, tmp_path, capsys):
    path = tmp_path / "selector.pt"
    if what == "corrupt":
        path.write_bytes(b"not a checkpoint")
    args = ["run", str(TREE), "--heap-size", "4", "--seed", "1", "--objects", "convex"]
    assert main([*args, "--set", f"model={path}"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err
    assert ("no such model checkpoint" if what == "missing" else "not a readable") in err


def test_eval_compares_with_largest_first_push_on_the_same_heaps(checkpoint):
    m = learn.evaluate("selector", 1, 7, checkpoint, objects="convex", heap_size=5)
    assert m["split"] == "test" and m["learned"]["heaps"] == m["largest_first_push"]["heaps"] == 1
    p = m["paired"]
    assert p["both_solved"] + p["only_learned"] + p["only_baseline"] <= 1
    assert 0.0 <= p["mcnemar_p"] <= 1.0
    assert m["leaf_seconds_per_timestep"] is None or m["leaf_seconds_per_timestep"] > 0


def test_selector_only_options_are_refused_elsewhere(tmp_path, capsys):
    from bt_search.cli import main

    argv = ["data", "segmentation", "--count", "1", "--out", str(tmp_path / "d")]
    assert main([*argv, "--behaviour", "random"]) == 2
    assert "--behaviour is for selector data" in capsys.readouterr().err
    assert main([*argv, "--perception", "image"]) == 2
    assert "--perception is for selector data" in capsys.readouterr().err
    argv = ["data", "selector", "--count", "1", "--out", str(tmp_path / "s")]
    assert main([*argv, "--model", str(tmp_path / "none.pt")]) == 2
    assert "no such checkpoint" in capsys.readouterr().err
    assert main(["eval", "segmenter", "--perception", "image"]) == 2
    assert "--perception is for the selector" in capsys.readouterr().err
    assert not (tmp_path / "d").exists() and not (tmp_path / "s").exists()


def test_with_images_the_memory_features_follow_each_action_by_place(convex_backend):
    """With images a mask id names one look's segment only, so ``failed_here``,
    ``pushed_here`` and ``acted_last`` follow an earlier action by its place: a failed jaw
    grasp at one object's centre counts on the mask there (whatever id that mask had when
    the grasp was made), a push on the mask where its tool stopped, and a grasp that lifted
    its object counts on nothing. With ground truth the same steps count by their ids."""
    import dataclasses

    from bt_search.leaves.selector import Candidate
    from bt_search.run.state import StepRecord
    from primitives.geometry import deproject_depth
    from primitives.types import ParallelJawGrasp, Push, SuctionGrasp

    b = convex_backend
    b.generate_heap(6, 3)
    obs = b.observe()
    gt = [o for o in obs.ground_truth.objects if o.modal.sum() >= 200][:3]
    assert len(gt) == 3
    points = deproject_depth(obs.depth, obs.K, obs.T_world_camera)

    def place(o):  # the world point under the pixel of the mask nearest its centroid
        vv, uu = np.nonzero(o.modal)
        k = int(np.argmin((vv - vv.mean()) ** 2 + (uu - uu.mean()) ** 2))
        return tuple(float(x) for x in points[vv[k], uu[k]])

    a, p, lifted = (place(o) for o in gt)
    steps = [
        StepRecord("parallel_jaw", gt[0].id, 0.4, "nothing", 0.0, False, mask=7,
                   action=ParallelJawGrasp(7, a, (1.0, 0.0, 0.0), (0.0, 0.0, -1.0), 0.03)),
        StepRecord("suction", gt[2].id, 0.9, "lifted", 0.0, False, mask=8,
                   action=SuctionGrasp(8, lifted, (0.0, 0.0, -1.0))),
        StepRecord("push", gt[1].id, 1.0, "moved", 0.0, False, mask=9,
                   action=Push(9, (p[0] - 0.05, p[1], p[2]), p)),
    ]  # fmt: skip
    # this look's masks carry other ids than the look the steps were made on
    masks = [ObjectMask.from_mask(10 + k, o.modal) for k, o in enumerate(gt)]
    cands = [Candidate("push", m.id, 1.0) for m in masks]
    col = {n: FEATURES.index(n) for n in ("failed_here", "pushed_here", "acted_last")}
    image_obs = dataclasses.replace(obs, ground_truth=None)
    rows = leaf_module.candidate_features(image_obs, masks, None, cands, steps, 6, 1)
    assert rows[:, col["failed_here"]].tolist() == [1, 0, 0]
    assert rows[:, col["pushed_here"]].tolist() == [0, 1, 0]
    assert rows[:, col["acted_last"]].tolist() == [0, 1, 0]
    # ground truth: ids persist, and the steps' ids (7, 8, 9 as masks) are objects here
    gt_steps = [dataclasses.replace(s, mask=None) for s in steps]
    gt_masks = [ObjectMask.from_mask(o.id, o.modal) for o in gt]
    gt_cands = [Candidate("push", m.id, 1.0) for m in gt_masks]
    rows = leaf_module.candidate_features(obs, gt_masks, None, gt_cands, gt_steps, 6, 1)
    assert rows[:, col["failed_here"]].tolist() == [1, 0, 0]
    assert rows[:, col["pushed_here"]].tolist() == [0, 1, 0]
    assert rows[:, col["acted_last"]].tolist() == [0, 1, 0]


def test_image_data_logged_without_the_memory_by_place_are_refused(data, tmp_path):
    """Image selector data from before the memory was kept by place (its features were 0
    there) are refused in one line naming the set; ground-truth data need no such stamp."""
    import shutil

    from bt_search.errors import UsageError

    old = tmp_path / "old_image"
    shutil.copytree(data, old)
    meta = json.loads((old / "meta.json").read_text())
    meta["perception"] = "image"
    meta.pop("memory", None)
    (old / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(UsageError, match="before the episode's memory was kept by place") as e:
        learn.Transitions(old)
    assert str(old) in str(e.value) and "\n" not in str(e.value)
    meta["memory"] = learn.MEMORY
    (old / "meta.json").write_text(json.dumps(meta))
    assert len(learn.Transitions(old)) == len(learn.Transitions(data))
