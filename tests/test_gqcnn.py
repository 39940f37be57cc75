"""GQ-CNNs: grasp data, the networks, training, checkpoints and the image grasp planner."""

from __future__ import annotations

# first: importing primitives pins the CPU kernels before numpy loads
import primitives  # noqa: F401

# isort: split

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from bt_search.errors import SearchError, UsageError  # noqa: E402
from bt_search.learning import data as ds  # noqa: E402
from bt_search.learning import grasps  # noqa: E402
from bt_search.run import planning  # noqa: E402
from primitives.learned import checkpoint  # noqa: E402
from primitives.learned import gqcnn as gq  # noqa: E402
from primitives.types import ObjectMask  # noqa: E402

KINDS = ("gqcnn-pj", "gqcnn-suction")
SMALL = {"pj": (8, 4), "suction": (8, 4)}


@pytest.fixture(scope="module")
def scene_backend():
    torch.set_num_threads(1)
    b = ds.scene_backend("train")
    yield b
    b.close()


def _samples(b, seed: int) -> dict[str, np.ndarray]:
    labeller = grasps.Labeller()
    parts: dict[str, list[np.ndarray]] = {}
    for i, bb, obs in ds.scenes(1, seed, "train", sizes=(4, 4), backend=b):
        for k, v in grasps.scene_samples(bb, obs, i, seed, labeller, per_object=SMALL).items():
            parts.setdefault(k, []).extend(v)
    return grasps._collect(parts)


def test_grasp_data_is_deterministic(scene_backend):
    a = _samples(scene_backend, 7)
    b = _samples(scene_backend, 7)
    assert set(a) == set(b)
    assert len(a["pj_label"]) > 0 and len(a["suction_label"]) > 0
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert a["pj_crops"].shape[1:] == (gq.CROP, gq.CROP)
    assert np.isfinite(a["pj_crops"].astype(float)).all()
    # the labels are the thresholded mesh qualities
    np.testing.assert_array_equal(
        a["suction_label"], (a["suction_quality"] >= grasps.LABEL_THRESHOLD).astype(np.uint8)
    )
    # the segment's mask on each crop: a suction point lies inside its segment, a jaw's
    # centre (between the fingers, on the object) nearly always; the rim of a crop rarely
    c = gq.CROP // 2
    for p, inside in (("suction", 0.99), ("pj", 0.8)):
        m = a[f"{p}_masks"]
        assert m.shape == a[f"{p}_crops"].shape and m.dtype == np.uint8
        centre = m[:, c - 1 : c + 1, c - 1 : c + 1].mean(axis=(1, 2)) / 255
        assert (centre > 0.5).mean() >= inside, (p, (centre > 0.5).mean())
        assert m.mean() / 255 < 0.9 and m.max() == 255


def test_mask_crops_share_the_depth_crops_squares():
    """A raised square seen in a rotated, scaled depth crop sits where its mask's crop
    is: the two channels of a crop are aligned pixel for pixel."""
    H = W = 160
    depth = np.full((H, W), 0.70, np.float32)
    mask = np.zeros((H, W), bool)
    mask[60:100, 70:95] = True
    depth[mask] = 0.66
    K = np.array([[500.0, 0, W / 2], [0, 500.0, H / 2], [0, 0, 1]])
    img = gq.DepthImage(depth, K, np.eye(4))
    u, v = np.array([80.0, 75.0]), np.array([85.0, 62.0])
    theta, ref = np.array([0.7, -1.2]), np.array([0.66, 0.66])
    d = gq.crops_at(img, u, v, theta, ref, 0.08)
    m = gq.mask_crops_at(img, mask, u, v, theta, ref, 0.08)
    assert m.shape == d.shape and m.min() >= 0.0 and m.max() <= 1.0
    for k in range(2):
        raised, masked = d[k] < 0.65, m[k] > 0.5  # the square: 0, the floor: +1.33
        iou = (raised & masked).sum() / (raised | masked).sum()
        assert masked.sum() > 30 and iou > 0.9, (k, iou)
    assert len(gq.mask_crops_at(img, mask, u[:0], v[:0], theta[:0], ref[:0], 0.08)) == 0


@pytest.mark.parametrize("kind", KINDS)
def test_forward_shapes(kind):
    net = gq.make_network(kind).eval()
    x = torch.zeros(5, 1, gq.CROP, gq.CROP)
    s = torch.zeros(5, gq.N_SCALARS[kind])
    assert tuple(net(x, s).shape) == (5, 2)
    params = sum(p.numel() for p in net.parameters())
    assert params < 200_000  # compact: a few hundred kB on disk


