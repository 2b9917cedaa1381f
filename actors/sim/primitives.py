"""The push and grasp primitives of the floating gripper (VPG's parameters).

Both are bounded in simulation steps: each straight-line motion runs at most
``motion_steps`` steps, finger closing at most ``FINGER_STEPS``, and the final wait for
rest at most ``settle_steps``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sag.sections.env import EnvConfig
from actors.sim.gripper import CLOSED_Q, Gripper
from actors.sim.physics import Physics

FINGER_STEPS = 120
ARRIVE_TOL = 0.002  #: metres: a motion has arrived
EXTRA_STEPS = 40  #: steps allowed after the pivot reached the goal
LIFTED_MIN_Z = 0.03  #: an object's lowest point above the table that counts as lifted
EMPTY_MARGIN = 0.002  #: finger travel short of closed that still means "closed on nothing"


@dataclass
class PrimitiveResult:
    """What a primitive did.

    Attributes:
        steps: simulation steps taken.
        grasped: body ids lifted (and removed) by a grasp.
        blocked: whether a motion did not reach its goal (e.g. landed on an object).
        end: the push's end point (world, m); None for grasps.
        last_poses: body id -> ``(7,)`` pose just before the body was removed.
    """

    steps: int = 0
    grasped: list[int] = field(default_factory=list)
    blocked: bool = False
    end: np.ndarray | None = None
    last_poses: dict[int, np.ndarray] = field(default_factory=dict)


def move_line(grip: Gripper, phys: Physics, goal: np.ndarray, cfg: EnvConfig) -> bool:
    """Drag the tool point in a straight line to ``goal``; return whether it arrived."""
    start = grip.target.copy()
    goal = np.asarray(goal, dtype=np.float64)
    length = float(np.linalg.norm(goal - start))
    per_step = cfg.gripper_speed * cfg.time_step
    n = min(int(np.ceil(length / per_step)) if length > 0 else 0, cfg.motion_steps)
    for k in range(1, n + 1):
        grip.pivot(start + (goal - start) * min(1.0, k / n))
        phys.step(1)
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
    """Closed gripper: come down at ``start``, push straight to ``end``, lift, park."""
    s0 = phys.steps
    grip.teleport(np.array([start[0], start[1], approach_z]), yaw, opening=0.0)
    blocked = not move_line(grip, phys, start, cfg)
    blocked |= not move_line(grip, phys, end, cfg)
    move_line(grip, phys, np.array([end[0], end[1], approach_z]), cfg)
    grip.park()
    phys.settle(bodies)
    return PrimitiveResult(steps=phys.steps - s0, blocked=blocked, end=np.asarray(end))


def _close(grip: Gripper, phys: Physics) -> None:
    grip.set_fingers(0.0)
    last = -1.0
    for _ in range(FINGER_STEPS // 4):
        phys.step(4)
        q = grip.finger_q()
        if abs(q - last) < 1e-5:
            break
        last = q


def grasp(
    grip: Gripper, phys: Physics, target: np.ndarray, yaw: float, approach_z: float, bodies: list[int], cfg: EnvConfig
) -> PrimitiveResult:
    """Open gripper: descend to ``target``, close, lift; lifted objects are removed.

    Success (``grasped`` non-empty) needs an object in contact with the gripper whose
    lowest point is above ``LIFTED_MIN_Z`` after the lift, and fingers not closed on
    nothing (VPG's "gripper not fully closed").
    """
    s0 = phys.steps
    grip.teleport(np.array([target[0], target[1], approach_z]), yaw, opening=1.0)
    blocked = not move_line(grip, phys, target, cfg)
    _close(grip, phys)
    move_line(grip, phys, np.array([target[0], target[1], cfg.lift_height]), cfg)
    not_empty = grip.finger_q() < CLOSED_Q - EMPTY_MARGIN
    lifted = []
    if not_empty:
        for b in bodies:
            touching = phys.c.getContactPoints(grip.body, b)
            if touching and phys.c.getAABB(b)[0][2] > LIFTED_MIN_Z:
                lifted.append(b)
    last = {}
    for b in lifted:
        pos, orn = phys.c.getBasePositionAndOrientation(b)
        last[b] = np.array([*pos, *orn])
        phys.c.removeBody(b)
    grip.park()
    rest = [b for b in bodies if b not in lifted]
    phys.settle(rest)
    return PrimitiveResult(steps=phys.steps - s0, grasped=lifted, blocked=blocked, last_poses=last)
