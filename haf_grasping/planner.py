"""The HAF grasp planner ("Empty the Basket", Section III): pure numpy/scipy, no ROS.

Pipeline for one request (all lengths in metres, angles in radians, poses in the cloud frame):

1. crop the cloud to the search region (plus one HAF window around it) and add the basket's
   walls as obstacle points when a basket is given;
2. for every tilt (0, 20, 40 degrees by default) and roll (0 ... 165 degrees in 15 degree steps;
   beta and beta + 180 degrees are the same parallel-jaw grasp at zero tilt) rotate the cloud
   into the grid frame G of that hand orientation (z_G = -approach, y_G = closing axis) and
   build the height grid above the support (``height_grid``), with cells scaled to the hand:
   cell = grid_resolution * opening / reference_opening, so the 14-cell HAF window always
   spans 1.4 hand openings;
3. evaluate the HA-Features through the integral image at every grid vertex inside the search
   region that has something under its centre, and classify them with the SVM (``svm``): the
   grasp classification grid (GCG, Fig. 7);
4. weight every positive vertex by its positive neighbours (eq. 6, Table I); the weight
   (normalised to [0, 1]), minus a small tilt penalty, ranks the vertices;
5. best first, turn vertices into grasp poses: the TCP goes ``grasp_depth`` below the top of
   what lies between the fingers, raised until the fingertips clear the heights under both
   finger footprints and the palm clears everything under it; then the observed points are
   checked against the open finger and palm boxes and the closing width is measured. The
   final score adds ``width_bonus`` x (1 - closed width / opening), which prefers closing
   across an object's narrow side among equally weighted grasps; nearby duplicates are
   suppressed. Grasp poses are transformed back to the cloud frame.
"""
from __future__ import annotations

import math
import time
from typing import List, Optional, Tuple

import numpy as np
from scipy.ndimage import correlate
from scipy.spatial import cKDTree

from bin_picking.basket_model import BasketModel
from bin_picking.grasp import GraspCandidate, PlanningError
from bin_picking.hand_geometry import HandGeometry
from bin_picking.haf_grasping.features import WINDOW, extract_windows
from bin_picking.haf_grasping.geometry import (HafGeometry, RollGrid, basket_wall_points,
                                               grid_frame_rotation, make_region_frame)
from bin_picking.haf_grasping.height_grid import integral_image
from bin_picking.haf_grasping.segments import ObjectSegments, segment_objects
from bin_picking.haf_grasping.settings import HafSettings
from bin_picking.haf_grasping.svm import HafModel, default_model_path
from bin_picking.planning import DEFAULT_APPROACH, PlanRequest, PlanResult
from bin_picking.planning import region_pose_and_size, timed, validate_request

PLANNER_NAME = 'haf'

# Table I of the paper: weights of the neighbours of a grasp hypothesis (GH, centre, 0).
# Printed with 9 columns along the grid's x (the finger-width direction, along which a good
# grasp area extends over the object's length) and 5 rows along the closing direction y.
TABLE_I = np.array([
    [0, 0, 1, 2, 3, 2, 1, 0, 0],
    [0, 0, 2, 3, 4, 3, 2, 0, 0],
    [1, 1, 3, 4, 0, 4, 3, 1, 1],
    [0, 0, 2, 3, 4, 3, 2, 0, 0],
    [0, 0, 1, 2, 3, 2, 1, 0, 0],
], dtype=np.float32)
NEIGHBOUR_KERNEL = TABLE_I.T.copy()          # (9 along x, 5 along y)
NEIGHBOUR_WEIGHT_SUM = float(TABLE_I.sum())  # 64


