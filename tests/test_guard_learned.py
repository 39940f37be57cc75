"""Guards on the learned models (issue 23): checkpoints of the wrong kind, version or
format are refused in one line; the recognizer applies the view rule and logit bias its
checkpoint chose, and scores against the views it is given; the GQ-CNNs infer in eval
mode, apply their checkpoint's calibration, keep suction within 45 degrees of the camera
and avoid the neighbourhood of a failed grasp. Each test fails with a one-line breakage
listed in benchmarks/mutation_check.py (section ``perception``). Nothing is trained:
the shipped checkpoints in models/ are loaded (and re-saved with other metadata)."""

from __future__ import annotations

# first: importing primitives pins the CPU kernels before numpy loads
import primitives  # noqa: F401

# isort: split

import dataclasses
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from backends.pybullet.backend import PybulletBackend  # noqa: E402
from bt_search.cli import main  # noqa: E402
from bt_search.run.perception import Perception  # noqa: E402
from primitives.learned import checkpoint  # noqa: E402
from primitives.learned import gqcnn as gq  # noqa: E402
from primitives.learned.checkpoint import CheckpointError, default_path  # noqa: E402
from primitives.learned.recognizer import load_recognizer  # noqa: E402
from primitives.learned.segmenter import load_segmenter  # noqa: E402
from primitives.types import ObjectMask  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _resave(tmp, kind: str, name: str, **meta) -> object:
    """The shipped ``kind`` checkpoint saved again with ``meta`` changed (None: removed)."""
    blob = checkpoint.load(default_path(kind), kind)
    new = {k: v for k, v in {**blob["meta"], **meta}.items() if v is not None}
    return checkpoint.save(tmp / name, kind, blob["config"], blob["state_dict"], new)


def _one_line_error(args: list[str], capsys) -> str:
    """Run ``bt-search ARGS``: exit status 2 and one line on stderr, which is returned."""
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


# -- checkpoints --------------------------------------------------------------------------
def test_a_checkpoint_of_another_kind_is_refused(capsys):
    seg = default_path("segmenter")
    err = _one_line_error(["eval", "recognizer", "--count", "1", "--checkpoint", str(seg)], capsys)
    assert f"{seg}: holds a 'segmenter' model, not a 'recognizer'" in err
    pj = default_path("gqcnn-pj")
    with pytest.raises(CheckpointError) as e:
        gq.load_gqcnn(pj, "gqcnn-suction")
    assert str(e.value) == f"{pj}: holds a 'gqcnn-pj' model, not a 'gqcnn-suction'"
    with pytest.raises(CheckpointError, match="holds a 'recognizer' model, not a 'segmenter'"):
        load_segmenter(default_path("recognizer"))


def test_a_checkpoint_of_another_version_or_format_is_refused(tmp_path, capsys):
    blob = checkpoint.load(default_path("gqcnn-pj"), "gqcnn-pj")
    later = tmp_path / "later.pt"
    torch.save({**blob, "version": 2}, later)
    err = _one_line_error(["eval", "gqcnn-pj", "--count", "1", "--checkpoint", str(later)], capsys)
    assert f"{later}: checkpoint format version 2, this build reads 1" in err
    other = tmp_path / "other.pt"
    torch.save({k: v for k, v in blob.items() if k != "format"}, other)
    with pytest.raises(CheckpointError) as e:
        gq.load_gqcnn(other, "gqcnn-pj")
    assert str(e.value) == f"{other}: not a bt_search model checkpoint"
    no_meta = tmp_path / "no_meta.pt"
    torch.save({k: v for k, v in blob.items() if k != "meta"}, no_meta)
    with pytest.raises(CheckpointError, match="checkpoint has no meta"):
        gq.load_gqcnn(no_meta, "gqcnn-pj")


def test_weights_that_do_not_fit_are_a_one_line_error(tmp_path, capsys):
    blob = checkpoint.load(default_path("gqcnn-pj"), "gqcnn-pj")
    narrow = checkpoint.save(
        tmp_path / "narrow.pt", "gqcnn-pj", {**blob["config"], "width": 8}, blob["state_dict"], {}
    )
    err = _one_line_error(["eval", "gqcnn-pj", "--count", "1", "--checkpoint", str(narrow)], capsys)
    assert f"{narrow}: weights do not fit the gqcnn-pj network" in err


