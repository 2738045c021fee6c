"""Feasibility of a grasp before it is executed: collisions (python-fcl) and the motion plan.

The hand's collision boxes (palm and both fingers, opened to the grasp's width) come from
``bin_picking.hand_geometry``, the one source of hand geometry. They are swept along the
straight approach from the pre-grasp pose to the grasp (each box stretched into the box it
sweeps: exact, one query per box) and tested against the basket's floor and walls
(``BasketModel.boxes()``) and an ``fcl.OcTree`` built from the observed object cloud. A
few occupied cells may be touched (sensor noise) before a box counts as colliding with the
cloud. Reachability is asked of a callable: by default the executive's own motion plan of
the whole pick in its perceived world (``executive.motion_check``: no IK, collision at the
grasp or no path), else the driver's ``execute_grasp`` with ``check_only``. In table-top
scenes (no basket) the table top below the objects is the obstacle instead. When a
hypothesis is infeasible its approach and roll are varied (see :mod:`perturbation`) before
it is dropped. A grasp whose closing volume
(between the pads) holds a basket box would close on the basket: infeasible too.

World frame, metres, radians. No rclpy.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable, List, Optional, Sequence, Tuple

import fcl
import numpy as np
import octomap

from bin_picking.basket_model import BasketModel
from bin_picking.executive.perturbation import perturbation_offsets, perturbed_poses
from bin_picking.grasp import GraspCandidate
from bin_picking.hand_geometry import HandGeometry, OrientedBox
from bin_picking.outcomes import FeasibilityRejection

TABLE_SLAB = 0.1          # m, thickness of the table obstacle in table-top scenes
BETWEEN_FINGERS_DEPTH = 0.03   # m behind the pads' centre (towards the palm) still counted
BETWEEN_FINGERS_MARGIN = 0.005  # m beyond each side of a finger still counted
OPENING_ROUNDING = 0.001   # m: a width this far beyond the stroke is clamped, not refused

# reachable(pose 4x4, opening m, pre-grasp distance m) -> (reachable, message) or
# (reachable, message, FeasibilityRejection or None) from the motion-plan check
ReachabilityCheck = Callable[[np.ndarray, float, float], Tuple]


def octree_from_points(points: np.ndarray, resolution: float) -> Optional[fcl.OcTree]:
    """An ``fcl.OcTree`` whose occupied cells hold the (N, 3) ``points`` (m); None if empty.

    Built with octomap (every point marks its cell occupied, no ray casting) and handed to
    python-fcl as octomap's binary stream (its header stripped: fcl reads the data part).
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    if points.shape[0] == 0:
        return None
    tree = octomap.OcTree(float(resolution))
    tree.updateNodes(np.ascontiguousarray(points), True)
    tree.updateInnerOccupancy()
    stream = tree.writeBinary()
    data = stream[stream.index(b'data\n') + len(b'data\n'):]
    return fcl.OcTree(float(resolution), data=np.frombuffer(data, np.int8).tolist())


def _box_object(box: OrientedBox, padding: float = 0.0) -> fcl.CollisionObject:
    half = np.maximum(np.asarray(box.half_extents, dtype=float) + padding, 1e-4)
    geometry = fcl.Box(*(2.0 * half))
    return fcl.CollisionObject(geometry, fcl.Transform(np.asarray(box.rotation, dtype=float),
                                                       np.asarray(box.centre, dtype=float)))


@dataclass
class CollisionReport:
    """Result of sweeping the hand along one approach: where and with what it collided."""

    collides: bool
    obstacle: str = ''          # 'basket:<box name>', 'table' or 'cloud'
    hand_box: str = ''          # 'palm', 'finger_neg', 'finger_pos', 'closing_volume'
    path_distance: float = 0.0  # m back from the grasp (0 = at it, -1 = on the approach)

    @property
    def rejection(self) -> Optional[FeasibilityRejection]:
        """The kind of this collision (None when collision-free)."""
        if not self.collides:
            return None
        if self.hand_box == 'closing_volume':
            return FeasibilityRejection.CLOSES_ON_BASKET
        if self.obstacle == 'cloud':
            return FeasibilityRejection.COLLISION_CLOUD
        if self.obstacle == 'table':
            return FeasibilityRejection.COLLISION_TABLE
        return FeasibilityRejection.COLLISION_BASKET

    def describe(self) -> str:
        """Short sentence for logs and feedback."""
        if not self.collides:
            return 'collision-free'
        if self.hand_box == 'closing_volume':
            return f'the fingers would close on {self.obstacle}'
        if self.path_distance < 0:
            where = 'on the approach'
        elif self.path_distance < 1e-9:
            where = 'at the grasp'
        else:
            where = f'{self.path_distance * 100:.1f} cm before the grasp'
        return f'{self.hand_box} hits {self.obstacle} {where}'


