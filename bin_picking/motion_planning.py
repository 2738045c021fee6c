"""Arm motion planning for the KUKA LBR iiwa with the parallel-jaw hand (pure core, no rclpy).

Built on ``mplib`` (OMPL RRT-Connect for joint-space paths, FCL collision checking, pinocchio
kinematics) and ``toppra`` (time-optimal parametrization within joint velocity and
acceleration limits). The arm is pybullet_data's ``kuka_iiwa/model.urdf`` with the SRDF
(collision pairs that never need checking) shipped in ``bin_picking/data`` (mplib would
otherwise spend about a minute generating it). The hand is attached to link 7 as boxes
generated from :mod:`bin_picking.hand_geometry` (palm and both fingers at the grasp's
opening), the one source of hand geometry.

One pick is planned as five segments, each a time-parametrized joint trajectory:

``transit``  the current configuration (the park pose) -> the pre-grasp, joint space
             (RRT-Connect), collision-free against everything with ``obstacle_margin``;
``approach`` pre-grasp -> grasp, a straight line of the TCP at ``approach_speed``;
``lift``     grasp -> ``lift_height`` straight up at ``lift_speed``;
``transfer`` lifted -> the drop-off pose outside the basket, joint space;
``return``   drop-off -> park, joint space.

Obstacles (:class:`MotionWorld`): the basket boxes, the table box, extra boxes and a point
cloud (an octree of ``cloud_resolution``). On the straight approach and lift the fingers
must enter the cloud around the object being grasped, so collisions between the fingers
and the cloud are not checked there (the executive's exact swept-box check covers them);
the palm, the arm links and all static boxes are checked on every segment.

World frame: z up, origin at the arm base. Metres, radians, seconds. Grasp (TCP) frame as
everywhere in the project: +z approach, +y closing.
"""
from __future__ import annotations

import enum
import os
import time
from dataclasses import dataclass, field, fields
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from bin_picking.basket_model import BasketModel
from bin_picking.hand_geometry import HandGeometry, OrientedBox
from bin_picking.transforms import make_transform, rot_x, rot_z

JOINT_COUNT = 7
ARM_LINKS = tuple(f'lbr_iiwa_link_{index}' for index in range(8))
MOVE_LINK = 'lbr_iiwa_link_7'
JOINT_NAMES = tuple(f'lbr_iiwa_joint_{index}' for index in range(1, 8))
FLANGE_OFFSET = 0.045        # m from the link 7 frame to the flange face along its z
PARK_JOINTS = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)   # straight up: out of the cameras' view
REST_JOINTS = (0.0, 0.6, 0.0, -1.6, 0.0, 0.95, 0.0)  # elbow up, hand down over the basket
# KUKA LBR iiwa 14 R820 rated joint speeds (data sheet), rad/s
IIWA_MAX_VELOCITY = tuple(float(v) for v in np.radians([85, 85, 100, 75, 130, 135, 135]))
SRDF_FILE = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'data',
                         'kuka_iiwa_mplib.srdf')
HAND_PREFIX = 'hand:'
HELD = 'held_object'
CLOUD = 'cloud'
MARGIN_PREFIX = 'margin:'


class PlanFailure(str, enum.Enum):
    """Why a pick could not be planned (a structured rejection reason)."""

    NONE = ''
    NO_IK = 'no_ik'                            # no joint configuration reaches the grasp
    COLLISION_AT_GRASP = 'collision_at_grasp'  # every configuration at the grasp collides
    NO_PATH = 'no_path'                        # straight segments or joint paths blocked


@dataclass(frozen=True)
class MotionSettings:
    """Tunables of the motion planner (SI units); the nodes declare them as parameters."""

    velocity_scale: float = 0.5           # fraction of the iiwa's rated joint speeds
    acceleration_limit: float = 3.0       # rad/s^2, every joint
    planning_time: float = 1.0            # s, RRT-Connect time limit per joint-space segment
    rrt_range: float = 0.3                # rad, RRT-Connect step
    collision_step: float = 0.04          # rad, check resolution of joint-space lines
    sample_time: float = 0.02             # s between trajectory samples
    cartesian_step: float = 0.01          # m between the IK waypoints of straight segments
    max_joint_step: float = 0.1           # rad between neighbouring straight-line waypoints
    approach_speed: float = 0.1           # m/s of the TCP on the approach
    lift_speed: float = 0.2               # m/s of the TCP on the lift
    cartesian_acceleration: float = 1.0   # m/s^2 of the TCP on straight segments
    ik_attempts: int = 8                  # IK starts at the grasp (rest pose, start, random)
    ik_position_tolerance: float = 5e-4   # m
    ik_orientation_tolerance: float = 5e-3  # rad
    obstacle_margin: float = 0.01         # m, clearance of the arm from boxes in joint space
    cloud_resolution: float = 0.01        # m, octree cell of the obstacle cloud
    hand_padding: float = 0.0             # m added to the hand boxes (negative shrinks)
    straight_cloud_exempt: str = 'fingers'  # hand parts not checked against the cloud on
    #                                         straight segments: 'fingers' or the whole 'hand'
    drop_off_position: Tuple[float, float, float] = (0.15, -0.55, 0.25)  # TCP, world m
    seed: int = 0                         # OMPL / IK random seed

    def __post_init__(self) -> None:
        positive = ('velocity_scale', 'acceleration_limit', 'planning_time', 'rrt_range',
                    'collision_step',
                    'sample_time', 'cartesian_step', 'max_joint_step', 'approach_speed',
                    'lift_speed', 'cartesian_acceleration', 'ik_position_tolerance',
                    'ik_orientation_tolerance', 'cloud_resolution')
        for name in positive:
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f'motion setting {name} must be positive, got {value}')
        if self.velocity_scale > 1.0:
            raise ValueError(f'velocity_scale must be at most 1, got {self.velocity_scale}')
        if self.ik_attempts < 1:
            raise ValueError(f'ik_attempts must be at least 1, got {self.ik_attempts}')
        if not (np.isfinite(self.obstacle_margin) and 0 <= self.obstacle_margin <= 0.1):
            raise ValueError(f'obstacle_margin must be in [0, 0.1] m, got '
                             f'{self.obstacle_margin}')
        if not (np.isfinite(self.hand_padding) and abs(self.hand_padding) <= 0.01):
            raise ValueError(f'hand_padding must be within 1 cm, got {self.hand_padding}')
        if self.straight_cloud_exempt not in ('fingers', 'hand'):
            raise ValueError(f"straight_cloud_exempt must be 'fingers' or 'hand', got "
                             f'{self.straight_cloud_exempt!r}')
        drop = np.asarray(self.drop_off_position, dtype=float)
        if drop.shape != (3,) or not np.all(np.isfinite(drop)):
            raise ValueError(f'drop_off_position must be 3 finite numbers, got '
                             f'{self.drop_off_position}')

    @property
    def velocity_limits(self) -> np.ndarray:
        """(7,) joint speed limits used, rad/s."""
        return np.asarray(IIWA_MAX_VELOCITY) * self.velocity_scale

    @property
    def acceleration_limits(self) -> np.ndarray:
        """(7,) joint acceleration limits used, rad/s^2."""
        return np.full(JOINT_COUNT, self.acceleration_limit)