class HafPlanner(HafGeometry):
    """HAF grasp planner for one hand and one trained model (see the module docstring);
    a :class:`bin_picking.planning.GraspPlanner`."""

    name = PLANNER_NAME

    def __init__(self, settings: HafSettings, model: Optional[HafModel] = None,
                 hand: Optional[HandGeometry] = None):
        super().__init__(settings, hand)
        if model is None:
            path = settings.model_path or default_model_path()
            model = HafModel.load(path)
        self.model = model
        self.evaluator = model.evaluator()
        self.dtype = np.float32 if settings.svm_precision == 'float32' else np.float64

    # -- the request --------------------------------------------------------------------------
    def _prepare(self, request: PlanRequest):
        """Points, region centre (3,), region size (3,), base rotation B and approach of a
        validated request (cloud frame); None when the cloud has too few points."""
        settings = self.settings
        points = request.points
        if len(points) < settings.min_points:
            return None
        approach = (np.asarray(DEFAULT_APPROACH) if request.approach is None
                    else np.asarray(request.approach, dtype=float))
        if request.region is None:
            region_pose = np.eye(4)
            region_size = np.asarray(settings.default_region_size, dtype=float)
        else:
            region_pose, region_size = region_pose_and_size(request.region)
        base_rotation = make_region_frame(region_pose, approach)
        centre = region_pose[:3, 3]
        if np.all(region_size[:2] == 0):
            # the whole cloud: its extent in the base frame
            local = (points - centre) @ base_rotation
            low, high = local.min(axis=0), local.max(axis=0)
            centre = centre + base_rotation @ ((low + high) / 2.0)
            region_size = np.array([high[0] - low[0], high[1] - low[1], region_size[2]])
            region_size[:2] = np.maximum(region_size[:2], self.hand.max_opening * 0.2)
        if np.any(region_size[:2] > settings.max_region_extent):
            raise PlanningError(f'search region {region_size[:2].tolist()} m is larger than '
                                f'max_region_extent = {settings.max_region_extent} m')
        return points, centre, region_size, base_rotation, approach

    def plan(self, request: PlanRequest) -> PlanResult:
        """Ranked grasps for ``request`` (see :mod:`bin_picking.planning`): an empty result
        with a reason when nothing is found, PlanningError for an unusable request."""
        started = time.perf_counter()
        request = validate_request(request, self.hand, self.settings.world_frame)
        if self.settings.blas_threads > 0:
            from threadpoolctl import threadpool_limits
            with threadpool_limits(limits=self.settings.blas_threads, user_api='blas'):
                result = self._plan(request, started)
        else:
            result = self._plan(request, started)
        return timed(PLANNER_NAME, started, result)

    def _no_grasp(self, reason: str, stage_times) -> PlanResult:
        return PlanResult(PLANNER_NAME, [], 'no grasp found: ' + reason, dict(stage_times),
                          extras={'grids': [], 'evaluated_vertices': 0,
                                  'positive_vertices': 0})

    def _plan(self, request: PlanRequest, started: float) -> PlanResult:
        settings = self.settings
        timings = {'prepare': 0.0, 'grids': 0.0, 'features': 0.0, 'svm': 0.0,
                   'weighting': 0.0, 'refine': 0.0}
        prepared = self._prepare(request)
        if prepared is None:
            return self._no_grasp(f'the cloud has {len(request.points)} valid points; the '
                                  f'HAF planner needs at least {settings.min_points}', timings)
        points, centre, region_size, base_rotation, approach = prepared
        opening = self.opening_for(request.opening or 0.0)
        cell = self.cell_size_for(opening)
        window_extent = WINDOW * cell
        max_grasps = request.max_grasps or settings.max_grasps
        budget = request.time_budget or settings.time_budget
        max_tilt = math.radians(settings.max_tilt_deg)
        if request.max_tilt is not None:
            max_tilt = min(max_tilt, float(request.max_tilt))

        # crop: region (x, y in the base frame) plus one window; z extent if given
        margin = window_extent + 2 * cell + self.hand.palm_depth
        local = (points - centre) @ base_rotation
        keep = ((np.abs(local[:, 0]) <= region_size[0] / 2 + margin)
                & (np.abs(local[:, 1]) <= region_size[1] / 2 + margin))
        in_region = ((np.abs(local[:, 0]) <= region_size[0] / 2)
                     & (np.abs(local[:, 1]) <= region_size[1] / 2))
        if region_size[2] > 0:
            in_z = np.abs(local[:, 2]) <= region_size[2] / 2
            keep &= in_z
            in_region &= in_z
        if int(in_region.sum()) < settings.min_points:
            return self._no_grasp(
                f'the search region ({region_size[0]:.3f} x {region_size[1]:.3f} m around '
                f'{np.round(centre, 3).tolist()}) holds {int(in_region.sum())} cloud points; '
                f'at least {settings.min_points} are needed', timings)
        region_points = points[keep]
        support_point, support_normal = self._support(points[in_region], request.basket,
                                                      request.support_height)
        obstacle = region_points
        obstacle_only = np.zeros(len(region_points), dtype=bool)
        if request.basket is not None:
            walls = basket_wall_points(request.basket, settings.basket_point_spacing)
            wall_local = (walls - centre) @ base_rotation
            near = ((np.abs(wall_local[:, 0]) <= region_size[0] / 2 + margin)
                    & (np.abs(wall_local[:, 1]) <= region_size[1] / 2 + margin))
            obstacle = np.concatenate([region_points, walls[near]])
            obstacle_only = np.concatenate([obstacle_only, np.ones(int(near.sum()), bool)])
        timings['prepare'] = time.perf_counter() - started

        rolls = [math.radians(settings.roll_range_deg) * k / settings.roll_count
                 for k in range(settings.roll_count)]
        tilts = [math.radians(t) for t in settings.tilts_deg if abs(math.radians(t))
                 <= max_tilt + 1e-9]
        if not tilts:
            return self._no_grasp(f'no configured tilt {list(settings.tilts_deg)} deg is '
                                  f'within the allowed max tilt '
                                  f'{math.degrees(max_tilt):.1f} deg', timings)
        grids: List[RollGrid] = []
        truncated = False
        for tilt in tilts:
            for roll in rolls:
                if time.perf_counter() - started > budget and grids:
                    truncated = True
                    break
                world_r_g = grid_frame_rotation(base_rotation, roll, tilt)
                roll_grid = self._classify(obstacle, centre, world_r_g, region_size, cell,
                                           opening, support_point, support_normal,
                                           base_rotation, timings, roll, tilt,
                                           obstacle[obstacle_only])
                if roll_grid is not None:
                    grids.append(roll_grid)
            if truncated:
                break
        refine_started = time.perf_counter()
        segments = None
        if (settings.com_offset_penalty > 0 or settings.same_object_contact_penalty > 0
                or settings.short_contact_penalty > 0 or settings.point_contact_rule != 'off'):
            # the rules that read the grasped object (its centre, rim grasps, its other
            # grasps) need the segmentation, whichever of them is on
            segments = segment_objects(region_points, support_point, support_normal,
                                       settings.segment_cell, settings.segment_min_height,
                                       settings.segment_max_jump, settings.segment_crease_depth,
                                       settings.segment_crease_span)
        grasps = self._select(grids, obstacle, obstacle_only, opening, cell, max_grasps,
                              support_point, support_normal, segments)
        timings['refine'] = time.perf_counter() - refine_started
        evaluated = int(sum(len(g.decision) for g in grids))
        positive = int(sum(int((g.decision > settings.svm_threshold).sum()) for g in grids))
        message = (f'{len(grasps)} grasps from {len(grids)} roll/tilt grids, {evaluated} '
                   f'vertices classified, {positive} positive')
        if truncated:
            message += f' (time budget {budget:.2f} s reached: searched {len(grids)} of ' \
                       f'{len(rolls) * len(tilts)} grids)'
        if not grasps:
            message = 'no grasp found: ' + message
        return PlanResult(PLANNER_NAME, grasps, message, timings,
                          extras={'grids': grids, 'evaluated_vertices': evaluated,
                                  'positive_vertices': positive})

    def _support(self, region_points: np.ndarray, basket: Optional[BasketModel],
                 support_height: Optional[float]) -> Tuple[np.ndarray, np.ndarray]:
        """A point on the support plane and its unit normal (cloud frame): the basket floor,
        else the lowest points (``support_from_lowest_point``), else the request's support
        height, else the ``support_z`` setting."""
        if basket is not None:
            return basket.pose[:3, 3].copy(), basket.pose[:3, 2].copy()
        if self.settings.support_from_lowest_point:
            z = float(np.percentile(region_points[:, 2], 1.0))
        elif support_height is not None:
            z = float(support_height)
        else:
            z = self.settings.support_z
        return np.array([0.0, 0.0, z]), np.array([0.0, 0.0, 1.0])

    def _classify(self, points, pivot, world_r_g, region_size, cell, opening, support_point,
                  support_normal, base_rotation, timings, roll, tilt,
                  wall_points: Optional[np.ndarray] = None) -> Optional[RollGrid]:
        started = time.perf_counter()
        built = self.build_grid(points, pivot, world_r_g, region_size, cell, support_point,
                                support_normal, base_rotation)
        if built is None:
            return None
        grid, support_g, vi, vj = built
        heights = grid.heights
        vi, vj = self.occupied_vertices(heights, vi, vj)
        if wall_points is not None and len(wall_points):
            vi, vj = self.off_wall_vertices(grid, (wall_points - pivot) @ world_r_g, vi, vj)
        if self.settings.prefilter_feasible and len(vi):
            # the SVM only decides where the hand can geometrically go down at all
            feasible = self.feasible_windows(extract_windows(heights, vi, vj), opening, cell)
            vi, vj = vi[feasible], vj[feasible]
        accumulated = integral_image(heights)
        timings['grids'] += time.perf_counter() - started
        started = time.perf_counter()
        inputs = self.evaluator.evaluate(accumulated, vi, vj)
        timings['features'] += time.perf_counter() - started
        started = time.perf_counter()
        decision = (self.model.decision_function(inputs, dtype=self.dtype) if len(vi)
                    else np.zeros(0))
        timings['svm'] += time.perf_counter() - started
        started = time.perf_counter()
        positive = decision > self.settings.svm_threshold
        gcg = np.zeros((grid.shape[0] + 1, grid.shape[1] + 1), dtype=np.float32)
        gcg[vi[positive], vj[positive]] = 1.0
        neighbours = correlate(gcg, NEIGHBOUR_KERNEL, mode='constant', cval=0.0)
        weight = np.where(positive, neighbours[vi, vj], 0.0)
        timings['weighting'] += time.perf_counter() - started
        return RollGrid(tilt=tilt, roll=roll, world_r_g=world_r_g, pivot=pivot, grid=grid,
                        support_g=support_g, vertex_i=vi, vertex_j=vj, decision=decision,
                        weight=weight)

    def _select(self, grids: List[RollGrid], points: np.ndarray, obstacle_only: np.ndarray,
                opening: float, cell: float, max_grasps: int,
                support_point: np.ndarray, support_normal: np.ndarray,
                segments: Optional[ObjectSegments] = None) -> List[GraspCandidate]:
        settings = self.settings
        entries = []
        for index, grid in enumerate(grids):
            positive = np.nonzero(grid.weight > 0)[0]
            if not len(positive):
                continue
            score = (grid.weight[positive] / NEIGHBOUR_WEIGHT_SUM
                     - settings.tilt_penalty * abs(grid.tilt)
                     + 1e-3 * np.tanh(grid.decision[positive]))
            entries.append(np.column_stack([score, np.full(len(positive), index), positive]))
        if not entries:
            return []
        table = np.concatenate(entries)
        table = table[np.argsort(-table[:, 0], kind='stable')]
        refined: List[GraspCandidate] = []
        pool = max(5 * max_grasps, 20)
        tree = None
        reach = float(np.hypot(*self.footprint_half_extents(opening))) + 1e-3
        # after the pool is full, each roll/tilt grid may still add its best
        # refine_per_grid grasps: a roll that closes across an elongated object can rank
        # below many oblique ones of other rolls before the closing-axis rule is applied
        per_grid = np.zeros(len(grids), dtype=int)
        for score, index, position in table[:settings.max_refined]:
            grid = grids[int(index)]
            if len(refined) >= pool and per_grid[int(index)] >= settings.refine_per_grid:
                continue
            vi, vj = int(grid.vertex_i[int(position)]), int(grid.vertex_j[int(position)])
            height = self.grasp_height(grid, vi, vj, opening)
            if height is None:
                continue
            pose = self._pose_of(grid, vi, vj, height[0])
            if pose[2, 2] < -1.0 + 1e-9:
                # vertical approach: only points within the hand's footprint matter
                if tree is None:
                    tree = cKDTree(points[:, :2])
                close_by = tree.query_ball_point(pose[:2, 3], reach)
                nearby, nearby_fixed = points[close_by], obstacle_only[close_by]
            else:
                nearby, nearby_fixed = points, obstacle_only
            width = self.check_and_close(pose, nearby, opening, nearby_fixed)
            if width is None:
                continue
            finger_points = np.stack([pose[:3, 3] - width / 2 * pose[:3, 1],
                                      pose[:3, 3] + width / 2 * pose[:3, 1]])
            final = float(score) + settings.width_bonus * (1.0 - width / opening)
            along, elongation = 0.0, 0.0
            if settings.across_axis_penalty > 0:
                along, elongation = self.closing_axis_alignment(pose, nearby, width,
                                                                nearby_fixed)
                final -= settings.across_axis_penalty * along * elongation
            com_across = com_along = contact = math.nan
            if segments is not None:
                # the grasped object's estimated centre of mass should lie near the line
                # between the pads: its weight's torque about that line is held only by the
                # friction of the two pad patches (corner pinches, chords of rims, the far
                # end of an L bracket slip)
                offsets = segments.centre_offsets(pose, width)
                if offsets is not None:
                    com_across, com_along = offsets[0], offsets[1]
                    free = settings.com_free_offset
                    if com_across > free and settings.com_free_offset_per_contact > 0:
                        # a long contact along the pads resists the torque (a box face,
                        # a lying cylinder); a point contact (a corner, a rim's chord) not
                        contact = self.contact_length(pose, nearby, opening, nearby_fixed)
                        free += settings.com_free_offset_per_contact * contact
                    final -= settings.com_offset_penalty * max(0.0, com_across - free)
            # a rim grasp (the object's centre beyond a pad along the closing line: one wall
            # of a bowl or box between the pads) holds by the wall's faces, whose inner side
            # the camera seldom sees
            rim_grasp = (not math.isnan(com_along)
                         and com_along > width / 2.0 + settings.rim_grasp_margin)
            grasped_height = math.nan
            if settings.low_object_tilt_penalty > 0 and abs(grid.tilt) > 1e-6:
                # a tilted hand on a low object (a pen, a flat part) closes with one pad
                # higher than the other on its rounded flank: prefer the straight grasp
                grasped_height = self.grasped_height(pose, nearby, width, support_point,
                                                     support_normal, nearby_fixed)
                if grasped_height < settings.low_object_height:
                    final -= settings.low_object_tilt_penalty * abs(grid.tilt)
            if settings.min_contact_length > 0 and (settings.short_contact_penalty > 0
                                                    or settings.report_contact_length):
                # a point contact on either pad (a corner pinch, the chord of a rim, the wide
                # end of a lying cone) lets the object turn about it or squeeze out: prefer
                # grasps whose pads both touch along the finger width. Not on low objects
                # (pens, flat parts: a few observed points on their flanks; their grasps
                # are ranked by the low-object rules)
                if math.isnan(grasped_height):
                    grasped_height = self.grasped_height(pose, nearby, width, support_point,
                                                         support_normal, nearby_fixed)
                if grasped_height >= settings.low_object_height and not rim_grasp:
                    if math.isnan(contact):
                        contact = self.contact_length(pose, nearby, opening, nearby_fixed)
                    shortfall = max(0.0, 1.0 - contact / settings.min_contact_length)
                    final -= settings.short_contact_penalty * shortfall
            segment_index = -1
            if segments is not None and offsets is not None:
                # which object it grasps
                segment_index = int(offsets[2])
                if settings.same_object_contact_penalty > 0 and settings.min_contact_length > 0:
                    if math.isnan(grasped_height):
                        grasped_height = self.grasped_height(pose, nearby, width,
                                                             support_point, support_normal,
                                                             nearby_fixed)
                    if grasped_height < settings.low_object_height:
                        # low objects (pens, flat parts) are ranked by the low-object rules
                        segment_index = -1
                    elif math.isnan(contact):
                        contact = self.contact_length(pose, nearby, opening, nearby_fixed)
            point_contact = None
            if settings.point_contact_rule != 'off':
                # a hard rule, not a penalty: in the basket a pad touching a sloped flank at
                # a point squeezes the object out; such grasps go after every grasp with a
                # longer contact (or are dropped). Low objects exempt, as for the
                # short-contact penalty, and rim grasps unless point_contact_rims
                point_contact = False
                if settings.point_contact_rims or not rim_grasp:
                    if math.isnan(grasped_height):
                        grasped_height = self.grasped_height(pose, nearby, width,
                                                             support_point, support_normal,
                                                             nearby_fixed)
                    if grasped_height >= settings.low_object_height:
                        if math.isnan(contact):
                            contact = self.contact_length(pose, nearby, opening, nearby_fixed)
                        point_contact = bool(contact <= settings.point_contact_length)
            refined.append(GraspCandidate(
                pose=pose, opening_width=opening, score=final, planner=PLANNER_NAME,
                finger_points=finger_points, roll=float(grid.roll), tilt=float(grid.tilt),
                details={'svm_decision': float(grid.decision[int(position)]),
                         'neighbour_weight': float(grid.weight[int(position)]),
                         'classification_score': float(score),
                         'closed_width': width, 'object_top_g': height[1],
                         'closing_along_axis': along, 'elongation': elongation,
                         'grasped_height': grasped_height,
                         'com_offset_across': com_across, 'com_offset_along': com_along,
                         'contact_length': contact, 'segment': segment_index,
                         'rim_grasp': rim_grasp,
                         'grid_index': int(index), 'vertex': (vi, vj), 'cell_size': cell}))
            if point_contact is not None:
                refined[-1].details['point_contact'] = point_contact
            per_grid[int(index)] += 1
            if len(refined) >= pool and settings.refine_per_grid <= 0:
                break
        if settings.same_object_contact_penalty > 0 and settings.min_contact_length > 0:
            _prefer_long_contacts_per_object(refined, settings.min_contact_length,
                                             settings.same_object_contact_penalty)
        refined.sort(key=lambda g: -g.score)
        if settings.point_contact_rule != 'off':
            refined = _point_contacts_last(refined, settings.point_contact_rule == 'drop')
        accepted: List[GraspCandidate] = []
        cos_limit = math.cos(math.radians(settings.nms_angle_deg))
        for grasp in refined:
            if any(np.linalg.norm(grasp.position - g.position) < settings.nms_distance
                   and _same_grasp_axes(grasp.pose, g.pose, cos_limit) for g in accepted):
                continue
            accepted.append(grasp)
            if len(accepted) >= max_grasps:
                break
        return accepted


