"""The cross-entropy-method grasp policy (:class:`GQCNNPolicy`) and the loading of a
shipped checkpoint into one (:func:`load_gqcnn`).

The policy samples candidates (:mod:`.sampler`), drops those the cheap collision checks
reject (:mod:`.collision`) or that lie near a grasp tried before, scores the rest with the
quality function (:mod:`.network`, mapped through :mod:`.calibration`), keeps the elite
fraction and resamples around it (Gaussian perturbations of the elites, shrinking), a few
rounds, and returns the best grasp in the world frame with quality = the (calibrated)
probability, or None and why. Everything is deterministic given the seed. It is the only
module that knows all the others: what chooses, apart from what proposes and what scores.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from primitives.grasp_parallel_jaw import ParallelJawSpec
from primitives.learned.checkpoint import CEM_ENV
from primitives.learned.gqcnn.calibration import calibrated
from primitives.learned.gqcnn.collision import jaw_clear, suction_clear, tool_axis_clear
from primitives.learned.gqcnn.depth import CROP_METRES, DepthImage, floor_crops_at
from primitives.learned.gqcnn.network import (
    KINDS,
    channels_of,
    jaw_inputs,
    mask_inputs,
    network_factory,
    probabilities,
    stacked,
    suction_inputs,
    symmetric_probabilities,
)
from primitives.learned.gqcnn.sampler import (
    MAX_TILT,
    OFFSET_RANGE,
    JawCandidates,
    MaskGeometry,
    SuctionCandidates,
    jaw_from_lines,
    sample_jaw_candidates,
    sample_suction_candidates,
    suction_at,
)
from primitives.types import ParallelJawGrasp, SuctionGrasp, SuctionSpec, vec3

TOOL_TILT_MARGIN = 0.0
"""How far (radians) the suction tool may lean off its planned approach as the robot
executes it, which its far end must still clear (:func:`tool_axis_clear`'s
``tilt_margin``). 0: the tool's cylinder is checked as planned. 3 degrees (about two
standard deviations of the simulated robot's tilt towards a wall) was tried: the tool hit
the bin in 4 suction attempts instead of 10 on the 150 training heaps and 4 instead of 6
on the 200 test heaps (Largest-First + Pushing), with no measurable gain in lifts,
success or actions (results/image_pipeline/README.md), so the check stays as it was."""

JAW_FLOOR_STOP = False
"""Whether the jaws' depth check knows the bin floor (:func:`jaw_clear`'s ``floor``):
fingertips that would reach below it stop on it, as the simulated robot's guarded descent
and the mesh planner have them do. Without it (as shipped) a jaw centred less than the
tips' depth minus the check's margin (8 mm) above the floor is refused, its fingertips
'hitting' the floor, though the sampler proposes centres down to 6.5 mm and such grasps
can lift. Tried (results/image_pipeline/README.md, "The floor under the fingertips"): on
200 test heaps Largest-First + Pushing met two of issue 21's targets with it (suction
89.4%, actions 1.03x ground truth's), but on 200 fresh heaps not; on both sets every
tree's jaws lifted 2-6 points less often, and over the 400 heaps singulate_first lost 3.75
points: the grasps it lets in are tried more often than they hold. Recalibrated on its own
training episodes it lost the same on the test heaps (singulate_first -5.5 points). So the
check stays as it was."""

SYMMETRIC_SCORING = False
"""Whether a candidate's score is the mean of the network's probabilities over its crop's
symmetric views (:func:`symmetric_probabilities`: four for a jaw, two for suction) instead
of the one crop's. Tried (results/image_pipeline/README.md, "Scoring the symmetric crops"):
at a first look it raised the jaws' within-segment ranking (ROC AUC 0.762 -> 0.781) and,
recalibrated, the jaws lifted 3-5 points more often in the loop, but success did not move
over 400 test heaps, and one plan takes 40 ms instead of 22 ms (benchmarks/plan_speed.py),
so a candidate is scored on its one crop."""


@dataclass(frozen=True)
class CEMSettings:
    """Cross-entropy method: ``initial`` samples, ``iterations`` rounds of ``per_round``
    resamples around the ``elite`` fraction. A checkpoint may record the size its
    calibration was fitted under (``meta["cem"] = {"initial": .., "iterations": ..}``);
    one without it is planned with these defaults, as it was when it was made."""

    initial: int = 128
    iterations: int = 2
    per_round: int = 48
    elite: float = 0.2
    jitter_px: float = 2.5
    jitter_angle: float = math.radians(12.0)
    jitter_offset: float = 0.004

    @property
    def label(self) -> str:
        """``INITIALxROUNDS``, as :meth:`parse` reads it."""
        return f"{self.initial}x{self.iterations}"

    @property
    def recorded(self) -> dict[str, int]:
        """What a checkpoint's ``meta["cem"]`` holds of these settings."""
        return {"initial": self.initial, "iterations": self.iterations}

    @classmethod
    def parse(cls, text: str, what: str | None = None) -> CEMSettings:
        """``"256x3"`` -> 256 initial samples, 3 rounds (ValueError, one line beginning with
        ``what``, by default ``CEM size 'TEXT'``, otherwise)."""
        what = what or f"CEM size {text!r}"
        parts = str(text).strip().lower().split("x")
        try:
            initial, iterations = (int(x) for x in parts)
        except ValueError:
            raise ValueError(f"{what}: expected INITIALxROUNDS, for example 256x3") from None
        if not (1 <= initial <= 4096 and 0 <= iterations <= 10):
            raise ValueError(f"{what}: initial samples must be 1-4096 and rounds 0-10")
        return cls(initial=initial, iterations=iterations)

    @classmethod
    def of(cls, meta: dict | None) -> CEMSettings:
        """The settings a checkpoint's ``meta`` records (the defaults where it records none)."""
        rec = (meta or {}).get("cem")
        if not rec:
            return cls()
        return cls(initial=int(rec["initial"]), iterations=int(rec["iterations"]))


