"""The simulated object set: size, split, laziness and the shape of every model's mesh."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from backends.pybullet.objects import (
    LARGEST_EXTENT,
    MASS_RANGE,
    MAX_HULL_VERTICES,
    SMALLEST_EXTENT,
    ObjectSet,
)


@pytest.fixture(scope="module")
def object_set() -> ObjectSet:
    return ObjectSet.default()


def test_at_least_1600_models_from_both_sources(object_set: ObjectSet) -> None:
    keys = object_set.keys()
    assert len(keys) >= 1600
    assert len(set(keys)) == len(keys)
    assert sum(k.startswith("random_urdfs/") for k in keys) >= 990
    assert sum(k.startswith("procedural/") for k in keys) >= 600
    assert "random_urdfs/042" in object_set
    assert "procedural/box_017" in object_set


def test_listing_is_lazy() -> None:
    fresh = ObjectSet()
    assert len(fresh) >= 1600
    assert fresh.n_loaded == 0
    fresh.model("procedural/pen_003")
    assert fresh.n_loaded == 1


def test_split_is_fixed_and_80_20(object_set: ObjectSet) -> None:
    test_keys = object_set.keys("test")
    assert ObjectSet().keys("test") == test_keys  # same in a new instance
    frac = len(test_keys) / len(object_set)
    assert 0.19 <= frac <= 0.21
    assert set(test_keys) | set(object_set.keys("train")) == set(object_set.keys())
    assert not set(test_keys) & set(object_set.keys("train"))
    assert object_set.model(test_keys[0]).split == "test"
    with pytest.raises(ValueError, match="unknown split"):
        object_set.keys("validation")  # type: ignore[arg-type]


def test_sampling_respects_the_split_and_the_seed(object_set: ObjectSet) -> None:
    a = object_set.sample(15, np.random.default_rng(7), split="test")
    b = object_set.sample(15, np.random.default_rng(7), split="test")
    assert a == b and len(set(a)) == 15
    assert all(object_set.split_of(k) == "test" for k in a)


def test_models_are_convex_centred_and_sized(object_set: ObjectSet) -> None:
    rng = np.random.default_rng(0)
    keys = list(object_set.sample(40, rng)) + ["random_urdfs/042", "procedural/pen_000"]
    for key in keys:
        m = object_set.model(key)
        v, f = m.mesh.vertices, m.mesh.faces
        assert m.mesh.key == key
        assert len(v) <= MAX_HULL_VERTICES
        tm = trimesh.Trimesh(v, f, process=False)
        assert tm.is_convex and tm.is_watertight, key
        assert tm.volume > 0
        assert np.allclose(tm.center_mass, 0.0, atol=1e-9), key
        ext = np.sort(m.extents)
        assert SMALLEST_EXTENT[0] <= ext[0] <= SMALLEST_EXTENT[1], (key, ext)
        assert LARGEST_EXTENT[0] <= ext[2] <= LARGEST_EXTENT[1], (key, ext)
        assert MASS_RANGE[0] <= m.mass <= MASS_RANGE[1]
        assert all(i > 0 for i in m.inertia)
        assert len(m.color) == 4 and all(0.0 <= c <= 1.0 for c in m.color)


def test_models_are_deterministic_and_memoised(object_set: ObjectSet) -> None:
    key = "random_urdfs/137"
    a = object_set.model(key)
    assert object_set.model(key) is a
    b = ObjectSet().model(key)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert a.mass == b.mass and a.color == b.color


def test_unknown_model_is_a_clear_error(object_set: ObjectSet) -> None:
    with pytest.raises(KeyError, match="unknown object model"):
        object_set.model("random_urdfs/1234")


def test_model_cache_gives_the_built_model_and_survives_a_corrupt_file(tmp_path) -> None:
    keys = ("random_urdfs/042", "procedural/cone_005")
    built = ObjectSet()
    first = ObjectSet(cache_dir=tmp_path)
    for k in keys:
        first.model(k)
    files = sorted(tmp_path.rglob("*.npz"))
    assert len(files) == len(keys)
    files[0].write_bytes(b"not a model")  # a corrupt entry is built again, not read
    second = ObjectSet(cache_dir=tmp_path)
    for k in keys:
        a, b = built.model(k), second.model(k)
        assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
        assert np.array_equal(a.mesh.faces, b.mesh.faces)
        assert (a.mass, a.inertia, a.color, a.split) == (b.mass, b.inertia, b.color, b.split)
    assert np.load(files[0])["key"].item() in keys  # and rewritten


MODEL_SAMPLE = {
    "convex": ("random_urdfs/000", "random_urdfs/042", "procedural/box_017", "procedural/pen_003"),
    "concave": (
        "concave/random_urdfs/042",
        "concave/mug_001",
        "concave/ring_000",
        "concave/bowl_007",
        "procedural/box_017",
    ),
}
MODEL_SAMPLE_DIGEST = {
    1: "ef3e6ccae125bf5b",
}
"""sha256 (16 hex digits) of the sample models of both built-in sets, per MODELS_VERSION."""


def _models_digest() -> str:
    import hashlib

    from backends.pybullet.objects import ConcaveObjectSet

    h = hashlib.sha256()
    for name, cls in (("convex", ObjectSet), ("concave", ConcaveObjectSet)):
        fresh = cls(cache_dir=None)  # built here, not read from a cache
        for key in MODEL_SAMPLE[name]:
            m = fresh.model(key)
            h.update(key.encode())
            for a in (m.mesh.vertices, *m.parts):
                h.update(np.round(np.asarray(a, dtype=np.float64), 7).tobytes())
            h.update(np.round([m.mass, *m.inertia, *m.color], 9).tobytes())
    return h.hexdigest()[:16]


def test_a_change_in_the_built_models_raises_the_models_version() -> None:
    """The digest a heap file's stamp holds covers MODELS_VERSION, not the models
    themselves (that would build all 2079): so a change in how models are built must raise
    the version. This fails on such a change until MODELS_VERSION is raised and its sample
    digest recorded here."""
    from backends.pybullet.objects import MODELS_VERSION

    got = _models_digest()
    assert MODEL_SAMPLE_DIGEST.get(MODELS_VERSION) == got, (
        f"the sample models changed (digest {got}): raise MODELS_VERSION in "
        "backends/pybullet/objects.py and record the digest in MODEL_SAMPLE_DIGEST"
    )
