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
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np
from scipy.ndimage import correlate
from scipy.spatial import cKDTree

from bin_picking.basket_model import BasketModel
from bin_picking.grasp import GraspCandidate, PlanningError
from bin_picking.hand_geometry import HandGeometry, hand_profile
from bin_picking.haf_grasping.features import HALF_WINDOW, WINDOW, extract_windows
from bin_picking.haf_grasping.height_grid import HeightGrid, integral_image, make_height_grid
from bin_picking.haf_grasping.svm import HafModel, default_model_path
from bin_picking.settings import load_settings, setting
from bin_picking.transforms import frame_from_axes, rot_y, rot_z

NODE_NAME = 'haf_grasp_planner'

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
# grid frame G -> grasp frame: x_grasp = -x_G, y_grasp = y_G, z_grasp = -z_G (approach down)
G_R_GRASP = np.diag([-1.0, 1.0, -1.0])


@dataclass(frozen=True)
class HafSettings:
    """Tunables of the HAF planner; defaults in config/haf_grasp_planner.yaml."""

    hand_profile: str = setting('hand of bin_picking.hand_geometry', choices=('sensorhand',
                                                                              'pg70'))
    hand_opening: float = setting('m, opening before closing; 0 = the hand\'s stroke', 0.0, 0.5)
    model_path: str = setting('HAF model .npz; empty = the model shipped in the package')
    grid_resolution: float = setting('m, height grid cell for a hand of reference_opening '
                                     '(scaled with the opening)', 0.002, 0.05)
    reference_opening: float = setting('m, hand opening the 14-cell window was designed for '
                                       '(window = 1.4 openings)', 0.02, 0.5)
    fill_radius: int = setting('cells: unknown cells enclosed by data within this distance '
                               'take the lower bounding height, others the support', 0, 10)
    roll_count: int = setting('number of hand rolls searched', 1, 72, dynamic=True)
    roll_range_deg: float = setting('deg, rolls spread evenly over [0, range)', 1.0, 360.0,
                                    dynamic=True)
    tilts_deg: List[float] = setting('deg, tilts of the approach about the closing axis '
                                     '(0 = along the request\'s approach vector)', -80.0, 80.0,
                                     dynamic=True)
    max_tilt_deg: float = setting('deg, tilts beyond this are skipped (request may lower it)',
                                  0.0, 80.0, dynamic=True)
    default_region_size: List[float] = setting('m, x y z of the search region when the '
                                               'request gives 0 (0 = the cloud\'s extent)',
                                               0.0, 5.0)
    max_region_extent: float = setting('m, largest allowed search region side', 0.05, 5.0)
    support_z: float = setting('m, height of the table/floor in the cloud frame (used without '
                               'a basket)', -10.0, 10.0)
    support_from_lowest_point: bool = setting('true: the support is the lowest point of the '
                                              'search region (clouds that include the floor)')
    min_points: int = setting('fewest cloud points in the search region', 1, 100000, dynamic=True)
    min_object_height: float = setting('m, a grasp centre needs this much above the support',
                                       0.0, 0.2, dynamic=True)
    prefilter_feasible: bool = setting('classify only vertices where the hand can go down '
                                       '(HafGeometry.feasible_windows)')
    svm_threshold: float = setting('SVM decision value above which a vertex is a grasp',
                                   -10.0, 10.0, dynamic=True)
    svm_precision: str = setting('BLAS precision of the SVM decision function',
                                 choices=('float32', 'float64'))
    blas_threads: int = setting('BLAS threads while planning (0 = the library default); '
                                '1 is fastest on a busy machine', 0, 64)
    grasp_depth: float = setting('m, TCP below the top of what lies between the fingers',
                                 0.0, 0.2)
    clearance: float = setting('m, fingertip/palm clearance above obstacles', 0.0, 0.05)
    min_pad_overlap: float = setting('m, the pads must reach this far below the object top',
                                     0.0, 0.1)
    closing_margin: float = setting('m, added to the measured object width when closing',
                                    0.0, 0.02)
    tilt_penalty: float = setting('score subtracted per rad of tilt', 0.0, 10.0, dynamic=True)
    width_bonus: float = setting('score added x (1 - closed width / opening): prefer grasps '
                                 'closing across the narrow side', 0.0, 10.0, dynamic=True)
    nms_distance: float = setting('m, grasps closer than this to a better one are dropped',
                                  0.0, 0.2, dynamic=True)
    nms_angle_deg: float = setting('deg, ... if their orientations differ by less', 0.0, 180.0,
                                   dynamic=True)
    max_grasps: int = setting('grasps returned at most', 1, 1000, dynamic=True)
    max_refined: int = setting('candidates turned into poses at most (best first)', 1, 100000,
                               dynamic=True)
    time_budget: float = setting('s, stop starting new roll/tilt grids after this', 0.05, 600.0,
                                 dynamic=True)
    max_grid_cells: int = setting('largest height grid (cells) per roll', 100, 10000000)
    basket_point_spacing: float = setting('m, spacing of obstacle points on basket walls',
                                          0.002, 0.05)
    marker_grasps: int = setting('top grasps drawn as arrows on the node\'s ~/markers', 0, 100,
                                 dynamic=True)
    request_queue_length: int = setting('plan_grasps requests that may wait behind the one being '
                                        'planned; more are refused as busy at once', 0, 8,
                                        dynamic=True)