def cem_override() -> CEMSettings | None:
    """The CEM size :data:`CEM_ENV` sets, or None where it is unset (ValueError, one line
    naming the variable, for a malformed value)."""
    text = os.environ.get(CEM_ENV, "").strip()
    return CEMSettings.parse(text, what=f"{CEM_ENV}={text}") if text else None


def candidate_grasp(
    img: DepthImage,
    cand: JawCandidates | SuctionCandidates,
    k: int,
    object_id: int,
    quality: float = 0.0,
) -> ParallelJawGrasp | SuctionGrasp:
    """Candidate ``k`` of ``cand`` (sampled on ``img``) as the world grasp a backend
    executes: a suction point with its approach, or a jaw line whose approach is the
    camera's optical axis made perpendicular to the jaw axis."""
    if isinstance(cand, SuctionCandidates):
        return SuctionGrasp(
            object_id=object_id,
            point=vec3(cand.points[k]),
            approach=vec3(cand.approach[k]),
            quality=quality,
        )
    best = cand.take(np.array([k]))
    centre = img.point(best.u, best.v, best.depth)[0]
    axis = img.image_dir_to_world(best.theta)[0]
    approach = img.T[:3, :3] @ np.array([0.0, 0.0, 1.0])
    approach = approach - (approach @ axis) * axis
    approach /= np.linalg.norm(approach)
    return ParallelJawGrasp(
        object_id=object_id,
        center=vec3(centre),
        axis=vec3(axis),
        approach=vec3(approach),
        width=float(best.opening[0]),
        quality=quality,
    )


