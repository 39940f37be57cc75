"""The simulated object set: >= 1600 convex models, listed lazily, built on demand.

Two sources, each model named by a key:

- ``random_urdfs/NNN``: the 1000 ``pybullet_data/random_urdfs/NNN/NNN.obj`` meshes;
- ``procedural/<family>_NNN``: household-like convex shapes made with trimesh from their
  index alone (boxes, cylinders, capsules, ellipsoids, cones, books, pens).

Every model is reduced to the one mesh used for physics, planning and rendering: its
convex hull (pybullet treats a dynamic mesh collider as its convex hull anyway, so the
grasp planner, the physics and the masks see the same solid) with at most
``MAX_HULL_VERTICES`` vertices, expressed in its principal frame of inertia (origin at the
centre of mass, axes along the principal axes, so the inertia is diagonal). Sizes are
chosen per model, deterministically, so that the smallest extent is 1.5-4 cm (a 5 cm
parallel-jaw opening fits across it) and the largest 4-12 cm. Mass is the hull volume
times a density drawn in 400-800 kg/m^3, clipped to [0.02, 0.5] kg.

Everything random about a model comes from a ``np.random.Generator`` seeded from
``(OBJECT_SET_SEED, crc32(key))``, so a model is the same whatever else is in the set; the
80/20 train/test split is a permutation of the sorted keys under a fixed seed.
"""

from __future__ import annotations

import colorsys
import functools
import os
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import trimesh

from primitives.cache import cache_dir, computation_tag, file_stem
from primitives.types import Mesh

Split = Literal["train", "test"]
SplitQuery = Literal["train", "test", "all"]

OBJECT_SET_SEED = 20190520
"""Seed of every per-model random choice (size, density, colour) and of the split."""
SPLIT_SEED = 1600
TEST_FRACTION = 0.2
MAX_HULL_VERTICES = 100
SMALLEST_EXTENT = (0.015, 0.04)
"""Allowed range of a model's smallest extent (metres): a 5 cm jaw opening fits across it
with the 1 cm a finger needs on either side of the object to close on it."""
THIN_MAX = SMALLEST_EXTENT[1] - 0.001
"""Largest thin dimension the procedural families draw (metres)."""
LARGEST_EXTENT = (0.04, 0.12)
"""Allowed range of a model's largest extent (metres)."""
DENSITY = (400.0, 800.0)
"""Range of densities (kg/m^3)."""
MASS_RANGE = (0.02, 0.5)
"""Masses are clipped into this range (kg)."""
N_RANDOM_URDFS = 1000
BROKEN_RANDOM_URDFS = frozenset({168})
"""random_urdfs whose .obj has no usable vertices (168: every vertex is NaN); left out."""
PROCEDURAL_FAMILIES = ("box", "cylinder", "capsule", "ellipsoid", "cone", "book", "pen")
PER_FAMILY = 100


@dataclass(frozen=True)
class ObjectModel:
    """One model of the set.

    ``mesh``: the convex hull in the object frame (metres, origin at the centre of mass,
    principal axes); ``mass`` kg; ``inertia`` principal moments (kg m^2) about the centre of
    mass; ``split`` train or test; ``color`` RGBA in [0, 1].
    """

    key: str
    mesh: Mesh
    mass: float
    split: Split
    color: tuple[float, float, float, float]
    inertia: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def extents(self) -> np.ndarray:
        """(3,) axis-aligned extents of the mesh in its object frame (metres)."""
        v = self.mesh.vertices
        return v.max(axis=0) - v.min(axis=0)


def _key_rng(key: str) -> np.random.Generator:
    return np.random.default_rng([OBJECT_SET_SEED, zlib.crc32(key.encode())])


def _farthest_points(points: np.ndarray, k: int) -> np.ndarray:
    """Indices of ``k`` points chosen by farthest-point sampling (deterministic)."""
    centroid = points.mean(axis=0)
    first = int(np.argmax(np.linalg.norm(points - centroid, axis=1)))
    chosen = [first]
    d = np.linalg.norm(points - points[first], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(points - points[i], axis=1))
    return np.array(sorted(chosen))


def _hull(points: np.ndarray) -> trimesh.Trimesh:
    """Convex hull of ``points`` with at most MAX_HULL_VERTICES vertices."""
    hull = trimesh.convex.convex_hull(np.asarray(points, dtype=float))
    if len(hull.vertices) > MAX_HULL_VERTICES:
        keep = _farthest_points(np.asarray(hull.vertices), MAX_HULL_VERTICES)
        hull = trimesh.convex.convex_hull(np.asarray(hull.vertices)[keep])
    return hull


