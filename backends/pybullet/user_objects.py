"""A user's own object set: a folder of meshes (OBJ, STL, PLY, GLB), or one mesh file, with
an optional YAML manifest.

The manifest is ``objects.yaml`` in the folder (or a ``.yaml`` file given instead of the
folder, its meshes named relative to it)::

    default:              # applies to every mesh (each key optional)
      scale: 0.001        # a number or [sx, sy, sz]: the file's units to metres (default 1)
      density: 600        # kg/m^3 (default 500), or
      # mass: 0.2         # kg: the model's mass whatever its volume
      friction: 0.6       # lateral friction (default: the world's, 0.5)
    objects:
      mug.obj: {scale: 0.01, split: test}   # split: train or test (default: 80/20 by key)
      teddy.obj: {mass: 0.15}

Every model is checked when the set is loaded, and the set is refused with one line
naming the file and what is wrong (:class:`ObjectSetError`, a ValueError) for a file that
cannot be read, a mesh that is empty or degenerate, one too big for the bin, or a bad
manifest entry; no model is ever dropped. A mesh that is not watertight (pybullet_data's
mug is not) is repaired where filling its holes closes it, and otherwise decomposed from
its surface (CoACD's own remeshing); :attr:`UserObjectSet.notes` says which, one line a
model. Each model is then a union of convex parts (:mod:`backends.pybullet.decomposition`,
cached by content), in its principal frame, keyed ``user/<file stem>``.
"""

from __future__ import annotations

import colorsys
import os
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
import yaml

from backends.pybullet import decomposition
from backends.pybullet.objects import (
    ObjectModel,
    ObjectSet,
    _key_rng,
    _moved,
    _principal_transform,
    parts_model,
)
from primitives.types import BinGeometry

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb")
MANIFEST = "objects.yaml"
DEFAULT_DENSITY = 500.0
ENTRY_KEYS = ("scale", "density", "mass", "friction", "split")
MIN_EXTENT = 0.003
"""A model thinner than this (m) along any axis is degenerate."""


class ObjectSetError(ValueError):
    """A user object set that cannot be loaded: ``PATH: what is wrong``, one line."""


def _fail(path: Path, message: str) -> ObjectSetError:
    return ObjectSetError(f"{path}: {message}")


