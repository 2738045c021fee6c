"""LoCoMo grasp planner (Adjigble et al. 2018, Algorithm 1) for parallel-jaw hands.

Pure numpy/scipy, no ROS. Input: an (N, 3) cloud in any right-handed frame (m), z up for
the default approach; output: ranked ``bin_picking.grasp.GraspCandidate`` in that frame.

Stages (each timed in ``PlanResult.stage_times``):

1. ``downsample``: crop to the search region (plus the hand's reach), voxel grid.
2. ``features``: normals towards the viewpoint and zero-moment shifts (``features.py``).
3. ``finger_matching``: finger poses around each contact point (K approach angles about the
   normal, optional depth offsets), each scored with the LoCoMo probability integrated over
   the pad, C_i (eq. 7, ``contact.py``).
4. ``pairing``: the parallel-jaw kinematics: pairs of contacts closer than the stroke whose
   normals both lie within the friction cone of the line joining them (a k-d tree returns
   only pairs within the stroke, never all N^2), approach directions sampled about the
   closing axis within the allowed tilt, ranked by R = k * prod C_i^w_i (eq. 6) with
   k = cos(tilt)^tilt_exponent (a preference for the requested approach).
5. ``collision``: best first, the open fingers and the palm, swept back to the pre-grasp,
   against an occupancy grid of all observed points and against the basket's boxes; stops
   once ``num_hypotheses`` collision-free grasps are ranked.
6. ``refine``: for the grasps returned, the fingers' stop positions from the raw points
   between the pads, an exact check that the open fingers hold no raw point, and
   non-maximum suppression.
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np
from scipy.spatial import cKDTree

from bin_picking.basket_model import BasketModel
from bin_picking.grasp import GraspCandidate, PlanningError
from bin_picking.hand_geometry import HandGeometry, OrientedBox, hand_profile
from bin_picking.settings import load_settings, setting

from .completion import hidden_walls
from .contact import expected_points_on_pad, finger_model, finger_pose_probabilities
from .contact import locomo_probability
from .features import compute_features, tangent_bases, voxel_downsample
from .geometry import boxes_overlap, DistanceGrid, inscribed_spheres, sphere_cover
from .geometry import spheres_clear

NODE_NAME = 'locomo_grasp_planner'
PLANNER_NAME = 'locomo'
MIN_TILT = np.radians(2.0)   # rad, smallest tilt allowance (a request for 0 gets this)


def _row_keys(rows: np.ndarray) -> np.ndarray:
    """One int64 per row of a 2-D integer array, equal exactly when the rows are equal
    (mixed radix over each column's range; falls back to row ranks when that overflows)."""
    rows = np.asarray(rows, dtype=np.int64)
    if rows.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    low = rows.min(axis=0)
    span = rows.max(axis=0) - low + 1
    if float(np.prod(span.astype(np.float64))) >= 2.0 ** 62:
        return np.unique(rows, axis=0, return_inverse=True)[1].ravel().astype(np.int64)
    strides = np.cumprod(np.r_[1, span[:0:-1]])[::-1]
    return (rows - low) @ strides


@dataclass(frozen=True)
class LocomoSettings:
    """Tunables of the LoCoMo planner; defaults in config/locomo_grasp_planner.yaml."""

    hand_profile: str = setting('hand model from bin_picking.hand_geometry',
                                choices=('pg70', 'sensorhand'))
    voxel_size: float = setting('m, voxel grid the cloud is reduced to before features',
                                0.001, 0.05)
    normal_radius: float = setting('m, radius of the PCA neighbourhood for normals',
                                   0.002, 0.1)
    rho: float = setting('m, radius of the zero-moment shift ball (rho, eq. 1)', 0.002, 0.1)
    sigma_normal: float = setting('m, Gaussian standard deviation of the shift error along '
                                  'the normal (sqrt of Sigma[0,0], eq. 4)', 1e-5, 0.1)
    sigma_tangential: float = setting('m, Gaussian standard deviation of the shift error in '
                                      'the tangent plane (sqrt of Sigma[1,1], eq. 4)',
                                      1e-5, 0.1)
    finger_distance: float = setting('m, object points within this distance of the pad face '
                                     'count for C_i (d in Algorithm 1)', 0.0005, 0.05)
    contact_spacing: float = setting('m, spacing of the contact points finger poses are '
                                     'sampled around (sampling density)', 0.001, 0.05)
    finger_angles: int = setting('finger poses per contact point (approach angles about the '
                                 'normal over 180 deg, 360 deg with depth offsets)', 1, 64)
    depth_offsets: Tuple[float, ...] = setting(
        'm, contact positions along the pad from its centre towards the fingertip that are '
        'tried (0 = pad centre on the contact)', -0.05, 0.05)
    approach_step: float = setting('rad, step of the approach directions sampled about the '
                                   'closing axis', 0.01, 3.2)
    friction_angle: float = setting('rad, half angle of the friction cone the contact '
                                    'normals must lie in', 0.0, 1.5)
    min_finger_probability: float = setting('C_i below which a finger pose is not paired',
                                            0.0, 1.0, dynamic=True)
    finger_weights: Tuple[float, ...] = setting('w_i of eq. 6 (two values, summing to 1)',
                                                0.0, 1.0)
    tilt_exponent: float = setting('k = cos(tilt)^tilt_exponent in eq. 6 (0: the paper\'s '
                                   'pure ranking)', 0.0, 20.0, dynamic=True)
    antipodal_exponent: float = setting('k also has (cos a_1 cos a_2)^antipodal_exponent, a_i '
                                        'the angle between contact normal and closing axis',
                                        0.0, 20.0, dynamic=True)
    max_tilt: float = setting('rad, largest angle between approach and the requested '
                              'direction when the request does not say', 0.0, 3.1416, dynamic=True)
    finger_clearance: float = setting('m, added on each side of the contact width to get '
                                      'the opening before closing', 0.0, 0.03)
    min_grasp_width: float = setting('m, smallest contact width considered', 0.0, 0.1)
    pre_grasp_distance: float = setting('m, pre-grasp pose back along the approach (the '
                                        'swept volume checked for collisions)', 0.0, 0.3)
    check_approach_sweep: bool = setting('check the hand swept from pre-grasp to grasp')
    collision_voxel: float = setting('m, occupancy grid cube of the observed cloud for '
                                     'collision checks', 0.001, 0.05)
    palm_sample_spacing: float = setting('m, sample spacing of the palm volume (checked on '
                                         'a grid dilated by one cube)', 0.002, 0.05)
    hypothesis_bin: float = setting('m, hypotheses with the TCP in the same cube and similar '
                                    'axes are one (the best is kept; 0: keep all)', 0.0, 0.05)
    threads: int = setting('threads for the collision checks (2 on a 2-core machine)', 1, 64)
    num_hypotheses: int = setting('collision-free hypotheses to rank before stopping',
                                  1, 100000, dynamic=True)
    max_grasps: int = setting('grasps returned when the request does not say', 1, 1000,
                              dynamic=True)
    nms_distance: float = setting('m, returned grasps closer than this (TCP) with a similar '
                                  'approach are suppressed (0: off)', 0.0, 0.2, dynamic=True)
    time_budget: float = setting('s, planning time when the request does not say: past it '
                                 'the collision checks stop once a grasp is found', 0.01,
                                 600.0, dynamic=True)
    viewpoint: Tuple[float, ...] = setting('m, camera position normals face (x, y, z)',
                                           -100.0, 100.0)
    viewpoint_relative: bool = setting('viewpoint is an offset from the cloud centroid')
    free_space_reach: float = setting('m, flip normals whose ray meets the object\'s far side '
                                      'within this distance while the opposite ray is free '
                                      '(complete/stitched clouds; 0: viewpoint only)',
                                      0.0, 0.5)
    min_neighbours: int = setting('points in the normal ball for a valid normal', 3, 1000)
    complete_hidden_walls: bool = setting('add the side walls a height map implies below '
                                          'observed tops (single views; needs z up)')
    wall_min_step: float = setting('m, height step between neighbouring cells that makes a '
                                   'hidden wall', 0.001, 0.5)
    request_queue_length: int = setting('plan_grasps requests that may wait behind the one being '
                                        'planned; more are refused as busy at once', 0, 8,
                                        dynamic=True)


def default_settings(**overrides) -> LocomoSettings:
    """Settings from config/locomo_grasp_planner.yaml with ``overrides`` applied."""
    return load_settings(LocomoSettings, NODE_NAME, overrides)


@dataclass
class GraspRequest:
    """What the caller asks for (cloud frame, m, rad); None means the planner's setting.

    search_region: contacts must lie in this box (collisions use the whole cloud);
    approach: unit vector the approach must stay within ``max_tilt`` of (default straight
    down); gripper_opening: the stroke to plan for (<= the hand's); basket: obstacle boxes;
    viewpoint: camera position normals face (overrides the setting).
    """

    search_region: Optional[OrientedBox] = None
    approach: Optional[np.ndarray] = None
    max_tilt: Optional[float] = None
    gripper_opening: Optional[float] = None
    max_grasps: Optional[int] = None
    time_budget: Optional[float] = None
    basket: Optional[BasketModel] = None
    viewpoint: Optional[np.ndarray] = None


@dataclass
class PlanResult:
    """Grasps (best first) and what it took to find them.

    points / point_probability: the down-sampled cloud and, per point, the best C_i of the
    finger poses around it (0 where no finger pose was evaluated), for Fig. 1-like displays.
    """

    grasps: List[GraspCandidate]
    stage_times: Dict[str, float]
    stats: Dict[str, int]
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    point_probability: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass
class _Hypotheses:
    """Ranked grasp hypotheses (all arrays of length H)."""

    first: np.ndarray        # contact index of the -y finger
    second: np.ndarray       # contact index of the +y finger
    centre: np.ndarray       # (H, 3) TCP
    rotation: np.ndarray     # (H, 3, 3) columns x, y (closing), z (approach)
    width: np.ndarray        # contact width, m
    probability: np.ndarray  # (H, 2) C_i of both fingers
    ranking: np.ndarray      # R of eq. 6 with k = 1
    score: np.ndarray        # R * k
    tilt: np.ndarray


class LocomoPlanner:
    """LoCoMo grasp planning with fixed settings and hand (reused across requests)."""

    def __init__(self, settings: LocomoSettings, hand: Optional[HandGeometry] = None):
        if len(settings.finger_weights) != 2 or abs(sum(settings.finger_weights) - 1) > 1e-6:
            raise ValueError('finger_weights must be two values summing to 1, got '
                             f'{list(settings.finger_weights)}')
        if len(settings.viewpoint) != 3:
            raise ValueError(f'viewpoint must have 3 values, got {list(settings.viewpoint)}')
        if not settings.depth_offsets:
            raise ValueError('depth_offsets needs at least one value (0.0: pad centre)')
        self.settings = settings
        self.hand = hand if hand is not None else hand_profile(settings.hand_profile)
        if max(abs(d) for d in settings.depth_offsets) >= self.hand.pad_length / 2:
            raise ValueError('depth_offsets must stay within half the pad length '
                             f'({self.hand.pad_length / 2 * 1000:.0f} mm)')
        self.finger = finger_model(self.hand, settings.rho,
                                   spacing=min(0.001, settings.voxel_size / 2))
        span = np.pi if all(d == 0 for d in settings.depth_offsets) else 2 * np.pi
        self.angle_span = span
        self.angles = np.arange(settings.finger_angles) * span / settings.finger_angles
        self.depth_offsets = np.asarray(settings.depth_offsets, dtype=np.float64)

    # ------------------------------------------------------------------------------------
    def plan(self, points: np.ndarray, request: Optional[GraspRequest] = None) -> PlanResult:
        """Ranked grasps on ``points`` (N, 3, m); raises PlanningError for unusable input."""
        started = time.perf_counter()
        request = request or GraspRequest()
        s = self.settings
        budget = s.time_budget if not request.time_budget else float(request.time_budget)
        max_grasps = int(request.max_grasps or s.max_grasps)
        times: Dict[str, float] = {}
        stats: Dict[str, int] = {}
        approach = self._approach(request)
        max_tilt = s.max_tilt if request.max_tilt is None or request.max_tilt < 0 \
            else float(request.max_tilt)
        # a contact line is never exactly perpendicular to the approach on real data
        max_tilt = max(max_tilt, MIN_TILT)
        stroke = self.hand.max_opening
        if request.gripper_opening:
            if request.gripper_opening <= 0 or not np.isfinite(request.gripper_opening):
                raise PlanningError(f'gripper opening must be positive, got '
                                    f'{request.gripper_opening}')
            stroke = min(stroke, float(request.gripper_opening))

        # 1. crop and down-sample -------------------------------------------------------
        tick = time.perf_counter()
        raw = self._validated(points)
        in_region = np.ones(raw.shape[0], dtype=bool)
        if request.search_region is not None:
            in_region = request.search_region.contains(raw)
            if not in_region.any():
                raise PlanningError(f'none of the {raw.shape[0]} points lies in the search '
                                    'region')
        reach = stroke + 2 * s.rho
        near = in_region if request.search_region is None else \
            request.search_region.contains(raw, margin=reach)
        solid = raw
        if s.complete_hidden_walls:
            walls = hidden_walls(raw, self._wall_cell(raw), s.wall_min_step)
            stats['wall_points'] = int(walls.shape[0])
            if walls.shape[0]:
                solid = np.vstack([raw, walls])
                near = np.concatenate([near, request.search_region.contains(walls, reach)
                                       if request.search_region is not None
                                       else np.ones(walls.shape[0], dtype=bool)])
        voxels, counts = voxel_downsample(solid[near], s.voxel_size)
        expected_patch = self.finger.area / s.voxel_size ** 2
        stats['input_points'] = int(raw.shape[0])
        stats['voxels'] = int(voxels.shape[0])
        if voxels.shape[0] < expected_patch:
            raise PlanningError(
                f'too few points: {voxels.shape[0]} after reducing to {s.voxel_size * 1000:.0f}'
                f' mm cubes, but one finger patch ({self.finger.width * 1000:.0f} x '
                f'{self.finger.length * 1000:.0f} mm) needs about {expected_patch:.0f}')
        times['downsample'] = time.perf_counter() - tick

        # 2. features ---------------------------------------------------------------------
        tick = time.perf_counter()
        viewpoint = self._viewpoint(request, raw)
        features = compute_features(voxels, counts, s.rho, s.normal_radius, viewpoint,
                                    s.min_neighbours, s.free_space_reach, s.voxel_size)
        stats['valid_normals'] = int(features.valid.sum())
        if not features.valid.any():
            raise PlanningError(f'no normals computable: none of the {voxels.shape[0]} points '
                                f'has {s.min_neighbours} neighbours on a surface within '
                                f'{s.normal_radius * 1000:.0f} mm (a sparse or line-like '
                                'cloud)')
        times['features'] = time.perf_counter() - tick

        # 3. kinematic pairing of contact points (a 6-D k-d tree, not all N^2 pairs) ------
        tick = time.perf_counter()
        contact_index = self._contacts(features, approach, max_tilt, request.search_region)
        stats['contacts'] = int(contact_index.size)
        pairs = self._candidate_pairs(features, contact_index, approach, max_tilt, stroke,
                                      stats)
        times['pairing'] = time.perf_counter() - tick
        point_probability = self._point_probability(features)

        # 4. finger matching on the paired contacts, ranking -----------------------------
        tick = time.perf_counter()
        hypotheses = None
        if pairs is not None:
            hypotheses = self._rank(features, pairs, approach, max_tilt, stats)
        times['finger_matching'] = time.perf_counter() - tick
        if hypotheses is None:
            raise PlanningError(self._no_grasp_message(
                features, 'no pair of finger poses satisfies the parallel-jaw kinematics '
                '(opposing contacts within the stroke and the friction cone, approach within '
                f'{np.degrees(max_tilt):.0f} deg of {np.round(approach, 2).tolist()}, C_i >= '
                f'{s.min_finger_probability})'))

        # 5. collisions -------------------------------------------------------------------
        tick = time.perf_counter()
        free = self._collision_free(hypotheses, solid, stroke, request.basket,
                                    started, budget, stats)
        times['collision'] = time.perf_counter() - tick
        if free.size == 0:
            raise PlanningError(self._no_grasp_message(
                features, f'all {stats.get("collision_checked", 0)} kinematically feasible '
                'grasps collide with the observed cloud or the basket'
                + (' (time budget reached)' if stats.get('budget_exhausted') else '')))

        # 6. refine the returned grasps on the raw points ----------------------------------
        tick = time.perf_counter()
        grasps = self._refine(hypotheses, free, features, solid, stroke, approach, max_grasps)
        times['refine'] = time.perf_counter() - tick
        times['total'] = time.perf_counter() - started
        if not grasps:
            raise PlanningError(self._no_grasp_message(
                features, 'every collision-free hypothesis failed the exact check of the open '
                'fingers against the raw points'))
        return PlanResult(grasps=grasps, stage_times=times, stats=stats, points=voxels,
                          point_probability=point_probability)

    # ------------------------------------------------------------------------------------
    def _wall_cell(self, points: np.ndarray) -> float:
        """Height-map cell for the hidden walls: the voxel size, or 3.5 times the median
        horizontal nearest-neighbour distance when the cloud is sparser (about twice the mean
        spacing: empty cells would make walls)."""
        rng = np.random.default_rng(0)
        sample = points[rng.choice(len(points), size=min(len(points), 2000), replace=False)]
        if len(sample) < 3:
            return self.settings.voxel_size
        tree = cKDTree(points[:, :2])
        distance, _ = tree.query(sample[:, :2], k=2)
        return float(max(self.settings.voxel_size, 3.5 * np.median(distance[:, 1])))

    @staticmethod
    def _validated(points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, dtype=np.float64)
        if points.size == 0:
            raise PlanningError('the cloud is empty')
        if points.ndim != 2 or points.shape[1] != 3:
            raise PlanningError(f'the cloud must be an (N, 3) array, got shape {points.shape}')
        finite = np.isfinite(points).all(axis=1)
        if not finite.any():
            raise PlanningError(f'none of the {points.shape[0]} points is finite')
        return points[finite]

    @staticmethod
    def _approach(request: GraspRequest) -> np.ndarray:
        if request.approach is None:
            return np.array([0.0, 0.0, -1.0])
        approach = np.asarray(request.approach, dtype=np.float64).reshape(3)
        norm = np.linalg.norm(approach)
        if not np.isfinite(norm):
            raise PlanningError(f'approach vector is not finite: {approach.tolist()}')
        if norm < 1e-9:
            return np.array([0.0, 0.0, -1.0])
        return approach / norm

    def _viewpoint(self, request: GraspRequest, points: np.ndarray) -> np.ndarray:
        if request.viewpoint is not None:
            return np.asarray(request.viewpoint, dtype=np.float64).reshape(3)
        viewpoint = np.asarray(self.settings.viewpoint, dtype=np.float64)
        return points.mean(axis=0) + viewpoint if self.settings.viewpoint_relative \
            else viewpoint

    def _contacts(self, features, approach: np.ndarray, max_tilt: float,
                  region: Optional[OrientedBox]) -> np.ndarray:
        """Indices of the points finger poses are sampled around (valid, usable, spaced)."""
        s = self.settings
        usable = features.valid.copy()
        if region is not None:
            usable &= region.contains(features.points)
        if max_tilt + s.friction_angle < np.pi / 2:
            # the closing axis is perpendicular to the approach and the normal within the
            # friction cone of it: normals too close to the approach can never pair
            limit = np.sin(max_tilt + s.friction_angle)
            usable &= np.abs(features.normals @ approach) <= limit + 1e-9
        candidates = np.flatnonzero(usable)
        if candidates.size == 0 or s.contact_spacing <= s.voxel_size:
            return candidates
        keys = np.floor((features.points[candidates] - features.points[candidates].min(axis=0))
                        / s.contact_spacing).astype(np.int64)
        _, first = np.unique(_row_keys(keys), return_index=True)
        return candidates[np.sort(first)]

    def _finger_probabilities(self, features, contact_index: np.ndarray) -> np.ndarray:
        """C_i of every finger pose: (contacts, angles, depth offsets)."""
        s = self.settings
        n_contacts = contact_index.size
        result = np.zeros((n_contacts, self.angles.size, self.depth_offsets.size))
        if n_contacts == 0:
            return result
        normals = features.normals[contact_index]
        first, second = tangent_bases(normals)
        expected = np.full(n_contacts, expected_points_on_pad(
            self.finger, features.neighbours, features.shift, features.valid, s.rho))
        return finger_pose_probabilities(
            features.points, features.shift_normal, features.shift_tangential,
            features.points[contact_index], normals, first, second, self.angles,
            self.finger, s.sigma_normal, s.sigma_tangential, s.finger_distance, expected,
            depth_offsets=self.depth_offsets)

    def _point_probability(self, features) -> np.ndarray:
        """Eq. 3 between each point and the pad's centre (Fig. 1 of the paper), 0 if invalid."""
        s = self.settings
        centre_normal, centre_tangential = self.finger.features_at(np.zeros(1), np.zeros(1))
        probability = locomo_probability(features.shift_normal + centre_normal[0],
                                         features.shift_tangential - centre_tangential[0],
                                         s.sigma_normal, s.sigma_tangential)
        return np.where(features.valid, probability, 0.0)

    def _candidate_pairs(self, features, contact_index: np.ndarray, approach: np.ndarray,
                         max_tilt: float, stroke: float, stats: Dict[str, int]
                         ) -> Optional[Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """Contact pairs the parallel jaw allows: (i, j, width, closing direction i -> j).

        Opposing contacts have n_i close to -n_j. Searching (p, lam * n) against
        (p, -lam * n) in one 6-D k-d tree with radius sqrt(2) * max width and
        lam = max width / (2 sin(friction angle)) returns every pair closer than the width
        whose normals oppose within twice the friction angle (|n_i + n_j| <= 2 sin(phi)),
        and few others; the exact cone test follows, vectorised.
        """
        s = self.settings
        if contact_index.size < 2:
            return None
        max_width = stroke - 2 * s.finger_clearance
        if max_width <= s.min_grasp_width:
            return None
        points = features.points[contact_index]
        normals = features.normals[contact_index]
        scale = max_width / (2 * max(np.sin(s.friction_angle), 1e-3))
        out = cKDTree(np.hstack([points, scale * normals]))
        back = cKDTree(np.hstack([points, -scale * normals]))
        found = out.sparse_distance_matrix(back, np.sqrt(2) * max_width, output_type='ndarray')
        i = found['i'].astype(np.intp)
        j = found['j'].astype(np.intp)
        upper = i < j
        i, j = i[upper], j[upper]
        stats['pairs_searched'] = int(i.size)
        gap = points[j] - points[i]
        width = np.linalg.norm(gap, axis=1)
        direction = gap / np.maximum(width, 1e-12)[:, None]
        cos_cone = np.cos(s.friction_angle)
        # n_i points away from j, n_j away from i (both outwards, within the cone)
        ok = (width >= max(s.min_grasp_width, 1e-6)) & (width <= max_width) \
            & (-np.einsum('ij,ij->i', normals[i], direction) >= cos_cone) \
            & (np.einsum('ij,ij->i', normals[j], direction) >= cos_cone)
        # the closing axis must allow an approach within max_tilt of the requested one
        lateral = np.sqrt(np.clip(1 - (direction @ approach) ** 2, 0, 1))
        ok &= lateral >= np.cos(max_tilt) - 1e-9
        stats['feasible_pairs'] = int(ok.sum())
        if not ok.any():
            return None
        return contact_index[i[ok]], contact_index[j[ok]], width[ok], direction[ok]

    def _rank(self, features, pairs, approach: np.ndarray, max_tilt: float,
              stats: Dict[str, int]) -> Optional[_Hypotheses]:
        """Finger matching on the paired contacts, approach sampling and eq. 6, best first."""
        s = self.settings
        first_point, second_point, width, direction = pairs
        used, inverse = np.unique(np.concatenate([first_point, second_point]),
                                  return_inverse=True)
        stats['matched_contacts'] = int(used.size)
        probability = self._finger_probabilities(features, used)
        i = inverse[:first_point.size]
        j = inverse[first_point.size:]
        best = probability.max(axis=(1, 2))
        usable = (best[i] >= s.min_finger_probability) & (best[j] >= s.min_finger_probability)
        if not usable.any():
            return None
        i, j, width, direction = i[usable], j[usable], width[usable], direction[usable]
        points = features.points[used]
        normals = features.normals[used]
        lateral = np.sqrt(np.clip(1 - (direction @ approach) ** 2, 0, 1))
        # approach directions about the closing axis: theta = 0 is the closest to ``approach``
        along = approach[None, :] - (direction @ approach)[:, None] * direction
        along_norm = np.linalg.norm(along, axis=1)
        fallback = np.cross(direction, np.where(np.abs(direction[:, :1]) < 0.9,
                                                [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]))
        e1 = np.where(along_norm[:, None] > 1e-6, along / np.maximum(along_norm, 1e-12)[:, None],
                      fallback / np.linalg.norm(fallback, axis=1, keepdims=True))
        e2 = np.cross(direction, e1)
        steps = max(1, int(round(2 * np.pi / s.approach_step)))
        thetas = (np.arange(steps) - steps // 2) * (2 * np.pi / steps)
        cos_tilt = np.cos(thetas)[None, :] * lateral[:, None]            # (P, M)
        allowed = cos_tilt >= np.cos(max_tilt) - 1e-9
        pair_id, theta_id = np.nonzero(allowed)
        if pair_id.size == 0:
            return None
        theta = thetas[theta_id]
        approach_h = np.cos(theta)[:, None] * e1[pair_id] + np.sin(theta)[:, None] * e2[pair_id]
        tilt = np.arccos(np.clip(cos_tilt[pair_id, theta_id], -1.0, 1.0))
        # finger-pose lookups: the approach's angle in each contact's tangent basis
        first_i, second_i = tangent_bases(normals[i[pair_id]])
        first_j, second_j = tangent_bases(normals[j[pair_id]])
        k_i = self._angle_index(approach_h, first_i, second_i)
        k_j = self._angle_index(approach_h, first_j, second_j)
        n_depth = self.depth_offsets.size
        pair_rep = np.repeat(pair_id, n_depth)
        depth_id = np.tile(np.arange(n_depth), pair_id.size)
        c_i = probability[i[pair_rep], np.repeat(k_i, n_depth), depth_id]
        c_j = probability[j[pair_rep], np.repeat(k_j, n_depth), depth_id]
        w_i, w_j = s.finger_weights
        ranking = np.power(c_i, w_i) * np.power(c_j, w_j)
        tilt_rep = np.repeat(tilt, n_depth)
        # k of eq. 6: a preference for the requested approach and for antipodal contacts
        antipodal = -np.einsum('ij,ij->i', normals[i], direction) \
            * np.einsum('ij,ij->i', normals[j], direction)
        score = ranking * np.power(np.cos(tilt_rep), s.tilt_exponent) \
            * np.power(np.clip(antipodal[pair_rep], 0.0, 1.0), s.antipodal_exponent)
        # keep only what the collision stage can use: the best few times num_hypotheses
        limit = min(score.size, max(50 * s.num_hypotheses, 20000))
        order = np.argpartition(-score, limit - 1)[:limit] if limit < score.size \
            else np.arange(score.size)
        order = order[np.argsort(-score[order], kind='stable')]
        order = order[score[order] > 0]
        stats['hypotheses'] = int(score.size)
        if order.size == 0:
            return None
        pair_rep, depth_id = pair_rep[order], depth_id[order]
        hyp = np.repeat(np.arange(pair_id.size), n_depth)[order]
        z_axis = approach_h[hyp]
        y_axis = direction[pair_rep]
        x_axis = np.cross(y_axis, z_axis)
        rotation = np.stack([x_axis, y_axis, z_axis], axis=2)
        midpoint = 0.5 * (points[i[pair_rep]] + points[j[pair_rep]])
        centre = midpoint - self.depth_offsets[depth_id][:, None] * z_axis
        # distinct hypotheses only: the best of each (TCP cube, approach, closing) bin
        distinct = self._distinct(centre, z_axis, y_axis)
        stats['distinct_hypotheses'] = int(distinct.size)
        keep = order[distinct]
        return _Hypotheses(first=used[i[pair_rep[distinct]]],
                           second=used[j[pair_rep[distinct]]], centre=centre[distinct],
                           rotation=rotation[distinct], width=width[pair_rep[distinct]],
                           probability=np.column_stack([c_i[keep], c_j[keep]]),
                           ranking=ranking[keep], score=score[keep], tilt=tilt_rep[keep])

    def _distinct(self, centre: np.ndarray, approach: np.ndarray, closing: np.ndarray
                  ) -> np.ndarray:
        """Indices (ascending) of the first hypothesis of each bin: TCP in cubes of
        ``hypothesis_bin`` m, approach and closing axis in cells of 0.2 per component."""
        size = self.settings.hypothesis_bin
        if size <= 0 or centre.shape[0] == 0:
            return np.arange(centre.shape[0])
        keys = np.hstack([np.floor(centre / size), np.floor(approach / 0.2),
                          np.floor(closing / 0.2)]).astype(np.int64)
        _, first = np.unique(_row_keys(keys), return_index=True)
        return np.sort(first)

    def _angle_index(self, approach: np.ndarray, first: np.ndarray, second: np.ndarray
                     ) -> np.ndarray:
        angle = np.arctan2(np.einsum('ij,ij->i', approach, second),
                           np.einsum('ij,ij->i', approach, first)) % self.angle_span
        step = self.angle_span / self.angles.size
        return np.rint(angle / step).astype(np.intp) % self.angles.size

    # ------------------------------------------------------------------------------------
    def _hand_boxes(self, opening: float, sweep: float) -> List[Tuple[np.ndarray, np.ndarray]]:
        """(centre, half extents) of palm and both open fingers, extended back by ``sweep``."""
        boxes = []
        for box in self.hand.collision_boxes(opening):
            centre = np.array(box.centre, dtype=np.float64)
            half = np.array(box.half_extents, dtype=np.float64)
            centre[2] -= sweep / 2
            half[2] += sweep / 2
            boxes.append((centre, half))
        return boxes

    def _collision_free(self, hyp: _Hypotheses, cloud: np.ndarray, stroke: float,
                        basket: Optional[BasketModel], started: float, budget: float,
                        stats: Dict[str, int]) -> np.ndarray:
        """Indices (into ``hyp``) of collision-free hypotheses, best first.

        The open fingers and the palm (each extended back to the pre-grasp pose when
        ``check_approach_sweep``) are covered by spheres; a hypothesis is free when every
        sphere centre is farther than its radius from the observed points (a distance
        transform of the cloud's voxel grid) and no hand box overlaps a basket box.
        """
        s = self.settings
        hand = self.hand
        sweep = s.pre_grasp_distance if s.check_approach_sweep else 0.0
        reach = float(np.linalg.norm([hand.palm_width, hand.palm_depth,
                                      hand.finger_length + hand.palm_height + sweep]))
        margin = 0.05    # beyond the largest sphere radius: farther points never matter
        lower = np.maximum(hyp.centre.min(axis=0) - reach, cloud.min(axis=0) - margin)
        upper = np.minimum(hyp.centre.max(axis=0) + reach, cloud.max(axis=0) + margin)
        nearby = cloud[np.all((cloud >= lower - margin) & (cloud <= upper + margin), axis=1)]
        voxel = s.collision_voxel
        while np.prod(np.floor((upper - lower) / voxel) + 1) > DistanceGrid.MAX_CELLS:
            voxel *= 1.5          # a huge planning volume: coarser but still bounded
        stats['collision_voxel_mm'] = int(round(voxel * 1000))
        grid = DistanceGrid(nearby, voxel, lower, upper)
        boxes = self._hand_boxes(0.0, sweep)
        palm_centres, palm_radius = sphere_cover(boxes[0][0], boxes[0][1],
                                                 s.palm_sample_spacing)
        # finger spheres relative to the finger box centre; the centre moves with the opening
        finger_half = boxes[1][1]
        finger_centres, finger_radius = sphere_cover((0.0, 0.0, 0.0), finger_half,
                                                     s.collision_voxel * 1.5)
        finger_z = boxes[1][0][2]
        # inscribed spheres: a point in one is certainly a collision (cheap early rejection)
        palm_inner, palm_inner_radius = inscribed_spheres(boxes[0][0], boxes[0][1])
        finger_inner, finger_inner_radius = inscribed_spheres((0.0, 0.0, 0.0), finger_half)
        finger_probe = finger_inner[np.linspace(0, len(finger_inner) - 1, 6).astype(int)]
        opening = np.minimum(hyp.width + 2 * s.finger_clearance, stroke)
        basket_boxes = basket.boxes() if basket is not None else []
        free: List[np.ndarray] = []
        found = checked = 0
        chunk = 1024

        def check(ids: np.ndarray) -> np.ndarray:
            rot, centre = hyp.rotation[ids], hyp.centre[ids]
            offset_y = opening[ids] / 2 + hand.finger_thickness / 2
            ok = np.ones(ids.size, dtype=bool)
            finger_origins = []
            for sign in (-1.0, 1.0):
                local = np.column_stack([np.zeros(ids.size), sign * offset_y,
                                         np.full(ids.size, finger_z)])
                finger_origins.append(centre + np.einsum('hij,hj->hi', rot, local))
            tests = [(finger_origins[0], finger_probe, finger_inner_radius),
                     (finger_origins[1], finger_probe, finger_inner_radius),
                     (finger_origins[0], finger_inner, finger_inner_radius),
                     (finger_origins[1], finger_inner, finger_inner_radius),
                     (centre, palm_inner, palm_inner_radius),
                     (finger_origins[0], finger_centres, finger_radius),
                     (finger_origins[1], finger_centres, finger_radius),
                     (centre, palm_centres, palm_radius)]
            for origin, sphere_centres, radius in tests:
                alive = np.flatnonzero(ok)
                if alive.size == 0:
                    break
                ok[alive] = spheres_clear(grid, rot[alive], origin[alive], sphere_centres,
                                          radius)
            alive = np.flatnonzero(ok)
            if alive.size and basket_boxes:
                ok[alive] = ~self._hits_basket(rot[alive], centre[alive], opening[ids][alive],
                                               sweep, basket_boxes)
            return ids[ok]

        # chunks in waves of ``threads`` (numpy releases the GIL in the gathers and
        # products); results are taken in rank order, so the outcome does not depend on it
        starts = list(range(0, hyp.score.size, chunk))
        workers = max(1, s.threads)
        pool = ThreadPoolExecutor(workers) if workers > 1 else None
        try:
            for wave in range(0, len(starts), workers):
                if time.perf_counter() - started > budget and found > 0:
                    stats['budget_exhausted'] = 1
                    break
                batch = [np.arange(start, min(start + chunk, hyp.score.size))
                         for start in starts[wave:wave + workers]]
                results = list(pool.map(check, batch)) if pool else [check(batch[0])]
                for ids, good in zip(batch, results):
                    checked += ids.size
                    free.append(good)
                    found += good.size
                    if found >= s.num_hypotheses:
                        break
                if found >= s.num_hypotheses:
                    break
        finally:
            if pool is not None:
                pool.shutdown()
        stats['collision_checked'] = int(checked)
        stats['collision_free'] = int(found)
        return np.concatenate(free) if free else np.zeros(0, dtype=np.intp)

    def _hits_basket(self, rot: np.ndarray, centre: np.ndarray, opening: np.ndarray,
                     sweep: float, basket_boxes: List[OrientedBox]) -> np.ndarray:
        """Whether palm or fingers (swept) overlap any basket box, per pose."""
        hit = np.zeros(rot.shape[0], dtype=bool)
        boxes = self._hand_boxes(0.0, sweep)
        for index, (c_local, h_local) in enumerate(boxes):
            local = np.tile(c_local, (rot.shape[0], 1))
            if index > 0:   # fingers: -y then +y, moved out by half the opening
                sign = -1.0 if index == 1 else 1.0
                local[:, 1] = sign * (opening / 2 + self.hand.finger_thickness / 2)
            world = centre + np.einsum('hij,hj->hi', rot, local)
            for obstacle in basket_boxes:
                hit |= boxes_overlap(world, rot, h_local, obstacle)
        return hit

    # ------------------------------------------------------------------------------------
    def _refine(self, hyp: _Hypotheses, free: np.ndarray, features, raw: np.ndarray,
                stroke: float, approach: np.ndarray, max_grasps: int) -> List[GraspCandidate]:
        """Exact finger positions and checks on the raw points for the returned grasps."""
        s = self.settings
        hand = self.hand
        tree = cKDTree(raw)
        reach = float(np.linalg.norm([hand.finger_width / 2, stroke / 2
                                      + hand.finger_thickness, hand.finger_length]))
        grasps: List[GraspCandidate] = []
        kept_centres: List[np.ndarray] = []
        kept_approaches: List[np.ndarray] = []
        cos_similar = np.cos(np.radians(20.0))
        for h in free:
            if len(grasps) >= max_grasps:
                break
            rotation, centre = hyp.rotation[h], hyp.centre[h]
            if s.nms_distance > 0 and kept_centres:
                # non-maximum suppression before the (costlier) exact check
                close = np.linalg.norm(np.asarray(kept_centres) - centre, axis=1) \
                    < s.nms_distance
                similar = np.asarray(kept_approaches) @ rotation[:, 2] > cos_similar
                if np.any(close & similar):
                    continue
            nearby = raw[tree.query_ball_point(centre, reach)]
            local = (nearby - centre) @ rotation
            opening = min(hyp.width[h] + 2 * s.finger_clearance, stroke)
            column = (np.abs(local[:, 0]) <= hand.finger_width / 2) \
                & (local[:, 2] >= hand.palm_face_z) & (local[:, 2] <= hand.fingertip_z) \
                & (np.abs(local[:, 1]) < opening / 2)
            if not column.any():
                continue
            low, high = local[column, 1].min(), local[column, 1].max()
            if low >= 0 or high <= 0:
                continue        # nothing on one side of the centre: no squeeze
            width = high - low
            opening = width + 2 * s.finger_clearance
            if opening > stroke + 1e-9 or width < s.min_grasp_width:
                continue
            shift = 0.5 * (low + high)
            centre = centre + shift * rotation[:, 1]
            local[:, 1] -= shift
            fingers = hand.finger_boxes(opening)
            if any(box.contains(local).any() for box in fingers):
                continue
            pose = np.eye(4)
            pose[:3, :3] = rotation
            pose[:3, 3] = centre
            kept_centres.append(hyp.centre[h])
            kept_approaches.append(rotation[:, 2])
            finger_points = np.stack([centre - width / 2 * rotation[:, 1],
                                      centre + width / 2 * rotation[:, 1]])
            first, second = hyp.first[h], hyp.second[h]
            roll = float(np.arctan2(rotation[1, 1], rotation[0, 1]))
            grasps.append(GraspCandidate(
                pose=pose, opening_width=float(opening), score=float(hyp.score[h]),
                planner=PLANNER_NAME, finger_points=finger_points, roll=roll,
                tilt=float(np.arccos(np.clip(rotation[:, 2] @ approach, -1, 1))),
                finger_contact_probability=(float(hyp.probability[h, 0]),
                                            float(hyp.probability[h, 1])),
                pre_grasp_distance=s.pre_grasp_distance,
                details={'ranking': float(hyp.ranking[h]),
                         'C': (float(hyp.probability[h, 0]), float(hyp.probability[h, 1])),
                         'contact_width': float(width),
                         'contacts': [features.points[first].tolist(),
                                      features.points[second].tolist()],
                         'contact_normals': [features.normals[first].tolist(),
                                             features.normals[second].tolist()]}))
        return grasps

    def _no_grasp_message(self, features, reason: str) -> str:
        """``reason``, plus what the cloud looked like when that is the likely cause."""
        valid = features.points[features.valid]
        if valid.shape[0] >= 3:
            centred = valid - valid.mean(axis=0)
            _, singular, _ = np.linalg.svd(centred, full_matrices=False)
            rms = singular[-1] / np.sqrt(valid.shape[0])
            if rms < max(self.settings.voxel_size, 0.003):
                return (f'no graspable surface: {reason}; all {valid.shape[0]} points lie on '
                        f'one plane (rms distance {rms * 1000:.1f} mm): a flat surface '
                        'offers no opposing contacts')
        return f'no graspable surface: {reason}'