class CollisionScene:
    """The obstacles of one perception (basket boxes, object-cloud octree) and the hand."""

    def __init__(self, hand: HandGeometry, basket: Optional[BasketModel],
                 object_points: Optional[np.ndarray], octree_resolution: float = 0.004,
                 hand_padding: float = 0.0, cloud_contact_tolerance: int = 0,
                 table_height: Optional[float] = None) -> None:
        """``table_height`` (world z, m): without a basket, the table top is an obstacle
        too (a 10 cm slab below it, 2 m wide, under the objects); None: no table."""
        self.hand = hand
        self.hand_padding = float(hand_padding)
        self.cloud_contact_tolerance = int(cloud_contact_tolerance)
        self.basket_objects: List[Tuple[str, fcl.CollisionObject]] = []
        if basket is not None:
            self.basket_objects = [(f'basket:{box.name}', _box_object(box))
                                   for box in basket.boxes()]
        elif table_height is not None and np.isfinite(table_height):
            centre = np.zeros(3)
            if object_points is not None and len(object_points):
                centre[:2] = np.nanmedian(np.asarray(object_points, dtype=float)[:, :2], axis=0)
            centre[2] = float(table_height) - TABLE_SLAB / 2.0
            table = OrientedBox('table', tuple(centre), (1.0, 1.0, TABLE_SLAB / 2.0))
            self.basket_objects = [('table', _box_object(table))]
        tree = None
        self.object_points = np.zeros((0, 3))
        if object_points is not None:
            tree = octree_from_points(object_points, octree_resolution)
            points = np.asarray(object_points, dtype=float).reshape(-1, 3)
            self.object_points = points[np.isfinite(points).all(axis=1)]
        self.cloud_object = None if tree is None else fcl.CollisionObject(tree, fcl.Transform())
        self._request = fcl.CollisionRequest()
        self._contact_request = fcl.CollisionRequest(
            num_max_contacts=8 * (self.cloud_contact_tolerance + 1), enable_contact=True)

    def _hand_objects(self, opening: float) -> List[Tuple[str, OrientedBox, fcl.CollisionObject]]:
        boxes = self.hand.collision_boxes(opening)
        return [(box.name, box, _box_object(box, self.hand_padding)) for box in boxes]

    def _collides_with_cloud(self, hand_object: fcl.CollisionObject) -> bool:
        if self.cloud_object is None:
            return False
        if self.cloud_contact_tolerance <= 0:
            return fcl.collide(hand_object, self.cloud_object, self._request,
                               fcl.CollisionResult()) > 0
        if fcl.collide(hand_object, self.cloud_object, self._request,
                       fcl.CollisionResult()) == 0:
            return False                            # cheap test first: no contacts asked
        result = fcl.CollisionResult()
        fcl.collide(hand_object, self.cloud_object, self._contact_request, result)
        # a box-box contact yields up to 8 contact points per cell: count distinct cells
        cells = {contact.b1 if isinstance(contact.o1, fcl.OcTree) else contact.b2
                 for contact in result.contacts}
        return len(cells) > self.cloud_contact_tolerance

    def _place(self, hand_objects, pose: np.ndarray, back: float = 0.0) -> None:
        rotation, origin = pose[:3, :3], pose[:3, 3]
        for _, box, hand_object in hand_objects:
            centre = rotation @ np.asarray(box.centre) + origin - back * pose[:3, 2]
            hand_object.setTransform(fcl.Transform(rotation @ np.asarray(box.rotation), centre))

    def _first_collision(self, hand_objects) -> Optional[Tuple[str, str]]:
        for name, _, hand_object in hand_objects:
            for label, obstacle in self.basket_objects:
                if fcl.collide(hand_object, obstacle, self._request,
                               fcl.CollisionResult()) > 0:
                    return label, name
            if self._collides_with_cloud(hand_object):
                return 'cloud', name
        return None

    def sweep(self, pose: np.ndarray, opening: float, pre_grasp_distance: float,
              path_step: Optional[float] = None) -> CollisionReport:
        """Check the opened hand at ``pose`` and along the straight approach to it.

        ``pose``: 4x4 world_T_grasp; ``opening``: pad distance (m); the approach starts at
        the pre-grasp pose ``pre_grasp_distance`` m back along -z. Default (``path_step``
        None or 0): exact, each hand box is stretched along the approach into the box it
        sweeps (the boxes are aligned with the grasp's z axis, so the swept volume is a
        box). With a ``path_step`` (m) the hand is instead placed every ``path_step`` m
        (the older, slower, discretised check; kept for the benchmark).
        """
        pose = np.asarray(pose, dtype=float)
        if path_step:
            return self._sweep_steps(pose, opening, pre_grasp_distance, path_step)
        at_grasp = self._hand_objects(opening)
        self._place(at_grasp, pose)
        hit = self._first_collision(at_grasp)       # most collisions are at the grasp
        if hit is not None:
            return CollisionReport(True, hit[0], hit[1], 0.0)
        closing_on = self._closes_on_obstacle(pose, opening)
        if closing_on is not None:
            return CollisionReport(True, closing_on, 'closing_volume', 0.0)
        if pre_grasp_distance <= 0:
            return CollisionReport(False)
        swept = self._swept_objects(opening, pre_grasp_distance)
        self._place(swept, pose)
        hit = self._first_collision(swept)
        if hit is None:
            return CollisionReport(False)
        return CollisionReport(True, hit[0], hit[1], -1.0)

    def points_between_fingers(self, pose: np.ndarray, opening: float) -> int:
        """Object points (of the observed cloud) between the open pads of the hand at
        ``pose`` (4x4 world_T_grasp), from the fingertips up to BETWEEN_FINGERS_DEPTH m
        behind the pads' centre towards the palm, BETWEEN_FINGERS_MARGIN m wider than a
        finger on each side: what the fingers would close on."""
        if not len(self.object_points):
            return 0
        pose = np.asarray(pose, dtype=float)
        local = (self.object_points - pose[:3, 3]) @ pose[:3, :3]
        half_x = self.hand.finger_width / 2.0 + BETWEEN_FINGERS_MARGIN
        half_y = opening / 2.0
        low_z = -self.hand.pad_length / 2.0 - BETWEEN_FINGERS_DEPTH
        high_z = self.hand.pad_length / 2.0
        inside = (np.abs(local[:, 0]) <= half_x) & (np.abs(local[:, 1]) <= half_y) \
            & (local[:, 2] >= low_z) & (local[:, 2] <= high_z)
        return int(np.count_nonzero(inside))

    def basket_hit(self, pose: np.ndarray, opening: float) -> Optional[str]:
        """'obstacle (hand box)' when the hand at ``pose`` (4x4 world_T_grasp) with the pads
        ``opening`` m apart hits a basket (or table) box, else None; the cloud is not
        checked (a recovery push is meant to touch it)."""
        hand_objects = self._hand_objects(opening)
        self._place(hand_objects, np.asarray(pose, dtype=float))
        for name, _, hand_object in hand_objects:
            for label, obstacle in self.basket_objects:
                if fcl.collide(hand_object, obstacle, self._request,
                               fcl.CollisionResult()) > 0:
                    return f'{label} ({name})'
        return None

    def _closes_on_obstacle(self, pose: np.ndarray, opening: float) -> Optional[str]:
        """The basket (or table) box lying between the pads at the grasp, if any: the hand
        would close on the basket itself (a wall between the fingers), not on an object."""
        if not self.basket_objects:
            return None
        volume = [('closing_volume', box, _box_object(box, self.hand_padding))
                  for box in [self.hand.closing_volume(opening)]]
        self._place(volume, pose)
        for label, obstacle in self.basket_objects:
            if fcl.collide(volume[0][2], obstacle, self._request, fcl.CollisionResult()) > 0:
                return label
        return None

    def _swept_objects(self, opening: float, distance: float):
        objects = []
        for box in self.hand.collision_boxes(opening):
            half = np.asarray(box.half_extents, dtype=float)
            centre = np.asarray(box.centre, dtype=float) - [0.0, 0.0, distance / 2.0]
            swept = OrientedBox(box.name, tuple(centre), (half[0], half[1],
                                                          half[2] + distance / 2.0),
                                box.rotation)
            objects.append((box.name, swept, _box_object(swept, self.hand_padding)))
        return objects

    def _sweep_steps(self, pose: np.ndarray, opening: float, pre_grasp_distance: float,
                     path_step: float) -> CollisionReport:
        hand_objects = self._hand_objects(opening)
        count = int(np.ceil(pre_grasp_distance / path_step)) if pre_grasp_distance > 0 else 0
        distances = np.linspace(0.0, pre_grasp_distance, count + 1) if count else np.zeros(1)
        for distance in distances:
            self._place(hand_objects, pose, float(distance))
            hit = self._first_collision(hand_objects)
            if hit is not None:
                return CollisionReport(True, hit[0], hit[1], float(distance))
            if distance == 0.0:
                closing_on = self._closes_on_obstacle(pose, opening)
                if closing_on is not None:
                    return CollisionReport(True, closing_on, 'closing_volume', 0.0)
        return CollisionReport(False)