def motion_settings_from(settings, prefix: str = 'motion_', **overrides) -> MotionSettings:
    """MotionSettings from a node's settings object: each field ``<prefix><name>`` present
    on ``settings`` replaces the default (tuples converted), then ``overrides``."""
    values = {}
    for item in fields(MotionSettings):
        name = prefix + item.name
        if hasattr(settings, name):
            value = getattr(settings, name)
            values[item.name] = tuple(float(v) for v in value) \
                if isinstance(value, (list, tuple)) else value
    values.update(overrides)
    return MotionSettings(**values)


@dataclass
class MotionWorld:
    """Obstacles the planner avoids (world frame, m)."""

    basket: Optional[BasketModel] = None
    table: Optional[OrientedBox] = None        # the table top slab; link 0 stands on it
    boxes: List[OrientedBox] = field(default_factory=list)   # further static boxes
    points: Optional[np.ndarray] = None        # (N, 3) obstacle cloud (observed or truth)


def table_slab(height: float, centre_xy: Sequence[float] = (0.5, 0.0),
               size_xy: Sequence[float] = (1.6, 1.6), thickness: float = 0.05) -> OrientedBox:
    """The table as a box whose top is at z = ``height`` (m)."""
    return OrientedBox('table', (float(centre_xy[0]), float(centre_xy[1]),
                                 float(height) - thickness / 2.0),
                       (float(size_xy[0]) / 2.0, float(size_xy[1]) / 2.0, thickness / 2.0))


@dataclass
class JointTrajectory:
    """A time-parametrized joint path: ``times`` (N,) s from the segment's start,
    ``positions`` and ``velocities`` (N, 7) rad, rad/s."""

    name: str
    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray

    @property
    def duration(self) -> float:
        """s from the first to the last sample."""
        return float(self.times[-1]) if len(self.times) else 0.0

    def sample(self, t: float) -> Tuple[np.ndarray, np.ndarray]:
        """Positions and velocities at time ``t`` (s; clamped to the segment), linearly
        interpolated between samples."""
        times = self.times
        if t <= times[0]:
            return self.positions[0].copy(), self.velocities[0].copy()
        if t >= times[-1]:
            return self.positions[-1].copy(), np.zeros(JOINT_COUNT)
        index = int(np.searchsorted(times, t)) - 1
        weight = (t - times[index]) / max(times[index + 1] - times[index], 1e-12)
        position = (1 - weight) * self.positions[index] + weight * self.positions[index + 1]
        velocity = (1 - weight) * self.velocities[index] + weight * self.velocities[index + 1]
        return position, velocity

    @property
    def end(self) -> np.ndarray:
        """(7,) final configuration."""
        return self.positions[-1].copy()


@dataclass
class PickPlan:
    """The planned motion of one pick, or why there is none."""

    feasible: bool
    failure: PlanFailure
    reason: str
    grasp_pose: Optional[np.ndarray] = None     # the grasp planned (maybe fingers swapped)
    segments: Dict[str, JointTrajectory] = field(default_factory=dict)
    planning_time: float = 0.0                  # s wall
    stage_times: Dict[str, float] = field(default_factory=dict)   # s wall per stage

    @property
    def motion_time(self) -> float:
        """s of planned motion over all segments."""
        return float(sum(segment.duration for segment in self.segments.values()))


class PlanningError(RuntimeError):
    """A segment could not be planned (``failure`` says which kind, ``str`` why)."""

    def __init__(self, failure: PlanFailure, message: str) -> None:
        super().__init__(message)
        self.failure = failure


def arm_urdf_path() -> str:
    """pybullet_data's KUKA iiwa URDF (the simulated arm)."""
    import pybullet_data
    return os.path.join(pybullet_data.getDataPath(), 'kuka_iiwa', 'model.urdf')