def _synthetic(kind: str, n: int = 600, seed: int = 0) -> dict[str, np.ndarray]:
    """Crops whose label is whether their centre is raised (learnable in a few epochs)."""
    rng = np.random.default_rng(seed)
    p = grasps.KIND_PREFIX[kind]
    crops = rng.normal(0, 0.3, (n, gq.CROP, gq.CROP)).astype(np.float32)
    y = rng.random(n) < 0.3
    crops[y, 12:20, 12:20] -= 1.5
    return {
        f"{p}_crops": crops.astype(np.float16),
        f"{p}_scalars": rng.random((n, gq.N_SCALARS[kind])).astype(np.float32),
        f"{p}_label": y.astype(np.uint8),
        f"{p}_quality": y.astype(np.float32),
        f"{p}_scene": (np.arange(n) // 20).astype(np.int32),
    }


def test_training_lowers_the_loss_and_learns_the_labels():
    """``grasps.fit`` on three seeds (its own and the data's): the training loss falls and
    the held-out scenes are classified, each seed by a margin. Measured on this CPU,
    pinned and with ATen's avx2 kernels: last / first epoch loss 0.13-0.49 over 8 seeds,
    balanced accuracy 1.0; it passes under every setting of ``benchmarks/cpu_variants.py``.
    With the optimiser step skipped, the labels shuffled or the outputs detached the loss
    stays at 1.0x (docs/perception.md)."""
    kind = "gqcnn-suction"
    ratios, accuracy = [], []
    for seed in range(3):
        net, config, metrics = grasps.fit(
            kind, _synthetic(kind, 400, seed), epochs=3, seed=seed, threads=1,
            settings={"batch": 64},
        )  # fmt: skip
        losses = [h["train_loss"] for h in metrics["history"]]
        ratios.append(losses[-1] / losses[0])
        accuracy.append(metrics["history"][-1]["balanced_accuracy"])
    assert max(ratios) < 0.8 and float(np.mean(ratios)) < 0.5, ratios
    assert min(accuracy) > 0.8, accuracy


def test_a_mask_channel_is_seen_when_asked_for():
    """Labels that only the mask channel carries (the depth is noise): a network trained
    with ``inputs="depth+mask"`` learns them and one trained on the depth cannot; the
    two-channel checkpoint loads as a policy that stacks the channels itself."""
    kind = "gqcnn-pj"
    rng = np.random.default_rng(3)
    n = 600
    data = _synthetic(kind, n, 3)
    data["pj_crops"] = rng.normal(0, 0.3, (n, gq.CROP, gq.CROP)).astype(np.float16)
    y = data["pj_label"].astype(bool)
    masks = np.zeros((n, gq.CROP, gq.CROP), np.uint8)
    masks[:, :, :16] = 255  # the segment on the left half ...
    masks[y] = 0
    masks[y, 8:24, 8:24] = 255  # ... or a square in the middle for the good ones
    data["pj_masks"] = masks
    acc = {}
    for inputs in ("depth", "depth+mask"):
        net, config, metrics = grasps.fit(
            kind, data, epochs=3, seed=0, threads=1, settings={"batch": 64, "inputs": inputs}
        )
        acc[inputs] = metrics["history"][-1]["balanced_accuracy"]
    assert acc["depth+mask"] > 0.9 and acc["depth"] < 0.7, acc
    assert config == {"width": 16, "hidden": 128, "channels": 2}
    assert gq.channels_of(net) == 2
    X = grasps.network_inputs(data, "pj", "depth+mask")
    assert X.shape == (n, 2, gq.CROP, gq.CROP)
    with pytest.raises(UsageError, match="no pj_masks"):
        grasps.network_inputs({"pj_crops": data["pj_crops"]}, "pj", "depth+mask")


def test_a_two_channel_policy_scores_its_candidates_with_their_masks(tmp_path):
    """A checkpoint of two channels plans on a box seen from above: every candidate it
    scored got the network's probability of its depth crop stacked with the segment's
    mask cut on the same square."""
    torch.manual_seed(1)
    H, W = 120, 160
    depth = np.full((H, W), 0.70, np.float32)
    mask = np.zeros((H, W), bool)
    mask[45:75, 60:100] = True  # a 5 cm high box, about 4 x 5 cm
    depth[mask] = 0.65
    K = np.array([[500.0, 0, W / 2], [0, 500.0, H / 2], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down from 0.7 m
    T[2, 3] = 0.7
    for kind in KINDS:
        net = gq.make_network(kind, channels=2).eval()
        config = {"width": 16, "hidden": 128, "channels": 2}
        path = checkpoint.save(tmp_path / f"{kind}.pt", kind, config, net.state_dict(), {})
        policy = gq.load_gqcnn(path, kind)
        assert policy.channels == 2
        g, why = policy.plan(depth, K, T, mask, 3, 0.0, seed=0)
        assert g is not None, why
        img, cand, q, _ = policy.last
        scored = np.flatnonzero(q >= 0)
        assert len(scored) > 10
        c = cand.take(scored)
        crops, scal = (gq.jaw_inputs if kind == "gqcnn-pj" else gq.suction_inputs)(img, c)
        x = gq.stacked(crops, gq.mask_inputs(img, c, mask))
        np.testing.assert_allclose(q[scored], policy.predict(x, scal), rtol=1e-6)


def test_rollout_calibration_recovers_platt_parameters():
    rng = np.random.default_rng(0)
    p = rng.uniform(0.01, 0.99, 4000)
    truth = (0.5, -1.0)
    success = rng.random(4000) < gq.calibrated(p, truth)
    a, b = grasps.fit_calibration(list(zip(p, success, strict=True)))
    assert abs(a - 0.5) < 0.1 and abs(b + 1.0) < 0.15
    q = gq.calibrated(np.array([0.1, 0.5, 0.9]), (a, b))
    assert np.all(np.diff(q) > 0)  # monotone: the CEM's choice does not change


def test_checkpoint_round_trip(tmp_path):
    kind = "gqcnn-pj"
    torch.manual_seed(0)
    net = gq.make_network(kind).eval()
    path = checkpoint.save(
        tmp_path / "pj.pt", kind, {"width": 16, "hidden": 128}, net.state_dict(), {"note": "x"}
    )
    policy = gq.load_gqcnn(path, kind)
    data = _synthetic(kind, 20)
    crops, scal = data["pj_crops"].astype(np.float32), data["pj_scalars"]
    with torch.no_grad():
        expected = torch.softmax(net(torch.from_numpy(crops[:, None]), torch.from_numpy(scal)), 1)
    np.testing.assert_allclose(policy.predict(crops, scal), expected[:, 1].numpy(), rtol=1e-6)
    assert policy.meta == {"note": "x"}
    with pytest.raises(checkpoint.CheckpointError, match="gqcnn-suction"):
        gq.load_gqcnn(path, "gqcnn-suction")


def test_shipped_checkpoints_plan_a_grasp_a_rollout_executes(backend):
    """The shipped networks plan through GraspPlanner (planner: image, no ground truth) on
    the object's mask, and the backend lifts the object with the planned grasp."""
    for kind in KINDS:
        assert checkpoint.default_path(kind).stat().st_size < 5_000_000
    backend.generate_heap(4, 11)
    truth = backend.observe_with_truth()
    obs = dataclasses.replace(truth, ground_truth=None)
    masks = tuple(ObjectMask.from_mask(o.id, o.modal) for o in truth.ground_truth.objects)
    planner = planning.GraspPlanner()
    planner.observe_masks(obs, masks)
    lifted = 0
    for m in sorted(masks, key=lambda m: -m.area)[:2]:
        for policy in ("suction", "parallel_jaw"):
            g, why = planner.grasp(obs, m.id, policy, planner="image")
            assert g is None or 0.0 <= g.quality <= 1.0
            if g is None:
                assert why
                continue
            assert g.object_id == m.id
            backend.reset(backend.heap)
            backend.start(g)
            r = backend.poll()
            assert r.touched == m.id, r.message
            lifted += r.lifted == m.id
    assert lifted >= 1


def test_missing_or_corrupt_checkpoint_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("BT_SEARCH_MODELS", str(tmp_path))
    monkeypatch.setattr(planning, "_GQCNN", {})
    with pytest.raises(SearchError) as e:
        planning.gqcnn_policy("suction")
    msg = str(e.value)
    assert str(tmp_path / "gqcnn_suction.pt") in msg and "\n" not in msg
    (tmp_path / "gqcnn_pj.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(SearchError) as e:
        planning.gqcnn_policy("parallel_jaw")
    msg = str(e.value)
    assert str(tmp_path / "gqcnn_pj.pt") in msg and "\n" not in msg
    # the command line says the same in one line, without a traceback
    from bt_search.cli import main

    bad = tmp_path / "gqcnn_pj.pt"
    assert main(["eval", "gqcnn-pj", "--checkpoint", str(bad)]) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(bad) in err, err


def test_run_width_is_the_segment_width_along_the_jaw_axis():
    """run_width: the width (m) of the mask through a jaw candidate's centre along its
    axis, at the candidate's depth: a 40 px by 20 px block seen at 0.6 m with fx 500 is
    0.048 m wide along u and 0.024 m along v."""
    from primitives.learned.gqcnn.sampler import JawCandidates, MaskGeometry, run_width

    K = np.array([[500.0, 0, 64], [0, 500.0, 48], [0, 0, 1]])
    img = gq.DepthImage(np.full((96, 128), 0.6, np.float32), K, np.eye(4))
    mask = np.zeros((96, 128), bool)
    mask[38:58, 44:84] = True
    one = np.ones(2)
    c = JawCandidates(
        64 * one, 48 * one, np.array([0.0, np.pi / 2]), 0.6 * one, 0.58 * one, 0.05 * one
    )
    w = run_width(img, MaskGeometry(mask), c)
    np.testing.assert_allclose(w, [40 * 0.6 / 500, 20 * 0.6 / 500], atol=0.6 / 500)
    assert run_width(img, MaskGeometry(mask), c.take(np.array([], int))).shape == (0,)


def _wall_view(x_wall: float = 0.1, height: float = 0.2, cam_z: float = 0.7):
    """A 2.5D view straight down from (0, 0, cam_z) of a floor (z = 0) and a block filling
    x >= x_wall up to ``height``: each pixel's depth by casting its ray (top, side, floor)."""
    H = W = 200
    K = np.array([[500.0, 0, 100], [0, 500.0, 100], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera z looks down the world's -z
    T[2, 3] = cam_z
    u = np.arange(W, dtype=float)[None, :].repeat(H, 0)
    a = (u - K[0, 2]) / K[0, 0]  # world x per unit depth
    depth = np.full((H, W), cam_z)
    top = cam_z - height
    depth[a * top >= x_wall] = top
    with np.errstate(divide="ignore"):
        t_side = np.where(a > 0, x_wall / a, np.inf)
    side = (a * top < x_wall) & (t_side >= top) & (t_side <= cam_z)
    depth[side] = t_side[side]
    return gq.DepthImage(depth.astype(np.float32), K, T, 0.0), x_wall


def test_the_suction_tools_far_end_must_clear_a_wall_when_it_may_lean():
    """tool_axis_clear: a vertical tool beside a wall taller than the tool clears it by
    its own radius and margin, but not once its rings widen by the execution tilt it may
    lean by (3 degrees: 7.9 mm at the tool's 15 cm end); farther off it clears either way,
    and a tilt margin of 0 changes nothing."""
    from primitives.types import SuctionSpec

    img, x_wall = _wall_view()
    spec = SuctionSpec()
    r = spec.tool_radius + 0.002  # the check's margin
    down = np.array([[0.0, 0.0, -1.0]])
    near = np.array([[x_wall - r - 0.003, 0.0, 0.0]])
    far = np.array([[x_wall - r - 0.012, 0.0, 0.0]])
    inside = np.array([[x_wall - r + 0.004, 0.0, 0.0]])
    lean = np.radians(3.0)
    assert gq.tool_axis_clear(img, near, down, spec).tolist() == [True]
    assert gq.tool_axis_clear(img, near, down, spec, tilt_margin=lean).tolist() == [False]
    assert gq.tool_axis_clear(img, far, down, spec, tilt_margin=lean).tolist() == [True]
    assert gq.tool_axis_clear(img, inside, down, spec).tolist() == [False]
    assert gq.tool_axis_clear(img, inside, down, spec, tilt_margin=0.0).tolist() == [False]


def _block_view(blocks, cam_z: float = 0.7):
    """A view straight down from (0, 0, cam_z) of the floor (z = 0) with boxes on it:
    ``blocks`` of (x0, x1, y0, y1, height) in metres (each pixel's depth at its centre's
    ray, box sides ignored)."""
    H = W = 160
    K = np.array([[500.0, 0, 80], [0, 500.0, 80], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[2, 3] = cam_z
    depth = np.full((H, W), cam_z)
    uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    for x0, x1, y0, y1, h in blocks:
        top = cam_z - h
        x = (uu - K[0, 2]) / K[0, 0] * top
        y = -(vv - K[1, 2]) / K[1, 1] * top
        on = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        depth[on] = np.minimum(depth[on], top)
    return gq.DepthImage(depth.astype(np.float32), K, T, 0.0)


def test_the_jaws_depth_check_lets_fingertips_stop_on_the_floor():
    """jaw_clear with the floor (floor_crops_at): a jaw centred 6.5 mm above the floor
    across a 2 cm block, its fingertips 10 mm below the centre, rides up on the floor and
    is clear; without the floor the floor itself counts as a hit. A 5 mm thing under a
    finger still collides, and a centre so low that the gripper would ride up more than
    MAX_FLOOR_RAISE is refused."""
    from primitives.grasp_parallel_jaw import MAX_FLOOR_RAISE, ParallelJawSpec
    from primitives.learned.gqcnn.depth import CROP_METRES, floor_crops_at
    from primitives.learned.gqcnn.sampler import JawCandidates

    cam_z, spec = 0.7, ParallelJawSpec()
    block = (-0.01, 0.01, -0.015, 0.015, 0.02)
    chip = (0.019, 0.03, -0.005, 0.005, 0.005)  # under the +x finger of a 4 cm opening

    def check(img, centre_z):
        one = np.ones(1)
        c = JawCandidates(
            80 * one,
            80 * one,
            0 * one,
            (cam_z - centre_z) * one,
            (cam_z - 0.02) * one,
            0.04 * one,
        )
        crops, _ = gq.jaw_inputs(img, c)
        floor = floor_crops_at(img, c.u, c.v, c.theta, c.depth, CROP_METRES["gqcnn-pj"])
        return bool(gq.jaw_clear(crops, c, spec)[0]), bool(
            gq.jaw_clear(crops, c, spec, floor=floor)[0]
        )

    assert check(_block_view([block]), 0.0065) == (False, True)
    assert check(_block_view([block]), 0.015) == (True, True)  # tips above the floor
    assert check(_block_view([block, chip]), 0.0065) == (False, False)
    too_low = spec.tip_depth - MAX_FLOOR_RAISE - 0.001
    assert check(_block_view([block]), too_low) == (False, False)


@pytest.mark.parametrize("kind", KINDS)
def test_a_symmetric_score_is_the_same_for_every_equivalent_crop(kind):
    """symmetric_probabilities: a candidate's crop flipped as SYMMETRIES allows scores the
    same as the crop itself (to float rounding), where the network alone does not; the
    score is the mean over those views; a flip the kind does not allow (a suction crop
    reversed along its tilt) changes it."""
    from primitives.learned.gqcnn.network import probabilities, symmetric_probabilities

    torch.manual_seed(0)
    net = gq.make_network(kind).eval()
    rng = np.random.default_rng(1)
    crops = rng.normal(0, 1, (6, gq.CROP, gq.CROP)).astype(np.float32)
    scal = rng.uniform(0, 1, (6, gq.N_SCALARS[kind])).astype(np.float32)
    sym = symmetric_probabilities(net, kind, crops, scal)
    rows = crops[:, ::-1, :]
    np.testing.assert_allclose(symmetric_probabilities(net, kind, rows, scal), sym, atol=1e-6)
    assert np.abs(probabilities(net, rows, scal) - probabilities(net, crops, scal)).max() > 1e-3
    views = [crops, rows]
    if kind == "gqcnn-pj":
        views += [crops[:, :, ::-1], crops[:, ::-1, ::-1]]
        cols = symmetric_probabilities(net, kind, crops[:, :, ::-1], scal)
        np.testing.assert_allclose(cols, sym, atol=1e-6)
    else:
        cols = symmetric_probabilities(net, kind, crops[:, :, ::-1], scal)
        assert np.abs(cols - sym).max() > 1e-3
    mean = np.mean([probabilities(net, v, scal) for v in views], axis=0)
    np.testing.assert_allclose(sym, mean, atol=1e-6)
    # the policy scores on them when asked (uncalibrated: the network's own probabilities)
    policy = gq.GQCNNPolicy(net, kind)
    np.testing.assert_allclose(policy.predict(crops, scal, symmetric=True), sym, atol=1e-6)
    np.testing.assert_allclose(
        policy.predict(crops, scal, symmetric=False), probabilities(net, crops, scal), atol=1e-6
    )