class GQCNNPolicy:
    """A loaded GQ-CNN and its CEM policy (:meth:`plan`)."""

    def __init__(self, net, kind: str, meta: dict | None = None) -> None:
        self.net = net
        self.kind = kind
        self.meta = dict(meta or {})
        self.pj_spec = ParallelJawSpec()
        self.suction_spec = SuctionSpec()
        self.cem = CEMSettings.of(self.meta)  # load_gqcnn applies BT_SEARCH_CEM over it
        self.channels = channels_of(net)  # 2: the segment's mask is its second channel
        self.last: tuple | None = None  # (image, candidates, qualities, object id)
        cal = self.meta.get("calibration")
        self.calibration = (float(cal[0]), float(cal[1])) if cal and len(cal) == 2 else None

    def predict(
        self, crops: np.ndarray, scalars: np.ndarray, symmetric: bool | None = None
    ) -> np.ndarray:
        """Probability of success (N,) of each input: the network's, mapped through the
        checkpoint's rollout calibration where it has one (see :func:`calibrated`).
        ``symmetric``: score each input on its crop's symmetric views
        (:func:`symmetric_probabilities`); None: as :data:`SYMMETRIC_SCORING` says."""
        if len(crops) == 0:
            return np.zeros(0)
        if SYMMETRIC_SCORING if symmetric is None else symmetric:
            p = symmetric_probabilities(self.net, self.kind, crops, scalars)
        else:
            p = probabilities(self.net, crops, scalars)
        return calibrated(p, self.calibration)

    def plan(
        self,
        depth: np.ndarray | DepthImage,
        K: np.ndarray,
        T_world_camera: np.ndarray,
        mask: np.ndarray,
        object_id: int,
        floor_z: float = 0.0,
        seed: int = 0,
        exclude: np.ndarray | None = None,
        exclude_radius: float = 0.01,
    ) -> tuple[ParallelJawGrasp | SuctionGrasp | None, str]:
        """The best grasp on the object of ``mask`` (world frame) and "", or None and why."""
        img = (
            depth
            if isinstance(depth, DepthImage)
            else DepthImage.of(depth, K, T_world_camera, floor_z)
        )
        geom = MaskGeometry(mask)
        if int(geom.mask.sum()) < 10:
            return None, "the object's mask is too small to plan a grasp on"
        rng = np.random.default_rng([int(seed), int(object_id), 0x6C])
        ex = (
            None
            if exclude is None or len(exclude) == 0
            else np.asarray(exclude, float).reshape(-1, 3)
        )
        if self.kind == "gqcnn-pj":
            return self._plan_jaw(img, geom, object_id, rng, ex, exclude_radius)
        return self._plan_suction(img, geom, object_id, rng, ex, exclude_radius)

    def _scored(self, img, c, mask, crops, scal, ok, points, ex, exr) -> np.ndarray:
        """Network probabilities of the candidates ``c`` (their depth ``crops`` and
        scalars) that passed ``ok`` and are not near a failed grasp in ``ex``; -1 for the
        others. A two-channel network also sees ``mask`` on each crop."""
        if ex is not None and len(points):
            ok &= ~_near(points, ex, exr)
        q = np.full(len(ok), -1.0)
        if ok.any():
            x = crops[ok]
            if self.channels == 2:
                x = stacked(x, mask_inputs(img, c.take(np.flatnonzero(ok)), mask))
            q[ok] = self.predict(x, scal[ok])
        return q

    def _cem(self, cand, q, perturb, score, rng):
        """Rounds of resampling around the elite fraction (perturbations shrinking)."""
        cem = self.cem
        for it in range(cem.iterations):
            n_el = max(2, int(round(cem.elite * len(cand))))
            el = np.argsort(-q, kind="stable")[:n_el]
            el = el[q[el] >= 0]
            pick = el[rng.integers(0, len(el), size=cem.per_round)]
            new = perturb(cand, pick, 0.6**it)
            if len(new) == 0:
                break
            cand = type(cand).concat([cand, new])
            q = np.concatenate([q, score(new)])
        return cand, q

    # -- parallel jaw ---------------------------------------------------------------
    def _score_jaw(self, img, geom, c: JawCandidates, ex, exr) -> np.ndarray:
        crops, scal = jaw_inputs(img, c)
        floor = None
        if JAW_FLOOR_STOP:
            floor = floor_crops_at(img, c.u, c.v, c.theta, c.depth, CROP_METRES["gqcnn-pj"])
        ok = jaw_clear(crops, c, self.pj_spec, floor=floor)
        points = img.point(c.u, c.v, c.depth)
        return self._scored(img, c, geom.mask, crops, scal, ok, points, ex, exr)

    def _plan_jaw(self, img, geom, object_id, rng, ex, exr):
        spec = self.pj_spec
        cand = sample_jaw_candidates(img, geom, self.cem.initial, rng, spec)
        if len(cand) == 0:
            return None, "no antipodal pair on the object's mask fits the gripper"
        q = self._score_jaw(img, geom, cand, ex, exr)
        if (q < 0).all():
            return None, f"all {len(cand)} sampled jaw grasps collide or were tried before"
        cand, q = self._cem(
            cand,
            q,
            lambda c, pick, f: perturb_jaws(img, geom, c, pick, rng, self.cem, f, spec),
            lambda c: self._score_jaw(img, geom, c, ex, exr),
            rng,
        )
        self.last = (img, cand, q, int(object_id))
        return self.grasp_of(int(np.argmax(q))), ""

    def grasp_of(self, k: int, last: tuple | None = None) -> ParallelJawGrasp | SuctionGrasp:
        """Candidate ``k`` of the last plan (or of ``last``, a plan's :attr:`last` kept
        by the caller) as a world grasp with its quality (the plan returns the best;
        evaluations execute others too)."""
        img, cand, q, object_id = self.last if last is None else last
        return candidate_grasp(img, cand, k, object_id, float(q[k]))

    def top(self, k: int, last: tuple | None = None) -> list[ParallelJawGrasp | SuctionGrasp]:
        """The ``k`` best scored candidates of the last plan (or of ``last``) as world
        grasps with their qualities, best first (ties in candidate order, so the first is
        the grasp the plan returned); candidates that collide or lie near a failed grasp
        (quality -1) are left out. Only reads: no draw, no score changes."""
        last = self.last if last is None else last
        if last is None or k <= 0:
            return []
        q = last[2]
        order = np.argsort(-q, kind="stable")[:k]
        return [self.grasp_of(int(i), last) for i in order if q[i] >= 0]

    # -- suction ----------------------------------------------------------------------
    def _score_suction(self, img, geom, c: SuctionCandidates, ex, exr) -> np.ndarray:
        crops, scal = suction_inputs(img, c)
        ok = suction_clear(crops, scal[:, 0] * MAX_TILT, self.suction_spec)
        ok[ok] = tool_axis_clear(
            img, c.points[ok], c.approach[ok], self.suction_spec, tilt_margin=TOOL_TILT_MARGIN
        )
        return self._scored(img, c, geom.mask, crops, scal, ok, c.points, ex, exr)

    def _plan_suction(self, img, geom, object_id, rng, ex, exr):
        cand = sample_suction_candidates(img, geom, self.cem.initial, rng)
        if len(cand) == 0:
            return (
                None,
                "no point of the object's mask faces within "
                f"{math.degrees(MAX_TILT):.0f}° of the camera",
            )
        q = self._score_suction(img, geom, cand, ex, exr)
        if (q < 0).all():
            return None, f"all {len(cand)} sampled suction points are blocked or were tried before"
        cand, q = self._cem(
            cand,
            q,
            lambda c, pick, f: perturb_suction(img, geom, c, pick, rng, self.cem, f),
            lambda c: self._score_suction(img, geom, c, ex, exr),
            rng,
        )
        self.last = (img, cand, q, int(object_id))
        return self.grasp_of(int(np.argmax(q))), ""


