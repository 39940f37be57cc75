"""The simulated camera's sensor model: what makes a rendering look like a real capture.

The renderer's depth is exact to the last bit; an industrial structured-light sensor (the
paper's robot used a Photoneo PhoXi) is not. :class:`SensorNoise` adds, in this order:

- **dropout at steep surfaces**: a pixel whose surface is seen at more than
  ``grazing_angle_deg`` from its viewing ray returns nothing with probability
  ``grazing_dropout`` (the projected pattern is too stretched to decode there);
- **dropout at occluding edges**: a pixel lying more than ``edge_step`` behind a
  neighbour within ``edge_width`` pixels (the far side of a depth step, where the
  projector's light is shadowed) returns nothing with probability ``edge_dropout``;
- **random dropout** of ``random_dropout`` of all pixels;
- **depth noise**: Gaussian, per pixel, with a standard deviation growing with depth,
  ``sigma(z) = depth_sigma_0 + depth_sigma_z2 * z**2`` metres (1.3 mm at 0.75 m with the
  defaults), then quantised to ``depth_step`` metres;
- **colour noise**: a per-image gain per channel (``rgb_gain``, relative) and per-pixel
  Gaussian noise of ``rgb_sigma`` grey levels.

Pixels without a return have depth 0, as real sensors report them. Everything is drawn
from the ``rng`` handed to :meth:`SensorNoise.apply`, so a seeded episode sees the same
noise every time. Pure numpy and OpenCV: no pybullet.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class SensorNoise:
    """Parameters of the sensor model (see the module docstring); metres, degrees."""

    depth_sigma_0: float = 0.0005
    depth_sigma_z2: float = 0.0015
    depth_step: float = 0.0001
    grazing_angle_deg: float = 75.0
    grazing_dropout: float = 0.7
    edge_step: float = 0.01
    edge_width: int = 1
    edge_dropout: float = 0.5
    random_dropout: float = 0.002
    rgb_sigma: float = 3.0
    rgb_gain: float = 0.04

    def to_json(self) -> dict:
        return asdict(self)

    def sigma(self, z: np.ndarray) -> np.ndarray:
        """Standard deviation (m) of the depth noise at depth ``z`` (m)."""
        return self.depth_sigma_0 + self.depth_sigma_z2 * np.square(z)

    def apply(
        self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """A noisy copy of (rgb (H,W,3) uint8, depth (H,W) float32 m); inputs untouched."""
        z = np.asarray(depth, dtype=np.float64)
        H, W = z.shape
        drop = self._steep(z, K) & (rng.random((H, W)) < self.grazing_dropout)
        drop |= self._far_side_of_edges(z) & (rng.random((H, W)) < self.edge_dropout)
        drop |= rng.random((H, W)) < self.random_dropout
        noisy = z + rng.standard_normal((H, W)) * self.sigma(z)
        if self.depth_step > 0:
            noisy = np.round(noisy / self.depth_step) * self.depth_step
        noisy[drop | (z <= 0)] = 0.0
        gain = 1.0 + self.rgb_gain * rng.standard_normal(3)
        colour = np.asarray(rgb, dtype=np.float64) * gain
        colour += rng.standard_normal(colour.shape) * self.rgb_sigma
        return (
            np.clip(np.rint(colour), 0, 255).astype(np.uint8),
            noisy.astype(np.float32),
        )

    def _steep(self, z: np.ndarray, K: np.ndarray) -> np.ndarray:
        """Pixels whose surface normal is more than the grazing angle from the view ray."""
        H, W = z.shape
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        u = (np.arange(W) - cx) / fx
        v = (np.arange(H) - cy) / fy
        P = np.stack([z * u[None, :], z * v[:, None], z], axis=-1)  # camera-frame points
        du = np.zeros_like(P)
        dv = np.zeros_like(P)
        du[:, 1:-1] = (P[:, 2:] - P[:, :-2]) / 2
        dv[1:-1] = (P[2:] - P[:-2]) / 2
        n = np.cross(du, dv)
        norm = np.linalg.norm(n, axis=-1)
        ray = P / np.maximum(np.linalg.norm(P, axis=-1, keepdims=True), 1e-9)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos = np.abs(np.sum(n * ray, axis=-1)) / norm
        return np.nan_to_num(cos, nan=1.0) < math.cos(math.radians(self.grazing_angle_deg))

    def _far_side_of_edges(self, z: np.ndarray) -> np.ndarray:
        """Pixels more than ``edge_step`` behind their nearest neighbour (``edge_width``)."""
        k = 2 * self.edge_width + 1
        nearest = cv2.erode(z.astype(np.float32), np.ones((k, k), np.uint8))
        return (z - nearest) > self.edge_step