# -- the recognizer -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def scenes():
    """Two image-only observations of different heaps (different targets) of the concave
    set, which the shipped recognizer was trained on, and the masks of each one's visible
    objects."""
    out = []
    with PybulletBackend(perception="image", target_views=5, object_set="concave") as b:
        for seed in (3, 5):
            b.generate_heap(6, seed)
            obs = b.observe_with_truth()
            masks = [o.modal for o in obs.ground_truth.objects if o.modal.sum() >= 100]
            out.append((dataclasses.replace(obs, ground_truth=None), masks))
    return out


def test_the_view_rule_a_checkpoint_chose_is_the_one_applied(scenes, tmp_path):
    """A mask's score is the max or the mean of its pair scores over the views, as the
    checkpoint says (the paper's max where it says nothing); the shipped one says max."""
    shipped = checkpoint.load(default_path("recognizer"), "recognizer")["meta"]["combine"]
    assert load_recognizer(default_path("recognizer")).combine == shipped == "max"
    spread = 0.0
    for rule in ("max", "mean", None):
        # bias 0: the target's pair scores spread between 0.5 and 1 (views disagree)
        ckpt = _resave(tmp_path, "recognizer", f"{rule}.pt", combine=rule, logit_bias=0.0)
        model = load_recognizer(ckpt)
        for obs, masks in scenes:
            pair = model.pair_scores(obs.rgb, masks, obs.target_views)
            want = pair.mean(axis=1) if rule == "mean" else pair.max(axis=1)
            np.testing.assert_allclose(model.scores(obs.rgb, masks, obs.target_views), want)
            spread = max(spread, float((pair.max(axis=1) - pair.mean(axis=1)).max()))
    assert spread > 0.05  # the two rules give other scores here


def test_the_checkpoints_logit_bias_shifts_every_pair_score(scenes, tmp_path):
    obs, masks = scenes[1]
    pairs = {}
    for bias in (0.0, 2.5):
        model = load_recognizer(_resave(tmp_path, "recognizer", f"b{bias}.pt", logit_bias=bias))
        pairs[bias] = model.pair_scores(obs.rgb, masks, obs.target_views)
    finite = np.ones(pairs[0.0].shape, bool)
    for p in pairs.values():
        finite &= (p > 1e-12) & (p < 1 - 1e-9)
    assert finite.sum() >= 8
    logit = {b: np.log(p[finite]) - np.log1p(-p[finite]) for b, p in pairs.items()}
    np.testing.assert_allclose(logit[2.5] - logit[0.0], 2.5, atol=1e-3)


def test_an_unknown_view_rule_is_a_one_line_error(tmp_path, capsys):
    bad = _resave(tmp_path, "recognizer", "median.pt", combine="median")
    err = _one_line_error(["eval", "recognizer", "--count", "1", "--checkpoint", str(bad)], capsys)
    assert f"{bad}: unknown view rule 'median'" in err


def test_a_recognizer_scores_against_the_views_it_is_given(scenes):
    """One model (as a bench worker keeps it) scoring one heap's views and then
    another's gives the second the scores a fresh model gives it."""
    (obs_a, masks_a), (obs_b, masks_b) = scenes
    model = load_recognizer(default_path("recognizer"))
    first = model.scores(obs_a.rgb, masks_a, obs_a.target_views)
    second = model.scores(obs_b.rgb, masks_b, obs_b.target_views)
    fresh = load_recognizer(default_path("recognizer"))
    assert second == fresh.scores(obs_b.rgb, masks_b, obs_b.target_views)
    # the comparison can fail: the first heap's views score the second heap otherwise
    stale = fresh.scores(obs_b.rgb, masks_b, obs_a.target_views)
    assert max(abs(x - y) for x, y in zip(second, stale, strict=True)) > 0.05
    assert first == model.scores(obs_a.rgb, masks_a, obs_a.target_views)


def test_a_checkpoint_given_to_perception_is_the_one_used(scenes, tmp_path):
    """``Perception(checkpoints=...)`` uses that file even after the shipped model was
    loaded in the same process (models are kept per file, not per kind)."""
    obs, masks = scenes[0]
    objs = tuple(ObjectMask.from_mask(i, m) for i, m in enumerate(masks))
    shipped = Perception().scores(obs, objs, "siamese")
    other = _resave(tmp_path, "recognizer", "mean.pt", combine="mean")
    got = Perception(checkpoints={"recognizer": other}).scores(obs, objs, "siamese")
    assert got == load_recognizer(other).scores(obs.rgb, masks, obs.target_views)
    assert got != shipped


