"""The grasp quality function: the torch GQ-CNN (:func:`make_network`), the inputs it
is given for each candidate (:func:`jaw_inputs`, :func:`suction_inputs`: an aligned depth
crop and a few scalars; for a network of two channels, :data:`INPUTS`, also the segment's
mask on the same square, :func:`mask_inputs`) and its probability of success
(:func:`probabilities`).

Separate from the sampler and the policy (as in Berkeley's gqcnn, where the quality
function is its own object): training (``bt_search.learning.grasps``) builds the same
inputs and the same network without planning anything, and the policy only asks it for
numbers. torch is imported on first use, so the rest of the package runs without it.
"""

from __future__ import annotations

import numpy as np

from primitives.learned.gqcnn.depth import (
    CROP_METRES,
    DEPTH_SCALE,
    DepthImage,
    crops_at,
    mask_crops_at,
)
from primitives.learned.gqcnn.sampler import MAX_TILT, JawCandidates, SuctionCandidates

KINDS = ("gqcnn-pj", "gqcnn-suction")
N_SCALARS = {"gqcnn-pj": 2, "gqcnn-suction": 1}


INPUTS = {"depth": 1, "depth+mask": 2}
"""What a GQ-CNN sees on its crop square, by name, and the channels that makes: the
depth alone (Dex-Net's), or the depth and the segment's mask (:func:`mask_inputs`)."""


