"""The simulated object sets, listed lazily, built on demand: ``convex`` (the default) and
``concave`` (:func:`object_set` gives either by name).

The convex set (:class:`ObjectSet`, >= 1600 models), each model named by a key:

- ``random_urdfs/NNN``: the 1000 ``pybullet_data/random_urdfs/NNN/NNN.obj`` meshes;
- ``procedural/<family>_NNN``: household-like convex shapes made with trimesh from their
  index alone (boxes, cylinders, capsules, ellipsoids, cones, books, pens).

Every convex model is reduced to the one mesh used for physics, planning and rendering: its
convex hull (pybullet treats a dynamic mesh collider as its convex hull anyway, so the
grasp planner, the physics and the masks see the same solid) with at most
``MAX_HULL_VERTICES`` vertices, expressed in its principal frame of inertia (origin at the
centre of mass, axes along the principal axes, so the inertia is diagonal). Sizes are
chosen per model, deterministically, so that the smallest extent is 1.5-4 cm (a 5 cm
parallel-jaw opening fits across it) and the largest 4-12 cm. Mass is the hull volume
times a density drawn in 400-800 kg/m^3, clipped to [0.02, 0.5] kg.

The concave set (:class:`ConcaveObjectSet`) keeps real shapes: each model is a union of at
most 12 convex parts (:mod:`backends.pybullet.decomposition`), the random_urdfs meshes as
they are and procedural families with concavities (mugs with handles, bowls, cups, trays,
L- and U-profiles, rings, boxes with a hole), with the same size, density and split rules.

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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import trimesh

from backends.pybullet import decomposition
from backends.pybullet.decomposition import farthest_points as _farthest_points
from primitives.cache import cache_dir, computation_tag, file_stem
from primitives.types import Mesh

Split = Literal["train", "test"]
SplitQuery = Literal["train", "test", "all"]

OBJECT_SET_SEED = 20190520
MODELS_VERSION = 1
"""Raised whenever a change in this module or :mod:`decomposition` changes any built model:
it is part of every built-in set's :meth:`ObjectSet.digest`, so heap files drawn before the
change are refused instead of silently loading other solids (see ``tests/test_object_set.py``,
which fails until it is raised)."""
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

    ``mesh``: the solid in the object frame (metres, origin at the centre of mass,
    principal axes) that physics, rendering and grasp planning all use: a convex model's
    hull, or a concave model's union of convex ``parts`` (each a (V,3) array of hull
    vertices; empty for a convex model), as :func:`decomposition.solid_mesh` gives it;
    ``mass`` kg; ``inertia`` principal moments (kg m^2) about the centre of mass; ``split``
    train or test; ``color`` RGBA in [0, 1]; ``solid_volume`` the concave solid's volume
    (m^3; 0 for a convex model, whose volume is its mesh's); ``friction`` its lateral
    friction coefficient (None: the world's).
    """

    key: str
    mesh: Mesh
    mass: float
    split: Split
    color: tuple[float, float, float, float]
    inertia: tuple[float, float, float] = (0.0, 0.0, 0.0)
    parts: tuple[np.ndarray, ...] = field(default=(), repr=False, compare=False)
    solid_volume: float = 0.0
    friction: float | None = None

    @property
    def extents(self) -> np.ndarray:
        """(3,) axis-aligned extents of the mesh in its object frame (metres)."""
        v = self.mesh.vertices
        return v.max(axis=0) - v.min(axis=0)

    @property
    def convex_parts(self) -> tuple[np.ndarray, ...]:
        """The convex pieces of the solid (object frame): ``parts``, or the hull itself."""
        return self.parts if self.parts else (np.asarray(self.mesh.vertices),)

    @property
    def volume(self) -> float:
        """Volume of the solid (m^3)."""
        if self.parts:
            return float(self.solid_volume)
        return float(trimesh.Trimesh(self.mesh.vertices, self.mesh.faces, process=False).volume)

    @property
    def hull_volume(self) -> float:
        """Volume of the solid's convex hull (m^3)."""
        return float(trimesh.convex.convex_hull(np.asarray(self.mesh.vertices)).volume)


