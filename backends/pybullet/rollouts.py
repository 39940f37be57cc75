"""Rollouts of the paper's three primitives through the physics (Sec. V, "Rollouts").

Grasps: the tool must reach its pose without collision (tool shapes checked against every
body with ``getClosestPoints``), the contacts are found by ray casts from the tool, a
wrench analysis (primitives.wrench) decides whether the object can be lifted, and if so it
is pulled up through the physics by a force-limited fixed constraint, carrying or shedding
what lies on it; the rest of the heap then settles. Pushes: a closed-gripper box is placed
at the start (collision-checked) and driven along the line through the physics.

Every commanded action is first perturbed by execution noise drawn from the caller's rng.
Units: metres, radians, seconds, newtons.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from backends.base import ActionResult
from backends.pybullet.world import World
from primitives.geometry import matrix_to_quat, normalize, orthonormal_basis, rotation_about_axis
from primitives.grasp_parallel_jaw import ParallelJawSpec
from primitives.grasp_suction import SuctionSpec, seal_ok
from primitives.push import PushSpec
from primitives.types import Action, ParallelJawGrasp, Push, SuctionGrasp
from primitives.wrench import GRAVITY, parallel_jaw_resists_gravity, suction_resists_gravity


@dataclass(frozen=True)
class RolloutConfig:
    """How actions are executed (metres, radians, seconds, newtons).

    Noise: ``position_noise`` std of each coordinate of a grasp centre / contact point and
    of a push's start and end (xy); ``angle_noise`` RMS tilt of the grasp axis and approach
    (a random rotation whose vector has per-component std ``angle_noise / sqrt(2)``).

    Collision: a tool penetrating any body deeper than ``penetration_tolerance`` collides.
    The parallel-jaw gripper (fingers from the ParallelJawSpec, a ``palm_height`` slab
    above them covering the fingers and the gap) is also checked at ``descent_samples``
    poses on its vertical way down from ``descent_height`` above its pose (as the grasp
    planner assumes); like a guarded move, it stops on the bin floor if its fingertips
    would reach at most ``floor_stop_max`` into it (so execution noise does not turn a
    grasp just above the floor into a collision). The suction tool is a cylinder
    (SuctionSpec) starting ``suction_tool_offset`` behind the contact. Contacts come from
    a ``ray_grid`` (across x up each finger) of rays.

    Lift: the object is held by a fixed constraint at its pose whose force is limited to
    its weight plus ``lift_extra_force`` (capped by the grip, 2 mu F) for parallel jaws,
    and to the vacuum force for suction; the constraint rises at ``lift_speed`` up to
    ``lift_height`` above the rim. The object is out once its lowest point is
    ``lift_clearance`` above the rim with nothing resting on it (or at the top), or
    sooner, once nothing touches it and nothing is in its way up to there: the rest of
    the rise is empty space, counted in the action's time but not stepped; if it
    lags its constraint by more than ``pinned_lag`` below the rim it is pinned, released
    and the grasp fails.

    Push: a box of ``push.tool_half_extents`` (along, across the push) and
    ``push_tool_height`` tall, of ``push_tool_mass``, driven at ``push_speed`` by a
    constraint of at most ``push_max_force``; like a force-limited robot it stops where
    the contact forces on it exceed ``push_force_limit`` or it lags its goal by more than
    ``push_blocked_lag`` (pressing a rigid heap against a rigid wall would otherwise
    squeeze objects through the 1 cm wall). A push is judged by the object it was for:
    its centre of mass's displacement from before the push to after the settle is the
    result's ``displacement`` (m), and a push that moved it ``moved_threshold`` or less
    reports ``nothing``, whatever else it nudged (a push that misses its object, or
    presses it against a wall).

    After an action everything settles until it is slower than ``settle_rest_speed`` (m/s;
    the angular limit scaled alike: 0.5 rad/s), for at most ``settle_max_steps`` steps.
    That is twice the world's rest speeds, at which heaps are generated: the next look
    and the next action happen at the same instant of the simulation, so a heap still
    creeping at 1-2 cm/s is seen where it is; on heaps of 20 settles take 12% fewer steps
    (30% fewer after taking one object out of a heap at rest).
    """

    position_noise: float = 0.0015
    angle_noise: float = math.radians(2.0)
    penetration_tolerance: float = 0.001
    descent_height: float = 0.10
    descent_samples: int = 5
    floor_stop_max: float = 0.01
    palm_height: float = 0.02
    suction_tool_offset: float = 0.005
    ray_grid: tuple[int, int] = (3, 4)
    lift_speed: float = 0.5
    lift_height: float = 0.30
    lift_clearance: float = 0.02
    lift_extra_force: float = 5.0
    pinned_lag: float = 0.03
    push_speed: float = 0.2
    push_tool_height: float = 0.08
    push_tool_mass: float = 0.5
    push_max_force: float = 30.0
    push_force_limit: float = 10.0
    push_blocked_lag: float = 0.015
    settle_max_steps: int = 240
    settle_rest_speed: float = 0.02
    moved_threshold: float = 0.002
    parallel_jaw: ParallelJawSpec = field(default_factory=ParallelJawSpec)
    suction: SuctionSpec = field(default_factory=SuctionSpec)
    push: PushSpec = field(default_factory=PushSpec)


# ---- execution noise --------------------------------------------------------------------


def _small_rotation(rng: np.random.Generator, rms_tilt: float) -> np.ndarray:
    """A random rotation (3,3) tilting any direction by ``rms_tilt`` RMS (rad)."""
    w = rng.normal(0.0, rms_tilt / math.sqrt(2.0), size=3)
    angle = float(np.linalg.norm(w))
    if angle < 1e-15:
        return np.eye(3)
    return rotation_about_axis(w / angle, angle)


def perturb(action: Action, rng: np.random.Generator, cfg: RolloutConfig) -> Action:
    """The action as the robot really executes it: the commanded one plus noise."""
    if isinstance(action, ParallelJawGrasp):
        R = _small_rotation(rng, cfg.angle_noise)
        c = np.asarray(action.center) + rng.normal(0.0, cfg.position_noise, size=3)
        axis0 = normalize(np.asarray(action.axis, dtype=float))
        approach0 = np.asarray(action.approach, dtype=float)
        approach0 = normalize(approach0 - (approach0 @ axis0) * axis0)
        axis, approach = R @ axis0, R @ approach0  # still orthonormal
        return dataclasses.replace(action, center=_v(c), axis=_v(axis), approach=_v(approach))
    if isinstance(action, SuctionGrasp):
        R = _small_rotation(rng, cfg.angle_noise)
        pt = np.asarray(action.point) + rng.normal(0.0, cfg.position_noise, size=3)
        approach = normalize(R @ np.asarray(action.approach, dtype=float))
        return dataclasses.replace(action, point=_v(pt), approach=_v(approach))
    if isinstance(action, Push):
        s = np.asarray(action.start, dtype=float).copy()
        e = np.asarray(action.end, dtype=float).copy()
        s[:2] += rng.normal(0.0, cfg.position_noise, size=2)
        e[:2] += rng.normal(0.0, cfg.position_noise, size=2)
        return dataclasses.replace(action, start=_v(s), end=_v(e))
    raise TypeError(f"unknown action type {type(action).__name__}")


def _v(a: np.ndarray) -> tuple[float, float, float]:
    a = np.asarray(a, dtype=float).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


# ---- geometry helpers -------------------------------------------------------------------


def _frame_quat(x: np.ndarray, z: np.ndarray) -> list[float]:
    """Quaternion (xyzw) of the frame with axes x and z (made orthonormal), y = z x x."""
    z = normalize(np.asarray(z, dtype=float))
    x = np.asarray(x, dtype=float)
    x = normalize(x - (x @ z) * z)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    return [float(v) for v in matrix_to_quat(R)]


# ---- collision probes -------------------------------------------------------------------


@dataclass
class _Shape:
    """A probe shape: ``kind`` "box" (half extents) or "cylinder" (radius, length along z)."""

    kind: str
    size: tuple[float, ...]


class _Probe:
    """Temporary static bodies used only for geometric queries, removed before any step."""

    def __init__(self, world: World, shapes: Sequence[_Shape]) -> None:
        self.world = world
        c = world.client
        self.bodies: list[int] = []
        for s in shapes:
            if s.kind == "box":
                col = p.createCollisionShape(p.GEOM_BOX, halfExtents=s.size, physicsClientId=c)
            else:
                col = p.createCollisionShape(
                    p.GEOM_CYLINDER, radius=s.size[0], height=s.size[1], physicsClientId=c
                )
            self.bodies.append(p.createMultiBody(0.0, col, -1, (0, 0, -10.0), physicsClientId=c))

    def place(self, poses: Sequence[tuple[Sequence[float], Sequence[float]]]) -> None:
        for body, (pos, quat) in zip(self.bodies, poses, strict=True):
            p.resetBasePositionAndOrientation(
                body,
                list(map(float, pos)),
                list(map(float, quat)),
                physicsClientId=self.world.client,
            )

    def deepest(self) -> tuple[float, int | None]:
        """(largest penetration depth m, body id penetrated) over all probe bodies."""
        c = self.world.client
        mine = set(self.bodies)
        worst, who = 0.0, None
        for body in self.bodies:
            lo, hi = p.getAABB(body, physicsClientId=c)
            near = p.getOverlappingObjects(lo, hi, physicsClientId=c) or ()
            for other in sorted({b for b, _ in near} - mine):
                for pt in p.getClosestPoints(body, other, 0.0, physicsClientId=c):
                    if -pt[8] > worst:
                        worst, who = -pt[8], other
        return worst, who

    def depth_against(self, other: int) -> float:
        """Largest penetration depth (m) of any probe body into body ``other``."""
        c = self.world.client
        worst = 0.0
        for body in self.bodies:
            for pt in p.getClosestPoints(body, other, 0.0, physicsClientId=c):
                worst = max(worst, -pt[8])
        return worst

    def remove(self) -> None:
        for body in self.bodies:
            p.removeBody(body, physicsClientId=self.world.client)
        self.bodies = []


def _hold(world: World, body: int, pos: list[float], orn: list[float], max_force: float) -> int:
    """Fix ``body`` to a world frame at ``pos``/``orn`` through a constraint that pulls with at
    most ``max_force`` newtons (a gripper's hold or a pusher's drive); move it with
    ``p.changeConstraint(cid, jointChildPivot=...)``. Returns the constraint id."""
    c = world.client
    cid = p.createConstraint(
        body,
        -1,
        -1,
        -1,
        p.JOINT_FIXED,
        (0, 0, 0),
        (0, 0, 0),
        pos,
        (0, 0, 0, 1),
        orn,
        physicsClientId=c,
    )
    p.changeConstraint(cid, maxForce=max_force, physicsClientId=c)
    return cid


def _deepest_at(
    world: World, shape: _Shape, pose: tuple[np.ndarray, list[float]]
) -> tuple[float, int | None]:
    """How deep one tool shape placed at ``pose`` penetrates anything, and what."""
    probe = _Probe(world, [shape])
    try:
        probe.place([pose])
        return probe.deepest()
    finally:
        probe.remove()


def _describe_body(world: World, body: int | None) -> str:
    if body is None:
        return "nothing"
    oid = world.object_id_of_body(body)
    if oid is not None:
        return f"object {oid}"
    return "the bin"


# ---- lifting ----------------------------------------------------------------------------


def _others_touching(world: World, body: int, within: float = math.inf) -> bool:
    """Whether another object has a contact point with ``body`` nearer than ``within`` (m;
    contact manifolds keep points up to Bullet's breaking threshold, 2 cm, apart)."""
    c = world.client
    objs = set(world.bodies.values()) - {body}
    return any(
        pt[2] in objs and pt[8] < within for pt in p.getContactPoints(bodyA=body, physicsClientId=c)
    )


_TOUCH_DISTANCE = 0.001
"""Bodies nearer than this (m) touch."""
_SWEEP_STEP = 0.004
"""Spacing (m) of the heights at which a rise is checked (see _way_up_clear)."""


def _way_up_clear(world: World, object_id: int, rise: float) -> bool:
    """Whether object ``object_id`` touches no other object and no other object is in the
    way of a straight rise by ``rise`` metres. The bin's walls are vertical and cannot be
    in the way of a rise.

    The rise is checked with the object's own collision shape at heights ``_SWEEP_STEP``
    apart, each against every other object near the column it sweeps, counting anything
    within half a step as in the way: every point of the swept volume is within that of
    one of the copies, so nothing in the way is missed. (A new swept-hull shape per check
    would be exact, but pybullet never frees a mesh shape: that grew a worker by ~200 KB
    an episode.)
    """
    c = world.client
    body = world.bodies[object_id]
    if _others_touching(world, body, _TOUCH_DISTANCE):
        return False
    objs = set(world.bodies.values()) - {body}
    lo, hi = p.getAABB(body, physicsClientId=c)
    column_hi = (hi[0], hi[1], hi[2] + rise)
    near = {b for b, _ in p.getOverlappingObjects(lo, column_hi, physicsClientId=c) or ()}
    near &= objs
    if not near:
        return True
    shape = world.collision_shapes[object_id]
    pos, orn = world.pose(object_id)
    x, y = float(pos[0]), float(pos[1])
    orientation = orn.tolist()
    n = max(1, math.ceil(rise / _SWEEP_STEP))
    reach = max(_TOUCH_DISTANCE, 0.5 * rise / n)
    others = sorted(near)
    for k in range(n + 1):
        at = (x, y, float(pos[2] + rise * k / n))
        for other in others:
            if p.getClosestPoints(
                bodyA=other,
                bodyB=-1,
                distance=reach,
                collisionShapeB=shape,
                collisionShapePositionB=at,
                collisionShapeOrientationB=orientation,
                physicsClientId=c,
            ):
                return False
    return True


def _lift(
    world: World, object_id: int, max_force: float, cfg: RolloutConfig
) -> tuple[bool, str, int]:
    """Pull object ``object_id`` up out of the bin; (lifted, message, steps)."""
    c = world.client
    body = world.bodies[object_id]
    pos, orn = world.pose(object_id)
    rim = world.bin.floor_z + world.bin.wall_height
    cid = _hold(world, body, pos.tolist(), orn.tolist(), max_force)
    dz = cfg.lift_speed * world.physics.timestep
    top_z = rim + cfg.lift_height + (pos[2] - p.getAABB(body, physicsClientId=c)[0][2])
    goal = pos.copy()
    steps = 0
    steps_at_top = 0
    lifted = False
    message = ""
    while True:
        goal[2] = min(goal[2] + dz, top_z)
        at_top = goal[2] >= top_z
        p.changeConstraint(
            cid,
            jointChildPivot=goal.tolist(),
            jointChildFrameOrientation=orn.tolist(),
            maxForce=max_force,
            physicsClientId=c,
        )
        world.step(1)
        steps += 1
        z_now = world.pose(object_id)[0][2]
        bottom = p.getAABB(body, physicsClientId=c)[0][2]
        if bottom < rim and goal[2] - z_now > cfg.pinned_lag:
            message = "is pinned by objects on top: it did not rise with the gripper"
            break
        if bottom > rim + cfg.lift_clearance and (
            at_top or (steps % 4 == 0 and not _others_touching(world, body))
        ):
            lifted = True
            break
        rise = rim + cfg.lift_clearance - bottom
        if rise > 0 and steps % 2 == 0 and _way_up_clear(world, object_id, rise):
            # The rest of the lift is a rise through empty space that nothing else takes
            # part in: it is not stepped (the heap's settling continues in _finish), only
            # its time is counted.
            world.sim_time += rise / cfg.lift_speed
            lifted = True
            break
        steps_at_top += at_top
        if steps_at_top > 60:
            message = "did not clear the rim"
            break
    p.removeConstraint(cid, physicsClientId=c)
    if lifted:
        world.remove_object(object_id)
    return lifted, message, steps


def _finish(
    world: World,
    action: Action,
    outcome: str,
    cfg: RolloutConfig,
    t0: float,
    message: str,
    lifted: int | None = None,
    pushed: tuple[int, np.ndarray] | None = None,
) -> ActionResult:
    """Settle, remove objects that left the bin, and build the result.

    ``pushed``: (object id, its position before a push): the push's outcome is ``moved``
    only if that object moved more than ``cfg.moved_threshold`` (measured after the
    settle, before objects that left the bin are removed)."""
    world.settle(max_steps=cfg.settle_max_steps, min_steps=8, rest_speed=cfg.settle_rest_speed)
    displacement = None
    if pushed is not None:
        oid, pos0 = pushed
        displacement = float(np.linalg.norm(np.asarray(world.pose(oid)[0]) - pos0))
        if displacement > cfg.moved_threshold:
            message += f"; object {oid} moved {displacement * 100:.1f} cm"
        else:
            outcome = "nothing"
            message += (
                f"; object {oid} moved {displacement * 1000:.1f} mm "
                f"(not more than {cfg.moved_threshold * 1000:g} mm)"
            )
    removed = [] if lifted is None else [lifted]
    for oid in sorted(world.bodies):
        if not world.in_bin(oid):
            world.remove_object(oid)
            removed.append(oid)
    if len(removed) > (1 if lifted is not None else 0):
        others = [r for r in removed if r != lifted]
        message += f"; object(s) {', '.join(map(str, others))} left the bin"
    return ActionResult(
        action=action,
        outcome=outcome,  # type: ignore[arg-type]
        removed=tuple(removed),
        lifted=lifted,
        duration_s=world.sim_time - t0,
        message=message,
        displacement=displacement,
    )


def _world_result(action: Action, outcome: str, message: str) -> ActionResult:
    return ActionResult(action=action, outcome=outcome, message=message)  # type: ignore[arg-type]


# ---- parallel jaw -----------------------------------------------------------------------


def _jaw_rays(
    world: World,
    g: ParallelJawGrasp,
    target: int,
    cfg: RolloutConfig,
    pad_centre: np.ndarray | None = None,
) -> list[tuple[int | None, np.ndarray, np.ndarray]]:
    """For each finger (-axis side, +axis side): what it touches first as it closes.

    Rays are cast along the axis from a grid over the finger's inner face (``ray_grid``:
    across the finger x up it, the grasp centre's height included) towards the other
    finger. Returns (body touched first, contact point, outward normal). If that body is
    the target, the contact is where the central ray (the grasp line, as in the grasp
    planner's contact model) meets it, or, if the central ray misses it, the centroid of
    the first-touching rays.
    """
    spec = cfg.parallel_jaw
    c = np.asarray(g.center)
    a = normalize(np.asarray(g.axis, dtype=float))
    app = np.asarray(g.approach, dtype=float)
    app = normalize(app - (app @ a) * a)
    side = np.cross(app, a)
    n_across, n_along = cfg.ray_grid
    across = np.linspace(-0.35, 0.35, max(n_across, 1)) * spec.finger_width
    along = np.linspace(spec.tip_depth - 0.002, -0.02, max(n_along - 1, 1))
    across = np.unique(np.append(across, 0.0))
    along = np.unique(np.append(along, 0.0))
    offs = (across[:, None, None] * side + along[None, :, None] * app).reshape(-1, 3)
    # the grid sits on the pads where the gripper actually is (``pad_centre``, raised when
    # it stopped on the floor); the central ray stays on the planned grasp line
    if pad_centre is not None:
        offs = offs + (np.asarray(pad_centre, dtype=float) - c)
    centre = len(offs)
    offs = np.vstack([offs, np.zeros(3)])
    tol = 0.001 / max(g.width, 1e-6)  # 1 mm, as a ray fraction
    out: list[tuple[int | None, np.ndarray, np.ndarray]] = []
    for sign in (-1.0, 1.0):
        starts = c + sign * (g.width / 2) * a + offs
        ends = starts - sign * g.width * a
        hits = p.rayTestBatch(starts.tolist(), ends.tolist(), physicsClientId=world.client)
        touched = [h for h in hits if h[0] >= 0]
        if not touched:
            out.append((None, np.zeros(3), np.zeros(3)))
            continue
        fmin = min(h[2] for h in touched)
        first = [h for h in touched if h[2] <= fmin + tol]
        others = [h for h in first if h[0] != target]
        if others:
            out.append((min(others, key=lambda h: h[2])[0], np.zeros(3), np.zeros(3)))
            continue
        h = hits[centre]
        if h[0] == target:
            out.append((target, np.asarray(h[3]), normalize(np.asarray(h[4]))))
        else:
            point = np.mean([h[3] for h in first], axis=0)
            normal = normalize(np.sum([h[4] for h in first], axis=0))
            out.append((target, point, normal))
    return out


def parallel_jaw(
    world: World, g: ParallelJawGrasp, cfg: RolloutConfig, commanded: Action
) -> ActionResult:
    """Execute (already perturbed) grasp ``g``; ``commanded`` is what the result reports."""
    t0 = world.sim_time
    spec = cfg.parallel_jaw
    oid = g.object_id
    if oid not in world.bodies:
        return _world_result(commanded, "nothing", f"object {oid} is not in the bin")
    if g.width > spec.max_width + 1e-6 or g.width <= 0:
        return _world_result(
            commanded, "nothing", f"jaw opening {g.width:.3f} m outside (0, {spec.max_width}] m"
        )
    c = np.asarray(g.center, dtype=float)
    a = normalize(np.asarray(g.axis, dtype=float))
    app = np.asarray(g.approach, dtype=float)
    app = normalize(app - (app @ a) * a)
    quat = _frame_quat(a, -app)  # tool frame: x = axis, z = up the gripper
    half_w = g.width / 2
    finger_c = spec.tip_depth - spec.finger_length / 2  # along the approach, from the centre
    palm_c = spec.tip_depth - spec.finger_length - cfg.palm_height / 2
    shapes = [
        _Shape("box", (spec.finger_thickness / 2, spec.finger_width / 2, spec.finger_length / 2)),
        _Shape("box", (spec.finger_thickness / 2, spec.finger_width / 2, spec.finger_length / 2)),
        _Shape("box", (half_w + spec.finger_thickness, spec.finger_width / 2, cfg.palm_height / 2)),
    ]

    def tool_poses(centre: np.ndarray) -> list[tuple[np.ndarray, list[float]]]:
        off = (half_w + spec.finger_thickness / 2) * a
        return [
            (centre - off + finger_c * app, quat),
            (centre + off + finger_c * app, quat),
            (centre + palm_c * app, quat),
        ]

    note = ""
    probe = _Probe(world, shapes)
    try:
        # guarded descent: fingertips that reach the bin floor stop on it
        probe.place(tool_poses(c))
        floor = probe.depth_against(world.floor_body)
        if cfg.penetration_tolerance < floor <= cfg.floor_stop_max and app[2] < -0.7:
            # the gripper rides up by less than tip_depth: the pads still span the grasp
            # line, so the contacts stay where the grasp was planned (``g`` is not moved)
            c = c - app * (floor / -app[2] + 0.0005)
            note = f"; fingertips stopped on the bin floor {floor * 1000:.1f} mm higher"
        n = max(cfg.descent_samples, 1)
        for k in range(n):
            lift = cfg.descent_height * (n - 1 - k) / max(n - 1, 1)
            probe.place(tool_poses(c + lift * np.array([0.0, 0.0, 1.0])))
            depth, body = probe.deepest()
            if depth > cfg.penetration_tolerance:
                where = "at the grasp pose" if lift == 0 else f"{lift * 100:.1f} cm above it"
                return _world_result(
                    commanded,
                    "collision",
                    f"gripper hits {_describe_body(world, body)} {where} "
                    f"(penetration {depth * 1000:.1f} mm)",
                )
    finally:
        probe.remove()
    target = world.bodies[oid]
    (b1, p1, n1), (b2, p2, n2) = _jaw_rays(world, g, target, cfg, pad_centre=c)
    for b in (b1, b2):
        if b is None:
            return _world_result(commanded, "nothing", "the jaws closed on nothing")
        if b != target:
            return _world_result(
                commanded,
                "nothing",
                f"{_describe_body(world, b)} is between the jaws and object {oid}",
            )
    model = world.models[oid]
    com = world.pose(oid)[0]
    weight = np.array([0.0, 0.0, -model.mass * GRAVITY])
    if not parallel_jaw_resists_gravity(p1, n1, p2, n2, com, weight, spec.mu, spec.grip_force):
        return _world_result(
            commanded, "nothing", f"the contacts on object {oid} cannot hold it against gravity"
        )
    hold = min(2 * spec.mu * spec.grip_force, model.mass * GRAVITY + cfg.lift_extra_force)
    lifted, why, _ = _lift(world, oid, hold, cfg)
    if lifted:
        msg = f"object {oid} lifted out{note}"
        return _finish(world, commanded, "lifted", cfg, t0, msg, lifted=oid)
    return _finish(world, commanded, "nothing", cfg, t0, f"object {oid} {why}{note}")


# ---- suction ----------------------------------------------------------------------------


def suction(world: World, g: SuctionGrasp, cfg: RolloutConfig, commanded: Action) -> ActionResult:
    """Execute (already perturbed) suction grasp ``g``."""
    t0 = world.sim_time
    spec = cfg.suction
    oid = g.object_id
    if oid not in world.bodies:
        return _world_result(commanded, "nothing", f"object {oid} is not in the bin")
    pt = np.asarray(g.point, dtype=float)
    app = normalize(np.asarray(g.approach, dtype=float))
    offset = cfg.suction_tool_offset
    t1, _ = orthonormal_basis(app[None])
    quat = _frame_quat(t1[0], -app)
    centre = pt - app * (offset + spec.tool_length / 2)
    depth, body = _deepest_at(
        world, _Shape("cylinder", (spec.tool_radius, spec.tool_length)), (centre, quat)
    )
    if depth > cfg.penetration_tolerance:
        return _world_result(
            commanded,
            "collision",
            f"suction tool hits {_describe_body(world, body)} (penetration {depth * 1000:.1f} mm)",
        )
    target = world.bodies[oid]
    reach = 0.03
    T1, T2 = orthonormal_basis(app[None])
    ang = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    rim = spec.cup_radius * (np.cos(ang)[:, None] * T1[0] + np.sin(ang)[:, None] * T2[0])
    starts = np.vstack([pt[None], pt + rim]) - reach * app
    ends = starts + 2 * reach * app
    hits = p.rayTestBatch(starts.tolist(), ends.tolist(), physicsClientId=world.client)
    h0 = hits[0]
    if h0[0] < 0:
        return _world_result(commanded, "nothing", "the suction cup found no surface")
    if h0[0] != target:
        return _world_result(
            commanded, "nothing", f"the suction cup meets {_describe_body(world, h0[0])} first"
        )
    point = np.asarray(h0[3])
    normal = normalize(np.asarray(h0[4]))
    rim_pts = np.array([h[3] if h[0] == target else (np.nan,) * 3 for h in hits[1:]], dtype=float)
    if not seal_ok(rim_pts, point, normal, spec):
        return _world_result(commanded, "nothing", f"no seal on object {oid} at that point")
    model = world.models[oid]
    com = world.pose(oid)[0]
    weight = np.array([0.0, 0.0, -model.mass * GRAVITY])
    if not suction_resists_gravity(point, normal, com, weight, spec):
        return _world_result(
            commanded, "nothing", f"the vacuum cannot hold object {oid} against gravity there"
        )
    lifted, why, _ = _lift(world, oid, spec.vacuum_force, cfg)
    if lifted:
        return _finish(world, commanded, "lifted", cfg, t0, f"object {oid} lifted out", lifted=oid)
    return _finish(world, commanded, "nothing", cfg, t0, f"object {oid} {why}")


# ---- push -------------------------------------------------------------------------------


def push(world: World, a: Push, cfg: RolloutConfig, commanded: Action) -> ActionResult:
    """Execute (already perturbed) push ``a`` with a closed-gripper box."""
    t0 = world.sim_time
    c = world.client
    s = np.asarray(a.start, dtype=float)
    e = np.asarray(a.end, dtype=float)
    d = e - s
    d[2] = 0.0
    length = float(np.linalg.norm(d))
    if length < 1e-4:
        return _world_result(commanded, "nothing", "push of zero length")
    d /= length
    hx, hy = cfg.push.tool_half_extents
    hz = cfg.push_tool_height / 2
    quat = _frame_quat(d, np.array([0.0, 0.0, 1.0]))
    lift = np.array([0.0, 0.0, hz])
    depth, body = _deepest_at(world, _Shape("box", (hx, hy, hz)), (s + lift, quat))
    if depth > cfg.penetration_tolerance:
        return _world_result(
            commanded,
            "collision",
            f"pusher hits {_describe_body(world, body)} at the start "
            f"(penetration {depth * 1000:.1f} mm)",
        )
    if a.object_id not in world.bodies:
        return _world_result(commanded, "nothing", f"object {a.object_id} is not in the bin")
    pos0 = np.asarray(world.pose(a.object_id)[0], dtype=float)
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=(hx, hy, hz), physicsClientId=c)
    tool = p.createMultiBody(
        cfg.push_tool_mass, col, -1, (s + lift).tolist(), quat, physicsClientId=c
    )
    p.changeDynamics(tool, -1, lateralFriction=world.physics.object_friction, physicsClientId=c)
    cid = _hold(world, tool, (s + lift).tolist(), quat, cfg.push_max_force)
    n_steps = max(1, int(math.ceil(length / (cfg.push_speed * world.physics.timestep))))
    travelled = length
    blocked = False
    for k in range(1, n_steps + 1):
        goal = s + lift + d * (length * k / n_steps)
        p.changeConstraint(
            cid,
            jointChildPivot=goal.tolist(),
            jointChildFrameOrientation=quat,
            maxForce=cfg.push_max_force,
            physicsClientId=c,
        )
        world.step(1)
        force = sum(pt[9] for pt in p.getContactPoints(bodyA=tool, physicsClientId=c))
        at = np.asarray(p.getBasePositionAndOrientation(tool, physicsClientId=c)[0])
        if force > cfg.push_force_limit or np.linalg.norm(goal - at) > cfg.push_blocked_lag:
            travelled = float((at - s - lift) @ d)
            blocked = True
            break
    p.removeConstraint(cid, physicsClientId=c)
    p.removeBody(tool, physicsClientId=c)
    if blocked:
        message = f"pusher blocked after {travelled * 100:.1f} of {length * 100:.1f} cm"
    else:
        message = f"pushed {length * 100:.1f} cm"
    return _finish(world, commanded, "moved", cfg, t0, message, pushed=(a.object_id, pos0))


def execute(
    world: World, action: Action, rng: np.random.Generator, cfg: RolloutConfig
) -> ActionResult:
    """Perturb ``action`` with ``rng`` and run it to completion in ``world``."""
    real = perturb(action, rng, cfg)
    if isinstance(real, ParallelJawGrasp):
        return parallel_jaw(world, real, cfg, action)
    if isinstance(real, SuctionGrasp):
        return suction(world, real, cfg, action)
    return push(world, real, cfg, action)
