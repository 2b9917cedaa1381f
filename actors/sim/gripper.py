"""A constraint-driven floating parallel-jaw gripper, built in code (no URDF file).

Positions given to it are the tool point's, the middle of the finger pads (the base frame
is the palm centre, above it); the fingertips are ``FINGER_HALF[2]`` (1.5 cm) below it. The
fingers slide along the base's x axis, so
at yaw theta the jaws close along (cos theta, sin theta) and pushes also travel along it.
The opening is 8.5 cm (an RG2's). A fixed constraint to the world, whose pivot moves a
little each step, drags the base along straight lines; finger joints are position-driven.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

PALM_HALF = (0.012, 0.055, 0.01)
FINGER_HALF = (0.005, 0.01, 0.015)
FINGER_TIP_BELOW = FINGER_HALF[2]  #: the fingertips are this far below the tool point
OPEN_HALF = 0.0425 + FINGER_HALF[0]  #: finger centre offset when fully open
CLOSED_Q = OPEN_HALF - FINGER_HALF[0]  #: joint travel at which the fingers touch
PARK = (0.0, 1.5, 1.0)  #: out of the camera's view


class Gripper:
    """The floating gripper in one BulletClient."""

    def __init__(self, client, finger_force: float, time_step: float):
        self.c = client
        self.finger_force = finger_force
        self.dt = time_step
        palm_col = client.createCollisionShape(p.GEOM_BOX, halfExtents=PALM_HALF)
        palm_vis = client.createVisualShape(p.GEOM_BOX, halfExtents=PALM_HALF, rgbaColor=[0.3, 0.3, 0.3, 1])
        f_col = client.createCollisionShape(p.GEOM_BOX, halfExtents=FINGER_HALF)
        f_vis = client.createVisualShape(p.GEOM_BOX, halfExtents=FINGER_HALF, rgbaColor=[0.6, 0.6, 0.6, 1])
        palm_z = FINGER_HALF[2] + PALM_HALF[2]
        self.body = client.createMultiBody(
            baseMass=0.5,
            baseCollisionShapeIndex=palm_col,
            baseVisualShapeIndex=palm_vis,
            basePosition=PARK,
            baseInertialFramePosition=[0, 0, 0],
            linkMasses=[0.05, 0.05],
            linkCollisionShapeIndices=[f_col, f_col],
            linkVisualShapeIndices=[f_vis, f_vis],
            linkPositions=[[OPEN_HALF, 0, -palm_z], [-OPEN_HALF, 0, -palm_z]],
            linkOrientations=[[0, 0, 0, 1]] * 2,
            linkInertialFramePositions=[[0, 0, 0]] * 2,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2,
            linkParentIndices=[0, 0],
            linkJointTypes=[p.JOINT_PRISMATIC] * 2,
            linkJointAxis=[[-1, 0, 0], [1, 0, 0]],
        )
        self.palm_z = palm_z  #: the base frame is the palm centre, palm_z above the tool
        for j in (0, 1):
            client.changeDynamics(self.body, j, lateralFriction=1.5, jointLowerLimit=0.0, jointUpperLimit=CLOSED_Q)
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
        self.c.changeConstraint(self.cid, base, self.orn, maxForce=500)
        q = (1.0 - opening) * CLOSED_Q
        for j in (0, 1):
            self.c.resetJointState(self.body, j, q)
        self.set_fingers(opening)

    def park(self) -> None:
        """Move out of the camera's view."""
        self.teleport(np.array(PARK), 0.0, 0.0)

    def set_fingers(self, opening: float) -> None:
        """Drive the fingers towards ``opening`` (1 open, 0 closed)."""
        q = (1.0 - opening) * CLOSED_Q
        for j in (0, 1):
            self.c.setJointMotorControl2(
                self.body, j, p.POSITION_CONTROL, targetPosition=q, force=self.finger_force, maxVelocity=0.1
            )

    def pivot(self, tool: np.ndarray) -> None:
        """Set the constraint target of the tool point for the next step."""
        self.target = np.asarray(tool, dtype=np.float64)
        self.c.changeConstraint(self.cid, self._base_of(self.target), self.orn, maxForce=500)

    def tool_position(self) -> np.ndarray:
        """The actual tool-point position."""
        pos, _ = self.c.getBasePositionAndOrientation(self.body)
        return np.array(pos) - [0, 0, self.palm_z]

    def finger_q(self) -> float:
        """Mean finger joint travel (0 open, CLOSED_Q touching)."""
        return float(np.mean([self.c.getJointState(self.body, j)[0] for j in (0, 1)]))