@dataclass
class FeasibilityResult:
    """Outcome of checking one hypothesis and its variations."""

    feasible: bool
    grasp: Optional[GraspCandidate]          # the (possibly varied) grasp to execute
    reason: str
    variations_checked: int = 0
    reachability_checks: int = 0
    offset: Tuple[float, float, float] = (0.0, 0.0, 0.0)   # rad, of the chosen variation
    duration: float = 0.0                    # s wall
    rejections: List[str] = field(default_factory=list)   # per refused variation, for people
    rejection_kinds: List[FeasibilityRejection] = field(default_factory=list)  # the same,
    #                                                         as structured values


class FeasibilityChecker:
    """Collision sweep + reachability with the paper's approach/roll variations."""

    def __init__(self, hand: HandGeometry, pre_grasp_distance: float, path_step: float,
                 max_approach_change: float, max_roll_change: float, steps: int,
                 max_variations: int, max_reachability_checks: int,
                 reachable: Optional[ReachabilityCheck] = None,
                 min_points_between_fingers: int = 0) -> None:
        self.hand = hand
        self.min_points_between_fingers = int(min_points_between_fingers)
        self.pre_grasp_distance = float(pre_grasp_distance)
        self.path_step = float(path_step) or None
        self.offsets = perturbation_offsets(max_approach_change, max_roll_change, steps,
                                            max_variations)
        self.max_reachability_checks = int(max_reachability_checks)
        self.reachable = reachable

    def opening_of(self, grasp: GraspCandidate) -> float:
        """Opening (m) the hand uses for ``grasp``: its width, or the full stroke when 0."""
        width = float(grasp.opening_width)
        if not np.isfinite(width) or width <= 0:
            return self.hand.max_opening
        if width <= self.hand.max_opening + OPENING_ROUNDING:
            width = min(width, self.hand.max_opening)   # planners' rounding
        return self.hand.validate_opening(width)

    def check(self, grasp: GraspCandidate, scene: CollisionScene,
              offsets: Optional[Sequence] = None) -> FeasibilityResult:
        """First feasible variation of ``grasp`` (the original first), or why there is none.

        Collision-free variations are asked for reachability, at most
        ``max_reachability_checks`` times. Raises ValueError for a grasp pose that is not a
        finite rigid transform or an opening beyond the stroke.
        """
        started = time.perf_counter()
        pose = np.asarray(grasp.pose, dtype=float)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise ValueError('grasp pose must be a finite 4x4 matrix')
        opening = self.opening_of(grasp)
        offsets = self.offsets if offsets is None else np.asarray(offsets, dtype=float)
        poses = perturbed_poses(pose, offsets)
        distance = grasp.pre_grasp_distance if grasp.pre_grasp_distance > 0 \
            else self.pre_grasp_distance
        rejections: List[str] = []
        kinds: List[FeasibilityRejection] = []
        reach_checks = 0
        last_collision = ''
        last_unreachable = ''
        for index, (offset, candidate_pose) in enumerate(zip(offsets, poses)):
            report = scene.sweep(candidate_pose, opening, distance, self.path_step)
            if report.collides:
                last_collision = report.describe()
                rejections.append(last_collision)
                kinds.append(report.rejection)
                continue
            if self.min_points_between_fingers > 0:
                between = scene.points_between_fingers(candidate_pose, opening)
                if between < self.min_points_between_fingers:
                    last_collision = (f'only {between} object points between the fingers '
                                      f'(at least {self.min_points_between_fingers})')
                    rejections.append(last_collision)
                    kinds.append(FeasibilityRejection.CLOSES_ON_NOTHING)
                    continue
            if self.reachable is not None:
                if reach_checks >= self.max_reachability_checks:
                    break
                reach_checks += 1
                answer = self.reachable(candidate_pose, opening, distance)
                ok, message = answer[0], answer[1]
                if not ok:
                    last_unreachable = message or 'unreachable'
                    rejections.append(f'unreachable: {last_unreachable}')
                    # a motion-plan check says which kind (no IK, collision, no path)
                    kind = answer[2] if len(answer) > 2 and answer[2] is not None \
                        else FeasibilityRejection.UNREACHABLE
                    kinds.append(kind)
                    continue
            varied = replace(grasp, pose=candidate_pose, pre_grasp_distance=distance,
                             roll=float(grasp.roll + offset[2]),
                             details=dict(grasp.details, perturbation=[float(v) for v in offset]))
            reason = 'feasible' if index == 0 else (
                f'feasible after varying approach by '
                f'{np.degrees(np.hypot(offset[0], offset[1])):.1f} deg and roll by '
                f'{np.degrees(offset[2]):.1f} deg')
            return FeasibilityResult(True, varied, reason, index + 1, reach_checks,
                                     tuple(float(v) for v in offset),
                                     time.perf_counter() - started, rejections, kinds)
        parts = []
        if last_collision:
            parts.append(f'collision ({last_collision})')
        if last_unreachable:
            parts.append(f'unreachable ({last_unreachable})')
        reason = (f'infeasible in all {len(rejections)} variations checked: '
                  + ' / '.join(parts)) if parts else 'infeasible'
        return FeasibilityResult(False, None, reason, len(rejections), reach_checks,
                                 duration=time.perf_counter() - started, rejections=rejections,
                                 rejection_kinds=kinds)


