"""The model-free geometry of the HAF planner: grid frames, height grids per roll/tilt,
grasp heights and the check of a grasp pose against the observed points (one hand).

Frames: the cloud frame (z up, m); the base frame B of a request (z_B = -approach, x_B the
search region's x axis); the grid frame G of one hand orientation (z_G = -approach of that
roll/tilt, y_G = closing axis). Grasp poses follow the package convention (+z approach,
+y closing). Pure numpy, no ROS.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import numpy as np

from bin_picking.basket_model import BasketModel
from bin_picking.grasp import PlanningError
from bin_picking.hand_geometry import HandGeometry, hand_profile
from bin_picking.haf_grasping.features import HALF_WINDOW, WINDOW
from bin_picking.haf_grasping.height_grid import HeightGrid, make_height_grid
from bin_picking.haf_grasping.settings import HafSettings
from bin_picking.transforms import frame_from_axes, rot_y, rot_z

# grid frame G -> grasp frame: x_grasp = -x_G, y_grasp = y_G, z_grasp = -z_G (approach down)
G_R_GRASP = np.diag([-1.0, 1.0, -1.0])
WIDENING_SLICE = 0.003   # m, slices in which a grasped part is followed below the fingertips
AXIS_CELL = 0.003        # m, footprint cells of the grasped part for its principal axis
WIDENING_JUMP = 0.006    # m, a slice reaching this much further out (or in) is something else
FINGER_ON_SUPPORT = 1e-4  # m, a finger footprint no higher than this holds only the support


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

    def occupied_vertices(self, heights: np.ndarray, vi: np.ndarray,
                          vj: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """The grid vertices (row, column index arrays) with something under the centre: the
        highest of the four cells around the vertex at least ``min_object_height`` m above
        the support (``heights``: the grid's heights above the support, m)."""
        centre_height = np.maximum.reduce([heights[vi - 1, vj - 1], heights[vi - 1, vj],
                                           heights[vi, vj - 1], heights[vi, vj]])
        occupied = centre_height >= self.settings.min_object_height
        return vi[occupied], vj[occupied]

    @staticmethod
    def off_wall_vertices(grid: HeightGrid, wall_points_g: np.ndarray, vi: np.ndarray,
                          vj: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """The grid vertices (row, column index arrays) none of whose four cells holds a
        point of the basket's walls (``wall_points_g``: (N, 3) in the grid frame G, m).

        The walls are in the height grid so that the features see them as obstacles, but a
        grasp centre on a wall grasps the basket: the SVM likes a wall top (a long ridge) and
        its candidates can fill the whole refinement pool while the objects' wait below it.
        """
        if not len(wall_points_g) or not len(vi):
            return vi, vj
        cells = np.floor((np.asarray(wall_points_g)[:, :2] - np.asarray(grid.origin))
                         / grid.cell_size).astype(int)
        rows, cols = grid.shape
        inside = (cells[:, 0] >= 0) & (cells[:, 1] >= 0) & (cells[:, 0] < rows) & \
            (cells[:, 1] < cols)
        wall = np.zeros(grid.shape, dtype=bool)
        wall[cells[inside, 0], cells[inside, 1]] = True
        on_wall = wall[vi - 1, vj - 1] | wall[vi - 1, vj] | wall[vi, vj - 1] | wall[vi, vj]
        return vi[~on_wall], vj[~on_wall]

    def feasible_windows(self, windows: np.ndarray, opening: float, cell: float) -> np.ndarray:
        """Mask of height windows (n, 14, 14; m above a flat support) where the hand can go
        down: something between the fingers, and the fingertips reach
        :meth:`required_pad_overlap` of its height below its top (``min_pad_overlap``, or
        ``min_pad_overlap_fraction`` of the height for a thinner object) while clearing both
        finger footprints and keeping the palm above everything (the rule of
        :meth:`grasp_height`, read from the window alone)."""
        settings, hand = self.settings, self.hand
        regions = self.window_footprints(opening, cell)

        def top(name: str) -> np.ndarray:
            rows, cols = regions[name]
            return windows[:, rows, cols].max(axis=(1, 2))
        centre = top('centre')
        fingers = np.maximum(top('finger_pos'), top('finger_neg'))
        low = centre < settings.low_object_height
        fingertip = np.maximum.reduce([
            centre - settings.grasp_depth - hand.pad_length / 2,
            self.finger_bound(fingers, low), self.support_bound(low),
            top('palm') + settings.clearance - hand.finger_length])
        return (centre >= settings.min_object_height) & \
            (fingertip <= centre - self.required_pad_overlap(centre))

    def support_bound(self, low):
        """Lowest fingertip height (m above the bare support): ``support_clearance`` under
        a low object (``low``: its top between the fingers below ``low_object_height``; a
        pen, a plate), else ``clearance`` (scalar or array, as ``low``)."""
        settings = self.settings
        return np.where(low, min(settings.support_clearance, settings.clearance),
                        settings.clearance)

    def finger_bound(self, finger_height, low):
        """Lowest fingertip height (m above the support) over finger footprints whose
        highest observed point is ``finger_height`` m above the support (scalar or array):
        ``clearance`` above anything observed there; over the bare support (no point
        higher than ``FINGER_ON_SUPPORT``) :meth:`support_bound`, so that the pads of a
        thin object lying on the support (``low``) reach below its widest section."""
        settings = self.settings
        height = np.asarray(finger_height, dtype=float)
        bare = self.support_bound(low)
        return np.maximum(np.where(height > FINGER_ON_SUPPORT, height + settings.clearance,
                                   bare), bare)

    def required_pad_overlap(self, height):
        """How far (m) the pads must reach below the top of an object ``height`` m above
        the support (scalar or array): ``min_pad_overlap``, or ``min_pad_overlap_fraction``
        of the height when that is less, so that a thin object lying on the support (a pen,
        a ring, a plate) is grasped below its widest section rather than not at all."""
        settings = self.settings
        if settings.min_pad_overlap_fraction <= 0:
            return settings.min_pad_overlap + 0.0 * np.asarray(height)
        return np.minimum(settings.min_pad_overlap,
                          settings.min_pad_overlap_fraction * np.asarray(height))

    def grasp_height(self, grid: RollGrid, vi: int, vj: int,
                     opening: float) -> Optional[Tuple[float, float]]:
        """z_G of the TCP for a grasp at vertex (vi, vj), and the object top (m, grid frame);
        None when the fingertips cannot reach :meth:`required_pad_overlap` below the top
        (``min_pad_overlap``, or ``min_pad_overlap_fraction`` of the object's height above
        the support under the centre when that is less) without touching anything."""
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
        finger_height = max(float(grid.grid.heights[f].max()) for f in fingers)
        pad_half = hand.pad_length / 2
        fingertip = top - settings.grasp_depth - pad_half
        low = top - support_centre < settings.low_object_height
        fingertip = max(fingertip, finger_support + float(self.support_bound(low)))
        if finger_height > FINGER_ON_SUPPORT:
            fingertip = max(fingertip, finger_top + settings.clearance)
        palm = self._footprint(grid, vi, vj, -hand.palm_width / 2, hand.palm_width / 2,
                               -hand.palm_depth / 2, hand.palm_depth / 2)
        palm_top = float(top_abs[palm].max())
        palm_above_tip = hand.finger_length  # the palm face is finger_length above the tip
        fingertip = max(fingertip, palm_top + settings.clearance - palm_above_tip)
        if fingertip > top - float(self.required_pad_overlap(top - support_centre)):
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
                        obstacle_only: Optional[np.ndarray] = None) -> Optional[float]:
        """Closed width (m) of a grasp ``pose`` against the observed ``points``, or None.

        None when a point lies inside the open finger boxes (swept from above: the boxes
        extend up to the palm) or the palm box, when nothing lies between the pads, when
        an ``obstacle_only`` point (the basket's walls) lies between the fingers, or when
        the grasped part is wider just below the fingertips (within
        ``widening_check_depth``, inside the open hand) by more than
        ``max_widening_below_pads`` on a side than between the pads: the pads would close
        above its widest section (a lying mug or bottle wider than the stroke).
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
        half_width = float(np.abs(local[between, 1]).max())
        if self.settings.widening_check_depth > 0:
            # the pads close above the widest section when the grasped part goes on getting
            # wider just below the fingertips: the squeeze would push it out downwards
            below = across & ~fixed & (local[:, 2] > z_tip) & \
                (local[:, 2] <= z_tip + self.settings.widening_check_depth) & \
                (np.abs(local[:, 1]) <= half_open)
            for sign in (-1.0, 1.0):        # each pad's side on its own
                side_between = sign * local[between, 1]
                reach = max(float(side_between.max()), 0.0) if len(side_between) else 0.0
                widening = self._widening(local[below, 2] - z_tip, sign * local[below, 1],
                                          reach, half_open)
                if widening > self.settings.max_widening_below_pads:
                    return None
        width = 2.0 * half_width + self.settings.closing_margin
        width = min(max(width, hand.min_opening), opening)
        return width

    def _widening(self, depth: np.ndarray, side: np.ndarray, reach: float,
                  half_open: float) -> float:
        """How much wider (m) than ``reach`` (the pad's contact, m from the TCP on one side)
        the grasped part gets below the fingertips. ``depth``: m below the fingertips and
        ``side``: m towards that pad of the points under the open hand. The part is followed
        down in slices of ``WIDENING_SLICE``; a slice whose outermost point lies more than
        ``WIDENING_JUMP`` beyond (or inside) the previous one's is a neighbour (or the part
        ends), and stops the descent.
        A part that fills the open hand below the fingertips is infinitely wider."""
        outer = reach
        for start in np.arange(0.0, self.settings.widening_check_depth, WIDENING_SLICE):
            in_slice = side[(depth > start) & (depth <= start + WIDENING_SLICE)]
            if not len(in_slice):
                continue
            widest = float(in_slice.max())
            if widest > outer + WIDENING_JUMP or widest < outer - WIDENING_JUMP:
                break                   # a jump out: something else; a jump in: it ended
            outer = max(outer, widest)
            if outer >= half_open - 1e-3:
                return math.inf
        return outer - reach

    def contact_length(self, pose: np.ndarray, points: np.ndarray, opening: float,
                       obstacle_only: Optional[np.ndarray] = None) -> float:
        """Shorter of the two pads' contact lengths (m) along the finger width, estimated
        from the observed ``points`` ((N, 3), cloud frame) for a grasp ``pose`` (4x4, cloud
        frame) opened to ``opening`` m.

        For each pad, the points between the open fingers (``|x| <= finger_width / 2``,
        between the fingertips and the palm, not basket walls) on its side are closed on:
        the outermost of them is the first contact, and the points within
        ``contact_tolerance`` of it span the contact along x. A face across the closing
        axis (a box side, a lying cylinder across its axis, a ball) spans most of the finger
        width; a corner or the chord of a rim touches the pad at a point, about which the
        object swings out under its weight. 0 when a side has no point.
        """
        _, local, between = self._between_pads(pose, points, opening, obstacle_only)
        lengths = []
        for sign in (-1.0, 1.0):
            side = between & (sign * local[:, 1] > 0.0)
            if not side.any():
                return 0.0
            outward = sign * local[side, 1]
            touching = outward >= outward.max() - self.settings.contact_tolerance
            along = local[side, 0][touching]
            lengths.append(float(along.max() - along.min()))
        return min(lengths)

    def grasped_height(self, pose: np.ndarray, points: np.ndarray, width: float,
                       support_point: np.ndarray, support_normal: np.ndarray,
                       obstacle_only: Optional[np.ndarray] = None) -> float:
        """Height (m, along ``support_normal`` above the support plane through
        ``support_point``; cloud frame) of the highest observed point between the closed
        pads of a grasp ``pose`` (4x4, cloud frame) closed to ``width`` m: the
        part's ``|x| <= finger_width / 2``, ``|y| <= width / 2``, below the fingertips and
        at most one finger length above them. Basket-wall points (``obstacle_only``) do not
        count. 0 when nothing is there."""
        offset, _, part = self._between_pads(pose, points, width, obstacle_only)
        if not part.any():
            return 0.0
        world = offset[part] + pose[:3, 3]
        return float(((world - support_point) @ support_normal).max())

    def _between_pads(self, pose: np.ndarray, points: np.ndarray, width: float,
                      obstacle_only: Optional[np.ndarray]
                      ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The observed ``points`` ((N, 3), cloud frame) near a grasp ``pose`` (4x4, cloud
        frame) with the pads ``width`` m apart, basket-wall points (``obstacle_only``) left
        out: their offsets from the TCP (M, 3; cloud axes), the same in the grasp frame
        (M, 3), and (M,) whether each lies between the pads (``|x| <= finger_width / 2``,
        ``|y| <= width / 2``, between the palm face and the fingertips)."""
        hand = self.hand
        offset = np.asarray(points) - pose[:3, 3]
        reach = hand.finger_length + width / 2.0 + hand.finger_width
        close = np.abs(offset).max(axis=1) <= reach
        if obstacle_only is not None:
            close &= ~np.asarray(obstacle_only, dtype=bool)
        offset = offset[close]
        local = offset @ pose[:3, :3]
        between = ((np.abs(local[:, 0]) <= hand.finger_width / 2.0)
                   & (np.abs(local[:, 1]) <= width / 2.0)
                   & (local[:, 2] <= hand.fingertip_z) & (local[:, 2] >= hand.palm_face_z))
        return offset, local, between

    def closing_axis_alignment(self, pose: np.ndarray, points: np.ndarray, width: float,
                               obstacle_only: Optional[np.ndarray] = None
                               ) -> Tuple[float, float]:
        """How far a grasp closes along the long axis of what it grasps.

        ``pose``: 4x4 grasp pose (cloud frame), ``points``: (N, 3) observed points near it,
        ``width``: closed width (m). The points of the grasped part are those within the
        closed width across the closing axis (``|y| <= width / 2``), above the fingertips
        (at most ``finger_length`` + ``axis_radius`` + width / 2 from the TCP), not basket
        walls, and within ``axis_radius`` of the TCP along the finger width (x); the principal axis
        of their footprint in the grasp's x-y plane (``AXIS_CELL`` cells) gives (|cos| of
        the angle between that axis and the closing axis y, elongation 1 - minor / major
        variance). (0, 0) when fewer than
        ``min_axis_points`` points are there. A lying cylinder grasped across its axis gives
        (about 0, near 1), one grasped along its axis (about 1, near 1); a sphere (any, 0).
        """
        settings = self.settings
        offset = np.asarray(points) - pose[:3, 3]
        # only points within a cube around the TCP can be part of it (cheap first cut)
        reach = settings.axis_radius + width / 2.0 + self.hand.finger_length
        close = np.abs(offset).max(axis=1) <= reach
        if obstacle_only is not None:
            close &= ~np.asarray(obstacle_only, dtype=bool)
        local = offset[close] @ pose[:3, :3]
        part = ((np.abs(local[:, 1]) <= width / 2.0) & (local[:, 2] <= self.hand.fingertip_z)
                & (np.abs(local[:, 0]) <= settings.axis_radius))
        if int(part.sum()) < settings.min_axis_points:
            return 0.0, 0.0
        # the part's footprint seen from the approach: one sample per AXIS_CELL cell, so
        # that steep walls (many points over few cells) do not weigh in
        index = np.floor(local[part, :2] / AXIS_CELL).astype(np.int64)
        keys = np.unique((index[:, 0] << 32) + (index[:, 1] & 0xFFFFFFFF))
        if len(keys) < 3:
            return 0.0, 0.0
        cells = np.column_stack([keys >> 32, (keys & 0xFFFFFFFF).astype(np.int64)])
        cells[:, 1] = np.where(cells[:, 1] >= 1 << 31, cells[:, 1] - (1 << 32), cells[:, 1])
        xy = (cells - cells.mean(axis=0)) * AXIS_CELL
        variances, axes = np.linalg.eigh(xy.T @ xy / len(xy))
        if variances[1] <= 1e-12:
            return 0.0, 0.0
        return float(abs(axes[1, 1])), float(1.0 - max(variances[0], 0.0) / variances[1])
