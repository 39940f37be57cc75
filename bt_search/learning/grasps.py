"""Grasp-quality data, training and evaluation: ``gqcnn-pj`` and ``gqcnn-suction``.

**Data** (the Dex-Net 2.0/3.0 recipe in our simulator). Each seeded heap of the training
split is observed twice: through the sensor model (the network's input) and exactly (the
labeller's heightmap). On every visible object, grasps are sampled from the noisy image
the way the policies sample them (antipodal mask-boundary pairs and CEM-like
perturbations of them; suction points with depth normals), and each is matched to the
object's mesh at its true pose:

- parallel jaw: the jaw line (centre deprojected at the sampled depth, horizontal axis)
  in the object frame is scored by the mesh planner's robust force closure
  (:func:`primitives.grasp_parallel_jaw.robust_force_closure`), the object must lie
  between the open jaws, the nominal contacts must hold its weight (the rollout's wrench
  test, :func:`primitives.wrench.parallel_jaw_resists_gravity_batch`), and
  :func:`primitives.grasp_parallel_jaw.plan_parallel_jaw` (one grasp, the jaw opening
  the image planned) must find it collision-free on the exact heightmap;
- suction: the approach ray through the image point finds the contact on the mesh, the
  cup must seal there as the rollout tests it (rim rays along the approach,
  :func:`primitives.grasp_suction.seal_measure` against the face hit), and
  :func:`primitives.grasp_suction.plan_suction` (one grasp, the tool along the image
  approach) must find the tool collision-free and give its robust wrench quality.

The label is ``quality >= LABEL_THRESHOLD`` with the geometric checks passed. Or, with
``--labels rollout``, each candidate is executed in the simulator from the heap at rest
(its own execution noise) and labelled by what the loop counts: an object lifted out
(:func:`rollout_labels`). The mesh label's wrench test passes contacts the simulated jaws
do not hold, and fails some they do: of the 6 best-scored jaw candidates of the shipped
policy on 3 training heaps, 10% were mesh positives and 42% lifted. A data set holds both
kinds (``pj_*`` and ``suction_*`` arrays: crops float16, scalars, labels, qualities
(0/1 for rollout labels), scene index); its meta records how it was labelled.

**Training**: the GQ-CNN of :mod:`primitives.learned.gqcnn` by Adam on a class-weighted
cross entropy, with the crop's symmetries as augmentation, validated on 10% of the scenes;
then its probability is calibrated against real rollouts on fresh training-split heaps
(Platt scaling, :func:`calibrate`), so that a plan's quality is a success probability
(the class weights train for an even prior, and the mesh labels are not the rollouts).
The calibration's plans are made as the loop makes them: on the learned segmenter's masks
of the noisy image, success = an object lifted out (``bt-search train KIND --calibrate
FILE`` refits a checkpoint's in place).
The classification metrics are of the network's own probability.

**Evaluation**: fresh test-split heaps labelled the same way (balanced accuracy and
precision at 0.5 against the mesh labels), the time of a whole plan, and a reliability
table from real rollouts: on each of the first ``ROLLOUT_SCENES`` heaps, for a few
objects, the mesh planner (ground truth) and the image planner (the GQ-CNN on the noisy
depth and the object's modal mask) each plan a grasp that the pybullet backend executes
from the same reset heap; success = that object lifted out. ``reliability.image`` bins
the image planner's chosen grasps; ``reliability.image_candidates`` adds, per object, one
scored candidate of each lower quality bin (what the CEM saw but did not choose), so the
whole range of the network's score meets real rollouts. ``reliability.image_loop`` (and
``image_loop_candidates``) is the same on the learned segmenter's masks, as the image
pipeline plans in the loop (success = an object lifted out): the table to trust.
``rollout_labels`` is the classification against rollout labels instead: the candidates
sampled on the learned segmenter's masks of the first ``ROLLOUT_LABEL_SCENES`` heaps,
each executed (:func:`rollout_labels`), what a network trained with ``--labels rollout``
learns.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from bt_search.learning import data as ds
from primitives.geometry import (
    RayMesh,
    invert_transform,
    normalize,
    transform_points,
    transform_vectors,
)
from primitives.grasp_parallel_jaw import (
    ParallelJawGraspSet,
    ParallelJawSpec,
    jaw_contacts,
    plan_parallel_jaw,
    robust_force_closure,
)
from primitives.grasp_suction import SuctionGraspSet, plan_suction, rim_offsets, seal_measure
from primitives.learned import gqcnn as gq
from primitives.types import SuctionSpec
from primitives.wrench import GRAVITY, parallel_jaw_resists_gravity_batch

KIND_PREFIX = {"gqcnn-pj": "pj", "gqcnn-suction": "suction"}
POLICY_OF = {"gqcnn-pj": "parallel_jaw", "gqcnn-suction": "suction"}
LABEL_THRESHOLD = 0.5
SEAL_REACH = 0.03  # the rollout's seal rays start this far before the contact (m)
MIN_AREA = 60  # visible pixels of an object worth sampling on
PER_OBJECT = {"pj": (36, 20), "suction": (20, 12)}  # (sampled, perturbed) per object
PJ_NEGATIVE_KEEP = 0.4  # jaw negatives kept (positives are rare in heaps: collisions)
LABEL_SOURCES = ("mesh", "rollout")
"""How a data set's candidates are labelled (``--labels``): on the object's mesh (the
Dex-Net recipe above) or by a rollout (:func:`rollout_labels`: executed in the simulator
from the heap at rest, positive when an object is lifted out, the loop's own success)."""
ROLLOUT_PER_OBJECT = {"pj": (12, 6), "suction": (8, 4)}
"""(sampled, perturbed) per object when every candidate costs a rollout (~0.03 s each)."""
SHARD_SCENES = 50
EVAL_COUNT = 40
ROLLOUT_SCENES = 40
ROLLOUT_OBJECTS = 4
ROLLOUT_LABEL_SCENES = 20  # eval: heaps whose learned-mask candidates are labelled by rollouts
BINS = (0.0, 0.25, 0.5, 0.75, 0.9, 1.0000001)
CALIBRATION_COUNT = 120  # training-split heaps whose rollouts calibrate a trained network
CALIBRATION_SEED = 5000
CALIBRATION_MASKS = "learned"
"""The masks a calibration's plans are made on: the learned segmenter's, as the loop makes
them. Calibrated on the simulator's true masks, the scores promised lifts that the loop's
plans did not make (issue 21: suction planned at 0.5-0.75 lifted 16% of the time in
episodes)."""
MASK_SOURCES = ("learned", "true")
ROLLOUT_MIN_AREA = 200  # visible pixels of an object (or segment) that rollouts plan on
TRAIN_THREADS = 1  # on the shared 2-core machine one thread trained 2.6x faster than two
TRAIN = {
    "epochs": 8,
    "batch": 256,
    "lr": 2e-3,
    "weight_decay": 1e-4,
    "width": 16,
    "hidden": 128,
    "inputs": "depth",
}


# --------------------------------------------------------------------------------------
# Labelling
# --------------------------------------------------------------------------------------


class Labeller:
    """Mesh labels of image-sampled grasps (see the module docstring)."""

    def __init__(self) -> None:
        from bt_search.run.planning import GraspPlanner

        self.pj = ParallelJawSpec()
        self.suction = SuctionSpec()
        self.planner = GraspPlanner()
        self._rm: dict[str, RayMesh] = {}

    def ray_mesh(self, mesh) -> RayMesh:
        rm = self._rm.get(mesh.key)
        if rm is None:
            rm = self._rm[mesh.key] = RayMesh(mesh.vertices, mesh.faces)
        return rm

    def jaw(self, img, c: gq.JawCandidates, o, hm, seed: int) -> np.ndarray:
        """(N,) quality of jaw candidates: robust force closure if the object fits between
        the jaws and the gripper is collision-free, else 0."""
        n = len(c)
        if n == 0:
            return np.zeros(0)
        T = np.asarray(o.pose, dtype=float)
        Ti = invert_transform(T)
        C = transform_points(Ti, img.point(c.u, c.v, c.depth))
        A = transform_vectors(Ti, img.image_dir_to_world(c.theta))
        rm = self.ray_mesh(o.mesh)
        contacts, normals, hit = jaw_contacts(rm, C, A)
        t = np.einsum("mkj,mj->mk", contacts - C[:, None, :], A)
        fit = hit & (np.abs(t).max(axis=1) <= c.opening / 2 - 0.001)
        q = robust_force_closure(rm, C, A, self.pj, rng=np.random.default_rng(seed))
        # the rollout's wrench test on the nominal contacts: the grip must hold the weight
        # (object frame: the centre of mass at the origin)
        weight = Ti[:3, :3] @ np.array([0.0, 0.0, -GRAVITY * float(o.mass)])
        holds = parallel_jaw_resists_gravity_batch(
            contacts[:, 0],
            normals[:, 0],
            contacts[:, 1],
            normals[:, 1],
            np.zeros(3),
            weight,
            self.pj.mu,
            self.pj.grip_force,
        )
        q = np.where(fit & holds, q, 0.0)
        for i in np.flatnonzero(q > 0):
            one = ParallelJawGraspSet(
                C[i : i + 1],
                A[i : i + 1],
                np.array([c.opening[i] - self.pj.clearance]),
                contacts[i : i + 1],
                normals[i : i + 1],
                q[i : i + 1],
            )
            g, _ = plan_parallel_jaw(one, T, hm, o.id, spec=self.pj)
            if g is None:
                q[i] = 0.0
        return q

    def suction_quality(self, c: gq.SuctionCandidates, o, hm, seed: int) -> np.ndarray:
        """(N,) robust suction quality of suction candidates where the cup meets this
        object near the image point, seals there and the tool is collision-free, else 0.

        The seal is judged as the rollout judges it: rays along the approach from the
        contact and from 12 rim points find the surface, and the rim must lie within the
        cup's stroke of the plane of the face hit at the contact."""
        n = len(c)
        if n == 0:
            return np.zeros(0)
        T = np.asarray(o.pose, dtype=float)
        Ti = invert_transform(T)
        P = transform_points(Ti, c.points)
        A = normalize(transform_vectors(Ti, c.approach))
        rm = self.ray_mesh(o.mesh)
        reach = SEAL_REACH
        rim = rim_offsets(A, self.suction.cup_radius, 12)  # (N,12,3), perpendicular to A
        starts = np.concatenate([P[:, None, :], P[:, None, :] + rim], axis=1) - reach * A[:, None]
        dirs = np.repeat(A[:, None, :], 13, axis=1)
        t, f = rm.first_hit(starts.reshape(-1, 3), dirs.reshape(-1, 3), t_max=2 * reach)
        t, f = t.reshape(n, 13), f.reshape(n, 13)
        hits = starts + np.where(np.isfinite(t), t, np.nan)[..., None] * dirs
        met = f[:, 0] >= 0
        Pc = np.where(met[:, None], hits[:, 0], P)
        face = rm.normals[np.maximum(f[:, 0], 0)]
        face = face * np.where(np.einsum("ij,ij->i", face, A) > 0, -1.0, 1.0)[:, None]
        sealed, planarity = seal_measure(hits[:, 1:], Pc, face, self.suction)
        q = np.zeros(n)
        N = -A  # the tool's axis: the image approach
        for i in np.flatnonzero(met & sealed):
            one = SuctionGraspSet(Pc[i : i + 1], N[i : i + 1], planarity[i : i + 1])
            g, _ = plan_suction(one, T, o.mass, hm, o.id, spec=self.suction, seed=seed + i)
            if g is not None:
                q[i] = g.quality
        return q


def mesh_heightmap(b, labeller: Labeller, exact, labels: str):
    """The exact heightmap the mesh labels check collisions on (``exact``: the noise-free
    observation, rendered if None); None for rollout labels, which need none."""
    if labels == "rollout":
        return None
    exact = exact if exact is not None else b.observe_with_truth(noisy=False)
    return labeller.planner.heightmap(exact)


def label_candidates(b, img, cand, o, hm, labeller: Labeller, seed: int, labels: str) -> np.ndarray:
    """(N,) qualities of ``cand`` (jaw or suction candidates on ``img``) as ``labels``
    says: the mesh labels of object ``o`` against the exact heightmap ``hm``, or the 0/1
    outcomes of rollouts from the backend's heap (:func:`rollout_labels`)."""
    if labels == "rollout":
        return rollout_labels(b, img, cand, seed=seed)
    if isinstance(cand, gq.JawCandidates):
        return labeller.jaw(img, cand, o, hm, seed=seed)
    return labeller.suction_quality(cand, o, hm, seed=seed)


def _perturbed(img, geom, base, n: int, rng):
    """CEM-like perturbations of sampled candidates (what the policy scores later)."""
    if len(base) == 0 or n <= 0:
        return base.take(np.zeros(0, dtype=np.intp))
    pick = rng.integers(0, len(base), size=n)
    perturb = gq.perturb_jaws if isinstance(base, gq.JawCandidates) else gq.perturb_suction
    return perturb(img, geom, base, pick, rng, gq.CEMSettings())


def _add(out: dict[str, list[np.ndarray]], prefix, crops, scal, q, oid, index, masks) -> None:
    """Append one object's labelled samples to a scene's ``out`` arrays (``masks``: the
    segment's mask on each crop, :func:`gq.mask_inputs`, stored as 0..255)."""
    out.setdefault(f"{prefix}_crops", []).append(crops.astype(np.float16))
    out.setdefault(f"{prefix}_masks", []).append(np.rint(masks * 255).astype(np.uint8))
    out.setdefault(f"{prefix}_scalars", []).append(scal.astype(np.float32))
    out.setdefault(f"{prefix}_quality", []).append(q.astype(np.float32))
    out.setdefault(f"{prefix}_label", []).append((q >= LABEL_THRESHOLD).astype(np.uint8))
    out.setdefault(f"{prefix}_scene", []).append(np.full(len(q), index, np.int32))
    out.setdefault(f"{prefix}_object", []).append(np.full(len(q), oid, np.int32))


def scene_samples(
    b,
    obs,
    index: int,
    seed: int,
    labeller: Labeller,
    per_object=None,
    negative_keep: float = PJ_NEGATIVE_KEEP,
    exact=None,
    masks: str = "true",
    labels: str = "mesh",
    kinds: tuple[str, ...] = ("pj", "suction"),
) -> dict[str, list[np.ndarray]]:
    """Labelled crops of one scene: ``{name: [array per object]}`` for the ``kinds`` asked
    (jaw negatives thinned to ``negative_keep``). ``exact``: the noise-free observation of
    the same state (rendered if not given). ``masks``: where the candidates are sampled,
    as :func:`sampling_masks` says. ``labels``: ``"mesh"`` or ``"rollout"``
    (:data:`LABEL_SOURCES`; ``per_object`` defaults to :data:`PER_OBJECT`, by rollout to
    :data:`ROLLOUT_PER_OBJECT`, and then no negative is thinned: each label is paid for).
    A kind left out is still sampled and its random draws made, so the other kind's
    candidates and labels are those of a scene sampled for both; only its labelling (the
    expensive part: mesh checks or rollouts) is skipped."""
    by_rollout = labels == "rollout"
    if per_object is None:
        per_object = ROLLOUT_PER_OBJECT if by_rollout else PER_OBJECT
    hm = mesh_heightmap(b, labeller, exact, labels)
    img = gq.DepthImage.of(obs.depth, obs.K, obs.T_world_camera, obs.bin.floor_z)
    out: dict[str, list[np.ndarray]] = {}

    def add(prefix, crops, scal, q, oid, cand, mask):
        _add(out, prefix, crops, scal, q, oid, index, gq.mask_inputs(img, cand, mask))

    for o, mask in sampling_masks(obs, masks):
        rng = np.random.default_rng([int(seed), int(index), int(o.id), 0x64A5])
        geom = gq.MaskGeometry(mask)
        n_s, n_p = per_object["pj"]
        jaws = gq.sample_jaw_candidates(img, geom, n_s, rng)
        jaws = gq.JawCandidates.concat([jaws, _perturbed(img, geom, jaws, n_p, rng)])
        if len(jaws):
            label_seed = int(rng.integers(2**31))
            thin = None if by_rollout else rng.random(len(jaws))
            if "pj" in kinds:
                q = label_candidates(b, img, jaws, o, hm, labeller, label_seed, labels)
                if thin is not None:
                    keep = (q >= LABEL_THRESHOLD) | (thin < negative_keep)
                    jaws, q = jaws.take(np.flatnonzero(keep)), q[keep]
                crops, scal = gq.jaw_inputs(img, jaws)
                add("pj", crops, scal, q, o.id, jaws, mask)
        n_s, n_p = per_object["suction"]
        cups = gq.sample_suction_candidates(img, geom, n_s, rng)
        cups = gq.SuctionCandidates.concat([cups, _perturbed(img, geom, cups, n_p, rng)])
        if len(cups):
            label_seed = int(rng.integers(2**31))
            if "suction" in kinds:
                q = label_candidates(b, img, cups, o, hm, labeller, label_seed, labels)
                crops, scal = gq.suction_inputs(img, cups)
                add("suction", crops, scal, q, o.id, cups, mask)
    return out


MAJORITY = 0.5
"""A learned segment is sampled on when one object covers at least this share of it."""


def sampling_masks(obs, masks: str) -> list[tuple[object, np.ndarray]]:
    """``(object, mask)`` pairs of a scene to sample grasp candidates in, each labelled
    against ``object``'s mesh: every visible object of at least ``MIN_AREA`` pixels in its
    own visible mask (``"true"``), or every learned segment of at least ``MIN_AREA`` pixels
    that one object covers at least ``MAJORITY`` of, with that object (``"learned"``: the
    crops the loop makes, boundaries and merges included; a candidate that lands on
    another object finds no contact on this one's mesh, so it is a negative)."""
    objects = list(obs.ground_truth.objects)
    if masks == "true":
        return [(o, o.modal) for o in objects if int(o.modal.sum()) >= MIN_AREA]
    out = []  # in the segmenter's order (its mask ids), as the loop meets the segments
    for _, seg in sorted(plan_masks(obs, masks, limit=None, min_area=MIN_AREA), key=lambda x: x[0]):
        cover = [int(np.count_nonzero(seg & o.modal)) for o in objects]
        if cover and max(cover) >= MAJORITY * np.count_nonzero(seg):
            out.append((objects[int(np.argmax(cover))], seg))
    return out


POLICY_TOP = {"pj": 12, "suction": 8}
"""Candidates kept from each plan of the policy when the data are mined from it
(``--from-policy``): its best-scored ones, CEM rounds included."""


def policy_samples(
    b,
    obs,
    index: int,
    seed: int,
    labeller: Labeller,
    policies: dict,
    exact=None,
    top=POLICY_TOP,
    labels: str = "mesh",
) -> dict[str, list[np.ndarray]]:
    """Labelled crops of what the loop's own policies choose in one scene: on every learned
    segment that one object mostly covers (:func:`sampling_masks` ``"learned"``), each
    GQ-CNN policy of ``policies`` (``{"pj": policy, "suction": policy}``) plans as in an
    episode, and its ``top`` best-scored candidates are labelled on that object's mesh.
    These are the hard examples (Dex-Net 4.0's on-policy data): the network trained on
    sampled candidates ranks well, but its CEM climbs to the grasps it over-scores (jaw
    precision at 0.5 was 0.27), and those are the ones it executes. ``labels``: on the
    object's mesh or by rollouts (:func:`rollout_labels`), as :data:`LABEL_SOURCES` says."""
    hm = mesh_heightmap(b, labeller, exact, labels)
    img = gq.DepthImage.of(obs.depth, obs.K, obs.T_world_camera, obs.bin.floor_z)
    out: dict[str, list[np.ndarray]] = {}
    for o, mask in sampling_masks(obs, "learned"):
        rng = np.random.default_rng([int(seed), int(index), int(o.id), 0x3F0C])
        for prefix, policy in policies.items():
            g, _ = policy.plan(
                img,
                obs.K,
                obs.T_world_camera,
                mask,
                o.id,
                obs.bin.floor_z,
                seed=int(rng.integers(2**31)),
            )
            if g is None:
                continue
            _, cand, q, _ = policy.last
            order = np.argsort(-q, kind="stable")[: top[prefix]]
            c = cand.take(order[q[order] >= 0])
            ql = label_candidates(b, img, c, o, hm, labeller, int(rng.integers(2**31)), labels)
            if prefix == "pj":
                crops, scal = gq.jaw_inputs(img, c)
            else:
                crops, scal = gq.suction_inputs(img, c)
            _add(out, prefix, crops, scal, ql, o.id, index, gq.mask_inputs(img, c, mask))
    return out


def loop_policies() -> dict:
    """The GQ-CNN policies the loop loads (``BT_SEARCH_MODELS`` or ``models/``), by data
    prefix, for mining (:func:`policy_samples`)."""
    from primitives.learned.checkpoint import default_path

    return {KIND_PREFIX[k]: gq.load_gqcnn(default_path(k), k) for k in KIND_PREFIX}


def _empty(prefix: str) -> dict[str, np.ndarray]:
    s = gq.N_SCALARS["gqcnn-pj" if prefix == "pj" else "gqcnn-suction"]
    return {
        f"{prefix}_crops": np.zeros((0, gq.CROP, gq.CROP), np.float16),
        f"{prefix}_masks": np.zeros((0, gq.CROP, gq.CROP), np.uint8),
        f"{prefix}_scalars": np.zeros((0, s), np.float32),
        f"{prefix}_quality": np.zeros(0, np.float32),
        f"{prefix}_label": np.zeros(0, np.uint8),
        f"{prefix}_scene": np.zeros(0, np.int32),
        f"{prefix}_object": np.zeros(0, np.int32),
    }


def _collect(parts: dict[str, list[np.ndarray]]) -> dict[str, np.ndarray]:
    arrays = {**_empty("pj"), **_empty("suction")}
    for k, v in parts.items():
        if v:
            arrays[k] = np.concatenate(v)
    return arrays


def generate(
    count: int,
    seed: int,
    split: str,
    on_shard=None,
    objects=None,
    masks: str = "true",
    policies: dict | None = None,
    labels: str = "mesh",
) -> dict[str, np.ndarray]:
    """Labelled samples of ``count`` seeded scenes of ``split`` (both kinds) of the object
    set ``objects`` (default: concave), sampled in ``masks`` (:func:`sampling_masks`), or
    mined from ``policies`` (:func:`policy_samples`) when given; with
    ``on_shard(index, arrays)`` they are handed over every ``SHARD_SCENES`` scenes instead
    of returned."""
    labeller = Labeller()
    parts: dict[str, list[np.ndarray]] = {}
    shard = 0
    for i, b, obs in ds.scenes(count, seed, split, objects=objects):
        if policies is not None:
            samples = policy_samples(b, obs, i, seed, labeller, policies, labels=labels)
        else:
            samples = scene_samples(b, obs, i, seed, labeller, masks=masks, labels=labels)
        for k, v in samples.items():
            parts.setdefault(k, []).extend(v)
        if on_shard is not None and ((i + 1) % SHARD_SCENES == 0 or i + 1 == count):
            on_shard(shard, _collect(parts))
            shard += 1
            parts = {}
    return _collect(parts)


def make_data(
    out: Path,
    count: int,
    seed: int,
    split: str,
    objects=None,
    masks: str = "true",
    from_policy: bool = False,
    labels: str = "mesh",
) -> dict:
    """``bt-search data grasps``: labelled crops of both kinds in shards under ``out``,
    from heaps of the object set ``objects`` (an ``ObjectSet``; default: concave), sampled
    in ``masks`` (``--masks``, :func:`sampling_masks`), or mined from the loop's own
    policies on the learned segmenter's masks (``--from-policy``, :func:`policy_samples`;
    the checkpoints' digests are recorded), each labelled on the mesh or by a rollout
    (``--labels``, :data:`LABEL_SOURCES`)."""
    from primitives.learned.checkpoint import digests

    if labels not in LABEL_SOURCES:
        raise ValueError(f"unknown labels {labels!r} (known: {', '.join(LABEL_SOURCES)})")
    t0 = time.perf_counter()
    policies = loop_policies() if from_policy else None
    if from_policy:
        masks = "learned"
    totals = {"pj": [0, 0], "suction": [0, 0]}

    def write(index, arrays):
        ds.write_shard(out, index, arrays)
        for p in totals:
            totals[p][0] += len(arrays[f"{p}_label"])
            totals[p][1] += int(arrays[f"{p}_label"].sum())

    out.mkdir(parents=True, exist_ok=True)
    generate(
        count,
        seed,
        split,
        on_shard=write,
        objects=objects,
        masks=masks,
        policies=policies,
        labels=labels,
    )
    summary = {
        "pj_samples": totals["pj"][0],
        "pj_positive": totals["pj"][1],
        "suction_samples": totals["suction"][0],
        "suction_positive": totals["suction"][1],
        "label_threshold": LABEL_THRESHOLD,
        "masks": masks,
        "labels": labels,
        **({"from_policy": digests()} if from_policy else {}),
        "seconds": round(time.perf_counter() - t0, 1),
    }
    ds.write_meta(out, "grasps", count, seed, split, objects, **summary)
    return {"out": str(out), **summary}


# --------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------


def _augment(crops, kind: str, rng: np.random.Generator):
    """Random symmetric flips of a batch (the jaw crop: both axes; suction: y only)."""
    import torch

    b = crops.shape[0]
    fy = torch.from_numpy(rng.random(b) < 0.5)
    crops = torch.where(fy[:, None, None, None], crops.flip(2), crops)
    if kind == "gqcnn-pj":
        fx = torch.from_numpy(rng.random(b) < 0.5)
        crops = torch.where(fx[:, None, None, None], crops.flip(3), crops)
    return crops


def fit(
    kind: str,
    arrays: dict[str, np.ndarray],
    epochs: int,
    device: str = "cpu",
    seed: int = 0,
    threads: int | None = 2,
    settings: dict | None = None,
    log=None,
):
    """Train a GQ-CNN on ``arrays`` (a data set's arrays); returns (net, config, metrics)."""
    import torch

    cfg = {**TRAIN, **(settings or {})}
    p = KIND_PREFIX[kind]
    dev = ds.torch_setup(seed, device, threads)
    X = network_inputs(arrays, p, cfg["inputs"])  # float16: converted batch by batch
    S = np.asarray(arrays[f"{p}_scalars"], dtype=np.float32)
    Y = np.asarray(arrays[f"{p}_label"], dtype=np.int64)
    scene = np.asarray(arrays[f"{p}_scene"])
    if len(Y) == 0:
        from bt_search.errors import UsageError

        raise UsageError(f"the data set has no {p} samples")
    scenes = np.unique(scene)
    rng = np.random.default_rng(seed)
    val_scenes = (
        rng.choice(scenes, size=max(1, len(scenes) // 10), replace=False)
        if len(scenes) > 1
        else scenes[:0]
    )
    val = np.isin(scene, val_scenes)
    tr = np.flatnonzero(~val)
    va = np.flatnonzero(val)
    pos = max(1, int(Y[tr].sum()))
    neg = max(1, len(tr) - int(Y[tr].sum()))
    weight = torch.tensor([len(tr) / (2 * neg), len(tr) / (2 * pos)], dtype=torch.float32)
    config = {"width": int(cfg["width"]), "hidden": int(cfg["hidden"])}
    if gq.INPUTS[cfg["inputs"]] != 1:  # a depth-only checkpoint's config stays as it was
        config["channels"] = gq.INPUTS[cfg["inputs"]]
    net = gq.make_network(kind, **config).to(dev)
    opt = torch.optim.Adam(net.parameters(), lr=cfg["lr"], weight_decay=cfg["weight_decay"])
    steps = max(1, epochs * math.ceil(len(tr) / cfg["batch"]))
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg["lr"], total_steps=steps)
    lossf = torch.nn.CrossEntropyLoss(weight=weight.to(dev))
    Xt, St, Yt = torch.from_numpy(X), torch.from_numpy(S), torch.from_numpy(Y)
    history = []
    t0 = time.perf_counter()
    for ep in range(int(epochs)):
        net.train()
        order = rng.permutation(tr)
        total, seen = 0.0, 0
        for k in range(0, len(order), cfg["batch"]):
            idx = torch.from_numpy(order[k : k + cfg["batch"]])
            x = _augment(Xt[idx].float(), kind, rng).to(dev)
            s, y = St[idx].to(dev), Yt[idx].to(dev)
            loss = lossf(net(x, s), y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(idx)
            seen += len(idx)
        row = {"epoch": ep + 1, "train_loss": total / max(seen, 1)}
        if len(va):
            pv = predict(net, X[va], S[va], dev)
            row.update(classification(pv, Y[va]))
        row["seconds"] = round(time.perf_counter() - t0, 1)
        history.append(row)
        if log is not None:
            log(json.dumps(row))
    net.eval()
    metrics = {
        "train_samples": len(tr),
        "val_samples": len(va),
        "train_positive_fraction": round(pos / len(tr), 4),
        "train_seconds": round(time.perf_counter() - t0, 1),
        "history": history,
    }
    return net.cpu(), config, metrics


def network_inputs(arrays: dict[str, np.ndarray], prefix: str, inputs: str) -> np.ndarray:
    """The network input (N,C,CROP,CROP) float16 of a data set's ``prefix`` samples:
    their depth crops, and for ``inputs`` ``"depth+mask"`` the segment's mask on each
    (:data:`gq.INPUTS`); UsageError for data made before the masks were stored."""
    from bt_search.errors import UsageError

    if inputs not in gq.INPUTS:
        raise UsageError(f"unknown --inputs {inputs!r} (known: {', '.join(gq.INPUTS)})")
    x = np.asarray(arrays[f"{prefix}_crops"], dtype=np.float16)[:, None]
    if gq.INPUTS[inputs] == 1:
        return x
    masks = arrays.get(f"{prefix}_masks")
    if masks is None or len(masks) != len(x):
        raise UsageError(
            f"--inputs {inputs}: the data set has no {prefix}_masks (made before grasps "
            "data stored the segment's mask on each crop): generate it again"
        )
    m = (np.asarray(masks, dtype=np.float32) / 255.0).astype(np.float16)[:, None]
    return np.concatenate([x, m], axis=1)


def predict(net, X, S, device="cpu", batch: int = 4096) -> np.ndarray:
    """Probabilities (N,) of inputs ``X`` ((N,C,CROP,CROP) from :func:`network_inputs`, or
    depth crops (N,CROP,CROP)) and scalars ``S``."""
    import torch

    X = X[:, None] if X.ndim == 3 else X
    net.eval()
    out = []
    with torch.no_grad():
        for k in range(0, len(X), batch):
            x = torch.from_numpy(np.asarray(X[k : k + batch], np.float32)).to(device)
            s = torch.from_numpy(np.asarray(S[k : k + batch], np.float32)).to(device)
            out.append(torch.softmax(net(x, s), dim=1)[:, 1].cpu().numpy())
    return np.concatenate(out) if out else np.zeros(0)


def classification(p: np.ndarray, y: np.ndarray, threshold: float = 0.5) -> dict:
    """Balanced accuracy, precision and recall at ``threshold``, and ROC AUC."""
    y = np.asarray(y).astype(bool)
    hat = np.asarray(p) >= threshold
    tpr = float((hat & y).sum() / max(1, y.sum()))
    tnr = float((~hat & ~y).sum() / max(1, (~y).sum()))
    prec = float((hat & y).sum() / hat.sum()) if hat.any() else float("nan")
    return {
        "balanced_accuracy": round((tpr + tnr) / 2, 4),
        "precision_at_0.5": round(prec, 4),
        "recall_at_0.5": round(tpr, 4),
        "auc": round(_auc(np.asarray(p), y), 4),
    }


def _auc(p: np.ndarray, y: np.ndarray) -> float:
    n1, n0 = int(y.sum()), int((~y).sum())
    if n1 == 0 or n0 == 0:
        return float("nan")
    order = np.argsort(p, kind="stable")
    ranks = np.empty(len(p))
    # average ranks over ties
    sp = p[order]
    i = 0
    while i < len(sp):
        j = i
        while j + 1 < len(sp) and sp[j + 1] == sp[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return float((ranks[y].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def read_data(kind: str, data: list[Path]) -> tuple[list[dict], dict[str, np.ndarray]]:
    """The metas and the ``kind`` arrays of one or several grasps data sets, concatenated
    (each set's scene indices offset so that validation scenes stay whole); UsageError if
    they were drawn from different object sets."""
    from bt_search.errors import UsageError

    metas = [ds.read_meta(d, "grasps") for d in data]
    stamps = [ds.drawn_from(m) for m in metas]
    for d, st in zip(data[1:], stamps[1:], strict=True):
        if (st.get("name"), st.get("digest")) != (stamps[0].get("name"), stamps[0].get("digest")):
            raise UsageError(
                f"--data {d}: drawn from the object set {st.get('name')!r}, but --data "
                f"{data[0]} from {stamps[0].get('name')!r} ({stamps[0].get('digest')}): "
                "train on data of one set"
            )
    prefix = KIND_PREFIX[kind] + "_"
    parts: dict[str, list[np.ndarray]] = {}
    for n, d in enumerate(data):
        for k, v in ds.read_shards(d).items():
            if k.startswith(prefix):
                parts.setdefault(k, []).append(v + n * SCENE_OFFSET if k.endswith("_scene") else v)
    return metas, {k: np.concatenate(v) for k, v in parts.items()}


SCENE_OFFSET = 1_000_000  # scene indices of the n-th data set of a training are offset n x this


def train(
    kind: str,
    data: Path | list[Path],
    out: Path,
    epochs: int | None,
    device: str,
    seed: int,
    inputs: str = "depth",
) -> dict:
    """``bt-search train gqcnn-pj|gqcnn-suction``: fit on one or several grasps data sets
    (``--data`` repeated: say the sampled set and one mined from the policy), save ``out``;
    ``inputs`` (``--inputs``): what the network sees on each crop (:data:`gq.INPUTS`)."""
    import sys

    from primitives.learned.checkpoint import save

    data = [Path(d) for d in data] if isinstance(data, (list, tuple)) else [Path(data)]
    metas, arrays = read_data(kind, data)
    meta = metas[0]
    ep = int(epochs) if epochs else TRAIN["epochs"]
    net, config, metrics = fit(
        kind,
        arrays,
        ep,
        device,
        seed,
        threads=TRAIN_THREADS,
        settings={"inputs": inputs},
        log=lambda s: print(s, file=sys.stderr),
    )
    last = metrics["history"][-1] if metrics["history"] else {}
    drawn = ds.drawn_from(meta)
    t0 = time.perf_counter()
    cal = calibrate(gq.GQCNNPolicy(net.eval(), kind), objects=ds.spec_of(drawn))
    cal["calibration_seconds"] = round(time.perf_counter() - t0, 1)
    save(
        out,
        kind,
        config,
        net.state_dict(),
        {
            "command": " ".join(["bt-search", *sys.argv[1:]]),
            "data": {k: meta.get(k) for k in ("count", "seed", "split", "command")}
            | {"object_set": drawn}
            | (
                {
                    "more": [
                        {k: m.get(k) for k in ("count", "seed", "split", "command", "masks")}
                        for m in metas[1:]
                    ]
                }
                if len(metas) > 1
                else {}
            ),
            "epochs": ep,
            "inputs": inputs,
            "label_threshold": LABEL_THRESHOLD,
            "metrics": {k: v for k, v in metrics.items() if k != "history"} | last,
            "environment": meta.get("environment"),
            **cal,
        },
    )
    return (
        {k: v for k, v in metrics.items() if k != "history"}
        | {k: v for k, v in last.items() if k not in ("epoch", "seconds")}
        | cal
    )


# --------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------


def rollout(b, action, of_object: bool = True, seed: int | None = None) -> bool:
    """Execute ``action`` from the backend's heap as it was reset; whether its object was
    lifted out (``of_object``: ``action.object_id`` is a true object id), or whether any
    object was (``of_object=False``: a plan on a learned segment, whose id is a mask's; the
    backend finds the object the tool meets, as in an image-mode episode). ``seed``: of
    the execution noise (default the heap's)."""
    b.reset(b.heap, seed)
    b.start(action)
    r = b.poll()
    if r is None or r.lifted is None:
        return False
    return r.lifted == action.object_id if of_object else True


def rollout_labels(b, img, cand, seed: int) -> np.ndarray:
    """(N,) 1.0 where candidate ``k`` of ``cand`` (sampled on ``img``), executed in the
    simulator from the backend's heap at rest, lifts an object out (whichever the tool
    meets, as in an image-mode episode), else 0.0. The execution noise of candidate ``k``
    is seeded from ``seed + k``; the backend is left reset to its heap."""
    q = np.zeros(len(cand))
    for k in range(len(cand)):
        g = gq.candidate_grasp(img, cand, k, object_id=-1)
        q[k] = float(rollout(b, g, of_object=False, seed=seed + k))
    if len(cand):
        b.reset(b.heap)
    return q


def candidate_rollouts(b, policy, chosen, seed, of_object: bool = True) -> list[tuple[float, bool]]:
    """Rollouts of a plan's chosen grasp and of one scored candidate from each lower
    quality bin (drawn with ``seed``): ``[(quality, success), ...]``, the chosen first
    (``of_object``: see :func:`rollout`)."""
    rows = [(float(chosen.quality), rollout(b, chosen, of_object))]
    rng = np.random.default_rng(seed)
    q = policy.last[2]
    for lo, hi in zip(BINS[:-2], BINS[1:-1], strict=True):
        pool = np.flatnonzero((q >= lo) & (q < hi))
        if len(pool):
            g = policy.grasp_of(int(rng.choice(pool)))
            rows.append((float(g.quality), rollout(b, g, of_object)))
    return rows


def plan_masks(
    obs, masks: str, limit: int | None = ROLLOUT_OBJECTS, min_area: int = ROLLOUT_MIN_AREA
) -> list[tuple[int, np.ndarray]]:
    """The masks a scene's rollouts plan on, ``(id, mask)``, the ``limit`` most visible
    (all for None) of at least ``min_area`` pixels: the learned segmenter's on the noisy
    image (``"learned"``, what the loop plans on; ids are mask ids) or the simulator's
    visible masks (``"true"``; ids are object ids)."""
    if masks == "true":
        found = [(o.id, o.modal, int(o.modal.sum())) for o in obs.ground_truth.objects]
    elif masks == "learned":
        from bt_search.run.perception import Perception

        found = [(m.id, m.mask, m.area) for m in Perception().segment(obs, "learned", 1)]
    else:
        raise ValueError(f"unknown masks {masks!r} (known: {', '.join(MASK_SOURCES)})")
    found = sorted((x for x in found if x[2] >= min_area), key=lambda x: -x[2])
    return [(i, m) for i, m, _ in (found if limit is None else found[:limit])]


def first_look_plans(policy, count: int, seed: int, split: str = "train", limit: int = 6):
    """For diagnostics of an image grasp policy: on ``count`` fresh scenes (4-20 objects,
    seeded), the ``limit`` largest learned segments of the first look and ``policy``'s plan
    on each. Yields ``(scene index, backend at the heap, depth image, mask id, mask, the
    segment's majority true object)`` for each segment it found a grasp on, with the plan
    in ``policy.last``; the backend is reset to the heap after each scene."""
    for i, b, obs in ds.scenes(count, seed, split):
        img = gq.DepthImage.of(obs.depth, obs.K, obs.T_world_camera, obs.bin.floor_z)
        objects = obs.ground_truth.objects
        for mid, mask in plan_masks(obs, "learned", limit=limit):
            obj = objects[int(np.argmax([int((o.modal & mask).sum()) for o in objects]))]
            g, _ = policy.plan(img, obs.K, obs.T_world_camera, mask, mid, obs.bin.floor_z, seed=i)
            if g is not None:
                yield i, b, img, mid, mask, obj
        b.reset(b.heap)


def fit_calibration(rows: list[tuple[float, bool]], l2: float = 1.0) -> tuple[float, float]:
    """Platt scaling ``(a, b)``: the logistic regression of rollout success on the logit of
    the network's probability, by damped Newton steps, with a ridge ``l2`` pulling towards
    the identity map ``(1, 0)``."""
    q = np.clip(np.array([r[0] for r in rows], dtype=float), 1e-4, 1 - 1e-4)
    y = np.array([r[1] for r in rows], dtype=float)
    X = np.stack([np.log(q / (1 - q)), np.ones(len(q))], axis=1)
    w0 = np.array([1.0, 0.0])
    sign = 2 * y - 1

    def loss(w):
        return float(np.logaddexp(0.0, -sign * (X @ w)).sum() + 0.5 * l2 * ((w - w0) ** 2).sum())

    w = w0.copy()
    for _ in range(100):
        z = np.clip(X @ w, -30, 30)
        p = 1.0 / (1.0 + np.exp(-z))
        grad = X.T @ (p - y) + l2 * (w - w0)
        hess = (X * (p * (1 - p))[:, None]).T @ X + l2 * np.eye(2)
        step = np.linalg.solve(hess, grad)
        t, base = 1.0, loss(w)
        while loss(w - t * step) > base and t > 1e-6:
            t /= 2
        w = w - t * step
        if np.abs(t * step).max() < 1e-9:
            break
    return float(w[0]), float(w[1])


def calibrate(
    policy,
    count: int = CALIBRATION_COUNT,
    seed: int = CALIBRATION_SEED,
    objects=None,
    masks: str = CALIBRATION_MASKS,
) -> dict:
    """Fit ``policy``'s calibration to rollouts on ``count`` training-split heaps (never the
    test split) of the object set ``objects`` (the set its data were drawn from; default
    :data:`~bt_search.learning.data.MODELS_OBJECT_SET`): the grasp each plan chooses, on
    every mask of at least ``ROLLOUT_MIN_AREA`` pixels (:func:`plan_masks`: the learned
    segmenter's by default, and success = an object lifted out, as in the loop). Only
    the chosen grasps: a plan's quality is the best of its candidates' scores, and a best
    score promises more than a score does (on the loop's hardest objects, a chosen grasp of
    0.15-0.3 lifted 3-5% of the time); every mask, not the most visible few, because the
    thresholds decide on the hard ones. Sets ``policy.calibration``; returns it with the
    rollout count (and the CEM size, where ``BT_SEARCH_CEM`` set the policy's)."""
    policy.calibration = None
    rows: list[tuple[float, bool]] = []
    for i, b, obs in ds.scenes(count, seed, "train", objects=objects):
        for oid, mask in plan_masks(obs, masks, limit=None):
            g, _ = policy.plan(
                obs.depth, obs.K, obs.T_world_camera, mask, oid, obs.bin.floor_z, seed=i
            )
            if g is not None:
                rows.append((float(g.quality), rollout(b, g, masks == "true")))
    a, bias = fit_calibration(rows) if len(rows) >= 20 else (1.0, 0.0)
    if a > 0:
        policy.calibration = (a, bias)
    # planned with a size BT_SEARCH_CEM set: the calibration holds for that size
    cem = {"cem": policy.cem.recorded} if gq.cem_override() is not None else {}
    return {
        **cem,
        "calibration": list(policy.calibration) if policy.calibration else None,
        "calibration_rollouts": len(rows),
        "calibration_success_rate": round(float(np.mean([r[1] for r in rows])), 4)
        if rows
        else None,
        "calibration_heaps": {
            "count": count,
            "seed": seed,
            "split": "train",
            "objects": objects or ds.MODELS_OBJECT_SET,
            "masks": masks,
        },
        "calibration_table": reliability(rows),
    }


def recalibrate(path: Path, kind: str, masks: str = CALIBRATION_MASKS) -> dict:
    """Refit the rollout calibration of checkpoint ``path`` in place (what :func:`train`
    does after fitting; ``bt-search train KIND --calibrate FILE``), on plans made on
    ``masks`` (:func:`plan_masks`), keeping its weights and the rest of its meta."""
    import torch

    from primitives.learned.checkpoint import load, save

    torch.set_num_threads(1)
    blob = load(path, kind)
    policy = gq.load_gqcnn(path, kind)
    t0 = time.perf_counter()
    cal = calibrate(policy, objects=ds.trained_on(blob["meta"]), masks=masks)
    cal["calibration_seconds"] = round(time.perf_counter() - t0, 1)
    save(path, kind, blob["config"], blob["state_dict"], {**blob["meta"], **cal})
    return cal


def _digest(path: Path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def episode_rows(
    runs: list[tuple[str, list[dict]]], kind: str, checkpoint: Path, split_of
) -> list[tuple[float, bool]]:
    """``(network probability, lifted)`` of every ``kind`` grasp that image-only episodes
    executed in the benches ``runs`` (``(name, result records)`` each, as the CLI reads
    them), made with ``checkpoint`` as it is now (its digest must be the records'), on
    training-split heaps (``split_of(heap_file)``, the heap file's header, says so). The
    probability is the step's quality mapped back through the checkpoint's calibration.
    UsageError for a run that is not such a bench."""
    from bt_search.errors import UsageError
    from primitives.learned.checkpoint import load

    primitive = POLICY_OF[kind]
    cal = load(checkpoint, kind)["meta"].get("calibration")
    a, b = (float(cal[0]), float(cal[1])) if cal and len(cal) == 2 else (1.0, 0.0)
    digest = _digest(checkpoint)
    rows: list[tuple[float, bool]] = []
    for run, records in runs:
        records = [r for r in records if "error" not in r]
        splits = {}
        for r in records:
            where = f"--episodes {run}: {r.get('tree')} on heap {r.get('index')}"
            if (r.get("backend_options") or {}).get("perception") != "image":
                raise UsageError(f"{where} is not an image-only episode (--perception image)")
            if (r.get("models") or {}).get(kind) != digest:
                raise UsageError(
                    f"{where} ran {kind} {(r.get('models') or {}).get(kind)}, not {checkpoint} "
                    f"({digest}): calibrate from episodes of the checkpoint as it is"
                )
            heap_file = r.get("heap_file")
            if heap_file not in splits:
                if not heap_file or not Path(heap_file).is_file():
                    raise UsageError(
                        f"{where}: its heap file {heap_file} is not here (the split is checked "
                        "from it: run the command where the bench ran, on a bench of --heaps FILE)"
                    )
                splits[heap_file] = split_of(heap_file)
            if splits[heap_file] != "train":
                raise UsageError(
                    f"{where}: its heaps ({heap_file}) are of the {splits[heap_file]!r} split, "
                    "not 'train' (a calibration never sees test heaps)"
                )
            for st in r.get("steps", ()):
                if st.get("primitive") != primitive or st.get("quality") is None:
                    continue
                q = min(max(float(st["quality"]), 1e-6), 1 - 1e-6)
                z = (math.log(q / (1 - q)) - b) / a
                rows.append((1.0 / (1.0 + math.exp(-z)), st.get("outcome") == "lifted"))
    return rows


def recalibrate_from_episodes(
    path: Path, kind: str, runs: list[tuple[str, list[dict]]], split_of
) -> dict:
    """Refit checkpoint ``path``'s calibration in place on the grasps that image-only
    episodes executed with it (``bt-search train KIND --calibrate FILE --episodes RUN``;
    :func:`episode_rows`): the attempts the loop really makes, the hard objects' repeated
    ones included, where a first look at a fresh heap (:func:`calibrate`) sees each object
    once."""
    from bt_search.errors import UsageError
    from primitives.learned.checkpoint import load, save

    rows = episode_rows(runs, kind, Path(path), split_of)
    if len(rows) < 20:
        raise UsageError(f"--episodes: {len(rows)} {POLICY_OF[kind]} grasps, too few to fit (20)")
    cem = episodes_cem(runs)
    blob = load(path, kind)
    a, bias = fit_calibration(rows)
    cal = {
        "calibration": [a, bias] if a > 0 else None,
        "calibration_rollouts": len(rows),
        "calibration_success_rate": round(float(np.mean([r[1] for r in rows])), 4),
        "calibration_heaps": {"episodes": [name for name, _ in runs], "split": "train"},
        "calibration_table": reliability(rows),
    }
    if cem is not None:  # the calibration holds for the CEM size the episodes planned with
        cal["cem"] = gq.CEMSettings.parse(cem).recorded
    save(path, kind, blob["config"], blob["state_dict"], {**blob["meta"], **cal})
    return cal


def episodes_cem(runs: list[tuple[str, list[dict]]]) -> str | None:
    """The CEM size that ``BT_SEARCH_CEM`` set over the checkpoints' own in the benches
    ``runs`` (recorded with their models as ``gqcnn-cem``), None where none was set:
    UsageError where their episodes planned with different ones."""
    from bt_search.errors import UsageError
    from primitives.learned.checkpoint import CEM_RECORD

    seen: dict[str | None, str] = {}
    for run, records in runs:
        for r in records:
            if "error" not in r:
                seen.setdefault((r.get("models") or {}).get(CEM_RECORD), run)
    if len(seen) > 1:
        own = "the checkpoints' own"
        said = ", ".join(f"{v or own} ({run})" for v, run in seen.items())
        raise UsageError(f"--episodes: the runs planned with different CEM sizes: {said}")
    return next(iter(seen), None)


def reliability(rows: list[tuple[float, bool]]) -> list[dict]:
    """Success rate per predicted-quality bin: ``[{"bin", "n", "success_rate",
    "mean_quality"}]`` (bins of BINS; empty bins kept with n = 0)."""
    out = []
    q = np.array([r[0] for r in rows], dtype=float)
    s = np.array([r[1] for r in rows], dtype=bool)
    for lo, hi in zip(BINS[:-1], BINS[1:], strict=True):
        m = (q >= lo) & (q < hi)
        out.append(
            {
                "bin": f"[{lo:.2f}, {min(hi, 1.0):.2f}{']' if hi > 1 else ')'}",
                "n": int(m.sum()),
                "success_rate": round(float(s[m].mean()), 3) if m.any() else None,
                "mean_quality": round(float(q[m].mean()), 3) if m.any() else None,
            }
        )
    return out


def evaluate(
    kind: str, count: int | None, seed: int, checkpoint: Path | None, objects: str | None = None
) -> dict:
    """``bt-search eval gqcnn-pj|gqcnn-suction`` on fresh test-split heaps of the object set
    ``objects`` (default: the set the checkpoint was trained on,
    :func:`~bt_search.learning.data.trained_on`)."""
    import torch

    from bt_search.run.planning import GraspPlanner
    from primitives.learned.checkpoint import default_path

    torch.set_num_threads(1)
    count = int(count) if count else EVAL_COUNT
    path = Path(checkpoint) if checkpoint else default_path(kind)
    policy = gq.load_gqcnn(path, kind)
    objects = objects or ds.trained_on(policy.meta)
    prefix = KIND_PREFIX[kind]
    labeller = Labeller()
    parts: dict[str, list[np.ndarray]] = {}
    times: list[float] = []
    rows: dict[str, list[tuple[float, bool]]] = {
        "mesh": [],
        "image": [],
        "image_candidates": [],
        "image_loop": [],
        "image_loop_candidates": [],
    }
    rollout_outcomes = {"mesh": [0, 0], "image": [0, 0], "image_loop": [0, 0]}
    by_rollout: dict[str, list[np.ndarray]] = {}
    for i, b, obs in ds.scenes(count, seed, "test", objects=objects):
        exact = b.observe_with_truth(noisy=False)
        one = (prefix,)  # label only the kind evaluated
        samples = scene_samples(
            b, obs, i, seed, labeller, negative_keep=1.0, exact=exact, kinds=one
        )
        if i < ROLLOUT_LABEL_SCENES:  # what the loop counts, on the loop's masks
            more = scene_samples(
                b, obs, i, seed, labeller, masks="learned", labels="rollout", kinds=one
            )
            for k, v in more.items():
                by_rollout.setdefault(k, []).extend(v)
        for k, v in samples.items():
            parts.setdefault(k, []).extend(v)
        # plans on the visible objects (timed), and rollouts on a few of them
        gt = obs.ground_truth
        visible = sorted(
            (o for o in gt.objects if int(o.modal.sum()) >= 200),
            key=lambda o: -int(o.modal.sum()),
        )
        mesh_planner = GraspPlanner()
        for n_obj, o in enumerate(visible):
            t0 = time.perf_counter()
            img_g, _ = policy.plan(
                obs.depth, obs.K, obs.T_world_camera, o.modal, o.id, obs.bin.floor_z, seed=i
            )
            times.append(time.perf_counter() - t0)
            if i >= ROLLOUT_SCENES or n_obj >= ROLLOUT_OBJECTS:
                continue
            mesh_g, _ = mesh_planner.grasp(exact, o.id, POLICY_OF[kind], "mesh")
            if mesh_g is not None:
                ok = rollout(b, mesh_g)
                rows["mesh"].append((float(mesh_g.quality), ok))
                rollout_outcomes["mesh"][0] += 1
                rollout_outcomes["mesh"][1] += int(ok)
            if img_g is not None:
                tried = candidate_rollouts(b, policy, img_g, [seed, i, o.id, 0xCA1])
                rows["image"].append(tried[0])
                rows["image_candidates"].extend(tried)
                rollout_outcomes["image"][0] += 1
                rollout_outcomes["image"][1] += int(tried[0][1])
            b.reset(b.heap)
        if i < ROLLOUT_SCENES:  # as the loop plans: on the learned segmenter's masks
            for mid, mask in plan_masks(obs, "learned"):
                g, _ = policy.plan(
                    obs.depth, obs.K, obs.T_world_camera, mask, mid, obs.bin.floor_z, seed=i
                )
                if g is not None:
                    tried = candidate_rollouts(b, policy, g, [seed, i, mid, 0xCA3], False)
                    rows["image_loop"].append(tried[0])
                    rows["image_loop_candidates"].extend(tried)
                    rollout_outcomes["image_loop"][0] += 1
                    rollout_outcomes["image_loop"][1] += int(tried[0][1])
            b.reset(b.heap)
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    arrays = {**_empty(prefix), **arrays}
    inputs = "depth+mask" if policy.channels == 2 else "depth"
    y = arrays[f"{prefix}_label"]
    p = predict(policy.net, network_inputs(arrays, prefix, inputs), arrays[f"{prefix}_scalars"])
    metrics = classification(p, y)
    rolled = {k: np.concatenate(v) for k, v in by_rollout.items()}
    yr = rolled.get(f"{prefix}_label", np.zeros(0))
    if len(yr):
        X = network_inputs(rolled, prefix, inputs)
        pr = predict(policy.net, X, rolled[f"{prefix}_scalars"])
        on_rollouts = {**classification(pr, yr), "samples": int(len(yr))}
        on_rollouts["positive_fraction"] = round(float(np.mean(yr)), 4)
        on_rollouts["scenes"] = min(count, ROLLOUT_LABEL_SCENES)
    else:
        on_rollouts = None
    return {
        "balanced_accuracy": metrics["balanced_accuracy"],
        "precision_at_0.5": metrics["precision_at_0.5"],
        "seconds_per_plan": round(float(np.median(times)), 4) if times else None,
        "recall_at_0.5": metrics["recall_at_0.5"],
        "auc": metrics["auc"],
        "test_samples": int(len(y)),
        "test_positive_fraction": round(float(np.mean(y)), 4) if len(y) else None,
        "seconds_per_plan_p90": round(float(np.percentile(times, 90)), 4) if times else None,
        "scenes": count,
        "seed": seed,
        "objects": objects,
        "checkpoint": str(path),
        "inputs": inputs,
        "rollouts": {
            name: {"n": v[0], "success_rate": round(v[1] / v[0], 3) if v[0] else None}
            for name, v in rollout_outcomes.items()
        },
        "reliability": {name: reliability(r) for name, r in rows.items()},
        "rollout_labels": on_rollouts,
    }