def _to_principal_frame(hull: trimesh.Trimesh) -> trimesh.Trimesh:
    """The hull moved so its centre of mass is the origin and its inertia is diagonal."""
    hull = hull.copy()
    hull.apply_translation(-hull.center_mass)
    _, vectors = np.linalg.eigh(hull.moment_inertia)
    R = vectors.T  # rows: principal axes
    if np.linalg.det(R) < 0:
        R[2] *= -1
    T = np.eye(4)
    T[:3, :3] = R
    hull.apply_transform(T)
    hull.apply_translation(-hull.center_mass)  # numerical clean-up
    return hull


def _fit_scale(extents: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Per-axis scale factors that bring ``extents`` into the allowed size ranges.

    Uniform where some uniform scale fits both the smallest and the largest extent (drawn
    uniformly from the feasible interval); for shapes too elongated for that, the largest
    extent is set to 8-12 cm and the thin axes are stretched to the minimum thickness.
    """
    e = np.asarray(extents, dtype=float)
    lo = max(SMALLEST_EXTENT[0] / e.min(), LARGEST_EXTENT[0] / e.max()) * 1.001
    hi = min(SMALLEST_EXTENT[1] / e.min(), LARGEST_EXTENT[1] / e.max()) * 0.999
    if lo <= hi:
        return np.full(3, rng.uniform(lo, hi))
    s = rng.uniform(0.08, LARGEST_EXTENT[1] * 0.999) / e.max()
    scales = np.full(3, s)
    thin = e * s < SMALLEST_EXTENT[0]
    scales[thin] = SMALLEST_EXTENT[0] * 1.001 / e[thin]
    return scales


def _within_sizes(extents: np.ndarray) -> bool:
    return (
        SMALLEST_EXTENT[0] <= extents.min() <= SMALLEST_EXTENT[1]
        and LARGEST_EXTENT[0] <= extents.max() <= LARGEST_EXTENT[1]
    )


# ---- procedural families: each returns raw points (metres) from the model's rng ----------


def _sorted_dims(rng: np.random.Generator) -> tuple[float, float, float]:
    """Smallest in 1.6-3.9 cm, largest in 4.2-11.8 cm, the middle between."""
    a = rng.uniform(0.016, THIN_MAX)
    c = rng.uniform(max(0.042, a + 0.005), 0.118)
    b = rng.uniform(a, c)
    return a, b, c


def _box(rng: np.random.Generator) -> np.ndarray:
    return trimesh.creation.box(extents=_sorted_dims(rng)).vertices


def _cylinder(rng: np.random.Generator) -> np.ndarray:
    sections = int(rng.integers(12, 25))
    if rng.random() < 0.5:  # tall: bottles, cans standing up
        d = rng.uniform(0.016, THIN_MAX)
        h = rng.uniform(max(0.042, d), 0.118)
    else:  # squat: tins, rolls of tape
        h = rng.uniform(0.016, THIN_MAX)
        d = rng.uniform(max(0.042, h), 0.10)
    return trimesh.creation.cylinder(radius=d / 2, height=h, sections=sections).vertices


def _capsule(rng: np.random.Generator) -> np.ndarray:
    d = rng.uniform(0.016, THIN_MAX)
    length = rng.uniform(max(0.042, d + 0.01), 0.118)
    m = trimesh.creation.capsule(height=length - d, radius=d / 2, count=[10, 10])
    return m.vertices


def _ellipsoid(rng: np.random.Generator) -> np.ndarray:
    return trimesh.creation.icosphere(subdivisions=2).vertices * (np.array(_sorted_dims(rng)) / 2)


def _cone(rng: np.random.Generator) -> np.ndarray:
    sections = int(rng.integers(12, 25))
    if rng.random() < 0.5:
        d = rng.uniform(0.02, THIN_MAX)
        h = rng.uniform(0.045, 0.118)
    else:
        h = rng.uniform(0.02, THIN_MAX)
        d = rng.uniform(0.045, 0.10)
    return trimesh.creation.cone(radius=d / 2, height=h, sections=sections).vertices


def _book(rng: np.random.Generator) -> np.ndarray:
    t = rng.uniform(0.016, 0.03)
    w = rng.uniform(0.05, 0.09)
    length = rng.uniform(w, 0.118)
    return trimesh.creation.box(extents=(t, w, length)).vertices


def _pen(rng: np.random.Generator) -> np.ndarray:
    d = rng.uniform(0.016, 0.022)
    length = rng.uniform(0.09, 0.118)
    sections = int(rng.choice([6, 8, 12]))
    return trimesh.creation.cylinder(radius=d / 2, height=length, sections=sections).vertices


_FAMILIES: dict[str, Callable[[np.random.Generator], np.ndarray]] = {
    "box": _box,
    "cylinder": _cylinder,
    "capsule": _capsule,
    "ellipsoid": _ellipsoid,
    "cone": _cone,
    "book": _book,
    "pen": _pen,
}


def _model_cache_dir(root: Path) -> Path:
    """``root/models/<tag>``: the tag changes with this module's source, the versions of the
    libraries that build a model and the CPU kernels in use, so a stale model is never read."""
    return root / "models" / computation_tag([Path(__file__)])


def _load_model(path: Path, key: str, split: Split) -> ObjectModel | None:
    """The model cached at ``path``, or None (missing, corrupt or not ``key``'s)."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            vertices = np.array(z["vertices"], dtype=np.float64)
            faces = np.array(z["faces"], dtype=np.int64)
            mass, i0, i1, i2, r, g, b, a = (float(x) for x in z["scalars"])
    except Exception:  # corrupt / truncated / foreign file: build the model again
        return None
    if vertices.ndim != 2 or vertices.shape[1:] != (3,) or faces.ndim != 2:
        return None
    vertices.setflags(write=False)
    faces.setflags(write=False)
    return ObjectModel(
        key=key,
        mesh=Mesh(key=key, vertices=vertices, faces=faces),
        mass=mass,
        split=split,
        color=(r, g, b, a),
        inertia=(i0, i1, i2),
    )


def _store_model(path: Path, m: ObjectModel) -> None:
    """Write ``m`` to ``path`` atomically (processes may write the same model at once);
    a cache that cannot be written is skipped."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        with open(tmp, "wb") as f:
            np.savez(
                f,
                key=np.array(m.key),
                vertices=m.mesh.vertices,
                faces=m.mesh.faces,
                scalars=np.array([m.mass, *m.inertia, *m.color], dtype=np.float64),
            )
        os.replace(tmp, path)
    except OSError:
        pass


def random_urdfs_dir() -> Path | None:
    """``pybullet_data/random_urdfs`` if pybullet_data is installed, else None."""
    try:
        import pybullet_data
    except ImportError:  # pragma: no cover - pybullet_data ships with pybullet
        return None
    d = Path(pybullet_data.getDataPath()) / "random_urdfs"
    return d if d.is_dir() else None


class ObjectSet:
    """The model set: keys are listed at once, meshes are built on first use and memoised.

    ``keys(split)`` lists models; ``model(key)`` builds (or returns the memoised)
    :class:`ObjectModel`; ``sample(n, rng, split)`` draws ``n`` distinct keys. With a
    ``cache_dir``, built models are also kept there (one small file each, under a tag of
    this module's source and the libraries that build them), so that a new process reads
    a model (~0.3 ms) instead of building it (~10 ms: ~15 s for the whole set).
    """

    def __init__(
        self,
        random_urdfs: Path | str | None = None,
        n_random_urdfs: int = N_RANDOM_URDFS,
        per_family: int = PER_FAMILY,
        cache_dir: Path | str | None = None,
    ) -> None:
        self._urdf_dir = Path(random_urdfs) if random_urdfs is not None else random_urdfs_dir()
        self._cache = _model_cache_dir(Path(cache_dir)) if cache_dir is not None else None
        keys: list[str] = []
        if self._urdf_dir is not None:
            for i in range(n_random_urdfs):
                if i in BROKEN_RANDOM_URDFS:
                    continue
                if (self._urdf_dir / f"{i:03d}" / f"{i:03d}.obj").is_file():
                    keys.append(f"random_urdfs/{i:03d}")
        for family in PROCEDURAL_FAMILIES:
            keys.extend(f"procedural/{family}_{i:03d}" for i in range(per_family))
        self._keys = tuple(sorted(keys))
        perm = np.random.default_rng(SPLIT_SEED).permutation(len(self._keys))
        n_test = int(round(TEST_FRACTION * len(self._keys)))
        test = {self._keys[i] for i in perm[:n_test]}
        self._split: dict[str, Split] = {k: ("test" if k in test else "train") for k in self._keys}
        self._models: dict[str, ObjectModel] = {}

    @staticmethod
    @functools.cache
    def default() -> ObjectSet:
        """The full set (999 random_urdfs + 700 procedural), shared within a process, its
        models cached in :func:`primitives.cache.cache_dir`."""
        return ObjectSet(cache_dir=cache_dir())

    def __len__(self) -> int:
        return len(self._keys)

    def __contains__(self, key: object) -> bool:
        return key in self._split

    @property
    def n_loaded(self) -> int:
        """How many models have been built so far."""
        return len(self._models)

    def keys(self, split: SplitQuery = "all") -> tuple[str, ...]:
        """Sorted keys of the models in ``split`` ("train", "test" or "all")."""
        if split == "all":
            return self._keys
        if split not in ("train", "test"):
            raise ValueError(f"unknown split {split!r} (known: train, test, all)")
        return tuple(k for k in self._keys if self._split[k] == split)

    def split_of(self, key: str) -> Split:
        return self._split[self._check(key)]

    def sample(
        self, n: int, rng: np.random.Generator, split: SplitQuery = "all"
    ) -> tuple[str, ...]:
        """``n`` distinct keys from ``split``, drawn with ``rng``."""
        pool = self.keys(split)
        if n > len(pool):
            raise ValueError(f"cannot sample {n} models from a split of {len(pool)}")
        idx = rng.choice(len(pool), size=n, replace=False)
        return tuple(pool[int(i)] for i in idx)

    def model(self, key: str) -> ObjectModel:
        """The model ``key``, built on first use (or read from the cache) and memoised."""
        m = self._models.get(key)
        if m is None:
            self._check(key)
            path = self._cache_path(key)
            m = _load_model(path, key, self._split[key]) if path is not None else None
            if m is None:
                m = self._build(key)
                if path is not None:
                    _store_model(path, m)
            self._models[key] = m
        return m

    def _cache_path(self, key: str) -> Path | None:
        if self._cache is None:
            return None
        source = self._urdf_dir if key.startswith("random_urdfs/") else None
        name = f"{file_stem(key)}.{zlib.crc32(str(source).encode()):08x}.npz"
        return self._cache / name

    def _check(self, key: str) -> str:
        if key not in self._split:
            raise KeyError(f"unknown object model {key!r}")
        return key

    def _raw_points(self, key: str, rng: np.random.Generator) -> tuple[np.ndarray, bool]:
        """Raw points of model ``key`` and whether they still need a random size."""
        source, name = key.split("/", 1)
        if source == "random_urdfs":
            assert self._urdf_dir is not None
            path = self._urdf_dir / name / f"{name}.obj"
            mesh = trimesh.load(os.fspath(path), force="mesh", process=False)
            return np.asarray(mesh.vertices, dtype=float), True
        family, _ = name.rsplit("_", 1)
        return np.asarray(_FAMILIES[family](rng), dtype=float), False

    def _build(self, key: str) -> ObjectModel:
        rng = _key_rng(key)
        points, needs_size = self._raw_points(key, rng)
        hull = _to_principal_frame(_hull(points))
        extents = hull.extents
        if needs_size or not _within_sizes(extents):
            scaled = np.asarray(hull.vertices) * _fit_scale(extents, rng)
            hull = _to_principal_frame(trimesh.Trimesh(scaled, np.asarray(hull.faces)))
        density = rng.uniform(*DENSITY)
        mass = float(np.clip(hull.volume * density, *MASS_RANGE))
        inertia = np.diag(hull.moment_inertia) * (mass / hull.volume)
        hue = rng.random()
        sat = rng.uniform(0.55, 1.0)
        val = rng.uniform(0.6, 1.0)
        r, g, b = colorsys.hsv_to_rgb(hue, sat, val)
        mesh = Mesh(
            key=key,
            vertices=np.ascontiguousarray(hull.vertices, dtype=np.float64),
            faces=np.ascontiguousarray(hull.faces, dtype=np.int64),
        )
        mesh.vertices.setflags(write=False)
        mesh.faces.setflags(write=False)
        return ObjectModel(
            key=key,
            mesh=mesh,
            mass=mass,
            split=self._split[key],
            color=(float(r), float(g), float(b), 1.0),
            inertia=(float(inertia[0]), float(inertia[1]), float(inertia[2])),
        )
