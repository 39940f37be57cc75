"""The depth image as the GQ-CNNs see it: the observation's depth prepared for planning
(:class:`DepthImage`: holes filled, lightly smoothed, with the camera's pixel-to-world
geometry) and the aligned crops cut from it (:func:`crops_at`).

A grasp candidate is seen by the network as a ``CROP x CROP`` depth crop centred on the
grasp and rotated so that its x axis is the grasp axis (parallel jaw) or the horizontal
direction of the approach (suction); the crop spans ``CROP_METRES[kind]``. Depth values
are taken relative to the gripper's depth and scaled by ``DEPTH_SCALE``; pixels without a
return (depth 0) are filled from their farthest valid neighbours first (a dropout is
usually the far side of an edge), so a hole reads as the lower surface.

World coordinates come from ``K`` and ``T_world_camera`` (a camera looking down on the
bin). Separate from the sampler, the network and the collision checks because all three
read the same prepared image and the same crops: this module is what they share.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

CROP = 32
DEPTH_SCALE = 0.03  # metres of depth per unit of the normalised crop
CROP_METRES = {"gqcnn-pj": 0.08, "gqcnn-suction": 0.06}


def fill_depth(depth: np.ndarray, iterations: int = 4) -> np.ndarray:
    """``depth`` (H,W) with 0 / non-finite pixels filled by the farthest valid neighbour
    (repeated 3x3 grey dilations), the rest by the farthest depth in the image; float32."""
    d = np.asarray(depth, dtype=np.float32).copy()
    d[~np.isfinite(d)] = 0.0
    hole = d <= 0
    if not hole.any():
        return d
    if hole.all():
        return np.ones_like(d)
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(iterations):
        grown = cv2.dilate(d, kernel)
        d[hole] = grown[hole]
        hole = d <= 0
        if not hole.any():
            return d
    d[hole] = float(d.max())
    return d


@dataclass
class DepthImage:
    """One observation's depth prepared for planning: filled and lightly smoothed depth,
    the camera, the floor's world height."""

    depth: np.ndarray  # (H,W) float32, filled
    K: np.ndarray
    T: np.ndarray  # T_world_camera
    floor_z: float = 0.0

    @staticmethod
    def of(depth: np.ndarray, K: np.ndarray, T: np.ndarray, floor_z: float = 0.0) -> DepthImage:
        filled = fill_depth(depth)
        return DepthImage(cv2.GaussianBlur(filled, (3, 3), 0.8), K, T, float(floor_z))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    def sample(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Bilinear depth at fractional pixels (clamped to the image)."""
        H, W = self.depth.shape
        u = np.clip(u, 0, W - 1.001)
        v = np.clip(v, 0, H - 1.001)
        u0 = np.floor(u).astype(np.intp)
        v0 = np.floor(v).astype(np.intp)
        du, dv = u - u0, v - v0
        d = self.depth
        return (
            d[v0, u0] * (1 - du) * (1 - dv)
            + d[v0, u0 + 1] * du * (1 - dv)
            + d[v0 + 1, u0] * (1 - du) * dv
            + d[v0 + 1, u0 + 1] * du * dv
        )

    def ray(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """World ray directions (N,3) (unit camera depth) through fractional pixels."""
        K = np.asarray(self.K, dtype=float)
        xn = (np.asarray(u, dtype=float) - K[0, 2]) / K[0, 0]
        yn = (np.asarray(v, dtype=float) - K[1, 2]) / K[1, 1]
        rc = np.stack([xn, yn, np.ones_like(xn)], axis=-1)
        return rc @ np.asarray(self.T, dtype=float)[:3, :3].T

    def point(self, u: np.ndarray, v: np.ndarray, d: np.ndarray) -> np.ndarray:
        """World points (N,3) at camera depth ``d`` through fractional pixels."""
        return np.asarray(d, dtype=float)[:, None] * self.ray(u, v) + self.T[:3, 3]

    def image_dir_to_world(self, theta: np.ndarray) -> np.ndarray:
        """Horizontal unit world directions (N,3) of image directions at angles ``theta``."""
        R = np.asarray(self.T, dtype=float)[:3, :3]
        v = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=-1) @ R.T
        v[:, 2] = 0.0
        return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)

    def max_depth_for_z(self, u: np.ndarray, v: np.ndarray, z_min: float) -> np.ndarray:
        """Largest camera depth along each pixel ray whose world point is still at least
        ``z_min`` high (the camera looks down: rays have negative z)."""
        r = self.ray(u, v)
        rz = np.minimum(r[:, 2], -1e-6)
        return (z_min - self.T[2, 3]) / rz


def _crop_pixels(
    img: DepthImage,
    u: np.ndarray,
    v: np.ndarray,
    theta: np.ndarray,
    ref_depth: np.ndarray,
    crop_metres: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The image pixels (two (N,CROP,CROP) float32 arrays: u, v) of aligned squares, each
    spanning ``crop_metres`` at camera depth ``ref_depth``, centred on pixel (u, v), its x
    axis along image angle ``theta``."""
    n = len(u)
    scale = img.fx / np.maximum(ref_depth, 0.1) * crop_metres / CROP  # px per crop pixel
    g = np.arange(CROP, dtype=np.float32) - np.float32((CROP - 1) / 2.0)
    c = (np.cos(theta) * scale).astype(np.float32)[:, None, None]
    s = (np.sin(theta) * scale).astype(np.float32)[:, None, None]
    gx, gy = g[None, None, :], g[None, :, None]  # columns, rows
    mx = u.astype(np.float32)[:, None, None] + (gx * c - gy * s)
    my = v.astype(np.float32)[:, None, None] + (gx * s + gy * c)
    return mx.reshape(n, CROP, CROP), my.reshape(n, CROP, CROP)


def _cut(
    image: np.ndarray,
    img: DepthImage,
    u: np.ndarray,
    v: np.ndarray,
    theta: np.ndarray,
    ref_depth: np.ndarray,
    crop_metres: float,
    border: int,
) -> np.ndarray:
    """``image`` (H,W float32, in ``img``'s pixels) sampled bilinearly on the aligned
    squares of :func:`_crop_pixels` (N,CROP,CROP) float32; outside the image as
    ``border`` (an OpenCV border mode; constant: 0) says."""
    n = len(u)
    if n == 0:
        return np.zeros((0, CROP, CROP), np.float32)
    mx, my = _crop_pixels(img, u, v, theta, ref_depth, crop_metres)
    mx, my = mx.reshape(n * CROP, CROP), my.reshape(n * CROP, CROP)
    out = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=border, borderValue=0.0)
    return out.reshape(n, CROP, CROP)


