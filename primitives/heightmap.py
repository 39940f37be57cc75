"""An orthographic top-surface heightmap of the bin, for collision checks of tools that
descend vertically (grippers, the suction tool, the closed gripper lowered for a push).

For a vertical descent, the top surface seen from straight above is exactly what a
finger hits first, so "the tool footprint's cells are all below the fingertip" is the
collision test.

Grid convention: cell ``(i, j)`` covers the square of side ``resolution`` centred on the
world point ``(x0 + j * resolution, y0 + i * resolution)``: the row index ``i`` runs
along world +y, the column index ``j`` along world +x. ``heights[i, j]`` is the world z
(metres) of the highest surface in that cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache, cached_property

import cv2
import numpy as np

from primitives.geometry import deproject_depth


@dataclass(frozen=True, eq=False)
class Heightmap:
    """Top-surface heights on a regular xy grid (see the module docstring for the axes).

    ``heights`` (H,W) float32 world z in metres; ``x0, y0`` world xy (m) of the centre
    of cell (0,0); ``resolution`` cell side (m); ``floor_z`` the world z of the floor the
    map was built over (no cell is lower). Compared and hashed by identity (it holds an
    array); treat ``heights`` as read-only.
    """

    heights: np.ndarray = field(repr=False)
    x0: float
    y0: float
    resolution: float
    floor_z: float = 0.0

    # -- construction -----------------------------------------------------------------
    @staticmethod
    def flat(
        bounds: tuple[float, float, float, float], resolution: float = 0.003, z: float = 0.0
    ) -> Heightmap:
        """A map of constant height ``z`` covering ``bounds = (xmin, xmax, ymin, ymax)``."""
        x0, y0, H, W = _grid(bounds, resolution)
        return Heightmap(np.full((H, W), z, dtype=np.float32), x0, y0, resolution, z)

    def with_box(
        self, center_xy: object, half_extents_xy: object, top_z: float, yaw: float = 0.0
    ) -> Heightmap:
        """A copy with every cell whose centre lies in the (yawed) rectangle raised to at
        least ``top_z`` (for synthetic scenes in tests and tools)."""
        ij = np.indices(self.shape).reshape(2, -1).T
        xy = self.xy_of(ij)
        d = xy - np.asarray(center_xy, dtype=float).reshape(2)
        c, s = np.cos(yaw), np.sin(yaw)
        lx = d[:, 0] * c + d[:, 1] * s
        ly = -d[:, 0] * s + d[:, 1] * c
        hx, hy = np.asarray(half_extents_xy, dtype=float).reshape(2)
        inside = ((np.abs(lx) <= hx) & (np.abs(ly) <= hy)).reshape(self.shape)
        h = self.heights.copy()
        h[inside] = np.maximum(h[inside], np.float32(top_z))
        return Heightmap(h, self.x0, self.y0, self.resolution, self.floor_z)

    # -- geometry of the grid ---------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.heights.shape  # type: ignore[return-value]

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """Outer ``(xmin, xmax, ymin, ymax)`` of the map (cell edges), metres."""
        H, W = self.shape
        r = self.resolution
        return (self.x0 - r / 2, self.x0 + (W - 0.5) * r, self.y0 - r / 2, self.y0 + (H - 0.5) * r)

    def _ij_float(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xy = np.asarray(xy, dtype=float)
        i = np.floor((xy[..., 1] - self.y0) / self.resolution + 0.5)
        j = np.floor((xy[..., 0] - self.x0) / self.resolution + 0.5)
        return i, j

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """Cell ``(i, j)`` (N,2) int of world points ``xy`` (N,2), clipped into the map."""
        i, j = self._ij_float(xy)
        H, W = self.shape
        return np.stack(
            [np.clip(i, 0, H - 1).astype(np.int64), np.clip(j, 0, W - 1).astype(np.int64)],
            axis=-1,
        )

    def in_bounds(self, xy: np.ndarray) -> np.ndarray:
        """Whether each world point ``xy`` (N,2) falls in a cell of the map; (N,) bool."""
        i, j = self._ij_float(xy)
        H, W = self.shape
        return (i >= 0) & (i < H) & (j >= 0) & (j < W)

    def xy_of(self, ij: np.ndarray) -> np.ndarray:
        """World xy (N,2) of the centres of cells ``ij`` (N,2) (row i, column j)."""
        ij = np.asarray(ij, dtype=float)
        return np.stack(
            [self.x0 + ij[..., 1] * self.resolution, self.y0 + ij[..., 0] * self.resolution],
            axis=-1,
        )

    def cell_centers(self) -> np.ndarray:
        """World xy (H,W,2) of every cell centre."""
        H, W = self.shape
        x = self.x0 + np.arange(W) * self.resolution
        y = self.y0 + np.arange(H) * self.resolution
        X, Y = np.meshgrid(x, y)
        return np.stack([X, Y], axis=-1)

    @cached_property
    def heights_dilated(self) -> np.ndarray:
        """(H,W) max of ``heights`` over each cell's 3x3 neighbourhood (computed once).

        Sampling this at a point bounds the surface within one cell side of that point
        in x and y, so a curve or area sampled at spacing <= ``1.4 * resolution`` here is
        checked conservatively.
        """
        h = np.where(np.isfinite(self.heights), self.heights, np.float32(3e38))
        d = cv2.dilate(h.astype(np.float32), np.ones((3, 3), np.uint8))
        return np.where(d >= np.float32(3e38), np.float32(np.inf), d)

    @cached_property
    def _padded(self) -> np.ndarray:
        """``heights`` with a border of +inf cells, flattened: (H+2)*(W+2)."""
        return _pad_inf(self.heights)

    @cached_property
    def _padded_dilated(self) -> np.ndarray:
        return _pad_inf(self.heights_dilated)

    def _lookup(self, fi: np.ndarray, fj: np.ndarray, dilated: bool) -> np.ndarray:
        """Heights at fractional padded indices (``cell index + 1.5``); +inf off the map.

        Overwrites ``fi`` and ``fj`` (float64 temporaries of the callers): in-place work
        avoids allocating several arrays of the query's size per call.
        """
        H, W = self.shape
        np.clip(fi, 0, H + 1, out=fi)
        np.clip(fj, 0, W + 1, out=fj)
        return self._gather(fi, fj, dilated)

    def _gather(self, fi: np.ndarray, fj: np.ndarray, dilated: bool) -> np.ndarray:
        """Heights at padded indices ``fi, fj`` already clipped into the padded map."""
        W = self.shape[1]
        i = fi.astype(np.intp)
        i *= W + 2
        i += fj.astype(np.intp)
        flat = self._padded_dilated if dilated else self._padded
        return flat[i]

    # -- queries ----------------------------------------------------------------------
    def sample(self, xy: np.ndarray, dilated: bool = False) -> np.ndarray:
        """Height (...,) of the cell containing each world point ``xy`` (...,2) (nearest
        cell); ``+inf`` outside the map (or for NaN input), so that leaving the map counts
        as a collision. With ``dilated``, the max over that cell's 3x3 neighbourhood
        (:attr:`heights_dilated`)."""
        xy = np.asarray(xy, dtype=float)
        return self.sample_xy(xy[..., 0], xy[..., 1], dilated)

    def sample_xy(self, x: np.ndarray, y: np.ndarray, dilated: bool = False) -> np.ndarray:
        """:meth:`sample` of the points with coordinates ``x``, ``y`` (same shape)."""
        H, W = self.shape
        fi = np.asarray((y - self.y0) / self.resolution + 1.5)
        fj = np.asarray((x - self.x0) / self.resolution + 1.5)
        # fmax sends NaN to 0 (the +inf border), as would replacing NaN by -1 and clipping
        for f, hi in ((fi, H + 1), (fj, W + 1)):
            np.fmax(f, 0, out=f)
            np.fmin(f, hi, out=f)
        return self._gather(fi, fj, dilated).astype(float)

    def box_points(
        self,
        centers_xy: np.ndarray,
        half_extents: np.ndarray,
        yaws: np.ndarray,
        spacing: float | None = None,
    ) -> np.ndarray:
        """Sample points (M,P,2) covering M rectangles at spacing <= ``spacing`` (default
        0.7 * resolution) so every cell a rectangle overlaps is visited.

        ``centers_xy`` (M,2); ``half_extents`` (M,2) or (2,) along the rectangle's own
        (u, v) axes; ``yaws`` (M,) angle of the u axis from world +x (rad).
        """
        C, Hx, c, s, gu, gv = self._box_grid(centers_xy, half_extents, yaws, spacing, None)
        U, V = np.meshgrid(gu, gv, indexing="ij")
        lu = Hx[:, :1] * U.ravel()[None, :]  # (M,P), or (1,P) when all boxes share a size
        lv = Hx[:, 1:] * V.ravel()[None, :]
        x = C[:, :1] + c * lu - s * lv
        y = C[:, 1:] + s * lu + c * lv
        return np.stack([x, y], axis=-1)

    def _box_grid(
        self,
        centers_xy: np.ndarray,
        half_extents: np.ndarray,
        yaws: np.ndarray,
        spacing: float | None,
        grid_extents: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The boxes' centres (M,2), half extents (M,2) or (1,2) (one size shared by all),
        cos and sin of the yaws (M,1), and the sample grid along u and v in units of the
        half extents (``gu`` (nu,), ``gv`` (nv,) in [-1, 1]). The grid is sized for the
        largest half extents of the boxes, or for ``grid_extents`` (2,) if given."""
        C = np.atleast_2d(np.asarray(centers_xy, dtype=float))
        M = len(C)
        Hx = np.asarray(half_extents, dtype=float)
        if Hx.shape == (2,):
            Hx = Hx.reshape(1, 2)  # shared by all boxes: broadcasting does the rest
        elif Hx.shape != (M, 2):
            Hx = np.broadcast_to(Hx, (M, 2))
        yaw = np.asarray(yaws, dtype=float)
        if yaw.shape != (M,):
            yaw = np.broadcast_to(yaw, (M,))
        step = spacing if spacing is not None else 0.7 * self.resolution
        if grid_extents is not None:
            hmax = np.asarray(grid_extents, dtype=float).reshape(2)
        else:
            hmax = Hx.max(axis=0) if M else np.zeros(2)
        # math.ceil on Python floats: the same double arithmetic as np.ceil, less overhead
        nu = math.ceil(2 * float(hmax[0]) / step) + 1
        nv = math.ceil(2 * float(hmax[1]) / step) + 1
        gu, gv = _unit_grid(nu), _unit_grid(nv)
        return C, Hx, np.cos(yaw)[:, None], np.sin(yaw)[:, None], gu, gv

    def max_in_boxes(
        self,
        centers_xy: np.ndarray,
        half_extents: np.ndarray,
        yaws: np.ndarray,
        spacing: float | None = None,
        grid_extents: np.ndarray | None = None,
        coarse: bool = False,
    ) -> np.ndarray:
        """Highest surface (M,) under each of M yawed rectangles (``+inf`` if any part is
        outside the map). Arguments as in :meth:`box_points`; ``grid_extents`` (2,), if
        given, sizes the sample grid instead of the largest of ``half_extents``, so that a
        subset of boxes is sampled exactly as in a call with all of them.

        With ``coarse``, only 3 x 3 of the samples (the first, middle and last along each
        axis) are looked at: a lower bound of the full answer (the same floats at those
        samples), for culling boxes that are certainly blocked at a fraction of the cost.
        """
        C = np.atleast_2d(np.asarray(centers_xy, dtype=float))
        if len(C) == 0:
            return np.zeros(0)
        inv = 1.0 / self.resolution
        C, Hx, c, s, gu, gv = self._box_grid(C, half_extents, yaws, spacing, grid_extents)
        if coarse:
            gu, gv = gu[[0, len(gu) // 2, -1]], gv[[0, len(gv) // 2, -1]]
        # Sample p = (a, b) of the nu x nv grid sits at local (lu, lv) = (hu gu[a], hv gv[b])
        # (in cells), at fractional column c lu - s lv and row s lu + c lv from the centre.
        # The products depend on a or on b only, so they are formed on (M,nu) and (M,nv)
        # and only the sums on the full (M,nu,nv) grid: the same operations on the same
        # numbers as on the flattened (M,P) grid, hence the same floats.
        lu = (Hx[:, :1] * inv) * gu[None, :]  # (M,nu) or (1,nu)
        lv = (Hx[:, 1:] * inv) * gv[None, :]  # (M,nv) or (1,nv)
        fj = (c * lu)[:, :, None] - (s * lv)[:, None, :]  # (M,nu,nv)
        fj += ((C[:, 0] - self.x0) * inv + 1.5)[:, None, None]
        fi = (s * lu)[:, :, None] + (c * lv)[:, None, :]
        fi += ((C[:, 1] - self.y0) * inv + 1.5)[:, None, None]
        M = len(C)
        h = self._lookup(fi.reshape(M, -1), fj.reshape(M, -1), False)
        return h.max(axis=1).astype(float)

    def max_in_box(self, center_xy: object, half_extents_xy: object, yaw: float = 0.0) -> float:
        """Highest surface (m) under one yawed rectangle; see :meth:`max_in_boxes`."""
        return float(
            self.max_in_boxes(
                np.asarray(center_xy, dtype=float).reshape(1, 2),
                np.asarray(half_extents_xy, dtype=float).reshape(2),
                np.asarray([yaw]),
            )[0]
        )


@cache
def _unit_grid(n: int) -> np.ndarray:
    """``n`` evenly spaced samples of [-1, 1] (just 0 for ``n == 1``), read-only (cached:
    a handful of sizes recur in thousands of box queries)."""
    g = np.linspace(-1.0, 1.0, n) if n > 1 else np.zeros(1)
    g.flags.writeable = False
    return g


def _pad_inf(h: np.ndarray) -> np.ndarray:
    H, W = h.shape
    p = np.full((H + 2, W + 2), np.inf, dtype=np.float32)
    p[1:-1, 1:-1] = h
    return p.ravel()


def _grid(
    bounds: tuple[float, float, float, float], resolution: float
) -> tuple[float, float, int, int]:
    xmin, xmax, ymin, ymax = (float(b) for b in bounds)
    if not (xmax > xmin and ymax > ymin and resolution > 0):
        raise ValueError(f"bad heightmap bounds {bounds} or resolution {resolution}")
    W = max(1, int(round((xmax - xmin) / resolution)))
    H = max(1, int(round((ymax - ymin) / resolution)))
    return xmin + resolution / 2, ymin + resolution / 2, H, W


def heightmap_from_points(
    points: np.ndarray,
    bounds: tuple[float, float, float, float],
    resolution: float = 0.003,
    floor_z: float = 0.0,
    max_fill_iterations: int = 200,
) -> Heightmap:
    """Bin world points (N,3) into a heightmap keeping the highest z per cell.

    Points outside ``bounds = (xmin, xmax, ymin, ymax)`` or not finite are ignored.
    Cells no point fell into (camera shadows, gaps between pixels) are filled
    conservatively: repeatedly by the maximum of their already-known 8-neighbours (a
    grey dilation), up to ``max_fill_iterations`` rings; cells still unknown after that
    (no point anywhere near) become ``+inf`` (treated as obstacles). No cell is lower than
    ``floor_z``.
    """
    x0, y0, H, W = _grid(bounds, resolution)
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    # cell coordinates before flooring; NaN and +-inf fail the range tests below, so a
    # point is kept exactly when it is finite and inside (floor(f) >= 0 iff f >= 0, and
    # floor(f) < W iff f < W for integer W; on [0, W) truncation equals floor). The
    # arithmetic is done in place: on ~1e5 points, fresh temporaries cost more than it.
    fj = P[:, 0] - x0
    fj /= resolution
    fj += 0.5
    fi = P[:, 1] - y0
    fi /= resolution
    fi += 0.5
    z = P[:, 2]
    ok = fi >= 0
    ok &= fi < H
    ok &= fj >= 0
    ok &= fj < W
    ok &= np.isfinite(z)
    cells = fi[ok].astype(np.int64)
    cells *= W
    cells += fj[ok].astype(np.int64)
    flat = np.full(H * W, -np.inf, dtype=np.float32)
    np.maximum.at(flat, cells, z[ok].astype(np.float32))
    h = flat.reshape(H, W)
    known = np.isfinite(h)
    if not known.all():
        kernel = np.ones((3, 3), np.uint8)
        low = np.float32(-1e6)  # stand-in for "unknown" that cv2 can dilate over
        work = np.where(known, h, low).astype(np.float32)
        for _ in range(max_fill_iterations):
            if known.all():
                break
            grown = cv2.dilate(work, kernel, borderType=cv2.BORDER_REPLICATE)
            new = grown > low
            new &= ~known
            if not new.any():
                break
            np.copyto(work, grown, where=new)
            known |= new
        h = np.where(known, work, np.float32(np.inf))
    h = np.maximum(h, np.float32(floor_z))
    return Heightmap(h.astype(np.float32), x0, y0, float(resolution), float(floor_z))


def heightmap_from_depth(
    depth: np.ndarray,
    K: np.ndarray,
    T_world_camera: np.ndarray,
    bounds: tuple[float, float, float, float],
    resolution: float = 0.003,
    floor_z: float = 0.0,
) -> Heightmap:
    """Top-surface heightmap of a depth image.

    ``depth`` (H,W) metres along the optical axis, ``K`` (3,3), ``T_world_camera`` (4,4);
    ``bounds = (xmin, xmax, ymin, ymax)`` world metres of the map, ``resolution`` m per
    cell, ``floor_z`` world z below which nothing is reported. Each valid pixel is
    deprojected and binned into the orthographic grid (highest z wins); empty cells are
    filled as in :func:`heightmap_from_points`.
    """
    P = deproject_depth(depth, K, T_world_camera).reshape(-1, 3)
    return heightmap_from_points(P, bounds, resolution=resolution, floor_z=floor_z)
