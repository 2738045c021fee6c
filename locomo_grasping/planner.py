"""LoCoMo grasp planner (Adjigble et al. 2018, Algorithm 1) for parallel-jaw hands.

Pure numpy/scipy, no ROS. A :class:`bin_picking.planning.GraspPlanner`: input a
:class:`~bin_picking.planning.PlanRequest` (an (N, 3) cloud, z up, m), output a
:class:`~bin_picking.planning.PlanResult` with ranked ``GraspCandidate`` in the cloud frame
(an empty result with the reason when no grasp is found).

Stages (each timed in ``PlanResult.stage_times``; 3-4 in ``pairing.py``, 5-6 in
``collision.py``):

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
   against an occupancy grid of all observed points, the basket's boxes and the request's
   support plane (table or floor, often removed from the cloud); stops
   once ``num_hypotheses`` collision-free grasps are ranked.
6. ``refine``: for the grasps returned, the fingers' stop positions from the raw points
   between the pads, an exact check that the open fingers hold no raw point, and
   non-maximum suppression.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Dict, Optional

import numpy as np
from scipy.spatial import cKDTree

from bin_picking.hand_geometry import HandGeometry, hand_profile
from bin_picking.planning import DEFAULT_APPROACH, PlanRequest, PlanResult, timed
from bin_picking.planning import validate_request

from .collision import HandCollision, PLANNER_NAME
from .completion import hidden_walls
from .contact import finger_model
from .features import compute_features, voxel_downsample
from .pairing import ContactPairing, Hypotheses
from .settings import LocomoSettings

MIN_TILT = np.radians(2.0)   # rad, smallest tilt allowance (a request for 0 gets this)
DENSE_CLOUD_POINTS = 80_000  # more raw points than this are reduced to half-voxel cubes


class NoGrasp(Exception):
    """Raised inside ``_plan`` for a valid request without a grasp; becomes an empty result."""


def _take(hypotheses: Hypotheses, index: np.ndarray) -> Hypotheses:
    """The hypotheses at ``index`` (in that order)."""
    return Hypotheses(**{field.name: getattr(hypotheses, field.name)[index]
                         for field in dataclasses.fields(Hypotheses)})


class LocomoPlanner(ContactPairing, HandCollision):
    """LoCoMo grasp planning with fixed settings and hand (reused across requests); a
    :class:`bin_picking.planning.GraspPlanner`."""

    name = PLANNER_NAME

    def __init__(self, settings: LocomoSettings, hand: Optional[HandGeometry] = None):
        self.settings = settings
        self.hand = hand if hand is not None else hand_profile(settings.hand_profile)
        if settings.min_pad_engagement >= self.hand.pad_length / 2:
            raise ValueError('min_pad_engagement must be below half the pad length '
                             f'({self.hand.pad_length / 2 * 1000:.0f} mm)')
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
    def plan(self, request: PlanRequest) -> PlanResult:
        """Ranked grasps for ``request`` (see :mod:`bin_picking.planning`): an empty result
        with the reason when no grasp is found, PlanningError for an unusable request."""
        started = time.perf_counter()
        request = validate_request(request, self.hand, self.settings.world_frame)
        times: Dict[str, float] = {}
        stats: Dict[str, int] = {}
        extras = {'points': np.zeros((0, 3)), 'point_probability': np.zeros(0),
                  'stats': stats}
        try:
            grasps = self._plan(request, started, times, extras)
            message = (f'{len(grasps)} grasps from {stats.get("collision_free", 0)} '
                       'collision-free hypotheses')
        except NoGrasp as reason:
            grasps, message = [], str(reason)
        return timed(PLANNER_NAME, started, PlanResult(PLANNER_NAME, grasps, message, times,
                                                       extras=extras))

    def _plan(self, request: PlanRequest, started: float, times: Dict[str, float],
              extras: Dict) -> list:
        s = self.settings
        stats = extras['stats']
        budget = request.time_budget or s.time_budget
        max_grasps = int(request.max_grasps or s.max_grasps)
        approach = (np.asarray(DEFAULT_APPROACH, dtype=np.float64) if request.approach is None
                    else np.asarray(request.approach, dtype=np.float64))
        max_tilt = s.max_tilt if request.max_tilt is None else float(request.max_tilt)
        # a contact line is never exactly perpendicular to the approach on real data
        max_tilt = max(max_tilt, MIN_TILT)
        stroke = self.hand.max_opening
        if request.opening:
            stroke = min(stroke, float(request.opening))
        region = request.region

        # 1. crop and down-sample -------------------------------------------------------
        tick = time.perf_counter()
        raw = request.points
        if raw.shape[0] > DENSE_CLOUD_POINTS:
            # a dense cloud (a high-resolution sensor, or several views) costs time in every
            # stage that works on the raw points (hidden walls, collisions, refinement) and
            # adds nothing at the scale of the fingers: one point per half-voxel cube
            raw, _ = voxel_downsample(raw, s.voxel_size / 2.0)
            stats['dense_cloud_reduced_to'] = int(raw.shape[0])
        if raw.shape[0] == 0:
            raise NoGrasp('no grasp found: the cloud is empty (no finite points)')
        in_region = np.ones(raw.shape[0], dtype=bool)
        if region is not None:
            in_region = region.contains(raw)
            if not in_region.any():
                raise NoGrasp(f'none of the {raw.shape[0]} points lies in the search region')
        reach = stroke + 2 * s.rho
        near = in_region if region is None else region.contains(raw, margin=reach)
        solid = raw
        support = request.support_height
        if s.complete_hidden_walls:
            walls = hidden_walls(raw, self._wall_cell(raw), s.wall_min_step,
                                 floor_height=support)
            stats['wall_points'] = int(walls.shape[0])
            if walls.shape[0]:
                solid = np.vstack([raw, walls])
                near = np.concatenate([near, region.contains(walls, reach)
                                       if region is not None
                                       else np.ones(walls.shape[0], dtype=bool)])
        voxels, counts = voxel_downsample(solid[near], s.voxel_size)
        extras['points'] = voxels
        expected_patch = self.finger.area / s.voxel_size ** 2
        stats['input_points'] = int(raw.shape[0])
        stats['voxels'] = int(voxels.shape[0])
        if voxels.shape[0] < expected_patch:
            raise NoGrasp(
                f'too few points: {voxels.shape[0]} after reducing to {s.voxel_size * 1000:.0f}'
                f' mm cubes, but one finger patch ({self.finger.width * 1000:.0f} x '
                f'{self.finger.length * 1000:.0f} mm) needs about {expected_patch:.0f}')
        times['downsample'] = time.perf_counter() - tick

        # 2. features ---------------------------------------------------------------------
        tick = time.perf_counter()
        viewpoint = self._viewpoint(request, raw)
        vertical = None
        if s.level_wall_normals and solid.shape[0] > raw.shape[0]:
            # voxels without an observed point are hidden wall only: vertical surfaces
            gap, _ = cKDTree(raw[near[:raw.shape[0]]]).query(
                voxels, k=1, distance_upper_bound=s.voxel_size)
            vertical = ~np.isfinite(gap)
            stats['wall_only_voxels'] = int(vertical.sum())
        features = compute_features(voxels, counts, s.rho, s.normal_radius, viewpoint,
                                    s.min_neighbours, s.free_space_reach, s.voxel_size,
                                    vertical=vertical)
        stats['valid_normals'] = int(features.valid.sum())
        if not features.valid.any():
            raise NoGrasp(f'no normals computable: none of the {voxels.shape[0]} points '
                          f'has {s.min_neighbours} neighbours on a surface within '
                          f'{s.normal_radius * 1000:.0f} mm (a sparse or line-like cloud)')
        times['features'] = time.perf_counter() - tick

        # 3. kinematic pairing of contact points (a 6-D k-d tree, not all N^2 pairs) ------
        tick = time.perf_counter()
        contact_index = self._contacts(features, approach, max_tilt, region, support)
        stats['contacts'] = int(contact_index.size)
        pairs = self._candidate_pairs(features, contact_index, approach, max_tilt, stroke,
                                      stats, observed=raw[near[:raw.shape[0]]],
                                      support_height=support)
        times['pairing'] = time.perf_counter() - tick
        extras['point_probability'] = self._point_probability(features)

        # 4. finger matching on the paired contacts, ranking -----------------------------
        tick = time.perf_counter()
        hypotheses = None
        if pairs is not None:
            hypotheses = self._rank(features, pairs, approach, max_tilt, stats, support,
                                    stroke)
        times['finger_matching'] = time.perf_counter() - tick
        if hypotheses is None:
            raise NoGrasp(self._no_grasp_message(
                features, 'no pair of finger poses satisfies the parallel-jaw kinematics '
                '(opposing contacts within the stroke and the friction cone, approach within '
                f'{np.degrees(max_tilt):.0f} deg of {np.round(approach, 2).tolist()}, C_i >= '
                f'{s.min_finger_probability})'))

        # 5. collisions -------------------------------------------------------------------
        tick = time.perf_counter()
        floor = float(support) if support is not None and s.support_obstacle else None
        shared: Dict = {}
        free = self._collision_free(hypotheses, solid, stroke, request.basket,
                                    started, budget, stats, support_height=floor,
                                    finger_margin=0.0, shared=shared)
        # with a finger margin: of the best ``finger_margin_hypotheses`` free with the
        # exact fingers, those the grown fingers clear too are refined first, all the exact
        # fingers' free ones only when these give no grasp (a preference: in clutter a
        # neighbour within the margin may be all there is)
        candidates = [free]
        if s.finger_margin > 0 and free.size:
            local: Dict[str, int] = {}
            best = free[:s.finger_margin_hypotheses]
            keep = self._collision_free(_take(hypotheses, best), solid, stroke,
                                        request.basket, started, budget, local,
                                        support_height=floor, shared=shared,
                                        fingers_only=True)
            stats['finger_margin_free'] = int(keep.size)
            if keep.size:
                candidates = [best[keep], free]
            else:
                stats['finger_margin_dropped'] = 1
        times['collision'] = time.perf_counter() - tick
        if free.size == 0:
            reason = (f'all {stats.get("collision_checked", 0)} kinematically feasible '
                      'grasps collide with the observed cloud or the basket'
                      + (' (time budget reached)' if stats.get('budget_exhausted') else ''))
        else:
            # 6. refine the returned grasps on the raw points ------------------------------
            tick = time.perf_counter()
            for number, chosen in enumerate(candidates):
                if number:
                    stats['finger_margin_dropped'] = 1
                grasps = self._refine(hypotheses, chosen, features, solid, stroke, approach,
                                      max_grasps, request.basket)
                if grasps:
                    break
            times['refine'] = time.perf_counter() - tick
            if grasps:
                return grasps
            reason = ('every collision-free hypothesis failed the exact check of the open '
                      'fingers against the raw points')

        # 7. fallback: closing axes turned in the vertical plane, depths fitted ------------
        fallback = self._fallback(features, pairs, approach, max_tilt, stroke, solid,
                                  request, floor, started, budget, max_grasps, times, stats)
        if fallback:
            return fallback
        if 'fallback_hypotheses' in stats:
            reason += (f'; so do all {stats.get("fallback_collision_checked", 0)} with the '
                       'closing axis turned by up to '
                       f'{np.degrees(max(s.fallback_closing_tilts, default=0.0)):.0f} deg'
                       + (' or the finger depth fitted to the support'
                          if s.fallback_fit_depth and floor is not None else ''))
        raise NoGrasp(self._no_grasp_message(features, reason))

    def _fallback(self, features, pairs, approach: np.ndarray, max_tilt: float,
                  stroke: float, solid: np.ndarray, request: PlanRequest,
                  floor: Optional[float], started: float, budget: float, max_grasps: int,
                  times: Dict[str, float], stats: Dict) -> list:
        """Grasps from the second hypothesis set, for a request whose first set gave none
        (every hypothesis collided or failed the exact check): the same pairs with their
        closing axes turned by ``fallback_closing_tilts`` (:meth:`_tilted_pairs`: one finger
        higher, the palm leaning away from a wall beside the object) and, with
        ``fallback_fit_depth`` and a support height, every axis (turned or not) with its
        finger depth fitted to the support (:meth:`_fit_depths`). Empty when off or when
        it finds nothing; its counts go to ``stats`` as ``fallback_*``. Cloud frame, m."""
        s = self.settings
        fit = bool(s.fallback_fit_depth and floor is not None)
        if not any(t > 0 for t in s.fallback_closing_tilts) and not fit:
            return []
        tick = time.perf_counter()
        turned = self._tilted_pairs(features, pairs, approach, max_tilt,
                                    s.fallback_closing_tilts, include_untilted=fit)
        local: Dict[str, int] = {}
        hypotheses = None
        if turned is not None:
            # finer axis bins: the turned axes of one pair differ by less than 0.2 per
            # component and must not be merged into one hypothesis
            hypotheses = self._rank(features, turned, approach, max_tilt, local,
                                    floor, stroke, fit_depths=fit, axis_cell=0.1)
        stats['fallback_hypotheses'] = int(local.get('distinct_hypotheses', 0))
        grasps: list = []
        if hypotheses is not None:
            free = self._collision_free(hypotheses, solid, stroke, request.basket, started,
                                        budget, local, support_height=floor)
            if free.size:
                grasps = self._refine(hypotheses, free, features, solid, stroke, approach,
                                      max_grasps, request.basket)
        stats['fallback_collision_checked'] = int(local.get('collision_checked', 0))
        stats['fallback_collision_free'] = int(local.get('collision_free', 0))
        stats['fallback_grasps'] = len(grasps)
        times['fallback'] = time.perf_counter() - tick
        return grasps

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

    def _viewpoint(self, request: PlanRequest, points: np.ndarray) -> np.ndarray:
        """Camera position (m) the normals face: the request's, else the setting (absolute,
        or relative to the cloud centroid)."""
        if request.viewpoint is not None:
            return np.asarray(request.viewpoint, dtype=np.float64).reshape(3)
        viewpoint = np.asarray(self.settings.viewpoint, dtype=np.float64)
        return points.mean(axis=0) + viewpoint if self.settings.viewpoint_relative \
            else viewpoint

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
