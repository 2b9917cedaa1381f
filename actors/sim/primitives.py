"""The push and grasp primitives of the floating gripper (VPG's parameters).

Both are bounded in simulation steps: each straight-line motion runs at most
``motion_steps`` steps, finger closing at most ``FINGER_STEPS`` (or the preset's full stroke
at its finger speed, whichever is longer), and the final wait for rest at most
``settle_steps``.

Grasp success depends on the gripper preset (:mod:`actors.sim.gripper`): ``legacy`` counts
every body that touches any gripper link and is above 3 cm after the lift; the faithful
presets (``rg2``, ``panda``) stop the descent on contact, hold the lifted gripper still for
``hold_steps`` and then count only the bodies held between the fingers
(:func:`held_bodies`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sag.sections.env import EnvConfig
from actors.sim.gripper import Gripper
from actors.sim.physics import Physics

FINGER_STEPS = 120
ARRIVE_TOL = 0.002  #: metres: a motion has arrived
EXTRA_STEPS = 40  #: steps allowed after the pivot reached the goal
MAX_LAG = 0.01  #: metres behind the commanded path at which a push's motion stops (free motion: 3.3 mm)
LIFTED_MIN_Z = 0.03  #: legacy: an object's lowest point above the table that counts as lifted
EMPTY_MARGIN = 0.002  #: legacy: finger travel short of closed that still means "closed on nothing"


@dataclass
class PrimitiveResult:
    """What a primitive did.

    Attributes:
        steps: simulation steps taken.
        grasped: body ids lifted (and removed) by a grasp.
        blocked: whether a motion did not reach its goal (e.g. landed on an object).
        end: the push's end point (world, m); None for grasps.
        last_poses: body id -> ``(7,)`` pose just before the body was removed.
        double: a grasp removed two or more bodies at once (a double grasp).
    """

    steps: int = 0
    grasped: list[int] = field(default_factory=list)
    blocked: bool = False
    end: np.ndarray | None = None
    last_poses: dict[int, np.ndarray] = field(default_factory=dict)
    double: bool = False


def move_line(
    grip: Gripper,
    phys: Physics,
    goal: np.ndarray,
    cfg: EnvConfig,
    stop_force: float | None = None,
    max_lag: float | None = None,
) -> bool:
    """Drag the tool point in a straight line to ``goal``; return whether it arrived.

    With ``stop_force``, the motion stops where it is (and returns False) as soon as the
    normal contact force on the gripper exceeds it; with ``max_lag``, as soon as the tool
    point is more than that (m) behind its commanded position (a following-error stop).
    """
    start = grip.target.copy()
    goal = np.asarray(goal, dtype=np.float64)
    length = float(np.linalg.norm(goal - start))
    per_step = cfg.gripper_speed * cfg.time_step
    n = min(int(np.ceil(length / per_step)) if length > 0 else 0, cfg.motion_steps)
    for k in range(1, n + 1):
        grip.pivot(start + (goal - start) * min(1.0, k / n))
        phys.step(1)
        if (stop_force is not None and grip.contact_force() > stop_force) or (
            max_lag is not None and float(np.linalg.norm(grip.target - grip.tool_position())) > max_lag
        ):
            grip.pivot(grip.tool_position())
            phys.step(1)
            return False
    grip.pivot(goal)
    for _ in range(EXTRA_STEPS):
        if np.linalg.norm(grip.tool_position() - goal) < ARRIVE_TOL:
            return True
        phys.step(1)
    return bool(np.linalg.norm(grip.tool_position() - goal) < ARRIVE_TOL)


def push(
    grip: Gripper,
    phys: Physics,
    start: np.ndarray,
    end: np.ndarray,
    yaw: float,
    approach_z: float,
    bodies: list[int],
    cfg: EnvConfig,
) -> PrimitiveResult:
    """Closed gripper: come down at ``start``, push straight to ``end``, lift, park.

    With ``cfg.push_collision_stop`` and a faithful preset (``rg2``, ``panda``), the descent
    and the stroke stop where the tool point falls ``MAX_LAG`` behind its path; a push whose
    descent stopped is not stroked, and the gripper lifts from where it stopped.
    """
    s0 = phys.steps
    lag = MAX_LAG if grip.spec.push_stops(cfg) else None
    grip.teleport(np.array([start[0], start[1], approach_z]), yaw, opening=0.0)
    arrived = move_line(grip, phys, start, cfg, max_lag=lag)
    blocked = not arrived
    if arrived or lag is None:
        blocked |= not move_line(grip, phys, end, cfg, max_lag=lag)
    if lag is not None:
        grip.target = grip.tool_position()  # a stopped motion lifts from where it stopped
    here = grip.target
    move_line(grip, phys, np.array([here[0], here[1], approach_z]), cfg)
    grip.park()
    phys.settle(bodies)
    return PrimitiveResult(steps=phys.steps - s0, blocked=blocked, end=np.asarray(end))


def _close(grip: Gripper, phys: Physics) -> None:
    grip.set_fingers(0.0)
    last = -1.0
    limit = FINGER_STEPS
    if grip.spec.faithful_success:  # the whole stroke at the finger speed, with a margin
        limit = max(limit, int(np.ceil(1.25 * grip.closed_q / grip.spec.finger_speed / grip.dt)))
    for _ in range(limit // 4):
        phys.step(4)
        q = grip.finger_q()
        if abs(q - last) < 1e-5:
            break
        last = q


def held_bodies(grip: Gripper, phys: Physics, bodies: list[int]) -> list[int]:
    """The faithful success test, read after the lift and the hold.

    The lifted bodies (lowest point above the preset's ``lift_min_z``, 5 cm) that the
    fingers squeeze: in contact with both finger links, or with one finger and a lifted
    body that touches the other (two objects side by side between the pads: a double
    grasp). Nothing is held when the pad gap is at most ``empty_gap`` (2 mm): VPG's
    "gripper not fully closed". A body resting on the palm, on one finger or on top of a
    held body does not count.
    """
    if grip.pad_gap() <= grip.spec.empty_gap:
        return []
    c = phys.c
    lifted = [b for b in bodies if c.getAABB(b)[0][2] > grip.spec.lift_min_z]
    on = [{b for b in lifted if c.getContactPoints(grip.body, b, j)} for j in (0, 1)]
    held = on[0] & on[1]
    for a in on[0] - held:
        for b in on[1] - held:
            if c.getContactPoints(a, b):
                held |= {a, b}
    return [b for b in bodies if b in held]


def _legacy_lifted(grip: Gripper, phys: Physics, bodies: list[int]) -> list[int]:
    lifted = []
    if grip.finger_q() < grip.closed_q - EMPTY_MARGIN:
        for b in bodies:
            touching = phys.c.getContactPoints(grip.body, b)
            if touching and phys.c.getAABB(b)[0][2] > LIFTED_MIN_Z:
                lifted.append(b)
    return lifted


def grasp(
    grip: Gripper, phys: Physics, target: np.ndarray, yaw: float, approach_z: float, bodies: list[int], cfg: EnvConfig
) -> PrimitiveResult:
    """Open gripper: descend to ``target``, close, lift; lifted objects are removed.

    Legacy success (``grasped`` non-empty) needs an object in contact with the gripper whose
    lowest point is above ``LIFTED_MIN_Z`` after the lift, and fingers not closed on
    nothing (VPG's "gripper not fully closed"). The faithful presets stop the descent on
    contact (``blocked``), hold the lifted gripper still for ``hold_steps`` and remove only
    :func:`held_bodies`; ``double`` says two or more were held.
    """
    s0 = phys.steps
    spec = grip.spec
    grip.teleport(np.array([target[0], target[1], approach_z]), yaw, opening=1.0)
    blocked = not move_line(grip, phys, target, cfg, stop_force=spec.stop_force)
    _close(grip, phys)
    lift = np.array([target[0], target[1], cfg.lift_height])
    if spec.faithful_success:
        grip.target = grip.tool_position()  # a stopped descent lifts from where it stopped
        move_line(grip, phys, lift, cfg)
        phys.step(spec.hold_steps)
        lifted = held_bodies(grip, phys, bodies)
    else:
        move_line(grip, phys, lift, cfg)
        lifted = _legacy_lifted(grip, phys, bodies)
    last = {}
    for b in lifted:
        pos, orn = phys.c.getBasePositionAndOrientation(b)
        last[b] = np.array([*pos, *orn])
        phys.c.removeBody(b)
    grip.park()
    rest = [b for b in bodies if b not in lifted]
    phys.settle(rest)
    return PrimitiveResult(
        steps=phys.steps - s0, grasped=lifted, blocked=blocked, last_poses=last, double=len(lifted) > 1
    )