def make_network(kind: str = "gqcnn-pj", width: int = 16, hidden: int = 128, channels: int = 1):
    """The GQ-CNN: three strided conv layers on the crop (5x5, 3x3, 3x3, each halving the
    resolution: about 0.55 M multiply-adds a crop, for the CPU), a small MLP on the
    scalars, a joint head of two logits (bad, good). Input ``(crops (B,channels,CROP,CROP),
    scalars (B,S))``: ``channels`` 1 (depth) or 2 (depth, mask; :data:`INPUTS`)."""
    import torch
    from torch import nn

    n_scalars = N_SCALARS[kind]

    class GQCNN(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            w = int(width)
            self.conv = nn.Sequential(
                nn.Conv2d(int(channels), w, 5, stride=2, padding=2),
                nn.ReLU(),  # 16x16
                nn.Conv2d(w, 2 * w, 3, stride=2, padding=1),
                nn.ReLU(),  # 8x8
                nn.Conv2d(2 * w, 2 * w, 3, stride=2, padding=1),
                nn.ReLU(),  # 4x4
            )
            self.scalar = nn.Sequential(nn.Linear(n_scalars, 16), nn.ReLU())
            self.head = nn.Sequential(
                nn.Linear(2 * w * 16 + 16, int(hidden)),
                nn.ReLU(),
                nn.Dropout(0.2),
                nn.Linear(int(hidden), 2),
            )

        def forward(self, crops: torch.Tensor, scalars: torch.Tensor) -> torch.Tensor:
            f = self.conv(crops).flatten(1)
            return self.head(torch.cat([f, self.scalar(scalars)], dim=1))

    return GQCNN()


def network_factory(kind: str):
    """``factory(**config)`` for :func:`primitives.learned.checkpoint.build`."""

    def factory(**config):
        return make_network(kind, **config)

    return factory


def channels_of(net) -> int:
    """The input channels of a GQ-CNN made by :func:`make_network` (1 or 2)."""
    return int(net.conv[0].in_channels)


def stacked(crops: np.ndarray, masks: np.ndarray | None) -> np.ndarray:
    """The network's input (N,C,CROP,CROP) float32 of depth ``crops`` (N,CROP,CROP) and,
    for a two-channel network, the segment ``masks`` on them (same shape, 0..1)."""
    x = np.asarray(crops, dtype=np.float32)[:, None]
    if masks is None:
        return x
    return np.concatenate([x, np.asarray(masks, dtype=np.float32)[:, None]], axis=1)


def probabilities(net, crops: np.ndarray, scalars: np.ndarray) -> np.ndarray:
    """The network's probability of success (N,) float64 of each input (crops
    (N,CROP,CROP), or (N,C,CROP,CROP) from :func:`stacked`; scalars (N,S)), without
    gradients; uncalibrated."""
    import torch

    x = crops[:, None] if crops.ndim == 3 else crops
    with torch.no_grad():
        x = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
        s = torch.from_numpy(np.ascontiguousarray(scalars, dtype=np.float32))
        p = torch.softmax(net(x, s), dim=1)[:, 1]
    return p.numpy().astype(float)


SYMMETRIES = {"gqcnn-pj": ("rows", "columns"), "gqcnn-suction": ("rows",)}
"""The flips of a candidate's crop that leave its grasp the same, by kind (training
augments with them): a jaw's crop mirrored across its axis (rows) or end for end
(columns: the fingers swap); a suction crop only across the approach's plane (rows: its
columns run along the tilt, which a flip would reverse)."""


def symmetric_probabilities(net, kind: str, crops: np.ndarray, scalars: np.ndarray) -> np.ndarray:
    """The mean of the network's probabilities (N,) over each input's symmetric views
    (:data:`SYMMETRIES`), in one batch: a score that does not depend on which of the
    equivalent crops the sampler happened to cut."""
    views = [np.asarray(crops)]
    if "rows" in SYMMETRIES[kind]:
        views += [v[..., ::-1, :] for v in views]
    if "columns" in SYMMETRIES[kind]:
        views += [v[..., :, ::-1] for v in views]
    p = probabilities(net, np.concatenate(views), np.tile(scalars, (len(views), 1)))
    return p.reshape(len(views), -1).mean(axis=0)


def jaw_inputs(img: DepthImage, c: JawCandidates) -> tuple[np.ndarray, np.ndarray]:
    """(crops (N,CROP,CROP), scalars (N,2)) of jaw candidates: the crop relative to the
    jaw centre's depth; scalars: depth below the segment top / DEPTH_SCALE, opening /
    5 cm."""
    crops = crops_at(img, c.u, c.v, c.theta, c.depth, CROP_METRES["gqcnn-pj"])
    scal = np.stack([(c.depth - c.top) / DEPTH_SCALE, c.opening / 0.05], axis=1)
    return crops, scal.astype(np.float32)


def suction_frame_angle(img: DepthImage, approach: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Image angle of each approach's horizontal direction and its tilt from the optical
    axis (rad)."""
    R = np.asarray(img.T, dtype=float)[:3, :3]
    a_cam = approach @ R  # camera frame
    theta = np.arctan2(a_cam[:, 1], a_cam[:, 0])
    tilt = np.arccos(np.clip(a_cam[:, 2], -1.0, 1.0))
    return theta, tilt


def suction_inputs(img: DepthImage, c: SuctionCandidates) -> tuple[np.ndarray, np.ndarray]:
    """(crops, scalars (N,1)) of suction candidates: the crop relative to the contact
    depth, x along the approach's horizontal direction; scalar: tilt / 45 deg."""
    theta, tilt = suction_frame_angle(img, c.approach)
    crops = crops_at(img, c.u, c.v, theta, c.depth, CROP_METRES["gqcnn-suction"])
    return crops, (tilt / MAX_TILT)[:, None].astype(np.float32)


def mask_inputs(
    img: DepthImage, c: JawCandidates | SuctionCandidates, mask: np.ndarray
) -> np.ndarray:
    """The segment's ``mask`` (H,W) cut on each candidate's crop square (N,CROP,CROP)
    float32 in [0, 1]: the second input channel of a network trained with masks
    (``channels = 2``), aligned with :func:`jaw_inputs` / :func:`suction_inputs`."""
    if isinstance(c, JawCandidates):
        return mask_crops_at(img, mask, c.u, c.v, c.theta, c.depth, CROP_METRES["gqcnn-pj"])
    theta, _ = suction_frame_angle(img, c.approach)
    return mask_crops_at(img, mask, c.u, c.v, theta, c.depth, CROP_METRES["gqcnn-suction"])