def _key_rng(key: str) -> np.random.Generator:
    return np.random.default_rng([OBJECT_SET_SEED, zlib.crc32(key.encode())])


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
    """``root/models/<tag>``: the tag changes with the source of this module and of
    :mod:`decomposition`, the versions of the libraries that build a model and the CPU
    kernels in use, so a stale model is never read."""
    return root / "models" / computation_tag([Path(__file__), Path(decomposition.__file__)])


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
            parts: tuple[np.ndarray, ...] = ()
            solid_volume = 0.0
            if "part_sizes" in z:
                sizes = np.array(z["part_sizes"], dtype=np.int64)
                pv = np.array(z["part_vertices"], dtype=np.float64)
                if pv.shape != (int(sizes.sum()), 3):
                    return None
                parts = tuple(np.split(pv, np.cumsum(sizes)[:-1]))
                solid_volume = float(z["solid_volume"])
    except Exception:  # corrupt / truncated / foreign file: build the model again
        return None
    if vertices.ndim != 2 or vertices.shape[1:] != (3,) or faces.ndim != 2:
        return None
    for part in parts:
        part.setflags(write=False)
    vertices.setflags(write=False)
    faces.setflags(write=False)
    return ObjectModel(
        key=key,
        mesh=Mesh(key=key, vertices=vertices, faces=faces),
        mass=mass,
        split=split,
        color=(r, g, b, a),
        inertia=(i0, i1, i2),
        parts=parts,
        solid_volume=solid_volume,
    )