def load_haf_settings(**overrides) -> HafSettings:
    """HafSettings from config/haf_grasp_planner.yaml with ``overrides`` applied."""
    return load_settings(HafSettings, NODE_NAME, overrides)


@dataclass
class PlanRequest:
    """One planning request in the cloud frame (m, rad). Zero sizes/vectors = defaults."""

    points: np.ndarray
    region_pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    region_size: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    approach_vector: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    max_tilt: float = -1.0
    gripper_opening: float = 0.0
    max_grasps: int = 0
    time_budget: float = 0.0
    basket: Optional[BasketModel] = None


@dataclass
class RollGrid:
    """Everything computed for one (tilt, roll): grid, classification and weights."""

    tilt: float
    roll: float
    world_r_g: np.ndarray          # 3x3
    pivot: np.ndarray              # (3,) cloud-frame origin of G
    grid: HeightGrid
    support_g: np.ndarray          # (nx, ny) z_G of the support per cell
    vertex_i: np.ndarray           # evaluated vertices
    vertex_j: np.ndarray
    decision: np.ndarray           # SVM decision per evaluated vertex
    weight: np.ndarray             # eq. 6 value per evaluated vertex (0 if not a grasp)


@dataclass
class PlanResult:
    """Ranked grasps plus what the node shows and the benchmark reports."""

    grasps: List[GraspCandidate]
    timings: Dict[str, float]
    grids: List[RollGrid]
    evaluated_vertices: int
    positive_vertices: int
    message: str = ''


