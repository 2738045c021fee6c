"""The simulated parallel-jaw hand: a pybullet multibody built from ``HandGeometry`` boxes.

Base link = the palm box, two prismatic finger links closing along the grasp frame's y axis.
The base link frame (= its inertial frame) sits at the palm centre, so pybullet's base pose is
unambiguous; :meth:`HandBody.tcp_pose` and :meth:`HandBody.set_tcp_pose` convert to the
grasp (TCP) frame of ``bin_picking.hand_geometry``. Joint value q of each finger = distance
of its pad from the TCP plane (m), so the opening is 2 q.

Rounded pads (``pad_radius`` > 0, the sensorhand profile) are a cylinder along z inside the
finger box, whose surface touches the box's inner face along the centre line, plus the
outer part of the box; flat pads are the plain box. Both stay inside the geometry's boxes.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np

from bin_picking.hand_geometry import HandGeometry
from bin_picking.transforms import make_transform, matrix_to_quaternion, quaternion_to_matrix

PALM_MASS = 0.4     # kg
FINGER_MASS = 0.05  # kg
PALM_COLOUR = (0.3, 0.3, 0.35, 1.0)
FINGER_COLOUR = (0.75, 0.75, 0.8, 1.0)


def _finger_shapes(pb, client: int, hand: HandGeometry, side: float) -> Tuple[int, int]:
    """Collision and visual shape of one finger in its link frame (finger centre, q = 0).

    ``side`` is +1 for the +y finger (its pad faces -y) and -1 for the -y finger.
    """
    half = [hand.finger_width / 2.0, hand.finger_thickness / 2.0, hand.finger_length / 2.0]
    if hand.pad_radius <= 0:
        collision = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half,
                                            physicsClientId=client)
        visual = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=FINGER_COLOUR,
                                      physicsClientId=client)
        return collision, visual
    radius = min(hand.pad_radius, hand.finger_width / 2.0, hand.finger_thickness)
    face_y = -side * hand.finger_thickness / 2.0                # the pad face, local y
    cylinder_y = face_y + side * radius
    outer_thickness = max(hand.finger_thickness - radius, 1e-3)
    outer_y = side * (hand.finger_thickness / 2.0 - outer_thickness / 2.0)
    shapes = [pb.GEOM_CYLINDER, pb.GEOM_BOX]
    kwargs = dict(shapeTypes=shapes, radii=[radius, 0.0],
                  halfExtents=[[0, 0, 0], [half[0], outer_thickness / 2.0, half[2]]],
                  lengths=[hand.finger_length, 0.0],
                  collisionFramePositions=[[0, cylinder_y, 0], [0, outer_y, 0]],
                  physicsClientId=client)
    collision = pb.createCollisionShapeArray(**kwargs)
    visual_kwargs = dict(kwargs)
    visual_kwargs['visualFramePositions'] = visual_kwargs.pop('collisionFramePositions')
    visual_kwargs['rgbaColors'] = [FINGER_COLOUR, FINGER_COLOUR]
    visual = pb.createVisualShapeArray(**visual_kwargs)
    return collision, visual


class HandBody:
    """A parallel-jaw hand in a pybullet world (floating or attached to an arm)."""

    def __init__(self, pb, client: int, hand: HandGeometry, tcp_pose: np.ndarray,
                 opening: float):
        self.pb, self.client, self.hand = pb, client, hand
        palm = hand.palm_box()
        self.palm_centre_z = palm.centre[2]        # palm centre in the grasp frame (< 0)
        self.base_T_tcp = make_transform(None, [0.0, 0.0, -self.palm_centre_z])
        self.tcp_T_base = make_transform(None, [0.0, 0.0, self.palm_centre_z])
        palm_collision = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=list(palm.half_extents),
                                                 physicsClientId=client)
        palm_visual = pb.createVisualShape(pb.GEOM_BOX, halfExtents=list(palm.half_extents),
                                           rgbaColor=PALM_COLOUR, physicsClientId=client)
        finger_centre_z = hand.fingertip_z - hand.finger_length / 2.0 - self.palm_centre_z
        collisions, visuals, positions, axes = [], [], [], []
        for side in (-1.0, 1.0):  # link 0: finger_neg (-y), link 1: finger_pos (+y)
            collision, visual = _finger_shapes(pb, client, hand, side)
            collisions.append(collision)
            visuals.append(visual)
            positions.append([0.0, side * hand.finger_thickness / 2.0, finger_centre_z])
            axes.append([0.0, side, 0.0])
        world_T_base = np.asarray(tcp_pose, dtype=float) @ self.tcp_T_base
        self.body = pb.createMultiBody(
            baseMass=PALM_MASS, baseCollisionShapeIndex=palm_collision,
            baseVisualShapeIndex=palm_visual, basePosition=world_T_base[:3, 3].tolist(),
            baseOrientation=matrix_to_quaternion(world_T_base[:3, :3]).tolist(),
            linkMasses=[FINGER_MASS, FINGER_MASS], linkCollisionShapeIndices=collisions,
            linkVisualShapeIndices=visuals, linkPositions=positions,
            linkOrientations=[[0, 0, 0, 1]] * 2, linkInertialFramePositions=[[0, 0, 0]] * 2,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2, linkParentIndices=[0, 0],
            linkJointTypes=[pb.JOINT_PRISMATIC] * 2, linkJointAxis=axes,
            physicsClientId=client)
        self.finger_links = (0, 1)
        for link in (-1, 0, 1):
            pb.changeDynamics(self.body, link, lateralFriction=hand.finger_friction,
                              spinningFriction=0.002, rollingFriction=0.0, frictionAnchor=1,
                              physicsClientId=client)
        for link in self.finger_links:
            pb.changeDynamics(self.body, link, jointLowerLimit=hand.min_opening / 2.0,
                              jointUpperLimit=hand.max_opening / 2.0,
                              linearDamping=0.0, physicsClientId=client)
        self.set_opening(opening)
        self.float_constraint = None

    # --- poses ---------------------------------------------------------------------------
    def tcp_pose(self) -> np.ndarray:
        """4x4 world_T_tcp of the hand as simulated now."""
        position, orientation = self.pb.getBasePositionAndOrientation(
            self.body, physicsClientId=self.client)
        return make_transform(quaternion_to_matrix(orientation), position) @ self.base_T_tcp

    def set_tcp_pose(self, tcp_pose: np.ndarray) -> None:
        """Place the hand (kinematically, zero velocity) with its TCP at ``tcp_pose``."""
        world_T_base = np.asarray(tcp_pose, dtype=float) @ self.tcp_T_base
        self.pb.resetBasePositionAndOrientation(
            self.body, world_T_base[:3, 3].tolist(),
            matrix_to_quaternion(world_T_base[:3, :3]).tolist(), physicsClientId=self.client)
        self.pb.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        if self.float_constraint is not None:
            self.drive_to(tcp_pose)

    # --- floating drive ------------------------------------------------------------------
    def make_floating(self, max_force: float) -> None:
        """Hold the hand with a world constraint (floating-hand mode)."""
        self.max_force = max_force
        world_T_base = self.tcp_pose() @ self.tcp_T_base
        self.float_constraint = self.pb.createConstraint(
            self.body, -1, -1, -1, self.pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
            world_T_base[:3, 3].tolist(),
            childFrameOrientation=matrix_to_quaternion(world_T_base[:3, :3]).tolist(),
            physicsClientId=self.client)
        self.drive_to(self.tcp_pose())

    def drive_to(self, tcp_pose: np.ndarray) -> None:
        """Move the floating constraint's target so the TCP goes to ``tcp_pose``."""
        world_T_base = np.asarray(tcp_pose, dtype=float) @ self.tcp_T_base
        self.pb.changeConstraint(
            self.float_constraint, jointChildPivot=world_T_base[:3, 3].tolist(),
            jointChildFrameOrientation=matrix_to_quaternion(world_T_base[:3, :3]).tolist(),
            maxForce=self.max_force, physicsClientId=self.client)

    # --- fingers -------------------------------------------------------------------------
    def finger_positions(self) -> np.ndarray:
        """(2,) joint values (pad distance from the TCP plane, m) of the two fingers."""
        states = self.pb.getJointStates(self.body, list(self.finger_links),
                                        physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def finger_velocities(self) -> np.ndarray:
        """(2,) finger joint velocities, m/s (positive = opening)."""
        states = self.pb.getJointStates(self.body, list(self.finger_links),
                                        physicsClientId=self.client)
        return np.array([s[1] for s in states])

    def opening(self) -> float:
        """Current distance between the pads, m."""
        return float(self.finger_positions().sum())

    def set_opening(self, opening: float) -> None:
        """Set both fingers kinematically to ``opening`` m and hold them there."""
        for link in self.finger_links:
            self.pb.resetJointState(self.body, link, opening / 2.0, 0.0,
                                    physicsClientId=self.client)
        self.command_opening(opening, self.hand.grip_force)

    def command_opening(self, opening: float, force: float) -> None:
        """Drive both fingers towards ``opening`` m with at most ``force`` N per finger at the
        hand's closing speed (a force-limited position servo, like a real gripper)."""
        for link in self.finger_links:
            self.pb.setJointMotorControl2(
                self.body, link, self.pb.POSITION_CONTROL, targetPosition=opening / 2.0,
                force=force, maxVelocity=self.hand.closing_speed, positionGain=0.5,
                physicsClientId=self.client)

    def close(self) -> None:
        """Close towards the minimum opening, squeezing with at most the grip force."""
        self.command_opening(self.hand.min_opening, self.hand.grip_force)
