"""The overhead RGB-D camera: pinhole intrinsics, OpenCV pose, pybullet rendering, masks.

Conventions. ``K`` is the usual pinhole matrix with pixel centres at integer coordinates
(pixel (u, v) covers [u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]); ``T_world_camera`` is the
camera pose with x right, y down, z forward (OpenCV). The OpenGL projection handed to
pybullet is built from K so that a world point projected with K and T_world_camera lands
on the pixel pybullet draws it on.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import pybullet as p

from primitives.types import BinGeometry

_EYE_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera frame -> OpenGL eye frame


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: ``K`` (3,3) pixels, ``T_world_camera`` (4,4), image size, clip planes.

    ``near``/``far`` (metres) bound the depth that pybullet can render.
    """

    width: int
    height: int
    K: np.ndarray = field(repr=False)
    T_world_camera: np.ndarray = field(repr=False)
    near: float = 0.05
    far: float = 2.0

    @staticmethod
    def overhead(
        bin: BinGeometry,
        width: int = 320,
        height: int = 240,
        height_above_floor: float = 0.75,
        margin: float = 0.01,
    ) -> Camera:
        """A camera above the bin's floor centre looking straight down.

        Square pixels; the focal length is the largest for which the bin's outer rim (walls
        included), grown by ``margin`` metres, fits in the image.
        """
        cx_w, cy_w, z0 = bin.center
        hx = bin.inner_size[0] / 2 + bin.wall_thickness + margin
        hy = bin.inner_size[1] / 2 + bin.wall_thickness + margin
        d = height_above_floor - bin.wall_height  # camera to the rim plane
        f = min((width / 2) * d / hx, (height / 2) * d / hy)
        K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
        T = np.eye(4)
        T[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
        T[:3, 3] = (cx_w, cy_w, z0 + height_above_floor)
        return Camera(width, height, K, T)

    # ---- OpenGL matrices for pybullet --------------------------------------------------

    @property
    def view_matrix(self) -> list[float]:
        """World -> OpenGL eye transform, column-major (16 floats), as pybullet wants."""
        T_eye_world = _EYE_FROM_CV @ np.linalg.inv(self.T_world_camera)
        return T_eye_world.flatten(order="F").tolist()

    @property
    def projection_matrix(self) -> list[float]:
        """OpenGL projection equivalent to K (column-major, 16 floats)."""
        W, H = self.width, self.height
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        n, f = self.near, self.far
        P = np.zeros((4, 4))
        P[0, 0] = 2 * fx / W
        # An exact OpenGL equivalent of K would use (cx + 0.5) and (cy + 0.5): pixel edges
        # at half-integers. TinyRenderer samples coverage at the pixel's lower-left corner
        # of its bottom-up raster instead of its centre, which moves the drawn image by half
        # a pixel in u and v; the principal point below is shifted to cancel that, so the
        # rendered pixels match K (checked in tests/test_pybullet_backend.py).
        P[0, 2] = 1 - 2 * cx / W
        P[1, 1] = 2 * fy / H
        P[1, 2] = 2 * (cy + 1.0) / H - 1
        P[2, 2] = -(f + n) / (f - n)
        P[2, 3] = -2 * f * n / (f - n)
        P[3, 2] = -1.0
        return P.flatten(order="F").tolist()

    # ---- rendering ---------------------------------------------------------------------

    def render(self, client: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Render with pybullet's TinyRenderer.

        Returns rgb (H,W,3) uint8, depth (H,W) float32 metres along the optical axis, and
        seg (H,W) int32 body id per pixel (-1 where nothing was drawn).
        """
        rgb, zb, seg = self.render_raw(client)
        return rgb, self.depth_from_zbuffer(zb), seg

    def render_raw(self, client: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """rgb (H,W,3) uint8, OpenGL z-buffer (H,W) in [0, 1] and seg (H,W) int32."""
        rgba, zb, seg = self.render_rgba(client)
        return cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB), zb, seg

    def render_rgba(self, client: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """rgba (H,W,4) uint8, OpenGL z-buffer (H,W) float32 in [0, 1] and seg (H,W) int32:
        the renderer's own buffers (new arrays on every call)."""
        _, _, rgba, zbuf, seg = p.getCameraImage(
            self.width,
            self.height,
            viewMatrix=self.view_matrix,
            projectionMatrix=self.projection_matrix,
            renderer=p.ER_TINY_RENDERER,
            shadow=0,
            lightDirection=(0.3, 0.4, 1.0),
            physicsClientId=client,
        )
        shape = (self.height, self.width)
        rgba = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(shape + (4,)))
        zb = np.asarray(zbuf, dtype=np.float32).reshape(shape)
        seg = np.asarray(seg, dtype=np.int32).reshape(shape)
        return rgba, zb, seg

    def depth_from_zbuffer(self, zbuf: np.ndarray) -> np.ndarray:
        """(H,W) float32 metres along the optical axis from an OpenGL z-buffer."""
        zb = np.asarray(zbuf, dtype=np.float64)
        n, f = self.near, self.far
        return (f * n / (f - (f - n) * zb)).astype(np.float32)

    @property
    def key(self) -> tuple:
        """A hashable identity of what this camera renders (size, intrinsics, pose, clip)."""
        return (
            self.width,
            self.height,
            self.K.tobytes(),
            self.T_world_camera.tobytes(),
            self.near,
            self.far,
        )

    # ---- geometry ----------------------------------------------------------------------

    def _camera_from_world(self) -> np.ndarray:
        """(4,4) T_camera_world, inverted once for each value of ``T_world_camera`` (the
        same ``np.linalg.inv`` as on every call before, so the same numbers)."""
        key = self.T_world_camera.tobytes()
        cached = self.__dict__.get("_T_cw")
        if cached is None or cached[0] != key:
            cached = (key, np.linalg.inv(self.T_world_camera))
            self.__dict__["_T_cw"] = cached  # a cache, not a field: frozen does not apply
        return cached[1]

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N,2) (u, v) and depths (N,) m of world points (N,3)."""
        P = np.asarray(points_world, dtype=float).reshape(-1, 3)
        T_cw = self._camera_from_world()
        Pc = P @ T_cw[:3, :3].T + T_cw[:3, 3]
        z = Pc[:, 2]
        uv = (Pc[:, :2] / z[:, None]) * np.diag(self.K)[:2] + self.K[:2, 2]
        return uv, z

    def silhouette(self, points_world: np.ndarray) -> np.ndarray:
        """(H,W) bool: the pixels whose centres lie inside the projected points' 2-D hull.

        For a convex solid given by its vertices this is exactly its amodal mask, drawn with
        the same coverage rule as the renderer (pixel centre inside), so an unoccluded
        object's amodal mask equals its modal mask pixel for pixel. (cv2.fillConvexPoly
        would also colour every pixel the outline touches: about half a pixel too wide.)
        """
        mask = np.zeros((self.height, self.width), dtype=bool)
        self.add_silhouette(mask, points_world)
        return mask

    def add_silhouette(self, mask: np.ndarray, points_world: np.ndarray) -> None:
        """Set in ``mask`` ((H,W) bool, in place) the pixels of :meth:`silhouette`: the
        union of several convex solids' silhouettes without an image per solid. (The
        amodal masks of a heap of 15 concave-set objects, ~90 parts: 12.0 ms instead of
        20.6 ms with an image per part and the camera's inverse pose recomputed for each;
        the same pixels.)"""
        H, W = self.height, self.width
        uv, z = self.project(points_world)
        if len(uv) < 3 or np.any(z <= 0):
            return
        hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2).astype(np.float64)
        u0 = max(int(np.floor(hull[:, 0].min())), 0)
        u1 = min(int(np.ceil(hull[:, 0].max())), W - 1)
        v0 = max(int(np.floor(hull[:, 1].min())), 0)
        v1 = min(int(np.ceil(hull[:, 1].max())), H - 1)
        if len(hull) < 3 or u0 > u1 or v0 > v1:
            return
        # each pixel row cuts the convex polygon in one interval of u
        vs = np.arange(v0, v1 + 1, dtype=np.float64)[:, None]
        a, b = hull, np.roll(hull, -1, axis=0)
        lo = np.minimum(a[:, 1], b[:, 1])
        hi = np.maximum(a[:, 1], b[:, 1])
        dv = b[:, 1] - a[:, 1]
        crosses = (vs >= lo) & (vs <= hi) & (hi > lo)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = a[:, 0] + (vs - a[:, 1]) / dv * (b[:, 0] - a[:, 0])
        u_min = np.where(crosses, u, np.inf).min(axis=1)
        u_max = np.where(crosses, u, -np.inf).max(axis=1)
        cols = np.arange(u0, u1 + 1, dtype=np.float64)[None, :]
        inside = (cols >= u_min[:, None]) & (cols <= u_max[:, None])
        mask[v0 : v1 + 1, u0 : u1 + 1] |= inside


@dataclass
class Frame:
    """One rendering: images plus per-object modal and (if asked for) amodal masks (object
    id -> (H,W) bool)."""

    rgb: np.ndarray
    depth: np.ndarray
    seg: np.ndarray
    modal: dict[int, np.ndarray]
    amodal: dict[int, np.ndarray]


def render_frame(
    camera: Camera,
    client: int,
    bodies: dict[int, int],
    vertices_world: dict[int, np.ndarray | Sequence[np.ndarray]],
    timers: dict[str, float] | None = None,
    render: Callable[[Camera], tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None,
    amodal: bool = True,
) -> Frame:
    """Render and build masks for the objects in ``bodies`` (object id -> body id).

    ``render(camera)`` -> (rgb, depth, seg) replaces :meth:`Camera.render` if given
    (the world's composited rendering, :meth:`World.render`).

    Modal masks come from the segmentation buffer; amodal masks (only with ``amodal``;
    see :func:`amodal_mask`) from the projected solids (``vertices_world``, object id ->
    (V,3) hull vertices, or a list of them: the convex parts of a concave solid).
    """
    t0 = time.perf_counter()
    rgb, depth, seg = render(camera) if render is not None else camera.render(client)
    modal: dict[int, np.ndarray] = {}
    amodals: dict[int, np.ndarray] = {}
    for oid, body in bodies.items():
        m = seg == body
        modal[oid] = m
        if amodal:
            amodals[oid] = amodal_mask(camera, vertices_world[oid], m)
    if timers is not None:
        timers["rendering"] = timers.get("rendering", 0.0) + time.perf_counter() - t0
    return Frame(rgb, depth, seg, modal, amodals)


def amodal_mask(
    camera: Camera, vertices_world: np.ndarray | Sequence[np.ndarray], modal: np.ndarray
) -> np.ndarray:
    """An object's amodal mask: its projected solid united with its modal mask, so that
    modal <= amodal holds pixel by pixel despite rasterisation differences at the edges.

    ``vertices_world``: a convex solid's vertices (V,3), or a sequence of them, the convex
    parts of a concave solid, whose silhouette is the union of the parts' (a mug's handle
    keeps its hole, a ring its middle)."""
    mask = modal.copy()
    if isinstance(vertices_world, np.ndarray):
        camera.add_silhouette(mask, vertices_world)
        return mask
    for part in vertices_world:
        camera.add_silhouette(mask, part)
    return mask