def make_region_frame(region_pose: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """3x3 base rotation B: z_B = -approach, x_B = the region's x axis made orthogonal."""
    up = -np.asarray(approach, dtype=float)
    up /= np.linalg.norm(up)
    x_axis = np.asarray(region_pose[:3, 0], dtype=float)
    if abs(float(x_axis @ up)) > 0.95:
        x_axis = np.asarray(region_pose[:3, 1], dtype=float)
    # frame_from_axes(z, y): put up as z and the region's x rotated into y, then re-order
    rotation = frame_from_axes(up, np.cross(up, x_axis))
    return rotation


def grid_frame_rotation(base_rotation: np.ndarray, roll: float, tilt: float) -> np.ndarray:
    """world_R_G for a hand ``roll`` about the base approach and ``tilt`` about the closing
    axis (rad)."""
    return base_rotation @ rot_z(roll) @ rot_y(tilt)


def basket_wall_points(basket: BasketModel, spacing: float) -> np.ndarray:
    """(N, 3) points on the surfaces of the basket's four walls (obstacles), world frame."""
    points = []
    for box in basket.boxes():
        if box.name == 'floor':
            continue
        half = np.asarray(box.half_extents)
        counts = np.maximum(2, np.ceil(2 * half / spacing).astype(int) + 1)
        axes = [np.linspace(-h, h, n) for h, n in zip(half, counts)]
        for axis in range(3):
            others = [a for a in range(3) if a != axis]
            u, v = np.meshgrid(axes[others[0]], axes[others[1]], indexing='ij')
            for sign in (-1.0, 1.0):
                local = np.zeros((u.size, 3))
                local[:, others[0]], local[:, others[1]] = u.ravel(), v.ravel()
                local[:, axis] = sign * half[axis]
                points.append(local @ np.asarray(box.rotation).T + np.asarray(box.centre))
    return np.concatenate(points)


class HafGeometry:
    """The model-free part of the planner: grids, grasp heights, point checks (one hand)."""

    def __init__(self, settings: HafSettings, hand: Optional[HandGeometry] = None):
        self.settings = settings
        self.hand = hand if hand is not None else hand_profile(settings.hand_profile)

    # -- geometry helpers -----------------------------------------------------------------------
    def opening_for(self, requested: float) -> float:
        """The opening (m) to plan with: the request's, else the settings', else the stroke."""
        opening = requested if requested > 0 else (self.settings.hand_opening
                                                   or self.hand.max_opening)
        if not np.isfinite(opening):
            raise PlanningError(f'gripper opening is not finite: {opening}')
        if opening > self.hand.max_opening + 1e-9:
            raise PlanningError(
                f'gripper opening {opening * 1000:.1f} mm is wider than the {self.hand.name} '
                f'hand can open ({self.hand.max_opening * 1000:.1f} mm)')
        if opening <= self.hand.min_opening:
            raise PlanningError(f'gripper opening {opening * 1000:.1f} mm is not above the '
                                f'hand\'s minimum {self.hand.min_opening * 1000:.1f} mm')
        return float(opening)

    def cell_size_for(self, opening: float) -> float:
        """Grid cell (m) for a hand opening: the window spans 1.4 openings."""
        return self.settings.grid_resolution * opening / self.settings.reference_opening

    def build_grid(self, points: np.ndarray, pivot: np.ndarray, world_r_g: np.ndarray,
                   region_size: np.ndarray, cell: float, support_point: np.ndarray,
                   support_normal: np.ndarray, base_rotation: np.ndarray):
        """Height grid of ``points`` in the grid frame G (origin ``pivot``, rotation
        ``world_r_g``) covering the search region plus one window, and the candidate
        vertices (inside the region, window inside the grid). None if the support is seen
        edge-on. Returns (grid, support_g, vertex_i, vertex_j)."""
        normal_g = world_r_g.T @ support_normal
        if normal_g[2] < 0.2:
            return None
        half = np.asarray(region_size[:2], dtype=float) / 2.0
        corners_b = np.array([[sx * half[0], sy * half[1], 0.0] for sx in (-1, 1)
                              for sy in (-1, 1)])
        corners_g = corners_b @ (base_rotation.T @ world_r_g)
        pad = (HALF_WINDOW + 2) * cell
        low = np.floor((corners_g[:, :2].min(axis=0) - pad) / cell) * cell
        high = np.ceil((corners_g[:, :2].max(axis=0) + pad) / cell) * cell
        shape = tuple(int(v) for v in np.round((high - low) / cell))
        if shape[0] * shape[1] > self.settings.max_grid_cells:
            raise PlanningError(
                f'height grid of {shape[0]} x {shape[1]} cells exceeds max_grid_cells = '
                f'{self.settings.max_grid_cells}: use a smaller region or coarser resolution')
        points_g = (points - pivot) @ world_r_g
        # support height per cell centre in G
        support_g_point = world_r_g.T @ (support_point - pivot)
        xs = low[0] + (np.arange(shape[0]) + 0.5) * cell
        ys = low[1] + (np.arange(shape[1]) + 0.5) * cell
        support_g = (support_g_point[2] + (normal_g[0] * (support_g_point[0] - xs[:, None])
                                           + normal_g[1] * (support_g_point[1]
                                                            - ys[None, :])) / normal_g[2])
        grid = make_height_grid(points_g, (low[0], low[1]), cell, shape,
                                support_g.astype(np.float32), self.settings.fill_radius)
        # vertices inside the search region (base-frame test) with a full window
        vi, vj = np.meshgrid(np.arange(HALF_WINDOW, shape[0] - HALF_WINDOW + 1),
                             np.arange(HALF_WINDOW, shape[1] - HALF_WINDOW + 1), indexing='ij')
        vi, vj = vi.ravel(), vj.ravel()
        vertex_g = np.column_stack([low[0] + vi * cell, low[1] + vj * cell,
                                    np.zeros(len(vi))])
        vertex_b = vertex_g @ (world_r_g.T @ base_rotation)
        inside = (np.abs(vertex_b[:, 0]) <= half[0]) & (np.abs(vertex_b[:, 1]) <= half[1])
        return grid, support_g, vi[inside], vj[inside]

    # -- from vertices to grasps --------------------------------------------------------------
    def _footprint(self, grid: RollGrid, vi: int, vj: int, x_low: float, x_high: float,
                   y_low: float, y_high: float) -> Tuple[slice, slice]:
        """Cell slices covering [x_low, x_high] x [y_low, y_high] (m, relative to a vertex)."""
        cell = grid.grid.cell_size
        nx, ny = grid.grid.shape
        i0 = max(0, vi + int(math.floor(x_low / cell + 1e-9)))
        i1 = min(nx, vi + int(math.ceil(x_high / cell - 1e-9)))
        j0 = max(0, vj + int(math.floor(y_low / cell + 1e-9)))
        j1 = min(ny, vj + int(math.ceil(y_high / cell - 1e-9)))
        return slice(i0, max(i1, i0 + 1)), slice(j0, max(j1, j0 + 1))

    def window_footprints(self, opening: float, cell: float) -> Dict[str, Tuple[slice, slice]]:
        """Cell slices, in HAF window coordinates (centre vertex at (7, 7)), of the column
        between the fingers, the two finger footprints and the palm footprint."""
        hand = self.hand
        fw, half_open, thick = hand.finger_width / 2, opening / 2, hand.finger_thickness

        def span(low: float, high: float) -> slice:
            start = max(0, HALF_WINDOW + int(math.floor(low / cell + 1e-9)))
            stop = min(WINDOW, HALF_WINDOW + int(math.ceil(high / cell - 1e-9)))
            return slice(start, max(stop, start + 1))
        across = span(-fw, fw)
        return {'centre': (across, span(-half_open, half_open)),
                'finger_pos': (across, span(half_open, half_open + thick)),
                'finger_neg': (across, span(-half_open - thick, -half_open)),
                'palm': (span(-hand.palm_width / 2, hand.palm_width / 2),
                         span(-hand.palm_depth / 2, hand.palm_depth / 2))}

    def feasible_windows(self, windows: np.ndarray, opening: float, cell: float) -> np.ndarray:
        """Mask of height windows (n, 14, 14; m above a flat support) where the hand can go
        down: something between the fingers, and the fingertips reach ``min_pad_overlap``
        below its top while clearing both finger footprints and keeping the palm above
        everything (the rule of :meth:`grasp_height`, read from the window alone)."""
        settings, hand = self.settings, self.hand
        regions = self.window_footprints(opening, cell)

        def top(name: str) -> np.ndarray:
            rows, cols = regions[name]
            return windows[:, rows, cols].max(axis=(1, 2))
        centre = top('centre')
        fingers = np.maximum(top('finger_pos'), top('finger_neg'))
        fingertip = np.maximum.reduce([
            centre - settings.grasp_depth - hand.pad_length / 2,
            fingers + settings.clearance, np.full(len(windows), settings.clearance),
            top('palm') + settings.clearance - hand.finger_length])
        return (centre >= settings.min_object_height) & \
            (fingertip <= centre - settings.min_pad_overlap)

    def grasp_height(self, grid: RollGrid, vi: int, vj: int,
                     opening: float) -> Optional[Tuple[float, float]]:
        """z_G of the TCP for a grasp at vertex (vi, vj), and the object top; None when the
        fingers cannot reach ``min_pad_overlap`` below the top without touching anything."""
        hand, settings = self.hand, self.settings
        top_abs = grid.grid.heights + grid.support_g
        fw, half_open, thick = hand.finger_width / 2, opening / 2, hand.finger_thickness
        centre = self._footprint(grid, vi, vj, -fw, fw, -half_open, half_open)
        top = float(top_abs[centre].max())
        support_centre = float(grid.support_g[centre].max())
        if top - support_centre < settings.min_object_height:
            return None
        fingers = [self._footprint(grid, vi, vj, -fw, fw, half_open, half_open + thick),
                   self._footprint(grid, vi, vj, -fw, fw, -half_open - thick, -half_open)]
        finger_top = max(float(top_abs[f].max()) for f in fingers)
        finger_support = max(float(grid.support_g[f].max()) for f in fingers)
        pad_half = hand.pad_length / 2
        fingertip = top - settings.grasp_depth - pad_half
        fingertip = max(fingertip, finger_top + settings.clearance,
                        finger_support + settings.clearance)
        palm = self._footprint(grid, vi, vj, -hand.palm_width / 2, hand.palm_width / 2,
                               -hand.palm_depth / 2, hand.palm_depth / 2)
        palm_top = float(top_abs[palm].max())
        palm_above_tip = hand.finger_length  # the palm face is finger_length above the tip
        fingertip = max(fingertip, palm_top + settings.clearance - palm_above_tip)
        if fingertip > top - settings.min_pad_overlap:
            return None
        return fingertip + pad_half, top

    def _pose_of(self, grid: RollGrid, vi: int, vj: int, tcp_z: float) -> np.ndarray:
        xy = grid.grid.vertex_xy(np.array([vi]), np.array([vj]))[0]
        pose = np.eye(4)
        pose[:3, :3] = grid.world_r_g @ G_R_GRASP
        pose[:3, 3] = grid.pivot + grid.world_r_g @ np.array([xy[0], xy[1], tcp_z])
        return pose

    def footprint_half_extents(self, opening: float) -> Tuple[float, float]:
        """Half extents (m) along the grasp x and y of everything the hand covers."""
        hand = self.hand
        return (max(hand.palm_width, hand.finger_width) / 2,
                max(hand.palm_depth / 2, opening / 2 + hand.finger_thickness))

    def check_and_close(self, pose: np.ndarray, points: np.ndarray, opening: float,
                        obstacle_only: Optional[np.ndarray] = None
                        ) -> Optional[Tuple[float, str]]:
        """Closed width (m) of a grasp ``pose`` against the observed ``points``, or None.

        None when a point lies inside the open finger boxes (swept from above: the boxes
        extend up to the palm) or the palm box, when nothing lies between the pads, or when
        an ``obstacle_only`` point (the basket's walls) lies between the fingers.
        """
        hand = self.hand
        local = (points - pose[:3, 3]) @ pose[:3, :3]
        half_x, half_y = self.footprint_half_extents(opening)
        near = (np.abs(local[:, 0]) <= half_x) & (np.abs(local[:, 1]) <= half_y) & \
            (local[:, 2] >= -0.5)
        local = local[near]
        fixed = (np.zeros(len(local), dtype=bool) if obstacle_only is None
                 else np.asarray(obstacle_only, dtype=bool)[near])
        fw = hand.finger_width / 2
        z_tip, z_palm = hand.fingertip_z, hand.palm_face_z
        across = np.abs(local[:, 0]) <= fw
        # the descent sweeps the fingers through everything above their final position
        column = across & (local[:, 2] <= z_tip)
        half_open = opening / 2
        in_fingers = column & (np.abs(local[:, 1]) > half_open) & \
            (np.abs(local[:, 1]) <= half_open + hand.finger_thickness)
        if in_fingers.any():
            return None
        palm = hand.palm_box()
        if palm.contains(local).any():
            return None
        between = across & (np.abs(local[:, 1]) <= half_open) & (local[:, 2] <= z_tip) & \
            (local[:, 2] >= z_palm)
        pads = between & (np.abs(local[:, 2]) <= hand.pad_length / 2)
        if (between & fixed).any():
            return None  # the basket wall between the fingers: that would grasp the basket
        if not pads.any():
            return None
        width = 2.0 * float(np.abs(local[between, 1]).max()) + self.settings.closing_margin
        width = min(max(width, hand.min_opening), opening)
        return width, ''


class HafPlanner(HafGeometry):
    """HAF grasp planner for one hand and one trained model (see the module docstring)."""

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
        settings = self.settings
        points = np.asarray(request.points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise PlanningError(f'cloud must be (N, 3) points, got shape {points.shape}')
        finite = np.isfinite(points).all(axis=1)
        points = points[finite]
        if len(points) < settings.min_points:
            raise PlanningError(f'cloud has {len(points)} valid points; the HAF planner needs '
                                f'at least {settings.min_points}')
        region_pose = np.asarray(request.region_pose, dtype=float)
        region_size = np.asarray(request.region_size, dtype=float).reshape(-1)
        approach = np.asarray(request.approach_vector, dtype=float).reshape(-1)
        if region_pose.shape != (4, 4) or not np.all(np.isfinite(region_pose)):
            raise PlanningError('search region pose is not a finite 4x4 transform (NaN?)')
        if region_size.shape != (3,) or not np.all(np.isfinite(region_size)):
            raise PlanningError(f'search region size must be 3 finite numbers, got '
                                f'{region_size.tolist()}')
        if np.any(region_size < 0):
            raise PlanningError(f'search region size is negative: {region_size.tolist()}')
        if approach.shape != (3,) or not np.all(np.isfinite(approach)):
            raise PlanningError('approach vector is not finite')
        if np.linalg.norm(approach) < 1e-9:
            approach = np.array([0.0, 0.0, -1.0])
        base_rotation = make_region_frame(region_pose, approach)
        if np.all(region_size == 0):
            region_size = np.asarray(settings.default_region_size, dtype=float)
        centre = region_pose[:3, 3]
        if np.all(region_size[:2] == 0):
            # the whole cloud: its extent in the base frame
            local = (points - centre) @ base_rotation
            low, high = local.min(axis=0), local.max(axis=0)
            centre = centre + base_rotation @ ((low + high) / 2.0)
            region_size = np.array([high[0] - low[0], high[1] - low[1], region_size[2]])
            region_size[:2] = np.maximum(region_size[:2], self.hand.max_opening * 0.2)
        if np.any(region_size[:2] <= 0):
            raise PlanningError(f'search region has a zero side: {region_size.tolist()}')
        if np.any(region_size[:2] > settings.max_region_extent):
            raise PlanningError(f'search region {region_size[:2].tolist()} m is larger than '
                                f'max_region_extent = {settings.max_region_extent} m')
        return points, centre, region_size, base_rotation, approach

    def plan(self, request: PlanRequest) -> PlanResult:
        """Ranked grasps for ``request``; PlanningError (a ValueError) for unusable input."""
        if self.settings.blas_threads > 0:
            from threadpoolctl import threadpool_limits
            with threadpool_limits(limits=self.settings.blas_threads, user_api='blas'):
                return self._plan(request)
        return self._plan(request)

    def _plan(self, request: PlanRequest) -> PlanResult:
        settings = self.settings
        started = time.perf_counter()
        timings = {'prepare': 0.0, 'grids': 0.0, 'features': 0.0, 'svm': 0.0,
                   'weighting': 0.0, 'refine': 0.0}
        points, centre, region_size, base_rotation, approach = self._prepare(request)
        opening = self.opening_for(request.gripper_opening)
        cell = self.cell_size_for(opening)
        window_extent = WINDOW * cell
        max_grasps = request.max_grasps or settings.max_grasps
        budget = request.time_budget if request.time_budget > 0 else settings.time_budget
        max_tilt = math.radians(settings.max_tilt_deg)
        if request.max_tilt >= 0:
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
            raise PlanningError(
                f'the search region ({region_size[0]:.3f} x {region_size[1]:.3f} m around '
                f'{np.round(centre, 3).tolist()}) holds {int(in_region.sum())} cloud points; '
                f'at least {settings.min_points} are needed')
        region_points = points[keep]
        support_point, support_normal = self._support(points[in_region], request.basket)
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
            raise PlanningError(f'no configured tilt {list(settings.tilts_deg)} deg is within '
                                f'the allowed max tilt {math.degrees(max_tilt):.1f} deg')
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
                                           base_rotation, timings, roll, tilt)
                if roll_grid is not None:
                    grids.append(roll_grid)
            if truncated:
                break
        refine_started = time.perf_counter()
        grasps = self._select(grids, obstacle, obstacle_only, opening, cell, max_grasps)
        timings['refine'] = time.perf_counter() - refine_started
        timings['total'] = time.perf_counter() - started
        evaluated = int(sum(len(g.decision) for g in grids))
        positive = int(sum(int((g.decision > settings.svm_threshold).sum()) for g in grids))
        message = (f'{len(grasps)} grasps from {len(grids)} roll/tilt grids, {evaluated} '
                   f'vertices classified, {positive} positive')
        if truncated:
            message += f' (time budget {budget:.2f} s reached: searched {len(grids)} of ' \
                       f'{len(rolls) * len(tilts)} grids)'
        if not grasps:
            message = 'no grasp found: ' + message
        return PlanResult(grasps, timings, grids, evaluated, positive, message)

    def _support(self, region_points: np.ndarray, basket: Optional[BasketModel]):
        """A point on the support plane and its unit normal (cloud frame)."""
        if basket is not None:
            return basket.pose[:3, 3].copy(), basket.pose[:3, 2].copy()
        if self.settings.support_from_lowest_point:
            z = float(np.percentile(region_points[:, 2], 1.0))
        else:
            z = self.settings.support_z
        return np.array([0.0, 0.0, z]), np.array([0.0, 0.0, 1.0])

    def _classify(self, points, pivot, world_r_g, region_size, cell, opening, support_point,
                  support_normal, base_rotation, timings, roll, tilt) -> Optional[RollGrid]:
        started = time.perf_counter()
        built = self.build_grid(points, pivot, world_r_g, region_size, cell, support_point,
                                support_normal, base_rotation)
        if built is None:
            return None
        grid, support_g, vi, vj = built
        # something under the centre: the highest of the four cells around the vertex
        heights = grid.heights
        centre_height = np.maximum.reduce([heights[vi - 1, vj - 1], heights[vi - 1, vj],
                                           heights[vi, vj - 1], heights[vi, vj]])
        occupied = centre_height >= self.settings.min_object_height
        vi, vj = vi[occupied], vj[occupied]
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
                opening: float, cell: float, max_grasps: int) -> List[GraspCandidate]:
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
        for score, index, position in table[:settings.max_refined]:
            grid = grids[int(index)]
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
            closed = self.check_and_close(pose, nearby, opening, nearby_fixed)
            if closed is None:
                continue
            width = closed[0]
            finger_points = np.stack([pose[:3, 3] - width / 2 * pose[:3, 1],
                                      pose[:3, 3] + width / 2 * pose[:3, 1]])
            final = float(score) + settings.width_bonus * (1.0 - width / opening)
            refined.append(GraspCandidate(
                pose=pose, opening_width=opening, score=final, planner='haf',
                finger_points=finger_points, roll=float(grid.roll), tilt=float(grid.tilt),
                details={'svm_decision': float(grid.decision[int(position)]),
                         'neighbour_weight': float(grid.weight[int(position)]),
                         'classification_score': float(score),
                         'closed_width': width, 'object_top_g': height[1],
                         'grid_index': int(index), 'vertex': (vi, vj), 'cell_size': cell}))
            if len(refined) >= pool:
                break
        refined.sort(key=lambda g: -g.score)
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


def _same_grasp_axes(pose_a: np.ndarray, pose_b: np.ndarray, cos_limit: float) -> bool:
    """True when two grasps approach alike and close along about the same line (+-y)."""
    return (float(pose_a[:3, 2] @ pose_b[:3, 2]) >= cos_limit
            and abs(float(pose_a[:3, 1] @ pose_b[:3, 1])) >= cos_limit)