def perturb_jaws(
    img: DepthImage,
    geom: MaskGeometry,
    c: JawCandidates,
    pick: np.ndarray,
    rng: np.random.Generator,
    cem: CEMSettings,
    scale: float = 1.0,
    spec: ParallelJawSpec | None = None,
) -> JawCandidates:
    """Jaw candidates resampled around ``c[pick]``: centre, angle and depth offset moved by
    Gaussian noise of the CEM's jitters times ``scale``, then re-fitted to the mask."""
    n = len(pick)
    offset = np.clip(
        c.depth[pick] - c.top[pick] + rng.normal(0, cem.jitter_offset * scale, n), *OFFSET_RANGE
    )
    return jaw_from_lines(
        img,
        geom,
        c.u[pick] + rng.normal(0, cem.jitter_px * scale, n),
        c.v[pick] + rng.normal(0, cem.jitter_px * scale, n),
        c.theta[pick] + rng.normal(0, cem.jitter_angle * scale, n),
        offset,
        spec or ParallelJawSpec(),
    )


def perturb_suction(
    img: DepthImage,
    geom: MaskGeometry,
    c: SuctionCandidates,
    pick: np.ndarray,
    rng: np.random.Generator,
    cem: CEMSettings,
    scale: float = 1.0,
) -> SuctionCandidates:
    """Suction candidates resampled around ``c[pick]`` (pixel moved by the CEM's jitter
    times ``scale``; the normal re-read from the depth)."""
    n = len(pick)
    return suction_at(
        img,
        geom,
        c.u[pick] + rng.normal(0, cem.jitter_px * scale, n),
        c.v[pick] + rng.normal(0, cem.jitter_px * scale, n),
    )


def _near(P: np.ndarray, Q: np.ndarray, radius: float) -> np.ndarray:
    d2 = ((P[:, None, :] - Q[None, :, :]) ** 2).sum(axis=2)
    return (d2 <= radius * radius).any(axis=1)


def load_gqcnn(path: str | Path, kind: str) -> GQCNNPolicy:
    """The GQ-CNN policy of checkpoint ``path`` (CheckpointError if missing or corrupt),
    planning with the CEM size its checkpoint records, or :data:`CEM_ENV`'s where set."""
    from primitives.learned.checkpoint import build

    if kind not in KINDS:
        raise ValueError(f"unknown GQ-CNN kind {kind!r} (known: {', '.join(KINDS)})")
    net, meta = build(path, kind, network_factory(kind))
    policy = GQCNNPolicy(net, kind, meta)
    override = cem_override()  # ValueError (one line) for a malformed value
    if override is not None:
        policy.cem = override
    return policy