# -- the GQ-CNNs --------------------------------------------------------------------------
def _look(backend):
    """An observation of a heap of six without its ground truth, and its objects' masks."""
    backend.generate_heap(6, 3)
    truth = backend.observe()
    masks = tuple(ObjectMask.from_mask(o.id, o.modal) for o in truth.ground_truth.objects)
    return dataclasses.replace(truth, ground_truth=None), masks


@pytest.mark.parametrize("kind", gq.KINDS)
def test_gqcnn_inference_is_deterministic_and_calibrated(kind, tmp_path, backend):
    """A loaded GQ-CNN runs in eval mode (no dropout: the same inputs, the same
    qualities) and maps its probabilities through its checkpoint's calibration."""
    policy = gq.load_gqcnn(default_path(kind), kind)
    obs, masks = _look(backend)
    for m in sorted(masks, key=lambda m: -m.area):
        if policy.plan(obs.depth, obs.K, obs.T_world_camera, m.mask, m.id)[0] is not None:
            break
    img, cand = policy.last[:2]  # the candidates of a real plan: the network's inputs
    crops, scal = (gq.jaw_inputs if kind == "gqcnn-pj" else gq.suction_inputs)(img, cand)
    q = policy.predict(crops, scal)
    np.testing.assert_array_equal(q, policy.predict(crops, scal))
    raw = gq.load_gqcnn(_resave(tmp_path, kind, "raw.pt", calibration=None), kind)
    cal = tuple(checkpoint.load(default_path(kind), kind)["meta"]["calibration"])
    p = raw.predict(crops, scal)
    np.testing.assert_allclose(q, gq.calibrated(p, cal), rtol=1e-12)
    assert not np.allclose(q, p, rtol=0.05, atol=0)  # the calibration moves these scores


def _rays(camera) -> tuple[np.ndarray, np.ndarray]:
    """The camera's centre (3,) and each pixel's world ray (H,W,3), unit camera depth."""
    K, T = camera.K, camera.T_world_camera
    v, u = np.mgrid[: camera.height, : camera.width].astype(float)
    r = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    return T[:3, 3], r @ T[:3, :3].T


def _boxes(camera, boxes: list[tuple]) -> tuple[np.ndarray, np.ndarray]:
    """Depth image of axis-aligned boxes (x0, x1, y0, y1, z0, z1) standing on the floor
    z = 0 (ray-box intersection: tops and sides), and the label of each pixel (0: floor,
    i: box i, 1-based)."""
    o, r = _rays(camera)
    depth = -o[2] / r[..., 2]
    label = np.zeros(depth.shape, int)
    for i, (x0, x1, y0, y1, z0, z1) in enumerate(boxes, 1):
        lo, hi = np.array([x0, y0, z0]), np.array([x1, y1, z1])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - o) / r, (hi - o) / r
        near = np.nanmax(np.minimum(t1, t2), axis=-1)
        far = np.nanmin(np.maximum(t1, t2), axis=-1)
        hit = (near <= far) & (far > 0) & (near < depth)
        depth[hit], label[hit] = near[hit], i
    return depth.astype(np.float32), label


def test_no_jaw_grasp_whose_fingers_land_on_a_neighbour(backend):
    """A 2 x 6 cm box, 3 cm tall, is grasped across its width alone; with 6 cm walls
    1.2 cm from each side (the fingers of the 4 cm opening would land on them) no jaw
    grasp is planned."""
    policy = gq.load_gqcnn(default_path("gqcnn-pj"), "gqcnn-pj")
    cam = backend.camera
    box = (-0.01, 0.01, -0.03, 0.03, 0.0, 0.03)
    walls = [(-0.04, -0.022, -0.05, 0.05, 0.0, 0.06), (0.022, 0.04, -0.05, 0.05, 0.0, 0.06)]
    depth, label = _boxes(cam, [box])
    g, why = policy.plan(depth, cam.K, cam.T_world_camera, label == 1, 1, seed=0)
    assert g is not None, why
    assert abs(g.axis[0]) > 0.9 and 0.02 < g.width <= 0.05  # across the box's width
    depth, label = _boxes(cam, [box, *walls])
    g, why = policy.plan(depth, cam.K, cam.T_world_camera, label == 1, 1, seed=0)
    assert g is None and "collide" in why, g


