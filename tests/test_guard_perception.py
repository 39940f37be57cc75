"""Guards on the image-only path (issue 23): the target views' extent, the masks a
segmentation yields, pushes through the visible centroid, and the sensor model's units
and defaults. Each test fails with a one-line breakage listed in
benchmarks/mutation_check.py (section ``perception``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hand_heaps import two_boxes

from backends.pybullet.backend import PybulletBackend
from backends.pybullet.sensor import SensorNoise
from backends.pybullet.views import CROP_MARGIN, crop_view
from bt_search.errors import PlannerUnavailableError
from bt_search.run.perception import Perception
from primitives.types import ObjectMask


@pytest.fixture(scope="module")
def image_backend():
    """The image-only bin on the convex set: the shipped segmenter was trained on its heaps
    (on the concave set it splits some objects in two, issue 21)."""
    b = PybulletBackend(perception="image", target_views=5, object_set="convex")
    yield b
    b.close()


# -- target views -------------------------------------------------------------------------
def _margins(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Background rows above and below, columns left and right of the mask's pixels."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    h, w = mask.shape
    return int(rows[0]), int(h - 1 - rows[-1]), int(cols[0]), int(w - 1 - cols[-1])


def test_a_target_view_is_the_whole_object_with_its_margin_all_round(image_backend):
    """Each reference view holds the object's whole silhouette, CROP_MARGIN pixels of
    background on every side (the views lie near the bin's centre: never clipped)."""
    for seed in (3, 8):
        image_backend.generate_heap(6, seed)
        views = image_backend.observe().target_views
        assert len(views) == 5
        for v in views:
            assert v.rgb.shape[:2] == v.mask.shape and v.mask.sum() > 100
            assert _margins(v.mask) == (CROP_MARGIN,) * 4, (seed, v.mask.shape)


def test_a_crop_keeps_every_pixel_of_the_mask():
    mask = np.zeros((40, 50), bool)
    mask[10:21, 5:9] = True  # rows 10..20, columns 5..8
    mask[30, 30] = True  # the last row and column of the object's box
    for margin in (0, 2):
        view = crop_view(np.zeros((40, 50, 3), np.uint8), mask, margin)
        assert view.mask.sum() == mask.sum()
        assert view.mask.shape == (30 - 10 + 1 + 2 * margin, 30 - 5 + 1 + 2 * margin)
        assert _margins(view.mask) == (margin,) * 4
    edge = np.zeros((40, 50), bool)
    edge[35:, 45:] = True  # at the image's corner: clipped there, nothing lost
    view = crop_view(np.zeros((40, 50, 3), np.uint8), edge, CROP_MARGIN)
    assert view.mask.sum() == edge.sum() and _margins(view.mask) == (CROP_MARGIN, 0, CROP_MARGIN, 0)


def test_target_views_carry_the_sensors_colour_noise(image_backend):
    """The views are rendered by the heap's camera through the same sensor model: the
    same object and pose without it has the same silhouette and other colours."""
    from backends.pybullet.views import render_target_views

    b = image_backend
    model = b.object_set.model(b.generate_heap(4, 3).models[b.heap.target])
    views = {}
    for name, noise in (("noisy", b.sensor), ("exact", None)):
        rng = np.random.default_rng(7)  # the first view's pose is drawn before any noise
        views[name] = render_target_views(model, 1, rng, b.bin, b.camera, noise)[0]
    noisy, exact = views["noisy"], views["exact"]
    assert np.array_equal(noisy.mask, exact.mask)
    diff = noisy.rgb.astype(float) - exact.rgb.astype(float)
    assert 2.0 < diff[noisy.mask].std() < 12.0  # 3 grey levels and a 4% gain


# -- segmentation -----------------------------------------------------------------------
@pytest.mark.parametrize("method", ["classical", "learned"])
def test_the_background_never_becomes_a_mask(image_backend, method):
    """Every mask an image-only segmentation yields lies on an object (the bin's floor,
    label 0, is never one), one mask an object on two boxes apart, ids 0..K-1."""
    for heap in (two_boxes(image_backend), image_backend.generate_heap(6, 3)):
        image_backend.reset(heap, seed=1)
        obs = image_backend.observe()
        truth = image_backend.observe_with_truth(noisy=False).ground_truth
        on_objects = np.zeros(obs.depth.shape, bool)
        for o in truth.objects:
            on_objects |= o.modal
        masks = Perception().segment(obs, method, 30)
        assert [m.id for m in masks] == list(range(len(masks)))
        assert 1 <= len(masks) <= len(truth.objects) + 1
        for m in masks:
            assert (m.mask & on_objects).sum() > 0.8 * m.area, (method, m.id, m.area)
        if len(heap.models) == 2:
            assert len(masks) == 2


def test_min_area_is_the_smallest_area_that_counts(image_backend, backend):
    """``segment``'s ``min_area``: a segment of exactly min_area pixels is a mask, one
    pixel fewer is not; for the image-only and the ground-truth masks alike."""
    image_backend.reset(image_backend.generate_heap(6, 3), seed=1)
    obs = image_backend.observe()
    labels = Perception().labels(obs, "classical")
    areas = np.bincount(labels.ravel())[1:]
    a = int(np.sort(areas)[len(areas) // 2])  # a segment of middling size
    masks = Perception().segment(obs, "classical", a)
    assert sorted(m.area for m in masks) == sorted(int(x) for x in areas if x >= a)
    assert a in [m.area for m in masks]
    assert a not in [m.area for m in Perception().segment(obs, "classical", a + 1)]

    backend.generate_heap(6, 3)
    gt_obs = backend.observe()
    visible = sorted(int(o.modal.sum()) for o in gt_obs.ground_truth.objects)
    b = visible[len(visible) // 2]
    got = Perception().segment(gt_obs, "ground_truth", b)
    assert sorted(m.area for m in got) == [x for x in visible if x >= b]


def test_auto_is_ground_truth_in_the_simulation_and_learned_without(image_backend, backend):
    image_backend.reset(image_backend.generate_heap(6, 3), seed=1)
    obs = image_backend.observe()
    p = Perception()
    auto = p.segment(obs, "auto", 30)
    learned = p.segment(obs, "learned", 30)
    assert [m.area for m in auto] == [m.area for m in learned]
    assert [m.area for m in auto] != [m.area for m in p.segment(obs, "classical", 30)]
    assert p.scores(obs, auto, "auto") == p.scores(obs, auto, "siamese")
    backend.generate_heap(6, 3)
    sim = backend.observe()
    truth = p.segment(sim, "auto", 30)
    assert [m.id for m in truth] == [o.id for o in sim.ground_truth.objects if o.modal.sum() >= 30]
    scores = p.scores(sim, truth, "auto")
    assert scores == [1.0 if m.id == sim.ground_truth.target_id else 0.0 for m in truth]


def test_each_new_look_is_segmented_anew(image_backend):
    """One service serves an episode's every look: the masks of a new observation are
    its own, not the previous look's."""
    p = Perception()
    looks = []
    for seed in (3, 5):
        image_backend.reset(image_backend.generate_heap(6, seed), seed=1)
        looks.append(image_backend.observe())
    first = [m.area for m in p.segment(looks[0], "classical", 30)]
    second = [m.area for m in p.segment(looks[1], "classical", 30)]
    assert second == [m.area for m in Perception().segment(looks[1], "classical", 30)]
    assert second != first


def test_what_needs_ground_truth_or_views_says_so_in_one_line(image_backend, planner):
    """Asked for a ground-truth method on an image-only look, the services raise a
    one-line error that names what is missing (the CLI prints it, exit status 2)."""
    from bt_search.errors import SearchError

    image_backend.reset(image_backend.generate_heap(4, 3), seed=1)
    obs = image_backend.observe()
    p = Perception()
    masks = p.segment(obs, "learned", 30)
    calls = [
        (lambda: p.segment(obs, "ground_truth", 30), "segment method 'ground_truth' needs"),
        (lambda: p.scores(obs, masks, "ground_truth"), "recognize_target method 'ground_truth'"),
        (
            lambda: p.scores(dataclasses.replace(obs, target_views=()), masks, "siamese"),
            "needs reference images of the target",
        ),
        (lambda: planner.grasp(obs, 0, "suction", "mesh"), "planner 'mesh' needs ground-truth"),
        (lambda: planner.grasp(obs, 0, "suction", "image"), "segment the observation first"),
    ]
    for call, words in calls:
        with pytest.raises(SearchError) as e:
            call()
        assert words in str(e.value) and "\n" not in str(e.value)


# -- pushes -----------------------------------------------------------------------------
class _NoTruth:
    """Ground truth that raises when anything of it is read."""

    def __getattr__(self, name: str):
        raise AssertionError(f"the ground truth was read ({name})")


def test_a_visible_centroid_push_uses_no_ground_truth(backend, planner):
    """``center: visible`` pushes through what the camera sees: with the ground truth
    there but untouchable the push is the one planned without ground truth; ``auto``
    (and ``ground_truth``) push through the simulator's centre of mass, which moves the
    push; ``ground_truth`` without it is an error."""
    backend.generate_heap(6, 3)
    obs = backend.observe()
    masks = [ObjectMask.from_mask(o.id, o.modal) for o in obs.ground_truth.objects]
    hidden = dataclasses.replace(obs, ground_truth=_NoTruth())
    blind = dataclasses.replace(obs, ground_truth=None)
    moved = 0
    for m in masks:
        if m.area < 30:
            continue
        visible, why = planner.push(hidden, m, "visible")
        assert visible == planner.push(blind, m, "visible")[0] == planner.push(blind, m)[0]
        truth = planner.push(obs, m, "ground_truth")[0]
        assert planner.push(obs, m)[0] == truth  # auto: the centre of mass where known
        moved += visible is not None and truth is not None and visible != truth
    assert moved >= 3  # the two centres give other pushes: the comparison can fail
    with pytest.raises(PlannerUnavailableError, match="center 'ground_truth' needs"):
        planner.push(blind, masks[0], "ground_truth")


# -- the sensor model -------------------------------------------------------------------
K = np.array([[500.0, 0, 79.5], [0, 500.0, 59.5], [0, 0, 1]])


def _flat(z: float, shape=(120, 160)) -> tuple[np.ndarray, np.ndarray]:
    return np.full((*shape, 3), 128, np.uint8), np.full(shape, z, np.float32)


def test_depth_noise_is_1_3_mm_at_the_cameras_height():
    """The defaults (docs/perception.md): sigma 1.3 mm at 0.75 m (0.5 mm + 1.5 mm/m^2 z^2),
    depths on a 0.1 mm grid, 0.2% of the pixels dropped at random on a flat surface."""
    noise = SensorNoise()
    assert noise.sigma(0.75) == pytest.approx(0.00134, abs=2e-5)
    rgb, depth = _flat(0.75)
    _, d = noise.apply(rgb, depth, K, np.random.default_rng(0))
    seen = d[d > 0].astype(np.float64)
    assert 0.00125 < (seen - 0.75).std() < 0.00145
    steps = seen / 1e-4
    assert np.abs(steps - np.round(steps)).max() < 1e-3  # float32 of a 0.1 mm grid
    dropped = float((d == 0).mean())
    assert 0.001 < dropped < 0.0035, dropped


def test_no_return_stays_no_return():
    """A pixel without a return (depth 0) gets no noise: still 0, never a reading."""
    rgb, depth = _flat(0.7)
    depth[40:80, 60:100] = 0.0
    _, d = SensorNoise().apply(rgb, depth, K, np.random.default_rng(1))
    assert (d[40:80, 60:100] == 0).all()


def test_the_far_side_of_a_2_cm_step_drops_out():
    """Dropout at occluding edges from a 1 cm step on (``edge_step``): behind a 2 cm
    step the first column drops half of what the steep near side leaves (0.3 x 0.5 kept,
    against 0.3), behind a 5 mm step almost nothing drops."""
    rgb, depth = _flat(0.70)
    depth[:, 40:80] = 0.72  # 2 cm lower: its first column is shadowed
    depth[:, 120:] = 0.705  # 5 mm lower: no shadow
    d = np.concatenate(
        [SensorNoise().apply(rgb, depth, K, np.random.default_rng(s))[1] for s in range(20)]
    )
    near, far = (d[:, 39] == 0).mean(), (d[:, 40] == 0).mean()
    assert 0.65 < near < 0.75 and 0.8 < far < 0.9, (near, far)  # steep both, edge: far
    assert (d[:, 120] == 0).mean() < 0.01


def test_surfaces_steeper_than_the_grazing_angle_drop_out():
    """A plane seen at more than 75 degrees from the view ray loses about 70% of its
    pixels; one at 60 degrees keeps almost all."""
    noise = SensorNoise()
    v, u = np.mgrid[:120, :160].astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0]  # ray slope along the image's x
    out = {}
    for tilt in (60.0, 80.0):  # a plane z = 0.7 + tan(tilt) * X through the optical axis
        t = np.tan(np.radians(tilt))
        z = 0.7 / (1 - t * x)  # where each pixel's ray meets it
        z = np.where((z > 0.3) & (z < 1.5), z, 0.0).astype(np.float32)
        rgb = np.full((120, 160, 3), 128, np.uint8)
        _, d = noise.apply(rgb, z, K, np.random.default_rng(2))
        core = (slice(10, 110), slice(70, 90))  # near the optical axis, away from the cut
        assert (z[core] > 0).all()
        out[tilt] = float((d[core] == 0).mean())
    assert out[60.0] < 0.02 and 0.6 < out[80.0] < 0.8, out


def test_colour_noise_is_3_grey_levels_and_a_4_percent_gain():
    rgb, depth = _flat(0.7)
    gains, spreads = [], []
    for seed in range(20):
        c, _ = SensorNoise().apply(rgb, depth, K, np.random.default_rng(seed))
        c = c.astype(np.float64)
        gains.append(c.mean(axis=(0, 1)) / 128 - 1)
        spreads.append(c.std(axis=(0, 1)))
    assert 2.7 < np.mean(spreads) < 3.3
    assert 0.025 < np.std(gains) < 0.06