def tcp_offset(hand: HandGeometry) -> float:
    """m from the link 7 frame to the TCP along link 7's z (flange, palm, fingers)."""
    return FLANGE_OFFSET + hand.palm_height - hand.palm_face_z


def flipped_about_approach(pose: np.ndarray) -> np.ndarray:
    """The same parallel-jaw grasp with the fingers swapped (rotated by pi about +z)."""
    flipped = np.asarray(pose, dtype=float).copy()
    flipped[:3, :3] = flipped[:3, :3] @ rot_z(np.pi)
    return flipped


def top_down_pose(position: Sequence[float], yaw: float = 0.0) -> np.ndarray:
    """4x4 TCP pose approaching straight down (+z of the grasp frame = world -z)."""
    return make_transform(rot_z(yaw) @ rot_x(np.pi), np.asarray(position, dtype=float))


def _pose(matrix: np.ndarray):
    import mplib
    return mplib.Pose(np.ascontiguousarray(matrix, dtype=np.float64))


def _pose_error(a: np.ndarray, b: np.ndarray) -> Tuple[float, float]:
    position = float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
    return position, float(np.arccos(np.clip(cos, -1.0, 1.0)))


class ArmMotionPlanner:
    """Plans the iiwa's motion with the hand attached in a :class:`MotionWorld`.

    One instance per world view (the driver's ground truth, the executive's perception);
    call :meth:`set_world` whenever the obstacles change. Not thread-safe.
    """

    def __init__(self, hand: HandGeometry, settings: Optional[MotionSettings] = None,
                 srdf: Optional[str] = None) -> None:
        import mplib
        from mplib.collision_detection import fcl as mplib_fcl
        self._fcl = mplib_fcl
        self.hand = hand
        self.settings = settings or MotionSettings()
        self.srdf = srdf or SRDF_FILE
        if not os.path.isfile(self.srdf):
            raise FileNotFoundError(f'the iiwa SRDF {self.srdf} is missing (package data)')
        mplib.pymp.set_global_seed(int(self.settings.seed) + 1)   # OMPL refuses seed 0
        self._planner = mplib.Planner(
            arm_urdf_path(), MOVE_LINK, srdf=self.srdf,
            joint_vel_limits=self.settings.velocity_limits,
            joint_acc_limits=self.settings.acceleration_limits)
        self._world = self._planner.planning_world
        self._acm = self._world.get_allowed_collision_matrix()
        self._robot_name = self._planner.robot.get_name()
        self._model = self._planner.pinocchio_model
        self._link_index = self._planner.link_name_2_idx[MOVE_LINK]
        self.lower = self._planner.joint_limits[:, 0].copy()
        self.upper = self._planner.joint_limits[:, 1].copy()
        self.link7_T_tcp = make_transform(None, [0.0, 0.0, tcp_offset(hand)])
        self.tcp_T_link7 = make_transform(None, [0.0, 0.0, -tcp_offset(hand)])
        self._obstacles: List[str] = []
        self._margin_obstacles: List[str] = []
        self._has_cloud = False
        self._held = False
        self.opening = -1.0
        self.set_opening(hand.max_opening)
        self._drop_off_joints: Optional[np.ndarray] = None

    # --- the robot model -------------------------------------------------------------
    def _attach_box(self, name: str, box: OrientedBox, padding: float,
                    touch_links: Sequence[str]) -> None:
        half = np.maximum(np.asarray(box.half_extents, dtype=float) + padding, 1e-4)
        geometry = self._fcl.Box(2.0 * half)
        link_T_box = self.link7_T_tcp @ make_transform(np.asarray(box.rotation, dtype=float),
                                                       np.asarray(box.centre, dtype=float))
        self._world.attach_object(name, geometry, self._robot_name, self._link_index,
                                  _pose(link_T_box), list(touch_links))

    def set_opening(self, opening: float) -> None:
        """Attach the hand's boxes with the pads ``opening`` m apart (palm and fingers from
        ``hand_geometry``; ``hand_padding`` added)."""
        opening = float(np.clip(opening, self.hand.min_opening, self.hand.max_opening))
        if abs(opening - self.opening) < 1e-6:
            return
        names = []
        for box in self.hand.collision_boxes(opening):
            name = HAND_PREFIX + box.name
            names.append(name)
            self._attach_box(name, box, self.settings.hand_padding, [MOVE_LINK])
        for first in names:
            for second in names:
                if first != second:
                    self._acm.set_entry(first, second, True)
        if self._held:
            for name in names:
                self._acm.set_entry(HELD, name, True)
        self.opening = opening
        self._apply_cloud_rules(straight=False)

    def attach_held_object(self, box: OrientedBox) -> None:
        """Carry a box (in the grasp frame, m) with the hand, e.g. the grasped object's
        extent; it is checked against the world on joint-space segments."""
        self._attach_box(HELD, box, 0.0, [MOVE_LINK])
        self._held = True
        for name in self._hand_names():
            self._acm.set_entry(HELD, name, True)

    def detach_held_object(self) -> None:
        """Drop the carried box (after the release)."""
        if self._held:
            self._world.detach_object(HELD, True)
            self._held = False

    def _hand_names(self) -> List[str]:
        return [HAND_PREFIX + box.name for box in self.hand.collision_boxes(self.hand.min_opening)]

    # --- the world -------------------------------------------------------------------
    def set_world(self, world: MotionWorld) -> None:
        """Replace every obstacle by those of ``world``."""
        for name in self._obstacles + self._margin_obstacles:
            self._world.remove_object(name)
        if self._has_cloud:
            self._world.remove_object(CLOUD)
        self._obstacles, self._margin_obstacles = [], []
        self._has_cloud = False
        boxes: List[Tuple[str, OrientedBox]] = []
        if world.basket is not None:
            boxes += [(f'basket:{box.name}', box) for box in world.basket.boxes()]
        if world.table is not None:
            boxes.append(('table', world.table))
        boxes += [(f'box:{index}:{box.name}', box) for index, box in enumerate(world.boxes)]
        margin = self.settings.obstacle_margin
        for name, box in boxes:
            self._add_box(name, box, 0.0)
            self._obstacles.append(name)
            if margin > 0:
                self._add_box(MARGIN_PREFIX + name, box, margin)
                self._margin_obstacles.append(MARGIN_PREFIX + name)
                # the margin keeps the arm away from the boxes; the hand must go close
                for hand_name in self._hand_names() + [HELD]:
                    self._acm.set_entry(MARGIN_PREFIX + name, hand_name, True)
            if name == 'table':        # the arm's base stands on the table
                for link in ARM_LINKS[:2]:
                    self._acm.set_entry(name, link, True)
                    self._acm.set_entry(MARGIN_PREFIX + name, link, True)
        if world.points is not None:
            points = np.asarray(world.points, dtype=np.float64).reshape(-1, 3)
            points = points[np.isfinite(points).all(axis=1)]
            if len(points):
                self._world.add_point_cloud(CLOUD, np.ascontiguousarray(points),
                                            self.settings.cloud_resolution)
                self._has_cloud = True
        self._apply_cloud_rules(straight=False)
        self._set_margins(True)

    def _add_box(self, name: str, box: OrientedBox, padding: float) -> None:
        half = np.maximum(np.asarray(box.half_extents, dtype=float) + padding, 1e-4)
        pose = make_transform(np.asarray(box.rotation, dtype=float),
                              np.asarray(box.centre, dtype=float))
        obstacle = self._fcl.CollisionObject(self._fcl.Box(2.0 * half), _pose(pose))
        self._world.add_object(name, obstacle)

    def _set_margins(self, active: bool) -> None:
        for name in self._margin_obstacles:
            self._acm.set_default_entry(name, not active)

    def _apply_cloud_rules(self, straight: bool) -> None:
        """Fingers vs the cloud: ignored on straight segments (they enter it around the
        object), checked on joint-space ones."""
        if not self._has_cloud:
            return
        exempt = self.hand.collision_boxes(self.hand.min_opening) \
            if self.settings.straight_cloud_exempt == 'hand' \
            else self.hand.finger_boxes(self.hand.min_opening)
        for box in exempt:
            self._acm.set_entry(CLOUD, HAND_PREFIX + box.name, straight)

    def _mode(self, straight: bool, margins: bool = True) -> None:
        self._set_margins(margins and not straight)
        self._apply_cloud_rules(straight)

    # --- kinematics ------------------------------------------------------------------
    def tcp_pose(self, joints: Sequence[float]) -> np.ndarray:
        """4x4 world_T_tcp of a joint configuration (forward kinematics)."""
        self._model.compute_forward_kinematics(np.asarray(joints, dtype=float))
        link = self._model.get_link_pose(self._link_index).to_transformation_matrix()
        return link @ self.link7_T_tcp

    def _ik(self, tcp_pose: np.ndarray, seed: np.ndarray) -> Optional[np.ndarray]:
        """A joint configuration (within limits) reaching ``tcp_pose`` from ``seed``."""
        s = self.settings
        goal = _pose(np.asarray(tcp_pose, dtype=float) @ self.tcp_T_link7)
        joints, _, _ = self._model.compute_IK_CLIK_JL(self._link_index, goal,
                                                      np.asarray(seed, dtype=float),
                                                      self.lower, self.upper,
                                                      eps=1e-6, max_iter=300)
        joints = np.asarray(joints, dtype=float)
        if np.any(joints < self.lower - 1e-4) or np.any(joints > self.upper + 1e-4):
            return None
        position, angle = _pose_error(self.tcp_pose(joints), tcp_pose)
        if position > s.ik_position_tolerance or angle > s.ik_orientation_tolerance:
            return None
        return np.clip(joints, self.lower, self.upper)

    def collisions(self, joints: Sequence[float]) -> List[str]:
        """'a-b' names of the colliding pairs at ``joints`` under the current mode."""
        self._world.set_qpos_all(np.asarray(joints, dtype=float))
        results = self._world.check_collision()
        return sorted({f'{r.link_name1 or r.object_name1}-{r.link_name2 or r.object_name2}'
                       for r in results})

    def _colliding_free_mode(self, joints: np.ndarray) -> bool:
        self._mode(straight=False)
        return self._colliding(joints)

    def _colliding(self, joints: np.ndarray) -> bool:
        self._world.set_qpos_all(np.asarray(joints, dtype=float))
        return bool(self._world.is_state_colliding())

    # --- segments --------------------------------------------------------------------
    def plan_joint_path(self, start: Sequence[float], goals: Sequence[np.ndarray],
                        name: str, margins: bool = True) -> JointTrajectory:
        """Collision-free joint-space trajectory (RRT-Connect, simplified, TOPP-RA) from
        ``start`` to any of ``goals``. Raises PlanningError(NO_PATH)."""
        s = self.settings
        self._mode(straight=False, margins=margins)
        start = np.clip(np.asarray(start, dtype=float), self.lower, self.upper)
        goals = [np.asarray(goal, dtype=float) for goal in goals]
        if self._colliding(start):
            raise PlanningError(PlanFailure.NO_PATH, f'{name}: the start configuration '
                                f'collides ({", ".join(self.collisions(start))})')
        free = [goal for goal in goals if not self._colliding(goal)]
        if not free:
            raise PlanningError(PlanFailure.NO_PATH, f'{name}: the goal configuration '
                                f'collides ({", ".join(self.collisions(goals[0]))})')
        if min(np.max(np.abs(goal - start)) for goal in free) < 1e-6:
            return _still(name, start)
        free.sort(key=lambda goal: float(np.max(np.abs(goal - start))))
        for goal in free:
            if self._segment_free(start, goal):        # the straight joint-space line
                return self._parametrize(name, np.vstack([start, goal]))
        # OMPL's own simplification ignores its time limit (seconds here): shortcut instead
        status, path = self._planner.planner.plan(
            start, free, time=s.planning_time, range=s.rrt_range, simplify=False)
        if status != 'Exact solution':
            raise PlanningError(PlanFailure.NO_PATH, f'{name}: no joint-space path '
                                f'({status})')
        return self._parametrize(name, self._shortcut(np.asarray(path, dtype=float)))

    def _segment_free(self, first: np.ndarray, second: np.ndarray) -> bool:
        """Whether the joint-space line between two configurations is collision-free,
        checked every ``collision_step`` rad (largest joint change), middle first."""
        count = int(np.ceil(np.max(np.abs(second - first)) / self.settings.collision_step))
        if count <= 1:
            return not self._colliding(second)
        order = _bisection_order(count)
        return not any(self._colliding(first + (second - first) * (k / count)) for k in order)

    def _shortcut(self, path: np.ndarray) -> np.ndarray:
        """Greedy shortcuts: from each kept waypoint jump to the furthest one reachable
        by a collision-free straight joint-space line."""
        kept = [0]
        while kept[-1] < len(path) - 1:
            current = kept[-1]
            for target in range(len(path) - 1, current, -1):
                if target == current + 1 or self._segment_free(path[current], path[target]):
                    kept.append(target)
                    break
        return path[kept]

    def _parametrize(self, name: str, path: np.ndarray) -> JointTrajectory:
        """Time-parametrize a piecewise-linear joint path (the lines that were checked for
        collisions): each line is travelled with the time-optimal synchronized trapezoid
        under the joint velocity and acceleration limits, stopping at its corners, so the
        arm follows exactly the checked lines."""
        s = self.settings
        keep = np.concatenate([[True], np.any(np.abs(np.diff(path, axis=0)) > 1e-9, axis=1)])
        path = path[keep]
        if len(path) < 2:
            return _still(name, path[0])
        times, positions, velocities = [np.zeros(1)], [path[:1]], [np.zeros((1, JOINT_COUNT))]
        offset = 0.0
        for first, second in zip(path[:-1], path[1:]):
            t, q, qd = line_profile(first, second, s.velocity_limits, s.acceleration_limits,
                                    s.sample_time)
            times.append(offset + t[1:])
            positions.append(q[1:])
            velocities.append(qd[1:])
            offset += float(t[-1])
        return JointTrajectory(name, np.concatenate(times), np.vstack(positions),
                               np.vstack(velocities))

    def retrace(self, executed: Sequence[np.ndarray], name: str,
                spacing: float = 0.02) -> JointTrajectory:
        """Back along an executed joint path (rad, oldest sample first) to its newest
        configuration that is collision-free in free-space mode without margins, as a
        trajectory: the way out when the arm stopped in contact (e.g. a finger on a basket
        wall) and no new path can start from where it stands. The arm came this way, so
        the stretch is one it has just travelled. Samples closer than ``spacing`` rad
        (largest joint change) are merged. Raises PlanningError(NO_PATH) when no sample
        is free."""
        self._mode(straight=False, margins=False)
        samples = [np.clip(np.asarray(q, dtype=float), self.lower, self.upper)
                   for q in executed]
        free_index = next((i for i in range(len(samples) - 1, -1, -1)
                           if not self._colliding(samples[i])), None)
        if free_index is None:
            raise PlanningError(PlanFailure.NO_PATH, f'{name}: no configuration of the '
                                'executed path is collision-free')
        backwards = samples[free_index:][::-1]
        kept = [backwards[0]]
        for joints in backwards[1:-1]:
            if np.max(np.abs(joints - kept[-1])) >= spacing:
                kept.append(joints)
        kept.append(backwards[-1])
        return self._parametrize(name, np.vstack(kept))

    def plan_straight(self, start_joints: Sequence[float], start_pose: np.ndarray,
                      end_pose: np.ndarray, speed: float, name: str) -> JointTrajectory:
        """The TCP on a straight line (fixed orientation) from ``start_pose`` (reached at
        ``start_joints``) to ``end_pose`` at ``speed`` m/s with a trapezoidal profile,
        slowed where a joint would exceed its limits. Fingers may enter the cloud; all else
        is checked. Raises PlanningError(NO_PATH)."""
        s = self.settings
        self._mode(straight=True)
        joints = np.asarray(start_joints, dtype=float)
        length = float(np.linalg.norm(end_pose[:3, 3] - start_pose[:3, 3]))
        count = max(1, int(np.ceil(length / s.cartesian_step)))
        path = [joints]
        for index in range(1, count + 1):
            pose = start_pose.copy()
            pose[:3, 3] = start_pose[:3, 3] + (end_pose[:3, 3] - start_pose[:3, 3]) \
                * (index / count)
            solution = self._ik(pose, path[-1])
            if solution is None:
                raise PlanningError(PlanFailure.NO_PATH, f'{name}: no IK '
                                    f'{index * length / count * 100:.1f} cm along the '
                                    'straight line')
            if np.max(np.abs(solution - path[-1])) > s.max_joint_step:
                raise PlanningError(PlanFailure.NO_PATH, f'{name}: a joint flips by '
                                    f'{np.max(np.abs(solution - path[-1])):.2f} rad on the '
                                    'straight line')
            if self._colliding(solution):
                raise PlanningError(PlanFailure.NO_PATH, f'{name}: collision '
                                    f'{index * length / count * 100:.1f} cm along the straight '
                                    f'line ({", ".join(self.collisions(solution))})')
            path.append(solution)
        return self._line_timing(name, np.asarray(path), length, speed)

    def _line_timing(self, name: str, path: np.ndarray, length: float,
                     speed: float) -> JointTrajectory:
        """Trapezoidal TCP speed profile along the straight line, within joint limits."""
        s = self.settings
        if length < 1e-9 or len(path) < 2:
            return _still(name, path[-1])
        fractions = np.linspace(0.0, 1.0, len(path))
        joint_per_metre = np.max(np.abs(np.diff(path, axis=0)), axis=0) \
            / (length / (len(path) - 1))
        joint_per_metre = np.maximum(joint_per_metre, 1e-9)
        speed = min(speed, float(np.min(s.velocity_limits / joint_per_metre)))
        accel = min(s.cartesian_acceleration,
                    float(np.min(s.acceleration_limits / joint_per_metre)))
        ramp = speed / accel
        if accel * ramp * ramp > length:            # triangle profile
            ramp = np.sqrt(length / accel)
            speed = accel * ramp
        total = 2 * ramp + (length - accel * ramp * ramp) / speed
        count = max(2, int(np.ceil(total / s.sample_time)) + 1)
        times = np.linspace(0.0, total, count)
        distance = np.where(
            times < ramp, 0.5 * accel * times ** 2,
            np.where(times > total - ramp, length - 0.5 * accel * (total - times) ** 2,
                     0.5 * accel * ramp ** 2 + speed * (times - ramp)))
        rate = np.where(times < ramp, accel * times,
                        np.where(times > total - ramp, accel * (total - times), speed))
        positions = np.empty((count, JOINT_COUNT))
        velocities = np.empty((count, JOINT_COUNT))
        slopes = np.diff(path, axis=0) / (np.diff(fractions)[:, None] * length)
        for joint in range(JOINT_COUNT):
            positions[:, joint] = np.interp(distance / length, fractions, path[:, joint])
        segment = np.clip(np.searchsorted(fractions, distance / length) - 1, 0, len(path) - 2)
        velocities[:] = slopes[segment] * rate[:, None]
        positions[-1] = path[-1]
        velocities[0] = velocities[-1] = 0.0
        return JointTrajectory(name, times, positions, velocities)

    # --- a whole pick ----------------------------------------------------------------
    def drop_off_pose(self, position: Optional[Sequence[float]] = None) -> np.ndarray:
        """The TCP pose where the held object is released: top-down at the drop-off."""
        return top_down_pose(self.settings.drop_off_position if position is None
                             else position)

    def drop_off_joints(self, position: Optional[Sequence[float]] = None,
                        near: Optional[Sequence[float]] = None) -> np.ndarray:
        """(7,) configuration at the drop-off pose (top-down at ``position``, m; None = the
        settings'). With ``near`` (7,) rad: the hand's yaw turns with the arm's swing about
        the base and the solution is sought from ``near`` first (a short transfer); else the
        default pose's
        solution from the rest pose (cached for the default position)."""
        if near is not None:
            near = np.asarray(near, dtype=float)
            tcp = self.tcp_pose(near)
            centre = np.asarray(self.settings.drop_off_position if position is None
                                else position, dtype=float)
            # the hand's yaw turned with the arm's swing about the base (joint 7 stays)
            swing = float(np.arctan2(centre[1], centre[0])
                          - np.arctan2(tcp[1, 3], tcp[0, 3]))
            yaw = float(np.arctan2(tcp[1, 0], tcp[0, 0])) + swing
            pose = top_down_pose(centre, yaw)
            for candidate in (pose, flipped_about_approach(pose)):
                joints = self._ik(candidate, near)
                if joints is not None and not self._colliding_free_mode(joints):
                    return joints
        if position is None and self._drop_off_joints is not None:
            return self._drop_off_joints.copy()
        pose = self.drop_off_pose(position)
        rng = np.random.default_rng(self.settings.seed)
        for seed in [np.asarray(REST_JOINTS)] + [rng.uniform(self.lower, self.upper)
                                                 for _ in range(20)]:
            joints = self._ik(pose, seed)
            if joints is not None:
                if position is None:
                    self._drop_off_joints = joints
                return joints.copy()
        raise PlanningError(PlanFailure.NO_IK, f'the drop-off pose at '
                            f'{np.round(pose[:3, 3], 3).tolist()} m is out of reach')

    def grasp_configurations(self, grasp_pose: np.ndarray, start: np.ndarray
                             ) -> Tuple[List[np.ndarray], List[str]]:
        """Distinct IK solutions at ``grasp_pose`` (straight-segment rules: the fingers may
        touch the cloud), the collision-free ones first ordered by distance from the rest
        pose, and the collisions of the others."""
        rng = np.random.default_rng(self.settings.seed)
        seeds = [np.asarray(REST_JOINTS), np.asarray(start, dtype=float)]
        while len(seeds) < self.settings.ik_attempts:
            seeds.append(rng.uniform(self.lower, self.upper))
        self._mode(straight=True)
        free: List[np.ndarray] = []
        hits: List[str] = []
        for seed in seeds[:self.settings.ik_attempts]:
            joints = self._ik(grasp_pose, seed)
            if joints is None or any(np.max(np.abs(joints - other)) < 0.05
                                     for other in free):
                continue
            collisions = self.collisions(joints)
            if collisions:
                hits.extend(collisions)
            else:
                free.append(joints)
        free.sort(key=lambda q: float(np.linalg.norm(q - np.asarray(REST_JOINTS))))
        return free, hits

    def plan_pick(self, grasp_pose: np.ndarray, opening: float, pre_grasp_distance: float,
                  lift_height: float, start: Sequence[float] = PARK_JOINTS,
                  drop_off: Optional[Sequence[float]] = None,
                  with_return: bool = True) -> PickPlan:
        """Plan transit, approach, lift, transfer (and return) for one grasp.

        ``grasp_pose``: 4x4 world_T_grasp (the fingers-swapped grasp is tried too);
        ``opening``: pad distance m; ``pre_grasp_distance``: m back along the approach;
        ``lift_height``: m straight up after closing; ``start``: (7,) rad; ``drop_off``:
        TCP position (m) of the release, None = settings. Never raises for an infeasible
        grasp: the PickPlan says why (``failure``, ``reason``).
        """
        started = time.perf_counter()
        grasp_pose = np.asarray(grasp_pose, dtype=float)
        start = np.asarray(start, dtype=float)
        self.set_opening(opening)
        stage_times: Dict[str, float] = {}
        reasons: List[str] = []
        failure = PlanFailure.NO_IK
        for candidate in (grasp_pose, flipped_about_approach(grasp_pose)):
            clock = time.perf_counter()
            configurations, hits = self.grasp_configurations(candidate, start)
            stage_times['ik'] = stage_times.get('ik', 0.0) + time.perf_counter() - clock
            if not configurations:
                if hits:
                    failure = _worse(failure, PlanFailure.COLLISION_AT_GRASP)
                    reasons.append('every configuration at the grasp collides ('
                                   + ', '.join(sorted(set(hits))[:4]) + ')')
                else:
                    reasons.append('no inverse kinematics solution at the grasp')
                continue
            pre = candidate.copy()
            pre[:3, 3] = candidate[:3, 3] - pre_grasp_distance * candidate[:3, 2]
            lifted = candidate.copy()
            lifted[:3, 3] = candidate[:3, 3] + np.array([0.0, 0.0, lift_height])
            for grasp_joints in configurations[:2]:
                try:
                    segments = self._plan_from_grasp(
                        candidate, grasp_joints, pre, lifted, start, drop_off, with_return,
                        stage_times)
                except PlanningError as error:
                    failure = _worse(failure, error.failure)
                    reasons.append(str(error))
                    continue
                return PickPlan(True, PlanFailure.NONE, 'planned', candidate, segments,
                                time.perf_counter() - started, stage_times)
        unique = list(dict.fromkeys(reasons))
        return PickPlan(False, failure, '; '.join(unique[:3]), None, {},
                        time.perf_counter() - started, stage_times)

    def plan_push(self, push_pose: np.ndarray, opening: float, descent: float,
                  push_vector: Sequence[float], rise: float,
                  start: Sequence[float] = PARK_JOINTS) -> PickPlan:
        """Plan a recovery push (issue 14): transit to ``descent`` m back along the
        approach of ``push_pose`` (4x4 world_T_tcp at the start of the push), straight
        approach to it, a straight push of the TCP by ``push_vector`` (world m, fixed
        orientation), a straight rise of ``rise`` m. The hand is held at ``opening`` m. The
        segments are 'transit', 'approach', 'push', 'retreat'; the hand may meet the cloud
        on the straight ones (the push is meant to), the arm never. Never raises for an
        infeasible push: the PickPlan says why."""
        started = time.perf_counter()
        push_pose = np.asarray(push_pose, dtype=float)
        vector = np.asarray(push_vector, dtype=float).reshape(3)
        start = np.asarray(start, dtype=float)
        s = self.settings
        self.set_opening(opening)
        reasons: List[str] = []
        failure = PlanFailure.NO_IK
        stage_times: Dict[str, float] = {}
        for candidate in (push_pose, flipped_about_approach(push_pose)):
            configurations, hits = self.grasp_configurations(candidate, start)
            if not configurations:
                if hits:
                    failure = _worse(failure, PlanFailure.COLLISION_AT_GRASP)
                    reasons.append('every configuration at the push start collides ('
                                   + ', '.join(sorted(set(hits))[:4]) + ')')
                else:
                    reasons.append('no inverse kinematics solution at the push start')
                continue
            pre = candidate.copy()
            pre[:3, 3] = candidate[:3, 3] - descent * candidate[:3, 2]
            end = candidate.copy()
            end[:3, 3] = candidate[:3, 3] + vector
            up = end.copy()
            up[2, 3] = end[2, 3] + rise
            for joints in configurations[:2]:
                try:
                    approach = _reversed(self.plan_straight(joints, candidate, pre,
                                                            s.approach_speed, 'approach'))
                    push = self.plan_straight(joints, candidate, end, s.approach_speed, 'push')
                    retreat = self.plan_straight(push.end, end, up, s.lift_speed, 'retreat')
                    try:
                        transit = self.plan_joint_path(start, [approach.positions[0]],
                                                       'transit')
                    except PlanningError:
                        transit = self.plan_joint_path(start, [approach.positions[0]],
                                                       'transit', margins=False)
                except PlanningError as error:
                    failure = _worse(failure, error.failure)
                    reasons.append(str(error))
                    continue
                segments = {'transit': transit, 'approach': approach, 'push': push,
                            'retreat': retreat}
                return PickPlan(True, PlanFailure.NONE, 'planned', candidate, segments,
                                time.perf_counter() - started, stage_times)
        unique = list(dict.fromkeys(reasons))
        return PickPlan(False, failure, '; '.join(unique[:3]), None, {},
                        time.perf_counter() - started, stage_times)

    def _plan_from_grasp(self, grasp: np.ndarray, grasp_joints: np.ndarray, pre: np.ndarray,
                         lifted: np.ndarray, start: np.ndarray, drop_off, with_return: bool,
                         stage_times: Dict[str, float]) -> Dict[str, JointTrajectory]:
        s = self.settings
        clock = time.perf_counter()
        backwards = self.plan_straight(grasp_joints, grasp, pre, s.approach_speed, 'approach')
        approach = _reversed(backwards)
        lift = self.plan_straight(grasp_joints, grasp, lifted, s.lift_speed, 'lift')
        stage_times['straight'] = stage_times.get('straight', 0.0) \
            + time.perf_counter() - clock
        clock = time.perf_counter()
        try:
            transit = self.plan_joint_path(start, [approach.positions[0]], 'transit')
        except PlanningError:
            # a deep pre-grasp lies within the arm's margin of a wall: plan without margins
            transit = self.plan_joint_path(start, [approach.positions[0]], 'transit',
                                           margins=False)
        stage_times['transit'] = stage_times.get('transit', 0.0) + time.perf_counter() - clock
        segments = {'transit': transit, 'approach': approach, 'lift': lift}
        clock = time.perf_counter()
        drop_joints = self.drop_off_joints(drop_off, near=lift.end)
        segments['transfer'] = self.plan_joint_path(lift.end, [drop_joints], 'transfer')
        stage_times['transfer'] = stage_times.get('transfer', 0.0) \
            + time.perf_counter() - clock
        if with_return:
            clock = time.perf_counter()
            segments['return'] = self.plan_joint_path(drop_joints, [start], 'return')
            stage_times['return'] = time.perf_counter() - clock
        return segments


