"""A simple geometric baseline planner: a top-down grasp across the highest blob's short axis.

The comparison point for HAF and LoCoMo in the benchmarks. No learning, no contact model:
1. a height grid of the object cloud (world frame, z up) at ``resolution`` m;
2. blobs: connected cells within ``blob_depth`` m of a local top, highest first;
3. for each blob: principal axes of its cells in x/y; the fingers close along the short axis,
   opened to the blob's extent along it plus a margin, TCP above the blob centroid so the pads
   cover the top ``grasp_depth`` m (never below the support);
4. rejected when the opening exceeds the hand's stroke or a finger box at the grasp pose
   contains observed points (the fingers would land on something).
Score: the blob's top height above the support (m): highest first, as a person would pick.
Pure numpy/scipy; the hand comes from bin_picking.hand_geometry. :class:`BaselinePlanner`
is its :class:`bin_picking.planning.GraspPlanner`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import List, Optional

import numpy as np
from scipy import ndimage

from bin_picking.grasp import GraspCandidate, PlanningError, finger_points_of, grasp_pose
from bin_picking.hand_geometry import HandGeometry
from bin_picking.planning import PlanRequest, PlanResult, timed, validate_request
from bin_picking.transforms import transform_points


@dataclass(frozen=True)
class BaselineSettings:
    """Tunables of the baseline planner (metres)."""

    resolution: float = 0.005      # m, height grid cell
    blob_depth: float = 0.03       # m, a blob: connected cells within this of its top
    grasp_depth: float = 0.025     # m, how far the pad centres go below the blob top
    opening_margin: float = 0.02   # m, added to the blob's short extent
    min_blob_cells: int = 6        # cells; smaller blobs are noise
    max_grasps: int = 10


class BaselinePlanner:
    """The baseline as a planner of the package contract (one hand).

    Its opening margin (added to the blob's short extent) is scaled to the hand: 15 % of
    the stroke, at most the baseline's default 2 cm (10 mm for the 68 mm PG70), so a 5 cm
    cube still fits the PG70. Only the points inside the request's region are used; the
    support is the request's support height, else the basket floor, else the cloud's lowest
    point.
    """

    name = 'baseline'

    def __init__(self, hand: HandGeometry, settings: Optional[BaselineSettings] = None):
        self.hand = hand
        default = BaselineSettings()
        self.settings = settings or BaselineSettings(
            opening_margin=min(default.opening_margin, 0.15 * hand.max_opening))

    def plan(self, request: PlanRequest) -> PlanResult:
        """Top-down grasps for ``request``; an empty result with the reason when none fits."""
        started = time.perf_counter()
        request = validate_request(request, self.hand)
        points = request.points
        if request.region is not None:
            points = points[request.region.contains(points)]
        if request.support_height is not None:
            support = float(request.support_height)
        elif request.basket is not None:
            support = float(request.basket.pose[2, 3])
        else:
            support = float(np.min(points[:, 2])) if len(points) else 0.0
        try:
            grasps = plan_baseline_grasps(points, self.hand, support, self.settings)
            message = f'{len(grasps)} baseline grasps'
        except PlanningError as error:
            grasps, message = [], f'no grasp found: {error}'
        if request.max_grasps:
            grasps = grasps[:request.max_grasps]
        return timed(self.name, started, PlanResult(self.name, grasps, message,
                                                    {'plan': time.perf_counter() - started}))


def plan_baseline_grasps(points: np.ndarray, hand: HandGeometry, support_height: float,
                         settings: BaselineSettings = BaselineSettings()
                         ) -> List[GraspCandidate]:
    """Top-down grasps on an object cloud (N, 3), world frame z up, best first.

    ``support_height``: z (m) of the basket floor or table under the objects.
    Raises PlanningError when the cloud is empty or nothing fits the hand.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    points = points[points[:, 2] > support_height + 0.005]
    if points.shape[0] < settings.min_blob_cells:
        raise PlanningError(f'baseline: only {points.shape[0]} object points above the support')
    res = settings.resolution
    origin = points[:, :2].min(axis=0)
    cells = np.floor((points[:, :2] - origin) / res).astype(int)
    shape = tuple(cells.max(axis=0) + 1)
    heights = np.full(shape, -np.inf)
    np.maximum.at(heights, (cells[:, 0], cells[:, 1]), points[:, 2])
    known = np.isfinite(heights)
    remaining = known.copy()
    grasps: List[GraspCandidate] = []
    while remaining.any() and len(grasps) < settings.max_grasps:
        top = np.where(remaining, heights, -np.inf)
        top_cell = np.unravel_index(np.argmax(top), shape)
        top_z = heights[top_cell]
        labels, _ = ndimage.label(remaining & (heights > top_z - settings.blob_depth))
        blob = labels == labels[top_cell]
        remaining &= ~blob
        if blob.sum() < settings.min_blob_cells:
            continue
        candidate = _grasp_on_blob(np.argwhere(blob), top_z, origin, res, hand,
                                   support_height, settings, points)
        if candidate is not None:
            grasps.append(candidate)
    if not grasps:
        raise PlanningError('baseline: no blob fits the hand (too wide or fingers blocked)')
    grasps.sort(key=lambda g: -g.score)
    return grasps


def _grasp_on_blob(blob_cells: np.ndarray, top_z: float, origin: np.ndarray, res: float,
                   hand: HandGeometry, support_height: float, settings: BaselineSettings,
                   points: np.ndarray) -> Optional[GraspCandidate]:
    xy = origin + (blob_cells + 0.5) * res
    centre = xy.mean(axis=0)
    covariance = np.cov((xy - centre).T) if len(xy) > 2 else np.eye(2)
    eigenvalues, eigenvectors = np.linalg.eigh(covariance)
    short_axis = eigenvectors[:, 0]
    extent = np.ptp((xy - centre) @ short_axis) + res
    opening = extent + settings.opening_margin
    if opening > hand.max_opening:
        return None
    min_tcp_z = support_height + hand.pad_length / 2.0 + 0.003
    tcp_z = max(top_z - settings.grasp_depth, min_tcp_z)
    pose = grasp_pose([centre[0], centre[1], tcp_z], [0.0, 0.0, -1.0],
                      [short_axis[0], short_axis[1], 0.0])
    grasp_to_world = pose
    world_to_grasp = np.linalg.inv(grasp_to_world)
    local = transform_points(world_to_grasp, points)
    for box in hand.finger_boxes(opening):
        if box.contains(local).any():
            return None
    if hand.palm_box().contains(local).any():
        return None
    roll = float(np.arctan2(short_axis[1], short_axis[0]))
    return GraspCandidate(pose=pose, opening_width=opening,
                          score=float(top_z - support_height), planner='baseline',
                          finger_points=finger_points_of(pose, min(extent, opening)),
                          roll=roll, tilt=0.0)
