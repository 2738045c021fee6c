"""Recovery pushes from the point cloud (issue 14 item 4): when no grasp is feasible.

When objects are seen but the planners return nothing feasible (or the failure memory
blocks every hypothesis), the loop asks the cell to push an object instead of giving up.
The push is designed from the observed object cloud and the detected basket only (no
ground truth):

1. the object cloud is split into clusters (26-connected voxels, as the object count);
2. each cluster's gap to the four basket walls is measured in the basket frame; clusters
   nearest a wall come first (they are the ones the planners cannot reach around), ties
   broken by the higher cluster;
3. for each cluster, the push goes horizontally away from its nearest wall (the wall's
   inward normal) and, as a second choice, from its centroid towards the basket centre;
   the hand (fingers closed) starts just behind the cluster on the wall side, its
   fingertips ``push_height`` above the floor (half the cluster's height, clipped), and
   pushes ``push_distance`` m past the cluster's near edge;
4. the hand's +x (finger width) points along the push, +z (approach) down, tilted by up to
   ``tilt`` rad towards the wall so that the palm leans away from it (an approach tilted
   away from the wall), when the upright hand does not fit between cluster and wall.

:func:`push_candidates` returns them best first; :class:`PushChecker` refuses those
whose hand hits the basket (at the start, on the descent, every centimetre of the push)
or the cloud (at the start and on the descent; the push itself is meant to touch it).
World frame, metres, radians. No rclpy.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from bin_picking.basket_model import BasketModel
from bin_picking.executive.scene_analysis import object_clusters
from bin_picking.hand_geometry import HandGeometry
from bin_picking.outcomes import FeasibilityRejection

WALLS = ('wall_x_neg', 'wall_x_pos', 'wall_y_neg', 'wall_y_pos')
# a to-centre push is added only when the cluster is this far from the basket centre (m)
# and its direction differs this much from the from-wall push (rad): otherwise the two
# pushes are the same motion and the second one only doubles the checks
TO_CENTRE_MIN_OFFSET = 0.02
TO_CENTRE_MIN_ANGLE = np.radians(20.0)
# a candidate starting within this distance (m) and direction angle (rad) of a push done
# in the run repeats it (the perception noise of one cluster's edges is below 1 cm)
REPEAT_RADIUS = 0.02
REPEAT_ANGLE = np.radians(30.0)
# the check of the swept push: one hand pose every PUSH_CHECK_STEP m (below the 15 mm
# finger width of the smallest hand, so no wall between two poses is missed)
PUSH_CHECK_STEP = 0.01
# the executive's pre_grasp_distance 0 means the driver's default: the descent of a push
# then is the driver's shipped pre_grasp_distance (config/robot_driver.yaml), m
DRIVER_PRE_GRASP_DISTANCE = 0.07
# m: a cluster this close to a second wall (of the other axis) is in a corner
CORNER_GAP = 0.04
# m: an edge push's finger centre lies this far inside the cluster's lateral edge
EDGE_INSET = 0.01
# m: the palm of a high push passes this far above the wall tops
PALM_OVER_WALL = 0.01
# m: a high push meets the cluster at least this far below its top
PUSH_MIN_CONTACT = 0.01
# m: a flat cluster wider than the stroke plus this in every direction is not pushed
WIDE_MARGIN = 0.005
# m: a targeted push (the object that keeps failing) pushes the cluster with a point
# horizontally this close to the target (a grasp TCP lies over its object's footprint)
TARGET_DISTANCE = 0.025


@dataclass
class PushCandidate:
    """One recovery push: the TCP pose where it starts, its direction and length."""

    pose: np.ndarray                 # 4x4 world_T_tcp at the start of the push
    direction: np.ndarray            # (3,) unit, horizontal, world
    distance: float                  # m of straight push
    opening: float                   # m between the pads during the push
    descent: float                   # m of straight approach down to the start
    cluster_centroid: np.ndarray     # (3,) world, of the pushed cluster
    cluster_points: int
    wall: str                        # the wall the cluster is nearest to
    wall_gap: float                  # m between the cluster and that wall
    tilt: float                      # rad, approach tilted towards the wall
    kind: str                        # 'from_wall' or 'to_centre'
    details: Dict = field(default_factory=dict)

    def to_dict(self) -> Dict:
        """JSON-ready description (for the attempt records)."""
        return dict(kind='push', pose=np.asarray(self.pose).tolist(),
                    direction=np.asarray(self.direction).tolist(),
                    distance=float(self.distance), opening=float(self.opening),
                    descent=float(self.descent),
                    cluster_centroid=np.asarray(self.cluster_centroid).tolist(),
                    cluster_points=int(self.cluster_points), wall=self.wall,
                    wall_gap=float(self.wall_gap), tilt=float(self.tilt), push_kind=self.kind)


@dataclass(frozen=True)
class PushSettings:
    """Tunables of the push design (from ExecutiveSettings ``recovery_*``)."""

    push_distance: float = 0.06      # m past the cluster's near edge
    push_clearance: float = 0.006    # m between the fingers and the cluster at the start
    min_push_height: float = 0.008   # m, fingertips above the floor
    max_push_height: float = 0.03
    descent: float = 0.07            # m of straight approach down to the start
    tilts: Tuple[float, ...] = (0.0, 0.35, 0.6)   # rad towards the wall
    cluster_voxel: float = 0.01
    cluster_min_points: int = 30
    max_clusters: int = 6
    wall_pushes: bool = True         # corner and along-the-wall pushes (see push_candidates)
    high_pushes: bool = True         # a push with the palm over the wall tops, when it fits
    flat_height: float = 0.025       # m: flat clusters wider than the stroke are not pushed


def clusters(points: np.ndarray, voxel: float, min_points: int) -> List[np.ndarray]:
    """The cloud's :func:`~bin_picking.executive.scene_analysis.object_clusters` (index
    arrays, largest first); none for a cloud too large to grid."""
    try:
        return object_clusters(points, voxel, min_points)
    except ValueError:
        return []


def push_pose(start: np.ndarray, direction: np.ndarray, tilt: float) -> np.ndarray:
    """4x4 world_T_tcp: +x along the horizontal ``direction``, +z (approach) down, tilted
    by ``tilt`` rad towards -direction (the palm leans along +direction); TCP at
    ``start``."""
    x_axis = np.array([direction[0], direction[1], 0.0], dtype=float)
    x_axis /= np.linalg.norm(x_axis)
    down = np.array([0.0, 0.0, -1.0])
    z_axis = np.cos(tilt) * down - np.sin(tilt) * x_axis
    x_tilted = np.cos(tilt) * x_axis + np.sin(tilt) * down
    y_axis = np.cross(z_axis, x_tilted)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = x_tilted, y_axis, z_axis
    pose[:3, 3] = start
    return pose


def is_flat_and_wide(local: np.ndarray, hand: HandGeometry, flat_height: float) -> bool:
    """Whether the cluster (M, 3) points in the basket frame (z above the floor, m) lies
    flat (top below ``flat_height`` m; 0 = never) and is wider than the hand's stroke
    (plus WIDE_MARGIN) in every horizontal direction (18 directions, 10 degrees apart): a
    plate lying flat, which no grasp from above can close across (docs/objects.md) and
    which a horizontal push only slides to another place where it lies flat again."""
    if flat_height <= 0 or float(local[:, 2].max()) >= flat_height:
        return False
    angles = np.radians(np.arange(0.0, 180.0, 10.0))
    axes = np.column_stack([np.cos(angles), np.sin(angles)])
    widths = np.ptp(local[:, :2] @ axes.T, axis=0)
    return bool(widths.min() > hand.max_opening + WIDE_MARGIN)


def _rotated_about_approach(pose: np.ndarray, angle: float) -> np.ndarray:
    """``pose`` rotated by ``angle`` rad about its own +z (the approach)."""
    if angle == 0.0:
        return pose
    rotation = np.eye(4)
    rotation[:2, :2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
    return pose @ rotation


def _push_heights(height: float, wall_height: float, hand: HandGeometry,
                  settings: PushSettings) -> List[float]:
    """Fingertip heights (m above the floor) of the pushes of a cluster ``height`` m tall:
    half its height (clipped to the settings' range) and, with ``high_pushes``, the height
    at which the palm passes over the wall tops (``wall_height`` m) when that still meets
    the cluster PUSH_MIN_CONTACT below its top."""
    low = float(np.clip(0.5 * height, settings.min_push_height, settings.max_push_height))
    heights = [low]
    if settings.high_pushes:
        over_walls = wall_height + PALM_OVER_WALL - hand.finger_length
        if over_walls > low + 0.005 and over_walls <= height - PUSH_MIN_CONTACT:
            heights.append(float(over_walls))
    return heights


def push_candidates(points: np.ndarray, basket: Optional[BasketModel], floor_height: float,
                    hand: HandGeometry, settings: PushSettings,
                    done: Sequence[Tuple[np.ndarray, np.ndarray]] = (),
                    target: Optional[np.ndarray] = None) -> List[PushCandidate]:
    """Recovery pushes for the (N, 3) world object ``points`` in ``basket`` (floor at
    ``floor_height`` m), best first (see the module docstring). ``done``: (start position,
    direction) of pushes already executed in this run; a candidate within REPEAT_RADIUS
    and REPEAT_ANGLE of one of them is left out (a push that moved nothing is not
    repeated). ``target`` (3,) world m: only the cluster with a point horizontally within
    TARGET_DISTANCE of it is pushed (the object that keeps failing), none when no cluster
    is that close.
    Without a basket there are no walls: no candidates."""
    if basket is None:
        return []
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    rotation = basket.pose[:3, :3]
    half = np.array([basket.inner_length / 2.0, basket.inner_width / 2.0])
    floor = float(basket.pose[2, 3]) if np.isfinite(basket.pose[2, 3]) else floor_height
    tip_offset = hand.pad_length / 2.0          # TCP to fingertips along the approach
    groups = clusters(points, settings.cluster_voxel, settings.cluster_min_points)
    if target is not None:
        target = np.asarray(target, dtype=float).reshape(3)
        near = [(float(np.min(np.linalg.norm(points[g, :2] - target[:2], axis=1))), g)
                for g in groups]
        near = [item for item in near if item[0] <= TARGET_DISTANCE]
        groups = [min(near, key=lambda item: item[0])[1]] if near else []
    ranked = []
    for group in groups[:max(settings.max_clusters, 1) * 3]:
        local = basket.to_local(points[group])
        if is_flat_and_wide(local, hand, settings.flat_height):
            continue
        low, high = local[:, :2].min(axis=0), local[:, :2].max(axis=0)
        gaps = np.array([low[0] + half[0], half[0] - high[0], low[1] + half[1],
                         half[1] - high[1]])
        nearest = int(np.argmin(gaps))
        top = float(local[:, 2].max())
        ranked.append((float(gaps[nearest]), -top, group, local, nearest, gaps))
    ranked.sort(key=lambda item: (round(item[0], 2), item[1]))
    inward_local = [np.array([1.0, 0.0]), np.array([-1.0, 0.0]), np.array([0.0, 1.0]),
                    np.array([0.0, -1.0])]
    candidates: List[PushCandidate] = []
    for gap, negative_top, group, local, nearest, gaps in ranked[:settings.max_clusters]:
        height = -negative_top
        centroid_local = local.mean(axis=0)
        inward = inward_local[nearest]
        # (kind, direction, lateral side of the contact: 0 the cluster's middle, +-1 its
        # edge on the +-lateral side, hand yaws about the approach)
        designs: List[Tuple[str, np.ndarray, float, Tuple[float, ...]]] = [
            ('from_wall', inward, 0.0, (0.0,))]
        to_centre = -centroid_local[:2]
        if np.linalg.norm(to_centre) > TO_CENTRE_MIN_OFFSET:
            to_centre = to_centre / np.linalg.norm(to_centre)
            if float(np.dot(to_centre, inward)) < np.cos(TO_CENTRE_MIN_ANGLE):
                designs.append(('to_centre', to_centre, 0.0, (0.0,)))
        if settings.wall_pushes:
            # a cluster in a corner: diagonally out of it
            across = 2 if nearest < 2 else 0          # the walls of the other axis
            second = across + int(gaps[across + 1] < gaps[across])
            if gaps[second] <= CORNER_GAP:
                diagonal = inward + inward_local[second]
                designs.append(('from_corner', diagonal / np.linalg.norm(diagonal), 0.0,
                                (0.0, np.pi / 2.0)))
            # along the wall, at the cluster's edge away from the wall (it turns about its
            # wall contact, its far end comes off the wall), both ways, the closed fingers
            # across or along the push
            tangent = np.array([-inward[1], inward[0]])
            # first the way towards the middle of the wall (away from the nearer corner)
            senses = (1.0, -1.0) if float(np.dot(tangent, -centroid_local[:2])) >= 0 \
                else (-1.0, 1.0)
            for sense in senses:
                along = sense * tangent
                # the lateral axis of a push is (-d_y, d_x): the side of the wall's
                # inward normal on it
                side = float(np.sign(np.dot(np.array([-along[1], along[0]]), inward)))
                designs.append(('along_wall', along, side, (0.0, np.pi / 2.0)))
        for kind, direction_local, side, yaws in designs:
            lateral_axis = np.array([-direction_local[1], direction_local[0]])
            lateral = local[:, :2] @ lateral_axis
            projection = local[:, :2] @ direction_local
            if side == 0.0:
                contact_lateral = 0.5 * (float(lateral.min()) + float(lateral.max()))
                band = np.ones(len(lateral), dtype=bool)
            else:
                edge = float(lateral.max()) if side > 0 else float(lateral.min())
                contact_lateral = edge - side * EDGE_INSET
                band = np.abs(lateral - contact_lateral) <= EDGE_INSET + hand.finger_width
            near_edge = float(projection[band].min())
            direction = rotation @ np.array([direction_local[0], direction_local[1], 0.0])
            direction[2] = 0.0
            direction /= np.linalg.norm(direction)
            for push_height in _push_heights(height, basket.wall_height, hand, settings):
                for yaw in yaws:
                    # the hand's extent along the push behind the TCP: the finger width
                    # (fingers across the push) or both closed fingers (along it)
                    reach = hand.finger_width / 2.0 if yaw == 0.0 else \
                        hand.finger_thickness + hand.min_opening / 2.0
                    behind = reach + settings.push_clearance
                    start_local_xy = (near_edge - behind) * direction_local \
                        + contact_lateral * lateral_axis
                    for tilt in settings.tilts:
                        # fingertips at push_height over the floor: the TCP is tip_offset
                        # above them along the (tilted) approach
                        tcp_height = push_height + tip_offset * np.cos(tilt)
                        start_local = np.array([start_local_xy[0], start_local_xy[1], 0.0])
                        start = basket.pose[:3, 3] + rotation @ start_local
                        start[2] = floor + tcp_height
                        # the fingertips lean towards the wall by tip_offset * sin(tilt):
                        # move the TCP inwards so that the tips stay behind the cluster
                        start = start + direction * tip_offset * np.sin(tilt)
                        if _repeats(start, direction, done):
                            continue
                        pose = _rotated_about_approach(push_pose(start, direction, tilt), yaw)
                        candidates.append(PushCandidate(
                            pose=pose, direction=direction,
                            distance=float(behind + settings.push_distance),
                            opening=hand.min_opening, descent=settings.descent,
                            cluster_centroid=points[group].mean(axis=0),
                            cluster_points=int(len(group)), wall=WALLS[nearest],
                            wall_gap=float(gap), tilt=float(tilt), kind=kind,
                            details=dict(cluster_height=height, push_height=push_height,
                                         yaw=float(yaw), edge=float(side))))
    return candidates


def _repeats(start: np.ndarray, direction: np.ndarray,
             done: Sequence[Tuple[np.ndarray, np.ndarray]]) -> bool:
    for position, previous in done:
        if np.linalg.norm(np.asarray(position)[:2] - start[:2]) < REPEAT_RADIUS \
                and float(np.dot(previous, direction)) > np.cos(REPEAT_ANGLE):
            return True
    return False


@dataclass
class PushCheck:
    """The verdict on one push candidate."""

    feasible: bool
    reason: str
    rejection: Optional[FeasibilityRejection] = None


class PushChecker:
    """Collision and motion checks of push candidates in one perception.

    ``scene_for(perception)`` gives the executive's CollisionScene (basket boxes, cloud
    octree; :class:`bin_picking.executive.feasibility.PerceptionFeasibility`);
    ``plan(candidate, perception) -> (feasible, message, rejection)`` is the motion check
    (None: collisions only).
    """

    def __init__(self, scene_for: Callable, plan: Optional[Callable] = None,
                 push_step: float = PUSH_CHECK_STEP) -> None:
        self.scene_for = scene_for
        self.plan = plan
        self.push_step = float(push_step)

    def __call__(self, candidate: PushCandidate, perception) -> PushCheck:
        scene = self.scene_for(perception)
        report = scene.sweep(candidate.pose, candidate.opening, candidate.descent)
        if report.collides:
            return PushCheck(False, f'push start: {report.describe()}', report.rejection)
        steps = max(1, int(np.ceil(candidate.distance / self.push_step)))
        for step in range(1, steps + 1):
            pose = candidate.pose.copy()
            pose[:3, 3] = pose[:3, 3] + candidate.direction * candidate.distance * step / steps
            hit = scene.basket_hit(pose, candidate.opening)
            if hit:
                return PushCheck(False, f'the push hits {hit} after '
                                 f'{candidate.distance * step / steps * 100:.0f} cm',
                                 FeasibilityRejection.COLLISION_BASKET)
        if self.plan is not None:
            feasible, message, rejection = self.plan(candidate, perception)
            if not feasible:
                return PushCheck(False, f'motion plan: {message}', rejection)
        return PushCheck(True, 'collision-free and planned' if self.plan else 'collision-free')


def push_settings_from(settings) -> PushSettings:
    """PushSettings from ExecutiveSettings (``recovery_*``, ``pre_grasp_distance``,
    ``cluster_*``); pre_grasp_distance 0 (the driver's default) gives
    DRIVER_PRE_GRASP_DISTANCE."""
    tilt = float(settings.recovery_max_tilt)
    tilts = (0.0,) if tilt <= 0 else (0.0, tilt / 2.0, tilt)
    return PushSettings(push_distance=float(settings.recovery_push_distance),
                        push_clearance=float(settings.recovery_push_clearance),
                        min_push_height=float(settings.recovery_min_push_height),
                        max_push_height=max(float(settings.recovery_push_height),
                                            float(settings.recovery_min_push_height)),
                        descent=float(settings.pre_grasp_distance)
                        or DRIVER_PRE_GRASP_DISTANCE, tilts=tilts,
                        cluster_voxel=float(settings.cluster_voxel),
                        cluster_min_points=int(settings.cluster_min_points),
                        max_clusters=int(settings.recovery_max_clusters),
                        wall_pushes=bool(settings.recovery_wall_pushes),
                        high_pushes=bool(settings.recovery_high_pushes),
                        flat_height=float(settings.recovery_flat_height))


@dataclass
class RecoveryStages:
    """What the loop needs for recovery pushes: ``design(perception, done, target=None)``
    -> candidates best first (``target``: a world point, only its object is pushed),
    ``check(candidate, perception)`` -> PushCheck, ``execute(candidate)`` -> the loop's
    ExecutionResult (raises DriverFailure like a grasp execution)."""

    design: Callable
    check: Callable
    execute: Callable


def recovery_stages(settings, hand: HandGeometry, feasibility, execute: Callable,
                    driver_check: Optional[Callable] = None) -> RecoveryStages:
    """Recovery stages on the loop's feasibility check ``feasibility`` (a
    PerceptionFeasibility: its collision scene, and its motion check when reachability is
    ``plan``; with ``reachability: driver``, ``driver_check(candidate)`` -> (feasible,
    message) asks the driver instead, None: collisions only)."""
    push_settings = push_settings_from(settings)

    def design(perception, done, target=None):
        return push_candidates(perception.object_points, perception.basket,
                               perception.support_height, hand, push_settings, done, target)

    motion = getattr(feasibility.checker, 'reachable', None)

    def planned(candidate, perception):
        motion.set_perception(perception)
        return motion.push(candidate)

    def driver_planned(candidate, perception):
        feasible, message = driver_check(candidate)
        return feasible, message, None if feasible else FeasibilityRejection.UNREACHABLE

    plan = None
    if settings.check_reachability and hasattr(motion, 'push'):
        plan = planned
    elif settings.check_reachability and driver_check is not None:
        plan = driver_planned
    return RecoveryStages(design, PushChecker(feasibility.scene_for, plan), execute)
