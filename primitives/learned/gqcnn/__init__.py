"""Grasp-quality CNNs (GQ-CNN, after Dex-Net 2.0/3.0) and the cross-entropy-method
policies that plan with them on a depth image, inside one object's mask.

Split the way Berkeley's gqcnn is (a grasp sampler, a grasp quality function, a
policy), one concept a module:

- :mod:`.depth`: the observation's depth prepared for planning (:class:`DepthImage`:
  filled, smoothed, pixel-to-world geometry) and the aligned ``CROP x CROP`` crops the
  network sees (:func:`crops_at`, ``DEPTH_SCALE``, ``CROP_METRES``);
- :mod:`.sampler`: candidates from the image alone: antipodal jaw pairs on the mask's
  boundary, suction points with normals from the depth (:class:`MaskGeometry`,
  :class:`JawCandidates`, :class:`SuctionCandidates`, ``MAX_TILT``);
- :mod:`.collision`: cheap depth-based collision checks that drop candidates before
  scoring (:func:`jaw_clear`, :func:`suction_clear`, :func:`tool_axis_clear`);
- :mod:`.network`: the quality function: the torch network, its inputs per candidate (the
  depth crop, and for a two-channel network the segment's mask on it) and its
  probability of success (:func:`make_network`, :func:`jaw_inputs`,
  :func:`suction_inputs`, :func:`mask_inputs`, :func:`~.network.probabilities`);
- :mod:`.calibration`: Platt scaling of those probabilities against rollouts
  (:func:`calibrated`);
- :mod:`.policy`: the CEM policy that uses them all (:class:`GQCNNPolicy`, its
  :class:`CEMSettings`) and :func:`load_gqcnn`, a shipped checkpoint as a policy.

World coordinates come from ``K`` and ``T_world_camera`` (a camera looking down on the
bin: the grasps approach along the optical axis or the surface normal). Everything is
deterministic given the seed. The names below are re-exported so that
``from primitives.learned.gqcnn import X`` reads the same as before the split.
"""

from __future__ import annotations

from primitives.learned.gqcnn.calibration import calibrated
from primitives.learned.gqcnn.collision import jaw_clear, suction_clear, tool_axis_clear
from primitives.learned.gqcnn.depth import (
    CROP,
    CROP_METRES,
    DEPTH_SCALE,
    DepthImage,
    crop_metres_grid,
    crops_at,
    fill_depth,
    mask_crops_at,
)
from primitives.learned.gqcnn.network import (
    INPUTS,
    KINDS,
    N_SCALARS,
    channels_of,
    jaw_inputs,
    make_network,
    mask_inputs,
    network_factory,
    stacked,
    suction_frame_angle,
    suction_inputs,
)
from primitives.learned.gqcnn.policy import (
    CEM_ENV,
    CEMSettings,
    GQCNNPolicy,
    candidate_grasp,
    cem_override,
    load_gqcnn,
    perturb_jaws,
    perturb_suction,
)
from primitives.learned.gqcnn.sampler import (
    MAX_TILT,
    MIN_CENTRE_ABOVE_FLOOR,
    OFFSET_RANGE,
    JawCandidates,
    MaskGeometry,
    SuctionCandidates,
    jaw_from_lines,
    sample_jaw_candidates,
    sample_suction_candidates,
    suction_at,
    surface_normals,
)

__all__ = [
    "CROP",
    "CROP_METRES",
    "DEPTH_SCALE",
    "INPUTS",
    "KINDS",
    "MAX_TILT",
    "MIN_CENTRE_ABOVE_FLOOR",
    "N_SCALARS",
    "OFFSET_RANGE",
    "CEM_ENV",
    "CEMSettings",
    "cem_override",
    "DepthImage",
    "GQCNNPolicy",
    "JawCandidates",
    "MaskGeometry",
    "SuctionCandidates",
    "calibrated",
    "candidate_grasp",
    "channels_of",
    "crop_metres_grid",
    "crops_at",
    "fill_depth",
    "mask_crops_at",
    "jaw_clear",
    "jaw_from_lines",
    "jaw_inputs",
    "load_gqcnn",
    "make_network",
    "mask_inputs",
    "network_factory",
    "perturb_jaws",
    "perturb_suction",
    "sample_jaw_candidates",
    "sample_suction_candidates",
    "stacked",
    "suction_at",
    "suction_clear",
    "suction_frame_angle",
    "suction_inputs",
    "surface_normals",
    "tool_axis_clear",
]
