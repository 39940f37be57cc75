"""Per-model grasp sets, computed once and cached (the paper's "precomputed Dex-Net
grasps").

Each model (``Mesh.key``) gets one parallel-jaw and one suction grasp set, sampled with a
seed derived from a stable hash of the key, memoised in memory and, with a
``cache_dir``, stored as ``.npz`` files named after the key, the kind, and a hash of the
gripper spec, the sample count and the file format version. A file whose contents do not
match (corrupt, truncated, another mesh under the same key) is recomputed and replaced.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import zlib
from functools import cache
from pathlib import Path

import numpy as np

from primitives.cache import computation_tag, file_stem
from primitives.grasp_parallel_jaw import (
    ParallelJawGraspSet,
    ParallelJawSpec,
    sample_parallel_jaw_grasps,
)
from primitives.grasp_suction import SuctionGraspSet, SuctionSpec, sample_suction_grasps
from primitives.types import Mesh

FORMAT_VERSION = 1
# the modules whose code decides a grasp set: a change to any of them makes new cache files
_SAMPLING_CODE = [
    Path(__file__).with_name(m)
    for m in (
        "grasp_database.py",
        "grasp_parallel_jaw.py",
        "grasp_suction.py",
        "wrench.py",
        "geometry.py",
        "types.py",
    )
]


@cache
def _code_tag() -> str:
    return computation_tag(_SAMPLING_CODE)


_DEFAULT_PJ = ParallelJawSpec()
_DEFAULT_SUCTION = SuctionSpec()
# stored arrays and their shapes after the leading grasp count
_PJ_FIELDS = {
    "centers": (3,),
    "axes": (3,),
    "widths": (),
    "contacts": (2, 3),
    "normals": (2, 3),
    "qualities": (),
}
_SUCTION_FIELDS = {"points": (3,), "normals": (3,), "planarity": ()}


def stable_seed(key: str) -> int:
    """A seed (0 <= seed < 2**32) that depends only on ``key`` (crc32 of its UTF-8)."""
    return zlib.crc32(key.encode("utf-8")) & 0xFFFFFFFF


def mesh_digest(mesh: Mesh) -> int:
    """crc32 of a mesh's vertex and face arrays (detects a different mesh under a key)."""
    v = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    return zlib.crc32(f.tobytes(), zlib.crc32(v.tobytes())) & 0xFFFFFFFF


class GraspDatabase:
    """Grasp sets per model, computed once per ``Mesh.key``.

    ``cache_dir``: where ``.npz`` files are kept (None: memory only); ``parallel_jaw`` and
    ``suction``: the gripper specs the grasps are sampled for; ``n_samples``: surface
    samples per model and kind.
    """

    def __init__(
        self,
        cache_dir: Path | None = None,
        parallel_jaw: ParallelJawSpec = _DEFAULT_PJ,
        suction: SuctionSpec = _DEFAULT_SUCTION,
        n_samples: int = 300,
    ) -> None:
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.parallel_jaw_spec = parallel_jaw
        self.suction_spec = suction
        self.n_samples = int(n_samples)
        self._memo: dict[tuple[str, str], ParallelJawGraspSet | SuctionGraspSet] = {}
        self.computed = 0  # grasp sets sampled (not loaded) by this instance
        self.loaded = 0  # grasp sets read from the disk cache

    # -- public ---------------------------------------------------------------------
    def parallel_jaw(self, mesh: Mesh) -> ParallelJawGraspSet:
        """The parallel-jaw grasp set of ``mesh`` (object frame, best first)."""
        return self._get(mesh, "pj")  # type: ignore[return-value]

    def suction(self, mesh: Mesh) -> SuctionGraspSet:
        """The suction grasp set of ``mesh`` (object frame, most planar first)."""
        return self._get(mesh, "suction")  # type: ignore[return-value]

    def cache_path(self, mesh: Mesh, kind: str) -> Path | None:
        """The file that holds ``mesh``'s grasps of ``kind`` ("pj" or "suction")."""
        if self.cache_dir is None:
            return None
        spec = self.parallel_jaw_spec if kind == "pj" else self.suction_spec
        tag = repr((FORMAT_VERSION, kind, dataclasses.astuple(spec), self.n_samples, _code_tag()))
        return self.cache_dir / f"{file_stem(mesh.key)}.{kind}.{zlib.crc32(tag.encode()):08x}.npz"

    # -- internals --------------------------------------------------------------------
    def _get(self, mesh: Mesh, kind: str) -> ParallelJawGraspSet | SuctionGraspSet:
        memo_key = (kind, mesh.key)
        if memo_key in self._memo:
            return self._memo[memo_key]
        path = self.cache_path(mesh, kind)
        digest = mesh_digest(mesh)
        result = self._load(path, kind, digest) if path is not None else None
        if result is None:
            result = self._compute(mesh, kind)
            self.computed += 1
            if path is not None:
                self._store(path, kind, digest, result)
        else:
            self.loaded += 1
        self._memo[memo_key] = result
        return result

    def _compute(self, mesh: Mesh, kind: str) -> ParallelJawGraspSet | SuctionGraspSet:
        seed = stable_seed(mesh.key)
        if kind == "pj":
            return sample_parallel_jaw_grasps(
                mesh, self.parallel_jaw_spec, n_samples=self.n_samples, seed=seed
            )
        return sample_suction_grasps(mesh, self.suction_spec, n_samples=self.n_samples, seed=seed)

    @staticmethod
    def _load(path: Path, kind: str, digest: int) -> ParallelJawGraspSet | SuctionGraspSet | None:
        if not path.is_file():
            return None
        fields = _PJ_FIELDS if kind == "pj" else _SUCTION_FIELDS
        try:
            with np.load(path, allow_pickle=False) as z:
                if int(z["format_version"]) != FORMAT_VERSION or int(z["mesh_digest"]) != digest:
                    return None
                arrays = {name: np.array(z[name], dtype=float) for name in fields}
        except Exception:  # corrupt / truncated / foreign file: recompute it
            return None
        m = len(arrays["normals"])
        for name, tail in fields.items():
            a = arrays[name]
            if a.shape != (m, *tail) or not np.isfinite(a).all():
                return None
        if kind == "pj":
            return ParallelJawGraspSet(**arrays)
        return SuctionGraspSet(**arrays)

    @staticmethod
    def _store(path: Path, kind: str, digest: int, result: object) -> None:
        fields = _PJ_FIELDS if kind == "pj" else _SUCTION_FIELDS
        data = {name: getattr(result, name) for name in fields}
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".npz")
            try:
                with os.fdopen(fd, "wb") as fh:
                    np.savez(
                        fh,
                        format_version=np.int64(FORMAT_VERSION),
                        mesh_digest=np.int64(digest),
                        **data,
                    )
                os.replace(tmp, path)
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
        except OSError:
            pass  # a read-only or full cache dir must not break planning