def _store_model(path: Path, m: ObjectModel) -> None:
    """Write ``m`` to ``path`` atomically (processes may write the same model at once);
    a cache that cannot be written is skipped."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        extra = {}
        if m.parts:
            extra = {
                "part_sizes": np.array([len(v) for v in m.parts], dtype=np.int64),
                "part_vertices": np.concatenate(m.parts),
                "solid_volume": np.float64(m.solid_volume),
            }
        with open(tmp, "wb") as f:
            np.savez(
                f,
                key=np.array(m.key),
                vertices=m.mesh.vertices,
                faces=m.mesh.faces,
                scalars=np.array([m.mass, *m.inertia, *m.color], dtype=np.float64),
                **extra,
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

    name = "convex"
    """The name the set is asked for by (:func:`object_set`)."""

    def __init__(
        self,
        random_urdfs: Path | str | None = None,
        n_random_urdfs: int = N_RANDOM_URDFS,
        per_family: int = PER_FAMILY,
        cache_dir: Path | str | None = None,
    ) -> None:
        self._urdf_dir = Path(random_urdfs) if random_urdfs is not None else random_urdfs_dir()
        self._cache_root = Path(cache_dir) if cache_dir is not None else None
        self._cache = _model_cache_dir(Path(cache_dir)) if cache_dir is not None else None
        self._keys = tuple(sorted(self._list_keys(n_random_urdfs, per_family)))
        perm = np.random.default_rng(SPLIT_SEED).permutation(len(self._keys))
        n_test = int(round(TEST_FRACTION * len(self._keys)))
        test = {self._keys[i] for i in perm[:n_test]}
        self._split: dict[str, Split] = {k: ("test" if k in test else "train") for k in self._keys}
        self._models: dict[str, ObjectModel] = {}

    def _urdf_ids(self, n_random_urdfs: int) -> list[int]:
        """Indices of the random_urdfs meshes present (and usable)."""
        if self._urdf_dir is None:
            return []
        return [
            i
            for i in range(n_random_urdfs)
            if i not in BROKEN_RANDOM_URDFS
            and (self._urdf_dir / f"{i:03d}" / f"{i:03d}.obj").is_file()
        ]

    def _list_keys(self, n_random_urdfs: int, per_family: int) -> list[str]:
        keys = [f"random_urdfs/{i:03d}" for i in self._urdf_ids(n_random_urdfs)]
        for family in PROCEDURAL_FAMILIES:
            keys.extend(f"procedural/{family}_{i:03d}" for i in range(per_family))
        return keys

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
        source = self._urdf_dir if "random_urdfs/" in key else None
        name = f"{file_stem(key)}.{zlib.crc32(str(source).encode()):08x}.npz"
        return self._cache / name

    def _check(self, key: str) -> str:
        if key not in self._split:
            raise KeyError(f"unknown object model {key!r}")
        return key

    def digest(self) -> str:
        """16 hex digits naming this set's models, what a heap file's ``object_set`` stamp
        records: the sha256 of the set's name, :data:`MODELS_VERSION` and its sorted keys
        with their splits.

        Cheap (no model is built: ~1 ms for the 2079 keys of the concave set, once per set
        object) and the same on every machine with the same keys. It changes when the set's
        models would: another list of keys (a ``per_family``, random_urdfs missing from
        ``pybullet_data``) or another :data:`MODELS_VERSION`, which a change in how a model
        is built must raise (``tests/test_object_set.py`` holds a digest of sample models
        of each set, and fails on such a change until the version and that digest are
        updated). A refactor that leaves every model as it was leaves committed heap files
        valid.
        """
        if getattr(self, "_digest", None) is None:
            import hashlib

            h = hashlib.sha256(f"{self.name}\0{MODELS_VERSION}\0".encode())
            for key in self._keys:
                h.update(f"{key}\0{self._split[key]}\0".encode())
            self._digest = h.hexdigest()[:16]
        return self._digest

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


# ---- the concave-rich set ----------------------------------------------------------------

CONCAVE_FAMILIES = ("mug", "bowl", "cup", "tray", "l_profile", "u_profile", "ring", "box_hole")
CONVEX_PER_FAMILY = 40
"""Models of each convex family (:data:`PROCEDURAL_FAMILIES`) in the concave set: boxes,
cans, books and pens still belong in a household heap, as a minority."""
CONCAVE_THRESHOLD = 0.85
"""A model has a real concavity when its volume is at most this fraction of its convex
hull's (the issue's target: at least 60% of a concave set's models)."""


def _ring_sectors(
    r_in: float, r_out: float, z0: float, z1: float, n: int, phase: float = 0.0
) -> list[np.ndarray]:
    """``n`` convex sectors (8 corners each) of an annulus between radii ``r_in`` and
    ``r_out`` and heights ``z0``..``z1``: its polygonal outline, touching, not overlapping."""
    ang = phase + np.linspace(0.0, 2 * np.pi, n + 1)
    out = []
    for a0, a1 in zip(ang[:-1], ang[1:], strict=True):
        pts = [
            (r * np.cos(a), r * np.sin(a), z)
            for a in (a0, a1)
            for r in (r_in, r_out)
            for z in (z0, z1)
        ]
        out.append(np.array(pts))
    return out


def _slanted_sectors(
    rb: tuple[float, float], rt: tuple[float, float], z0: float, z1: float, n: int
) -> list[np.ndarray]:
    """``n`` convex sectors of a conical shell: inner/outer radii ``rb`` at ``z0``, ``rt``
    at ``z1`` (a bowl's wall)."""
    ang = np.linspace(0.0, 2 * np.pi, n + 1)
    out = []
    for a0, a1 in zip(ang[:-1], ang[1:], strict=True):
        pts = []
        for a in (a0, a1):
            c, s = np.cos(a), np.sin(a)
            pts += [(r * c, r * s, z0) for r in rb] + [(r * c, r * s, z1) for r in rt]
        out.append(np.array(pts))
    return out