def crops_at(
    img: DepthImage,
    u: np.ndarray,
    v: np.ndarray,
    theta: np.ndarray,
    ref_depth: np.ndarray,
    crop_metres: float,
) -> np.ndarray:
    """Aligned crops (N,CROP,CROP) float32: depth sampled on a ``crop_metres`` square
    centred on pixel (u, v), x axis along image angle ``theta``, minus ``ref_depth`` and
    divided by DEPTH_SCALE (positive = farther from the camera, i.e. lower)."""
    d = _cut(img.depth, img, u, v, theta, ref_depth, crop_metres, cv2.BORDER_REPLICATE)
    d -= ref_depth.astype(np.float32)[:, None, None]
    d *= np.float32(1.0 / DEPTH_SCALE)
    return np.clip(d, -3.0, 3.0, out=d)


def floor_crops_at(
    img: DepthImage,
    u: np.ndarray,
    v: np.ndarray,
    theta: np.ndarray,
    ref_depth: np.ndarray,
    crop_metres: float,
) -> np.ndarray:
    """Where the bin's floor lies on the squares of :func:`crops_at`: at each crop pixel
    the camera depth of the floor plane (``img.floor_z``) along that pixel's ray, in the
    crops' units (relative to ``ref_depth``, over DEPTH_SCALE, clipped alike). What the
    jaws' check needs to tell the floor, where the fingertips may stop, from an object."""
    if len(u) == 0:
        return np.zeros((0, CROP, CROP), np.float32)
    mx, my = _crop_pixels(img, u, v, theta, ref_depth, crop_metres)
    floor = img.max_depth_for_z(mx.ravel(), my.ravel(), img.floor_z).reshape(mx.shape)
    d = (floor - np.asarray(ref_depth, dtype=float)[:, None, None]) / DEPTH_SCALE
    return np.clip(d, -3.0, 3.0).astype(np.float32)


def mask_crops_at(
    img: DepthImage,
    mask: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    theta: np.ndarray,
    ref_depth: np.ndarray,
    crop_metres: float,
) -> np.ndarray:
    """The object's ``mask`` (H,W) cut on the same aligned squares as :func:`crops_at`
    (N,CROP,CROP) float32 in [0, 1] (bilinear: 0.5 on the mask's edge; 0 outside the image):
    where the segment lies relative to the gripper, which the depth alone leaves to guess
    where objects touch."""
    m = np.asarray(mask, dtype=bool).astype(np.float32)
    out = _cut(m, img, u, v, theta, ref_depth, crop_metres, cv2.BORDER_CONSTANT)
    return np.clip(out, 0.0, 1.0)


def crop_metres_grid(crop_metres: float) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) metres of each crop pixel's centre from the crop centre, each (CROP,CROP)."""
    g = (np.arange(CROP) - (CROP - 1) / 2.0) * crop_metres / CROP
    return np.meshgrid(g, g)
