"""The KUKA LBR iiwa of pybullet_data with the parallel-jaw hand on its flange.

The arm base is fixed at the world origin (on the table top by default) and driven by
joint position servos through joint waypoints. Inverse kinematics runs in a private
kinematic twin (a second pybullet DIRECT client holding only the arm), so checking
reachability never moves the simulated robot. Every IK solution is verified by forward
kinematics (the reached-pose check). The hand is a separate multibody held at the flange
by a stiff fixed constraint.
"""
from __future__ import annotations

from typing import List, Optional, Sequence, Tuple

import numpy as np

from bin_picking.transforms import invert_transform, make_transform, matrix_to_quaternion
from bin_picking.transforms import quaternion_to_matrix, rot_z

END_LINK = 6                 # lbr_iiwa_link_7
FLANGE_OFFSET = 0.045        # m from the link 7 frame to the flange face along its z
JOINT_COUNT = 7
PARK_JOINTS = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)   # straight up: out of the cameras' view
REST_JOINTS = (0.0, 0.6, 0.0, -1.6, 0.0, 0.95, 0.0)  # elbow up, hand down over the basket
MAX_JOINT_STEP = 0.5         # rad between consecutive waypoints (2-4 cm): more is a flip


def _urdf_path() -> str:
    import pybullet_data
    return pybullet_data.getDataPath() + '/kuka_iiwa/model.urdf'


def make_twin(pb) -> Tuple[int, int]:
    """A private DIRECT client holding only the arm (base at the origin), for IK:
    (client id, body id)."""
    client = pb.connect(pb.DIRECT)
    body = pb.loadURDF(_urdf_path(), [0.0, 0.0, 0.0], useFixedBase=True,
                       physicsClientId=client)
    return client, body