def _worse(current: PlanFailure, new: PlanFailure) -> PlanFailure:
    """The more specific failure: no path > collision at the grasp > no IK."""
    order = [PlanFailure.NONE, PlanFailure.NO_IK, PlanFailure.COLLISION_AT_GRASP,
             PlanFailure.NO_PATH]
    return new if order.index(new) > order.index(current) else current


def line_profile(first: np.ndarray, second: np.ndarray, velocity_limits: np.ndarray,
                 acceleration_limits: np.ndarray, sample_time: float
                 ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The time-optimal motion along the joint-space line ``first`` -> ``second`` from rest
    to rest with |velocity| <= ``velocity_limits`` and |acceleration| <=
    ``acceleration_limits`` per joint (rad/s, rad/s^2): a trapezoid (or triangle) of the
    line's parameter, limited by the tightest joint. Returns times (N,) s, positions and
    velocities (N, 7) sampled every ``sample_time`` s or finer."""
    delta = np.asarray(second, dtype=float) - np.asarray(first, dtype=float)
    moving = np.abs(delta) > 1e-12
    if not np.any(moving):
        return np.zeros(1), np.asarray(first, dtype=float)[None], np.zeros((1, len(delta)))
    # the line parameter u in [0, 1]: joint j moves delta_j * u
    speed = float(np.min(velocity_limits[moving] / np.abs(delta[moving])))
    accel = float(np.min(acceleration_limits[moving] / np.abs(delta[moving])))
    ramp = speed / accel
    if accel * ramp * ramp > 1.0:                     # never reaches the top speed
        ramp = float(np.sqrt(1.0 / accel))
        speed = accel * ramp
    total = 2.0 * ramp + (1.0 - accel * ramp * ramp) / speed
    count = max(2, int(np.ceil(total / sample_time)) + 1)
    times = np.linspace(0.0, total, count)
    u = np.where(times < ramp, 0.5 * accel * times ** 2,
                 np.where(times > total - ramp, 1.0 - 0.5 * accel * (total - times) ** 2,
                          0.5 * accel * ramp ** 2 + speed * (times - ramp)))
    rate = np.where(times < ramp, accel * times,
                    np.where(times > total - ramp, accel * (total - times), speed))
    u[-1], rate[0], rate[-1] = 1.0, 0.0, 0.0
    positions = np.asarray(first, dtype=float)[None] + u[:, None] * delta[None]
    return times, positions, rate[:, None] * delta[None]


def _bisection_order(count: int) -> List[int]:
    """Indices 1..count in coarse-to-fine order (midpoint first): a blocked line is
    usually found after a few checks."""
    order, seen = [], set()
    step = count
    while step >= 1:
        for k in range(step, count + 1, step):
            if k not in seen:
                seen.add(k)
                order.append(k)
        step //= 2
    return order


def _still(name: str, joints: np.ndarray) -> JointTrajectory:
    joints = np.asarray(joints, dtype=float).reshape(1, JOINT_COUNT)
    return JointTrajectory(name, np.zeros(1), joints.copy(), np.zeros((1, JOINT_COUNT)))


def _reversed(trajectory: JointTrajectory) -> JointTrajectory:
    """The same path backwards in time (a trapezoid profile is symmetric)."""
    times = trajectory.times[-1] - trajectory.times[::-1]
    return JointTrajectory(trajectory.name, times, trajectory.positions[::-1].copy(),
                           -trajectory.velocities[::-1].copy())