def _disc(r: float, z0: float, z1: float, n: int) -> np.ndarray:
    """A convex ``n``-gon prism of circumradius ``r`` between heights ``z0`` and ``z1``."""
    ang = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
    return np.vstack([np.c_[ring, np.full(n, z0)], np.c_[ring, np.full(n, z1)]])


def _block(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> np.ndarray:
    """The 8 corners of the box ``lo``..``hi``."""
    return np.array(
        [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )


def _cup_dims(rng: np.random.Generator) -> tuple[float, float]:
    """(outer diameter, height) m of a cup-like body: tall and narrow, or squat and wide."""
    if rng.random() < 0.5:
        d = rng.uniform(0.03, THIN_MAX)
        h = rng.uniform(0.05, 0.11)
    else:
        h = rng.uniform(0.02, THIN_MAX)
        d = rng.uniform(0.05, 0.095)
    return d, h


def _cup_parts(rng: np.random.Generator, n_walls: int = 11) -> list[np.ndarray]:
    d, h = _cup_dims(rng)
    wall = rng.uniform(0.003, 0.005)
    floor = rng.uniform(0.003, 0.006)
    r = d / 2
    return [_disc(r, 0.0, floor, n_walls)] + _ring_sectors(r - wall, r, floor, h, n_walls)


def _mug_parts(rng: np.random.Generator) -> list[np.ndarray]:
    n_walls = 8
    d, h = _cup_dims(rng)
    if rng.random() < 0.5:  # a squat mug: keep the diameter plus handle inside the sizes
        d = min(d, 0.08)
    wall = rng.uniform(0.003, 0.005)
    floor = rng.uniform(0.003, 0.006)
    r = d / 2
    parts = [_disc(r, 0.0, floor, n_walls)] + _ring_sectors(
        r - wall, r, floor, h, n_walls, phase=np.pi / n_walls
    )
    # the handle: a C of three bars on the +x side, its grip 1.2-2 cm out from the wall
    reach = rng.uniform(0.012, 0.02)
    bar = rng.uniform(0.004, 0.007)
    half_w = rng.uniform(0.003, 0.005)
    x_wall = r * np.cos(np.pi / n_walls)  # the flat outer face of the wall sector at +x
    z_lo, z_hi = floor + 0.15 * (h - floor), h - 0.1 * (h - floor)
    if z_hi - z_lo < 3 * bar:
        z_lo, z_hi = floor, h
        bar = min(bar, (z_hi - z_lo) / 3)
    parts.append(_block((x_wall, -half_w, z_hi - bar), (x_wall + reach - bar, half_w, z_hi)))
    parts.append(_block((x_wall, -half_w, z_lo), (x_wall + reach - bar, half_w, z_lo + bar)))
    parts.append(_block((x_wall + reach - bar, -half_w, z_lo), (x_wall + reach, half_w, z_hi)))
    return parts


def _bowl_parts(rng: np.random.Generator) -> list[np.ndarray]:
    n_walls = 11
    h = rng.uniform(0.02, THIN_MAX)
    r_top = rng.uniform(0.03, 0.055)
    r_bot = rng.uniform(0.4, 0.6) * r_top
    wall = rng.uniform(0.003, 0.005)
    floor = rng.uniform(0.003, 0.005)
    parts = [_disc(r_bot, 0.0, floor, n_walls)]
    parts += _slanted_sectors((r_bot - wall, r_bot), (r_top - wall, r_top), floor, h, n_walls)
    return parts


def _tray_parts(rng: np.random.Generator) -> list[np.ndarray]:
    length = rng.uniform(0.07, 0.118)
    width = rng.uniform(0.05, min(length, 0.09))
    h = rng.uniform(0.016, 0.03)
    wall = rng.uniform(0.003, 0.006)
    floor = rng.uniform(0.003, 0.005)
    a, b = length / 2, width / 2
    return [
        _block((-a, -b, 0.0), (a, b, floor)),
        _block((-a, -b, floor), (a, -b + wall, h)),
        _block((-a, b - wall, floor), (a, b, h)),
        _block((-a, -b + wall, floor), (-a + wall, b - wall, h)),
        _block((a - wall, -b + wall, floor), (a, b - wall, h)),
    ]


def _l_profile_parts(rng: np.random.Generator) -> list[np.ndarray]:
    length = rng.uniform(0.05, 0.118)
    leg_a = rng.uniform(0.02, THIN_MAX)
    leg_b = rng.uniform(0.02, THIN_MAX)
    t = rng.uniform(0.003, 0.006)
    return [
        _block((0.0, 0.0, 0.0), (length, leg_a, t)),
        _block((0.0, 0.0, t), (length, t, leg_b)),
    ]


def _u_profile_parts(rng: np.random.Generator) -> list[np.ndarray]:
    length = rng.uniform(0.05, 0.118)
    width = rng.uniform(0.025, THIN_MAX)
    depth = rng.uniform(0.016, THIN_MAX)
    t = rng.uniform(0.003, 0.006)
    return [
        _block((0.0, 0.0, 0.0), (length, width, t)),
        _block((0.0, 0.0, t), (length, t, depth)),
        _block((0.0, width - t, t), (length, width, depth)),
    ]


def _ring_parts(rng: np.random.Generator) -> list[np.ndarray]:
    n = int(rng.integers(10, MAX_RING_SECTORS + 1))
    r_out = rng.uniform(0.021, 0.05)
    band = rng.uniform(0.004, min(0.012, 0.45 * r_out))
    h = rng.uniform(0.016, THIN_MAX)
    return _ring_sectors(r_out - band, r_out, 0.0, h, n)


def _box_hole_parts(rng: np.random.Generator) -> list[np.ndarray]:
    length = rng.uniform(0.05, 0.118)
    width = rng.uniform(0.045, min(length, 0.09))
    h = rng.uniform(0.016, THIN_MAX)
    a, b = length / 2, width / 2
    wall_x = rng.uniform(0.006, 0.3 * a)
    wall_y = rng.uniform(0.006, 0.3 * b)
    return [
        _block((-a, -b, 0.0), (a, -b + wall_y, h)),
        _block((-a, b - wall_y, 0.0), (a, b, h)),
        _block((-a, -b + wall_y, 0.0), (-a + wall_x, b - wall_y, h)),
        _block((a - wall_x, -b + wall_y, 0.0), (a, b - wall_y, h)),
    ]


MAX_RING_SECTORS = 12
_CONCAVE_FAMILIES: dict[str, Callable[[np.random.Generator], list[np.ndarray]]] = {
    "mug": _mug_parts,
    "bowl": _bowl_parts,
    "cup": _cup_parts,
    "tray": _tray_parts,
    "l_profile": _l_profile_parts,
    "u_profile": _u_profile_parts,
    "ring": _ring_parts,
    "box_hole": _box_hole_parts,
}


def _principal_transform(center: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """(4,4) taking a solid with centre of mass ``center`` and inertia tensor ``inertia``
    (about it) to its principal frame (as :func:`_to_principal_frame` does a hull)."""
    _, vectors = np.linalg.eigh(inertia)
    R = vectors.T
    if np.linalg.det(R) < 0:
        R[2] *= -1
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ center
    return T


def _moved(parts: list[np.ndarray], T: np.ndarray) -> list[np.ndarray]:
    return [np.asarray(v, dtype=float) @ T[:3, :3].T + T[:3, 3] for v in parts]


def _hull_parts(parts: list[np.ndarray]) -> list[np.ndarray]:
    return [
        np.ascontiguousarray(decomposition.convex_part(v).vertices, dtype=np.float64) for v in parts
    ]


class ConcaveObjectSet(ObjectSet):
    """The concave-rich set (``concave``): real shapes, each a union of convex parts.

    Keys: ``concave/random_urdfs/NNN`` (the random_urdfs meshes with their real shape,
    decomposed by CoACD, :mod:`decomposition`), ``concave/<family>_NNN`` for the
    procedural families of :data:`CONCAVE_FAMILIES` (built directly as touching convex
    parts: mugs with a handle, bowls, cups, trays, L- and U-profiles, rings, boxes with a
    hole), and ``procedural/<family>_NNN`` for :data:`CONVEX_PER_FAMILY` models of each
    convex family (the very models of the convex set). Sizes, densities, colours and the
    80/20 split follow the same rules as the convex set's. Each random_urdfs mesh is a
    union of convex bodies, which are its parts (:func:`decomposition.decompose`); its
    mass properties are the union's (counted on a grid: the bodies overlap). A procedural
    model's are its parts' (which do not overlap).
    """

    name = "concave"

    def __init__(
        self,
        random_urdfs: Path | str | None = None,
        n_random_urdfs: int = N_RANDOM_URDFS,
        per_family: int = PER_FAMILY,
        cache_dir: Path | str | None = None,
        convex_per_family: int = CONVEX_PER_FAMILY,
    ) -> None:
        self._convex_per_family = int(convex_per_family)
        super().__init__(random_urdfs, n_random_urdfs, per_family, cache_dir)

    def _list_keys(self, n_random_urdfs: int, per_family: int) -> list[str]:
        keys = [f"concave/random_urdfs/{i:03d}" for i in self._urdf_ids(n_random_urdfs)]
        for family in CONCAVE_FAMILIES:
            keys.extend(f"concave/{family}_{i:03d}" for i in range(per_family))
        for family in PROCEDURAL_FAMILIES:
            keys.extend(f"procedural/{family}_{i:03d}" for i in range(self._convex_per_family))
        return keys

    @staticmethod
    @functools.cache
    def default() -> ConcaveObjectSet:  # type: ignore[override]
        """The full concave set, shared within a process, its models and decompositions
        cached in :func:`primitives.cache.cache_dir`."""
        return ConcaveObjectSet(cache_dir=cache_dir())

    def _build(self, key: str) -> ObjectModel:
        if key.startswith("procedural/"):
            return super()._build(key)
        rng = _key_rng(key)
        name = key.split("/", 1)[1]
        if name.startswith("random_urdfs/"):
            return self._build_mesh(key, name.split("/", 1)[1], rng)
        family, _ = name.rsplit("_", 1)
        return self._build_parts(key, _CONCAVE_FAMILIES[family](rng), rng)

    def _build_parts(
        self, key: str, raw: list[np.ndarray], rng: np.random.Generator
    ) -> ObjectModel:
        # hulls once; rigid moves and axis scalings keep a hull's vertices its vertices
        parts = _hull_parts(raw)
        _, com, inertia = decomposition.disjoint_mass_properties(parts)
        parts = _moved(parts, _principal_transform(com, inertia))
        extents = np.ptp(np.concatenate(parts), axis=0)
        if not _within_sizes(extents):
            scale = _fit_scale(extents, rng)
            parts = [v * scale for v in parts]
            _, com, inertia = decomposition.disjoint_mass_properties(parts)
            parts = _moved(parts, _principal_transform(com, inertia))
        volume, _, inertia = decomposition.disjoint_mass_properties(parts)
        return self._finish(key, parts, volume, np.diag(inertia), rng)

    def _build_mesh(self, key: str, name: str, rng: np.random.Generator) -> ObjectModel:
        assert self._urdf_dir is not None
        path = self._urdf_dir / name / f"{name}.obj"
        mesh = trimesh.load(os.fspath(path), force="mesh", process=True)
        # the real mesh's own convex bodies (or CoACD's parts), cached by the mesh's content
        raw = decomposition.decompose(
            np.asarray(mesh.vertices), np.asarray(mesh.faces), cache_dir=self._cache_root
        )
        _, com, inertia = decomposition.union_mass_properties(raw)
        parts = _moved(list(raw), _principal_transform(com, inertia))
        scale = _fit_scale(np.ptp(np.concatenate(parts), axis=0), rng)
        parts = [v * scale for v in parts]
        _, com, inertia = decomposition.union_mass_properties(parts)
        parts = _moved(parts, _principal_transform(com, inertia))
        volume, _, inertia = decomposition.union_mass_properties(parts)
        return self._finish(key, parts, volume, np.diag(inertia), rng)

    def _finish(
        self,
        key: str,
        parts: list[np.ndarray],
        volume: float,
        unit_inertia: np.ndarray,
        rng: np.random.Generator,
    ) -> ObjectModel:
        density = rng.uniform(*DENSITY)
        mass = float(np.clip(volume * density, *MASS_RANGE))
        hue = rng.random()
        sat = rng.uniform(0.55, 1.0)
        val = rng.uniform(0.6, 1.0)
        r, g, b = colorsys.hsv_to_rgb(hue, sat, val)
        return parts_model(key, parts, mass, unit_inertia, volume, (r, g, b), self._split[key])


def parts_model(
    key: str,
    parts: list[np.ndarray],
    mass: float,
    unit_inertia: np.ndarray,
    volume: float,
    rgb: tuple[float, float, float],
    split: Split,
    friction: float | None = None,
) -> ObjectModel:
    """The model of a solid made of convex ``parts`` (object frame, principal axes):
    its surface (:func:`decomposition.solid_mesh`), ``mass`` kg over ``volume`` m^3, the
    principal moments ``unit_inertia`` per unit density scaled to that mass; every array
    read-only. Shared by the concave set and a user's set."""
    inertia = np.asarray(unit_inertia) * (mass / volume)
    vertices, faces = decomposition.solid_mesh(parts)
    mesh = Mesh(key=key, vertices=vertices, faces=faces)
    mesh.vertices.setflags(write=False)
    mesh.faces.setflags(write=False)
    parts = [np.ascontiguousarray(v, dtype=np.float64) for v in parts]
    for v in parts:
        v.setflags(write=False)
    r, g, b = rgb
    return ObjectModel(
        key=key,
        mesh=mesh,
        mass=float(mass),
        split=split,
        color=(float(r), float(g), float(b), 1.0),
        inertia=(float(inertia[0]), float(inertia[1]), float(inertia[2])),
        parts=tuple(parts),
        solid_volume=float(volume),
        friction=friction,
    )


OBJECT_SETS: dict[str, Callable[[], ObjectSet]] = {
    "convex": ObjectSet.default,
    "concave": ConcaveObjectSet.default,
}
"""The object sets by name."""
DEFAULT_OBJECT_SET = "concave"
"""The set heaps are drawn from when none is named: real shapes (issue 20; the study in
``results/paper_study/``)."""
UNSTAMPED_OBJECT_SET = "convex"
"""The set of a heap file or bench record that names none: every one written before heap
files named their set was drawn from the convex set (``results/paper_study_convex/``), and
records of the convex set still name none, so that they resume those."""


def object_set(name: str = DEFAULT_OBJECT_SET) -> ObjectSet:
    """The named object set (shared within a process). Raises ValueError for an unknown
    name, listing the known ones."""
    try:
        make = OBJECT_SETS[name]
    except KeyError:
        import difflib

        close = difflib.get_close_matches(str(name), OBJECT_SETS, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ValueError(
            f"unknown object set {name!r} (known: {', '.join(OBJECT_SETS)}){hint}"
        ) from None
    return make()


def default_object_set() -> ObjectSet:
    """The set heaps are drawn from when none is named (:data:`DEFAULT_OBJECT_SET`)."""
    return object_set(DEFAULT_OBJECT_SET)