class IiwaArm:
    """The arm body in the cell's client plus its IK twin."""

    def __init__(self, pb, client: int, hand_body, settings,
                 twin: Optional[Tuple[int, int]] = None):
        self.pb, self.client, self.hand_body, self.settings = pb, client, hand_body, settings
        # the arm base is the world origin (the table top may sit above or below it)
        self.body = pb.loadURDF(_urdf_path(), [0.0, 0.0, 0.0], useFixedBase=True,
                                physicsClientId=client)
        if twin is None:
            twin = make_twin(pb)
        self.twin_client, self.twin = twin
        infos = [pb.getJointInfo(self.body, j, physicsClientId=client)
                 for j in range(JOINT_COUNT)]
        self.lower = np.array([info[8] for info in infos])
        self.upper = np.array([info[9] for info in infos])
        self.max_torque = [info[10] for info in infos]
        hand = hand_body.hand
        # link 7 frame -> TCP: flange, palm, fingers (the pads' centres)
        self.tcp_offset = FLANGE_OFFSET + hand.palm_height - hand.palm_face_z
        self.link_T_tcp = make_transform(None, [0.0, 0.0, self.tcp_offset])
        self.tcp_T_link = invert_transform(self.link_T_tcp)
        for link in range(-1, JOINT_COUNT):
            pb.changeDynamics(self.body, link, lateralFriction=0.5, physicsClientId=client)
        for link in (END_LINK, END_LINK - 1):
            pb.setCollisionFilterPair(self.body, hand_body.body, link, -1, 0,
                                      physicsClientId=client)
            for finger in hand_body.finger_links:
                pb.setCollisionFilterPair(self.body, hand_body.body, link, finger, 0,
                                          physicsClientId=client)
        self.reset_joints(PARK_JOINTS)
        # attach the hand at the flange: constraint frames are relative to centres of mass
        state = pb.getLinkState(self.body, END_LINK, computeForwardKinematics=1,
                                physicsClientId=client)
        world_T_com = make_transform(quaternion_to_matrix(state[1]), state[0])
        world_T_base = hand_body.tcp_pose() @ hand_body.tcp_T_base
        com_T_base = invert_transform(world_T_com) @ world_T_base
        self.attach = pb.createConstraint(
            self.body, END_LINK, hand_body.body, -1, pb.JOINT_FIXED, [0, 0, 0],
            com_T_base[:3, 3].tolist(), [0, 0, 0],
            parentFrameOrientation=matrix_to_quaternion(com_T_base[:3, :3]).tolist(),
            physicsClientId=client)
        pb.changeConstraint(self.attach, maxForce=20000, erp=0.8, physicsClientId=client)
        self.path: List[np.ndarray] = []

    def close(self) -> None:
        """Disconnect the IK twin (when the arm owns it; a shared twin is kept)."""
        if self.twin_client is not None and not getattr(self, 'shared_twin', False):
            try:
                self.pb.disconnect(physicsClientId=self.twin_client)
            except Exception:  # already gone
                pass
            self.twin_client = None

    # --- kinematics ----------------------------------------------------------------------
    def tcp_of(self, joints: Sequence[float]) -> np.ndarray:
        """4x4 world_T_tcp of a joint configuration (forward kinematics in the twin)."""
        pb, twin = self.pb, self.twin_client
        for j, q in enumerate(joints):
            pb.resetJointState(self.twin, j, float(q), physicsClientId=twin)
        state = pb.getLinkState(self.twin, END_LINK, computeForwardKinematics=1,
                                physicsClientId=twin)
        return make_transform(quaternion_to_matrix(state[5]), state[4]) @ self.link_T_tcp

    def solve(self, tcp_pose: np.ndarray, seed: Sequence[float], near_seed: bool = False
              ) -> Tuple[np.ndarray, float, float]:
        """IK for a TCP pose from ``seed``: (joints, position error m, angle error rad),
        errors measured by forward kinematics of the clipped solution.

        ``near_seed``: the seed solves a pose a few cm away (the previous waypoint), so a
        few damped least-squares steps from it are tried first (about 10x cheaper).
        """
        if near_seed:
            tcp_pose = np.asarray(tcp_pose, dtype=float)
            start = np.asarray(seed, dtype=float)
            _, position_error, angle_error = self._errors(tcp_pose, start)
            refined = self._refine(tcp_pose, (start, position_error, angle_error),
                                   iterations=12)
            if refined[1] < 2e-4 and refined[2] < 2e-3:
                return refined
        pb, twin = self.pb, self.twin_client
        target = np.asarray(tcp_pose, dtype=float) @ self.tcp_T_link
        position = target[:3, 3].tolist()
        orientation = matrix_to_quaternion(target[:3, :3]).tolist()
        joints = np.asarray(seed, dtype=float)
        ranges = (self.upper - self.lower).tolist()
        best = (joints, np.inf, np.inf)
        for _ in range(2):
            for j, q in enumerate(joints):
                pb.resetJointState(self.twin, j, float(q), physicsClientId=twin)
            solution = pb.calculateInverseKinematics(
                self.twin, END_LINK, position, orientation, lowerLimits=self.lower.tolist(),
                upperLimits=self.upper.tolist(), jointRanges=ranges,
                restPoses=list(REST_JOINTS), maxNumIterations=100, residualThreshold=1e-7,
                physicsClientId=twin)
            joints = np.clip(np.asarray(solution[:JOINT_COUNT]), self.lower, self.upper)
            reached = self.tcp_of(joints)
            position_error = float(np.linalg.norm(reached[:3, 3] - tcp_pose[:3, 3]))
            cos = (np.trace(reached[:3, :3].T @ tcp_pose[:3, :3]) - 1.0) / 2.0
            angle_error = float(np.arccos(np.clip(cos, -1.0, 1.0)))
            if position_error + 0.1 * angle_error < best[1] + 0.1 * best[2]:
                best = (joints, position_error, angle_error)
            if position_error < 2e-4 and angle_error < 2e-3:
                return best
        return self._refine(tcp_pose, best)

    def _errors(self, tcp_pose: np.ndarray, joints: np.ndarray) -> Tuple[np.ndarray, float,
                                                                         float]:
        """6-vector TCP error (position m, rotation vector rad) and their norms."""
        reached = self.tcp_of(joints)
        position = tcp_pose[:3, 3] - reached[:3, 3]
        delta = tcp_pose[:3, :3] @ reached[:3, :3].T
        cos = np.clip((np.trace(delta) - 1.0) / 2.0, -1.0, 1.0)
        angle = float(np.arccos(cos))
        axis = np.array([delta[2, 1] - delta[1, 2], delta[0, 2] - delta[2, 0],
                         delta[1, 0] - delta[0, 1]])
        norm = np.linalg.norm(axis)
        rotation = axis / norm * angle if norm > 1e-12 else np.zeros(3)
        return np.concatenate([position, rotation]), float(np.linalg.norm(position)), angle

    def _refine(self, tcp_pose: np.ndarray, start: Tuple[np.ndarray, float, float],
                iterations: int = 60, damping: float = 0.02
                ) -> Tuple[np.ndarray, float, float]:
        """Damped least-squares IK from ``start`` with joint limits (clipped each step)."""
        pb, twin = self.pb, self.twin_client
        joints = np.asarray(start[0], dtype=float)
        best = start
        tcp_local = [0.0, 0.0, self.tcp_offset]
        for _ in range(iterations):
            error, position_error, angle_error = self._errors(tcp_pose, joints)
            if position_error + 0.1 * angle_error < best[1] + 0.1 * best[2]:
                best = (joints.copy(), position_error, angle_error)
            if position_error < 2e-4 and angle_error < 2e-3:
                break
            zeros = [0.0] * JOINT_COUNT
            linear, angular = pb.calculateJacobian(self.twin, END_LINK, tcp_local,
                                                   joints.tolist(), zeros, zeros,
                                                   physicsClientId=twin)
            jacobian = np.vstack([np.asarray(linear), np.asarray(angular)])
            step = jacobian.T @ np.linalg.solve(jacobian @ jacobian.T
                                                + damping ** 2 * np.eye(6), error)
            scale = min(1.0, 0.3 / max(np.max(np.abs(step)), 1e-12))
            joints = np.clip(joints + scale * step, self.lower, self.upper)
        return best

    def plan(self, poses: Sequence[np.ndarray]) -> Tuple[Optional[List[np.ndarray]], str]:
        """Joint waypoints for a sequence of TCP poses (each within the reach tolerances
        and without a configuration flip between neighbours), or (None, reason)."""
        s = self.settings
        seed = np.array(REST_JOINTS)
        path = []
        for index, pose in enumerate(poses):
            joints, position_error, angle_error = self.solve(pose, seed, near_seed=index > 0)
            if index == 0 and (position_error > s.reach_position_tolerance
                               or angle_error > s.reach_orientation_tolerance):
                # a second start from the park configuration
                joints2, p2, a2 = self.solve(pose, PARK_JOINTS)
                if p2 + 0.1 * a2 < position_error + 0.1 * angle_error:
                    joints, position_error, angle_error = joints2, p2, a2
            if position_error > s.reach_position_tolerance \
                    or angle_error > s.reach_orientation_tolerance:
                return None, (f'no inverse kinematics solution within tolerance at waypoint '
                              f'{index} of {len(poses)}: {position_error * 1000:.1f} mm, '
                              f'{np.degrees(angle_error):.1f} deg off')
            if path and np.max(np.abs(joints - path[-1])) > MAX_JOINT_STEP:
                return None, (f'the straight path needs a joint flip of '
                              f'{np.max(np.abs(joints - path[-1])):.2f} rad at waypoint {index}')
            path.append(joints)
            seed = joints
        return path, ''

    # --- the simulated arm ---------------------------------------------------------------
    def reset_joints(self, joints: Sequence[float]) -> None:
        """Place the arm kinematically at ``joints`` and hold it there; the hand follows."""
        pb, c = self.pb, self.client
        for j, q in enumerate(joints):
            pb.resetJointState(self.body, j, float(q), 0.0, physicsClientId=c)
        self.command(joints)
        self.hand_body.set_tcp_pose(self.tcp_of(joints))

    def command(self, joints: Sequence[float],
                velocities: Optional[Sequence[float]] = None) -> None:
        """Joint position servo targets (rad) with the target velocities (rad/s, default
        zero) of a trajectory."""
        velocities = [0.0] * JOINT_COUNT if velocities is None else velocities
        self.pb.setJointMotorControlArray(
            self.body, list(range(JOINT_COUNT)), self.pb.POSITION_CONTROL,
            targetPositions=[float(q) for q in joints],
            targetVelocities=[float(v) for v in velocities], forces=self.max_torque,
            positionGains=[0.6] * JOINT_COUNT, velocityGains=[1.0] * JOINT_COUNT,
            physicsClientId=self.client)

    def joints(self) -> np.ndarray:
        """(7,) current joint angles, rad."""
        states = self.pb.getJointStates(self.body, list(range(JOINT_COUNT)),
                                        physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def park(self) -> None:
        """Back to the park configuration (straight up, out of the cameras' view)."""
        self.reset_joints(PARK_JOINTS)


def flipped_about_approach(pose: np.ndarray) -> np.ndarray:
    """The same parallel-jaw grasp with the fingers swapped (rotated by pi about +z)."""
    flipped = np.asarray(pose, dtype=float).copy()
    flipped[:3, :3] = flipped[:3, :3] @ rot_z(np.pi)
    return flipped