def test_the_suction_tool_does_not_run_into_a_tall_neighbour(backend):
    """On a slope facing a 15 cm wall 3.5 or 5 cm away (beyond the GQ-CNN's 6 cm crop)
    the suction tool, 15 cm long along the approach, never passes through the wall: the
    policy takes a point whose tool clears it (its axis stays 5 mm or more away; the
    check samples the tool's surface, so its rim may graze the wall)."""
    policy = gq.load_gqcnn(default_path("gqcnn-suction"), "gqcnn-suction")
    cam = backend.camera
    o, r = _rays(cam)
    for tilt in (30.0, 35.0, 40.0):
        for wall_x in (0.035, 0.05):
            wall = (wall_x, wall_x + 0.03, -0.1, 0.1, 0.0, 0.15)
            depth, label = _boxes(cam, [wall])
            s = -math.tan(math.radians(tilt))  # z = 4 cm + s x: it faces the wall (+x)
            t = (0.04 + s * o[0] - o[2]) / (r[..., 2] - s * r[..., 0])
            p = o + t[..., None] * r
            slope = (np.abs(p[..., 0]) < 0.03) & (np.abs(p[..., 1]) < 0.03) & (p[..., 2] > 0)
            slope &= (label == 0) & (t < depth)
            depth[slope] = t[slope]
            g, why = policy.plan(depth, cam.K, cam.T_world_camera, slope, 1, seed=0)
            assert g is not None, why
            axis, p0 = -np.asarray(g.approach), np.asarray(g.point)
            gap = min(
                math.hypot(max(wall[0] - q[0], 0.0, q[0] - wall[1]), max(q[2] - wall[5], 0.0))
                for q in (p0 + k * axis for k in np.linspace(0.02, 0.15, 100))
            )
            assert gap >= 0.005, (tilt, wall_x, gap)


def _ramp(camera, tilt_deg: float, half: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """Depth image (camera of the simulated bin) of a plane tilted ``tilt_deg`` about
    world y through (0, 0, 4 cm), cut to |x|, |y| < half above the floor; its mask."""
    K, T = camera.K, camera.T_world_camera
    H, W = camera.height, camera.width
    v, u = np.mgrid[:H, :W].astype(float)
    r = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    r = r @ T[:3, :3].T
    o = T[:3, 3]
    depth = -o[2] / r[..., 2]  # the floor, z = 0
    s = math.tan(math.radians(tilt_deg))
    t = (0.04 + s * o[0] - o[2]) / (r[..., 2] - s * r[..., 0])
    p = o + t[..., None] * r
    mask = (np.abs(p[..., 0]) < half) & (np.abs(p[..., 1]) < half) & (p[..., 2] > 0)
    depth[mask] = t[mask]
    return depth.astype(np.float32), mask


def test_suction_approaches_within_45_degrees_of_the_camera(backend):
    """On planes tilted 20 to 55 degrees the suction policy never approaches more than
    45 degrees off vertical (on the steep ones it finds flatter points near the foot)."""
    policy = gq.load_gqcnn(default_path("gqcnn-suction"), "gqcnn-suction")
    cam = backend.camera
    for tilt in (20.0, 40.0, 47.0, 50.0, 55.0):
        depth, mask = _ramp(cam, tilt)
        g, why = policy.plan(depth, cam.K, cam.T_world_camera, mask, 1, seed=0)
        assert g is not None, why
        off = math.degrees(math.acos(-g.approach[2]))
        assert off <= 45.0 + 1e-6, (tilt, off)
        if tilt <= 40.0:  # a plane gentler than 45 degrees: sucked along its normal
            assert off == pytest.approx(tilt, abs=0.5)


def test_a_failed_grasps_neighbourhood_is_avoided_when_replanning(backend, planner):
    """The image planner, asked again on the same look with a failed grasp's point
    excluded, plans a grasp more than 1 cm from it (docs: within 1 cm is not chosen)."""
    obs, masks = _look(backend)
    planner.observe_masks(obs, masks)
    near = 0
    replanned = 0
    for m in sorted(masks, key=lambda m: -m.area)[:3]:
        for policy, where in (("suction", "point"), ("parallel_jaw", "center")):
            g, _ = planner.grasp(obs, m.id, policy, planner="image")
            if g is None:
                continue
            p = np.asarray(getattr(g, where))
            again, _ = planner.grasp(obs, m.id, policy, planner="image", exclude=(tuple(p),))
            if again is None:
                continue
            replanned += 1
            d = float(np.linalg.norm(np.asarray(getattr(again, where)) - p))
            assert d > 0.01, (m.id, policy, d)
            near += d < 0.02
    assert replanned >= 3 and near >= 1  # some replans land just beyond the 1 cm