def _number(path: Path, where: str, key: str, value: Any, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
        raise _fail(path, f"{where}: {key} must be a number, got {value!r}")
    if positive and value <= 0:
        raise _fail(path, f"{where}: {key} must be positive, got {value!r}")
    return float(value)


def _entry(path: Path, where: str, entry: Any) -> dict[str, Any]:
    """A checked manifest entry (``default`` or one object's)."""
    if entry is None:
        return {}
    if not isinstance(entry, dict):
        raise _fail(path, f"{where}: expected a mapping of {', '.join(ENTRY_KEYS)}")
    out: dict[str, Any] = {}
    for key, value in entry.items():
        if key not in ENTRY_KEYS:
            raise _fail(path, f"{where}: unknown key {key!r} (known: {', '.join(ENTRY_KEYS)})")
        if key == "scale":
            if isinstance(value, list):
                if len(value) != 3:
                    raise _fail(path, f"{where}: scale must be a number or [sx, sy, sz]")
                out[key] = np.array([_number(path, where, key, v) for v in value])
            else:
                out[key] = np.full(3, _number(path, where, key, value))
        elif key == "split":
            if value not in ("train", "test"):
                raise _fail(path, f"{where}: split must be train or test, got {value!r}")
            out[key] = value
        else:
            out[key] = _number(path, where, key, value)
    if "mass" in out and "density" in out:
        raise _fail(path, f"{where}: give mass or density, not both")
    return out


def _read_manifest(path: Path) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise _fail(path, f"cannot read the manifest ({e.__class__.__name__})") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        raise _fail(path, f"{where}not valid YAML") from None
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise _fail(path, "the manifest must be a mapping with 'default' and 'objects'")
    unknown = set(data) - {"default", "objects"}
    if unknown:
        raise _fail(path, f"unknown top-level key {sorted(unknown)[0]!r} (known: default, objects)")
    objects = data.get("objects") or {}
    if not isinstance(objects, dict):
        raise _fail(path, "'objects' must map mesh file names to entries")
    default = _entry(path, "default", data.get("default"))
    return default, {str(k): _entry(path, f"objects: {k}", v) for k, v in objects.items()}


def _find_meshes(source: Path) -> tuple[list[Path], Path | None]:
    """The mesh files of ``source`` (a folder, a mesh file or a manifest) and the manifest."""
    if source.is_dir():
        meshes = sorted(q for q in source.iterdir() if q.suffix.lower() in MESH_SUFFIXES)
        manifest = source / MANIFEST
        if not meshes:
            raise _fail(source, f"no mesh files ({', '.join(MESH_SUFFIXES)}) in this folder")
        return meshes, manifest if manifest.is_file() else None
    if not source.exists():
        raise _fail(source, "no such file or folder")
    if source.suffix.lower() in (".yaml", ".yml"):
        return [], source
    if source.suffix.lower() not in MESH_SUFFIXES:
        raise _fail(source, f"not a mesh file ({', '.join(MESH_SUFFIXES)}) nor a folder")
    return [source], None


class UserObjectSet(ObjectSet):
    """The models of a folder of meshes, a mesh file or a manifest (see the module doc).

    ``bin`` is the bin the models must fit in; ``cache_dir`` keeps decompositions and
    models (as the other sets do). Raises :class:`ObjectSetError` on the first bad model
    or manifest entry.
    """

    def __init__(
        self,
        source: Path | str,
        bin: BinGeometry | None = None,
        cache_dir: Path | str | None = None,
    ) -> None:
        self.source = Path(source)
        self.bin = bin if bin is not None else BinGeometry()
        self.notes: list[str] = []
        meshes, manifest = _find_meshes(self.source)
        default, entries = _read_manifest(manifest) if manifest is not None else ({}, {})
        if manifest is not None and not meshes:  # a manifest file: its entries are the meshes
            meshes = [manifest.parent / name for name in sorted(entries)]
            if not meshes:
                raise _fail(manifest, "the manifest lists no objects")
        base = manifest.parent if manifest is not None else None
        by_name = {q.name: q for q in meshes}
        for name in entries:
            target = (base / name) if base is not None else None
            if name not in by_name and (target is None or not target.is_file()):
                raise _fail(manifest, f"objects: {name}: no such mesh file")  # type: ignore[arg-type]
        self._files: dict[str, Path] = {}
        self._entries: dict[str, dict[str, Any]] = {}
        for q in meshes:
            key = f"user/{q.stem}"
            if key in self._files:
                raise _fail(
                    q, f"two meshes are named {q.stem!r} ({self._files[key].name}, {q.name})"
                )
            self._files[key] = q
            self._entries[key] = {**default, **entries.get(q.name, {})}
        self.name = f"user:{self.source}"
        super().__init__(random_urdfs=None, n_random_urdfs=0, per_family=0, cache_dir=None)
        self._cache_root = Path(cache_dir) if cache_dir is not None else None
        for key, entry in self._entries.items():
            if "split" in entry:
                self._split[key] = entry["split"]
        for key in self._keys:  # every model is checked now, not when a heap first needs it
            self.model(key)

    def _list_keys(self, n_random_urdfs: int, per_family: int) -> list[str]:
        return list(self._files)

    def digest(self) -> str:
        """8 hex digits of the set's files and manifest entries (what a heap stamp names)."""
        crc = 0
        for key in self._keys:
            crc = zlib.crc32(self._files[key].read_bytes(), crc)
            crc = zlib.crc32(
                repr(sorted((k, str(v)) for k, v in self._entries[key].items())).encode(), crc
            )
        return f"{crc & 0xFFFFFFFF:08x}"

    def _build(self, key: str) -> ObjectModel:
        path = self._files[key]
        entry = self._entries[key]
        try:
            loaded = trimesh.load(os.fspath(path), force="mesh", process=True)
        except Exception as e:  # trimesh raises many kinds for a broken file
            raise _fail(
                path, f"cannot read this mesh ({e.__class__.__name__}: {e})"[:300]
            ) from None
        if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
            raise _fail(path, "the mesh is empty (no triangles)")
        mesh = loaded
        if not np.isfinite(mesh.vertices).all():
            raise _fail(path, "the mesh has vertices that are not finite numbers")
        mesh.apply_transform(np.diag([*entry.get("scale", np.ones(3)), 1.0]))
        mesh.remove_unreferenced_vertices()
        ext = mesh.extents
        if ext.min() < MIN_EXTENT:
            raise _fail(
                path,
                f"the mesh is degenerate: {ext.min() * 1000:.2g} mm thick (at least "
                f"{MIN_EXTENT * 1000:g} mm; is its scale right?)",
            )
        room = min(self.bin.inner_size[0], self.bin.inner_size[1], self.bin.wall_height * 3)
        if ext.max() > room:
            raise _fail(
                path,
                f"the mesh is too big for the bin: {ext.max():.3g} m across (at most {room:g} m; "
                "give a scale in the manifest if its units are not metres)",
            )
        remesh = False
        if not mesh.is_watertight:
            holes = mesh.copy()
            trimesh.repair.fill_holes(holes)
            if holes.is_watertight:
                mesh = holes
                self.notes.append(f"{path}: not watertight; repaired by filling its holes")
            else:
                remesh = True
                self.notes.append(
                    f"{path}: not watertight and its holes cannot be filled; decomposed from its "
                    "surface (CoACD's remeshing)"
                )
        single = bool(mesh.is_watertight and mesh.body_count == 1)
        parts = decomposition.decompose(
            np.asarray(mesh.vertices),
            np.asarray(mesh.faces),
            remesh=remesh or not (single or decomposition.convex_bodies(mesh.vertices, mesh.faces)),
            cache_dir=self._cache_root,
        )
        if single and mesh.volume > 0:
            volume, com, inertia = float(mesh.volume), mesh.center_mass, mesh.moment_inertia
        else:
            volume, com, inertia = decomposition.union_mass_properties(parts)
        if not volume > 0:
            raise _fail(path, "the mesh encloses no volume: it cannot be made solid")
        T = _principal_transform(np.asarray(com), np.asarray(inertia))
        parts_local = _moved(list(parts), T)
        unit_inertia = np.diag(T[:3, :3] @ np.asarray(inertia) @ T[:3, :3].T)
        mass = entry["mass"] if "mass" in entry else volume * entry.get("density", DEFAULT_DENSITY)
        rng = _key_rng(key)
        rgb = colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.55, 1.0), rng.uniform(0.6, 1.0))
        return parts_model(
            key,
            parts_local,
            mass,
            unit_inertia,
            volume,
            rgb,
            self._split[key],
            friction=entry.get("friction"),
        )


def open_object_set(spec: str, bin: BinGeometry | None = None) -> ObjectSet:
    """The object set ``spec`` names: a set's name (:func:`objects.object_set`), or a folder,
    mesh file or manifest of the user's (:class:`UserObjectSet`, its models and
    decompositions cached in :func:`primitives.cache.cache_dir`). Raises ValueError
    (:class:`ObjectSetError` for a user set) with a one-line message."""
    from backends.pybullet.objects import OBJECT_SETS, object_set
    from primitives.cache import cache_dir

    if spec in OBJECT_SETS:
        return object_set(spec)
    looks_like_path = os.sep in spec or Path(spec).suffix != "" or Path(spec).exists()
    if not looks_like_path:
        return object_set(spec)  # the unknown-name error, with its did-you-mean
    return UserObjectSet(Path(spec), bin=bin, cache_dir=cache_dir())