def _prefer_long_contacts_per_object(grasps: List[GraspCandidate], min_contact: float,
                                     penalty: float) -> None:
    """Lower, in place, the score of every grasp whose shorter pad contact
    (``details['contact_length']``, m) is below ``min_contact`` m by ``penalty`` x the
    missing fraction, when another grasp on the same segmented object
    (``details['segment']``, >= 0) touches over at least ``min_contact``. Rim grasps
    (``details['rim_grasp']``: the inner face of the wall is seldom observed) are neither
    lowered nor counted. Adds ``same_object_contact_penalty`` (the amount) to the details."""
    best = {}
    for grasp in grasps:
        details = grasp.details
        contact, segment = details.get('contact_length', math.nan), details.get('segment', -1)
        if segment < 0 or details.get('rim_grasp') or math.isnan(contact):
            continue
        best[segment] = max(best.get(segment, 0.0), contact)
    for grasp in grasps:
        details = grasp.details
        contact, segment = details.get('contact_length', math.nan), details.get('segment', -1)
        amount = 0.0
        if (segment >= 0 and not details.get('rim_grasp') and not math.isnan(contact)
                and contact < min_contact and best.get(segment, 0.0) >= min_contact):
            amount = penalty * (1.0 - contact / min_contact)
            grasp.score -= amount
        details['same_object_contact_penalty'] = amount


def _point_contacts_last(grasps: List[GraspCandidate], drop: bool) -> List[GraspCandidate]:
    """``grasps`` (sorted best first) with those flagged ``details['point_contact']`` (the
    shorter estimated pad contact at most ``point_contact_length`` m) after all the others,
    each group keeping its order; without them when ``drop``. Scores are not changed."""
    longer = [g for g in grasps if not g.details.get('point_contact')]
    if drop:
        return longer
    return longer + [g for g in grasps if g.details.get('point_contact')]


def _same_grasp_axes(pose_a: np.ndarray, pose_b: np.ndarray, cos_limit: float) -> bool:
    """True when two grasps approach alike and close along about the same line (+-y)."""
    return (float(pose_a[:3, 2] @ pose_b[:3, 2]) >= cos_limit
            and abs(float(pose_a[:3, 1] @ pose_b[:3, 1])) >= cos_limit)
