"""A constraint-driven floating parallel-jaw gripper, built in code (no URDF file).

Positions given to it are the tool point's, ``TIP_BELOW`` (1.5 cm) above the fingertips
(for ``legacy`` the middle of its 3 cm finger pads); the base frame is the palm centre,
above it. The fingers slide along the base's x axis, so at yaw theta the jaws close along
(cos theta, sin theta) and pushes also travel along it. A fixed constraint to the world,
whose pivot moves a little each step, drags the base along straight lines; finger joints
are position-driven.

Three presets (``EnvConfig.gripper``), :data:`SPECS`:

``legacy`` (the default; every committed result used it): 8.5 cm opening, fingers 1 x 2 x
3 cm, finger friction 1.5 (x 0.6 of the objects: mu = 0.9), ``EnvConfig.finger_force``
(30 N) per finger, a 500 N descent that pushes through whatever it meets, and the old
success test (any body touching any gripper link above 3 cm).

``rg2``, the OnRobot RG2 of the paper and of VPG: stroke 0-110 mm and gripping force
0-40 N (datasheet; the OnRobot ROS driver's ``OnRobotRGOutput.msg``: ``rGWD`` 0-1100 x
0.1 mm, ``rGFR`` 0-400 x 0.1 N); finger pads 20 mm wide (VPG ``main.py``:
``finger_width = 0.02``), 10 mm thick (approximate), 50 mm long below the palm: a
length chosen (not a datasheet figure) so that the palm clears a 5 cm block when the tool
point is at its lowest, 2 cm.

``panda``, the Franka Emika Panda hand of ``pybullet_data/franka_panda/panda.urdf``:
opening 0-80 mm (finger joints 0-0.04 m each), effort 20 N per finger joint, fingers
21 mm wide and 54 mm long; 10 mm thick (approximate).

Both faithful presets use finger friction 1.0 (``panda.urdf``'s ``lateral_friction``;
rubber-like pads), which PyBullet multiplies with the objects' 0.6: mu = 0.6 at the
pads. Their descent constraint is limited to ``descent_force`` (100 N) and a grasp's
descent stops as soon as the normal contact force on the gripper exceeds
``stop_force`` (10 N, ten times a block's weight): a finger that lands on a neighbour or on
the top of the target stops there (``blocked``) instead of bulldozing through. Their success
test is :func:`actors.sim.primitives.held_bodies`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

TIP_BELOW = 0.015  #: the tool point is this far above the fingertips (every preset)
PALM_HALF = (0.012, 0.055, 0.01)  #: legacy
FINGER_HALF = (0.005, 0.01, 0.015)  #: legacy
FINGER_TIP_BELOW = TIP_BELOW  #: the fingertips are this far below the tool point
OPEN_HALF = 0.0425 + FINGER_HALF[0]  #: legacy: finger centre offset when fully open
CLOSED_Q = OPEN_HALF - FINGER_HALF[0]  #: legacy: joint travel at which the fingers touch
PARK = (0.0, 1.5, 1.0)  #: out of the camera's view


@dataclass(frozen=True)
class GripperSpec:
    """One gripper preset (see the module docstring for the sources).

    Attributes:
        name: ``legacy``, ``rg2`` or ``panda``.
        open_width: gap (m) between the finger pads when fully open.
        finger_half: half extents (m) of a finger box: thickness (x, the closing axis),
            pad width (y), length (z, palm to tip).
        palm_half: half extents (m) of the palm box.
        finger_friction: lateral friction of the fingers (PyBullet multiplies it with the
            object's).
        force: motor force (N) of each finger joint; None: ``EnvConfig.finger_force``.
        descent_force: maximum force (N) of the constraint that moves the gripper.
        stop_force: a grasp's descent stops when the summed normal contact force on the
            gripper exceeds this (N); None: it never stops (legacy).
        faithful_success: the both-fingers success test (else the legacy one).
        lift_min_z: lowest point (m) above the table of a body that counts as lifted.
        empty_gap: the fingers are "closed on nothing" when the pad gap is at most this (m).
        hold_steps: simulation steps the lifted gripper waits before success is read.
        finger_speed: finger joint speed (m/s).
    """

    name: str
    open_width: float
    finger_half: tuple[float, float, float]
    palm_half: tuple[float, float, float]
    finger_friction: float
    force: float | None
    descent_force: float
    stop_force: float | None
    faithful_success: bool
    lift_min_z: float
    empty_gap: float
    hold_steps: int
    finger_speed: float = 0.1

    def push_stops(self, cfg) -> bool:
        """Whether this preset's pushes stop on a following error (``env.push_collision_stop``;
        the faithful presets only): :func:`actors.sim.primitives.push` stops them and
        :func:`actors.sim.pushes.palm_clear` leaves out the starts where they would."""
        return bool(cfg.push_collision_stop and self.faithful_success)

    @property
    def closed_q(self) -> float:
        """Joint travel at which the pads touch (half the opening)."""
        return self.open_width / 2


def _faithful(name: str, open_width: float, finger_half, force: float) -> GripperSpec:
    palm_half = (open_width / 2 + 2 * finger_half[0], max(finger_half[1], 0.02), 0.01)
    return GripperSpec(
        name,
        open_width,
        finger_half,
        palm_half,
        finger_friction=1.0,
        force=force,
        descent_force=100.0,
        stop_force=10.0,
        faithful_success=True,
        lift_min_z=0.05,
        empty_gap=0.002,
        hold_steps=60,
    )


SPECS: dict[str, GripperSpec] = {
    "legacy": GripperSpec(
        "legacy",
        0.085,
        FINGER_HALF,
        PALM_HALF,
        finger_friction=1.5,
        force=None,
        descent_force=500.0,
        stop_force=None,
        faithful_success=False,
        lift_min_z=0.03,
        empty_gap=0.004,
        hold_steps=0,
    ),
    "rg2": _faithful("rg2", 0.110, (0.005, 0.010, 0.025), 40.0),
    "panda": _faithful("panda", 0.080, (0.005, 0.0105, 0.027), 20.0),
}


class Gripper:
    """The floating gripper in one BulletClient."""

    def __init__(self, client, finger_force: float, time_step: float, spec: GripperSpec | str = "legacy"):
        self.c = client
        self.spec = SPECS[spec] if isinstance(spec, str) else spec
        s = self.spec
        self.finger_force = finger_force if s.force is None else s.force
        self.dt = time_step
        self.closed_q = s.closed_q
        fx, _, fz = s.finger_half
        open_half = s.open_width / 2 + fx
        palm_col = client.createCollisionShape(p.GEOM_BOX, halfExtents=s.palm_half)
        palm_vis = client.createVisualShape(p.GEOM_BOX, halfExtents=s.palm_half, rgbaColor=[0.3, 0.3, 0.3, 1])
        f_col = client.createCollisionShape(p.GEOM_BOX, halfExtents=s.finger_half)
        f_vis = client.createVisualShape(p.GEOM_BOX, halfExtents=s.finger_half, rgbaColor=[0.6, 0.6, 0.6, 1])
        palm_z = 2 * fz - TIP_BELOW + s.palm_half[2]  #: palm centre above the tool point
        finger_z = s.palm_half[2] + fz  #: finger centre below the palm centre
        self.body = client.createMultiBody(
            baseMass=0.5,
            baseCollisionShapeIndex=palm_col,
            baseVisualShapeIndex=palm_vis,
            basePosition=PARK,
            baseInertialFramePosition=[0, 0, 0],
            linkMasses=[0.05, 0.05],
            linkCollisionShapeIndices=[f_col, f_col],
            linkVisualShapeIndices=[f_vis, f_vis],
            linkPositions=[[open_half, 0, -finger_z], [-open_half, 0, -finger_z]],
            linkOrientations=[[0, 0, 0, 1]] * 2,
            linkInertialFramePositions=[[0, 0, 0]] * 2,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2,
            linkParentIndices=[0, 0],
            linkJointTypes=[p.JOINT_PRISMATIC] * 2,
            linkJointAxis=[[-1, 0, 0], [1, 0, 0]],
        )
        self.palm_z = palm_z  #: the base frame is the palm centre, palm_z above the tool
        for j in (0, 1):
            client.changeDynamics(
                self.body, j, lateralFriction=s.finger_friction, jointLowerLimit=0.0, jointUpperLimit=self.closed_q
            )
        client.changeDynamics(self.body, -1, lateralFriction=0.5)
        self.cid = client.createConstraint(self.body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], PARK)
        self.target = np.array(PARK, dtype=np.float64)
        self.orn = [0.0, 0.0, 0.0, 1.0]
        self.park()

    def _base_of(self, tool: np.ndarray) -> list[float]:
        return [float(tool[0]), float(tool[1]), float(tool[2] + self.palm_z)]

    def teleport(self, tool: np.ndarray, yaw: float, opening: float) -> None:
        """Put the tool point at ``tool`` with ``yaw``; fingers open by ``opening`` in [0, 1]."""
        self.orn = list(self.c.getQuaternionFromEuler([0, 0, yaw]))
        self.target = np.asarray(tool, dtype=np.float64)
        base = self._base_of(self.target)
        self.c.resetBasePositionAndOrientation(self.body, base, self.orn)
        self.c.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0])
        self.c.changeConstraint(self.cid, base, self.orn, maxForce=self.spec.descent_force)
        q = (1.0 - opening) * self.closed_q
        for j in (0, 1):
            self.c.resetJointState(self.body, j, q)
        self.set_fingers(opening)

    def park(self) -> None:
        """Move out of the camera's view."""
        self.teleport(np.array(PARK), 0.0, 0.0)

    def set_fingers(self, opening: float) -> None:
        """Drive the fingers towards ``opening`` (1 open, 0 closed)."""
        q = (1.0 - opening) * self.closed_q
        for j in (0, 1):
            self.c.setJointMotorControl2(
                self.body,
                j,
                p.POSITION_CONTROL,
                targetPosition=q,
                force=self.finger_force,
                maxVelocity=self.spec.finger_speed,
            )

    def pivot(self, tool: np.ndarray) -> None:
        """Set the constraint target of the tool point for the next step."""
        self.target = np.asarray(tool, dtype=np.float64)
        self.c.changeConstraint(self.cid, self._base_of(self.target), self.orn, maxForce=self.spec.descent_force)

    def tool_position(self) -> np.ndarray:
        """The actual tool-point position."""
        pos, _ = self.c.getBasePositionAndOrientation(self.body)
        return np.array(pos) - [0, 0, self.palm_z]

    def finger_q(self) -> float:
        """Mean finger joint travel (0 open, ``closed_q`` touching)."""
        return float(np.mean([self.c.getJointState(self.body, j)[0] for j in (0, 1)]))

    def pad_gap(self) -> float:
        """Gap (m) between the finger pads now."""
        return float(self.spec.open_width - sum(self.c.getJointState(self.body, j)[0] for j in (0, 1)))

    def contact_force(self) -> float:
        """Summed normal force (N) of every contact on the gripper now."""
        return float(sum(cp[9] for cp in self.c.getContactPoints(bodyA=self.body)))