class PerceptionFeasibility:
    """``check(grasp, perception)`` for the loop: one CollisionScene per perception.

    ``perception`` is anything with ``object_points`` ((N, 3) world, m) and ``basket``
    (BasketModel or None); the octree is built once per perception object and reused for
    every hypothesis and variation checked against it.
    """

    def __init__(self, checker: FeasibilityChecker, octree_resolution: float,
                 hand_padding: float, cloud_contact_tolerance: int,
                 table_obstacle: bool = False) -> None:
        self.checker = checker
        self.table_obstacle = bool(table_obstacle)
        self.octree_resolution = float(octree_resolution)
        self.hand_padding = float(hand_padding)
        self.cloud_contact_tolerance = int(cloud_contact_tolerance)
        self._perception = None
        self._scene: Optional[CollisionScene] = None
        self.scene_build_time = 0.0

    def scene_for(self, perception) -> CollisionScene:
        """The collision scene of ``perception`` (built on first use)."""
        if self._scene is None or perception is not self._perception:
            started = time.perf_counter()
            table = getattr(perception, 'support_height', None) if self.table_obstacle \
                else None
            self._scene = CollisionScene(self.checker.hand, perception.basket,
                                         perception.object_points, self.octree_resolution,
                                         self.hand_padding, self.cloud_contact_tolerance,
                                         table_height=table)
            self._perception = perception
            self.scene_build_time = time.perf_counter() - started
        return self._scene

    def __call__(self, grasp: GraspCandidate, perception) -> FeasibilityResult:
        set_perception = getattr(self.checker.reachable, 'set_perception', None)
        if set_perception is not None:          # the motion-plan check: the perceived world
            set_perception(perception)
        return self.checker.check(grasp, self.scene_for(perception))


def feasibility_from_settings(settings, hand: HandGeometry,
                              reachable: Optional[ReachabilityCheck]) -> PerceptionFeasibility:
    """The loop's feasibility check configured from ExecutiveSettings.

    With ``check_reachability`` and ``reachability: plan`` the reachability check is the
    executive's own motion plan in its perceived world (:mod:`motion_check`) and
    ``reachable`` (the driver's check) is not used.
    """
    if settings.check_reachability and getattr(settings, 'reachability', 'driver') == 'plan':
        from bin_picking.executive.motion_check import MotionCheck
        from bin_picking.motion_planning import motion_settings_from
        motion = motion_settings_from(settings, straight_cloud_exempt='hand')
        reachable = MotionCheck(hand, motion, settings.motion_lift_height)
    checker = FeasibilityChecker(
        hand, settings.pre_grasp_distance, settings.path_step,
        settings.perturbation_approach_angle, settings.perturbation_roll_angle,
        settings.perturbation_steps, settings.max_variations, settings.max_reachability_checks,
        reachable if settings.check_reachability else None,
        settings.min_points_between_fingers)
    return PerceptionFeasibility(checker, settings.octree_resolution, settings.hand_padding,
                                 settings.cloud_contact_tolerance, settings.table_obstacle)
