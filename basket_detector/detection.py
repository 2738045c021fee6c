"""Basket detection (the HAF paper's ``DetectAndDeleteBox``): find the basket in a scene cloud,
keep it as an obstacle (a BasketModel) and cut out the points of the objects inside it.

Pure numpy/scipy, no rclpy. Input: an (N, 3) scene cloud in the world frame (metres, z up):
basket + objects + floor or table. Output: a :class:`BasketDetection` with the basket
(pose = centre of the inner floor, x along the long side, z up out of the basket), its inner
length, width, wall height and wall thickness, and a mask of the object points (inside the
basket, above its floor, with floor, walls and rim removed).

Method (every stage vectorised, on a strided subsample of ``fit_points`` points; only the
final cut touches every point):

1. Support planes: peaks of the height histogram, refined by least squares (floor, table, or
   the basket's own floor when nothing else is in view).
2. For a support plane (lowest first): points above it, a top-view occupancy grid, its
   connected components; the minimum-area rectangle of a component's convex hull is the
   first footprint of a basket candidate.
3. The rim: the highest point of every 1 cm bin along the footprint's border, a RANSAC plane
   through them (tolerates objects that hide part of the rim) gives the basket's tilt and
   rim height; the outer rim edges of the four sides (see :func:`_side_edges`) give the yaw
   and the footprint, re-measured looking along the rim normal (three rounds).
4. Plausibility: sizes in range, rim visible along ``min_rim_coverage`` of the border, a
   cavity (a box top or a table is not a basket).
5. Refinement: robust (Cauchy) least squares of the signed distance of the points near the
   model to the floor and wall boxes, over the pose (6) and, for unknown dimensions, inner
   length, width, wall height and wall thickness (the thickness through the outer rim
   edges).
6. Cut: points inside the inner walls (less ``wall_margin``) and above the floor by more
   than ``floor_margin`` or, when the floor is noisier, ``noise_factor`` robust standard
   deviations of its points (sensor noise grows with the square of the distance); the same
   for each wall (a wall seen face-on by an oblique camera is noisier across its face).

Table-top mode removes only the support plane. Bad input raises ValueError with a message
saying what is wrong (empty cloud, no basket in view, two planes, ...).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError

from bin_picking.basket_model import BasketModel
from bin_picking.settings import load_settings, setting
from bin_picking.transforms import make_transform, rotation_about_axis

NODE_NAME = 'basket_detector'
CORNER_GAP = 0.01  # m, the ends of each side left out when its rim edge is measured
EDGE_BIN_QUANTILE = 85.0  # percentile of the per-bin outermost rim points taken as the edge


@dataclass(frozen=True)
class BasketDetectorSettings:
    """Every parameter of the ``basket_detector`` node (defaults: config/basket_detector.yaml).

    Lengths in metres, angles in radians.
    """

    frame_id: str = setting('frame the input cloud must be in (world frame, z up)')
    table_top: bool = setting('no basket: remove only the support plane (table-top mode)')
    known_dimensions: bool = setting('true: the inner_length, inner_width, wall_height and '
                                     'wall_thickness below are known, fit only the pose')
    inner_length: float = setting('known inner length of the basket, m', 0.05, 3.0)
    inner_width: float = setting('known inner width of the basket, m', 0.05, 3.0)
    wall_height: float = setting('known wall height (inner floor to rim), m', 0.01, 1.0)
    wall_thickness: float = setting('known wall thickness (also the first guess when '
                                    'the dimensions are estimated), m', 0.001, 0.1)
    floor_thickness: float = setting('thickness of the basket floor (not observable from '
                                     'above), m', 0.0, 0.1)
    min_inner_size: float = setting('smallest inner width accepted as a basket, m', 0.02, 3.0)
    max_inner_size: float = setting('largest inner length accepted as a basket, m', 0.05, 5.0)
    min_wall_height: float = setting('lowest wall height accepted as a basket, m', 0.005, 1.0)
    max_wall_thickness: float = setting('thickest wall searched for, m', 0.002, 0.2)
    max_tilt: float = setting('largest basket tilt from world z accepted, rad', 0.0, 1.0)
    max_support_tilt: float = setting('largest tilt of a support plane (floor, table) from '
                                      'world z, rad', 0.0, 1.0)
    fit_points: int = setting('points kept (strided subsample) for the fit', 1000, 10000000)
    refine_points: int = setting('points used by the least-squares refinement', 200, 1000000)
    grid_cell: float = setting('cell size of the top-view occupancy grid, m', 0.001, 0.05)
    support_band: float = setting('half thickness of a support plane, m', 0.001, 0.05)
    min_plane_fraction: float = setting('smallest share of the points that makes a support '
                                        'plane', 0.001, 1.0)
    min_rim_coverage: float = setting('share of the rim border that must be seen', 0.0, 1.0)
    min_cavity_fraction: float = setting('share of the inner area that must lie well below the '
                                         'rim (tells a basket from a box top)', 0.0, 1.0)
    fit_scale: float = setting('scale of the robust (Cauchy) loss of the refinement, m',
                               0.0005, 0.05)
    wall_margin: float = setting('object points keep this distance from the inner walls, m',
                                 0.0, 0.1)
    floor_margin: float = setting('object points lie at least this far above the basket '
                                  'floor, m', 0.0, 0.1)
    noise_factor: float = setting('object points lie this many robust standard deviations '
                                  'of the floor (wall) points away from the floor (wall) '
                                  'when that is more than floor_margin (wall_margin)',
                                  0.0, 10.0)
    max_floor_margin: float = setting('largest floor margin the noise may ask for, m',
                                      0.0, 0.1)
    max_wall_margin: float = setting('largest wall margin the noise may ask for, m',
                                     0.0, 0.1)
    table_margin: float = setting('table-top mode: object points lie this far above the '
                                  'table plane, m', 0.0, 0.1)
    min_points: int = setting('fewest finite points accepted in a cloud', 1, 10000000)


def load_detector_settings(**overrides: Any) -> BasketDetectorSettings:
    """Settings with defaults from config/basket_detector.yaml and ``overrides`` applied."""
    return load_settings(BasketDetectorSettings, NODE_NAME, overrides)


@dataclass(frozen=True)
class Plane:
    """A plane n . p = offset (world frame, unit normal pointing up) and its inlier share."""

    normal: np.ndarray
    offset: float
    fraction: float

    def height_of(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (m) of (N, 3) world points above the plane."""
        return dot_rows(points, self.normal) - self.offset

    def height_at(self, x: float, y: float) -> float:
        """World z (m) of the plane above/below the world point (x, y)."""
        n = self.normal
        return float((self.offset - n[0] * x - n[1] * y) / n[2])


@dataclass
class BasketDetection:
    """Result of :func:`detect_basket` (world frame, metres).

    ``object_mask`` is a boolean mask over the input points (NaN points are False).
    ``support_height``: world z of the basket's inner floor centre, or of the table plane
    below the objects' centroid in table-top mode.
    """

    basket: Optional[BasketModel]
    object_mask: np.ndarray
    support: Optional[Plane]
    support_height: float
    message: str
    timings: Dict[str, float] = field(default_factory=dict)
    floor_margin: float = 0.0   # m, the margin above the floor (or table) that was cut
    wall_margins: Tuple[float, ...] = ()  # m, margins of the +x, -x, +y, -y inner walls

    @property
    def basket_found(self) -> bool:
        """True when a basket was fitted (False in table-top mode)."""
        return self.basket is not None


# ---------------------------------------------------------------------------------------------
# small geometry helpers
# ---------------------------------------------------------------------------------------------
def min_area_rectangle(points_2d: np.ndarray) -> Tuple[np.ndarray, float, np.ndarray]:
    """Minimum-area enclosing rectangle of (N, 2) points (rotating calipers on the hull).

    Returns (centre (2,), angle of its first axis in rad, half extents (2,)) with the first
    axis the longer one.
    """
    try:
        hull = points_2d[ConvexHull(points_2d).vertices]
    except (QhullError, ValueError):
        hull = points_2d
    edges = np.diff(np.vstack([hull, hull[:1]]), axis=0)
    angles = np.unique(np.mod(np.arctan2(edges[:, 1], edges[:, 0]), np.pi / 2.0))
    cos, sin = np.cos(angles), np.sin(angles)
    along = hull[:, 0][None, :] * cos[:, None] + hull[:, 1][None, :] * sin[:, None]
    across = -hull[:, 0][None, :] * sin[:, None] + hull[:, 1][None, :] * cos[:, None]
    span_a = along.max(axis=1) - along.min(axis=1)
    span_b = across.max(axis=1) - across.min(axis=1)
    best = int(np.argmin(span_a * span_b))
    angle = float(angles[best])
    mid_a = (along[best].max() + along[best].min()) / 2.0
    mid_b = (across[best].max() + across[best].min()) / 2.0
    centre = np.array([mid_a * cos[best] - mid_b * sin[best],
                       mid_a * sin[best] + mid_b * cos[best]])
    half = np.array([span_a[best], span_b[best]]) / 2.0
    if half[1] > half[0]:
        angle += np.pi / 2.0
        half = half[::-1]
    return centre, angle, half


def to_frame(points: np.ndarray, origin: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """(N, 3) points (m) expressed in the frame (origin, rotation columns = axes).

    Element-wise arithmetic, not BLAS: an (N, 3) x (3, 3) product through a multithreaded
    BLAS slows down badly when other processes share the cores.
    """
    dtype = points.dtype if points.dtype in (np.float32, np.float64) else np.float64
    rotation = np.asarray(rotation, dtype=dtype)
    origin = np.asarray(origin, dtype=dtype)
    x = points[:, 0] - origin[0]
    y = points[:, 1] - origin[1]
    z = points[:, 2] - origin[2]
    local = np.empty((points.shape[0], 3), dtype=dtype)
    for axis in range(3):
        column = local[:, axis]
        np.multiply(x, rotation[0, axis], out=column)
        column += y * rotation[1, axis]
        column += z * rotation[2, axis]
    return local


def dot_rows(points: np.ndarray, vector: np.ndarray) -> np.ndarray:
    """(N,) dot products of (N, 3) points with a 3-vector (element-wise, no BLAS)."""
    vector = np.asarray(vector, dtype=points.dtype if points.dtype == np.float32 else float)
    result = points[:, 0] * vector[0]
    result += points[:, 1] * vector[1]
    result += points[:, 2] * vector[2]
    return result


def _plane_basis(normal: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane perpendicular to ``normal`` (first one ~world x)."""
    reference = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0])
    first = reference - normal * (reference @ normal)
    first /= np.linalg.norm(first)
    return first, np.cross(normal, first)


def _fit_plane(points: np.ndarray) -> Tuple[np.ndarray, float]:
    """Least-squares plane (unit normal with positive z, offset) through (N, 3) points."""
    centroid = points.mean(axis=0)
    centred = points - centroid
    normal = np.linalg.eigh(centred.T @ centred)[1][:, 0]
    if normal[2] < 0:
        normal = -normal
    return normal, float(normal @ centroid)


def _ransac_height_plane(xy: np.ndarray, h: np.ndarray, threshold: float,
                         rng: np.random.Generator, hypotheses: int = 200
                         ) -> Tuple[np.ndarray, np.ndarray]:
    """Robust plane h = a x + b y + c through samples; returns ((a, b, c), inlier mask)."""
    count = xy.shape[0]
    design = np.column_stack([xy, np.ones(count)])
    picks = rng.integers(0, count, (hypotheses, 3))
    coefficients = np.full((hypotheses, 3), np.nan)
    systems = design[picks]
    determinants = np.linalg.det(systems)
    solvable = np.abs(determinants) > 1e-9
    coefficients[solvable] = np.linalg.solve(systems[solvable],
                                             h[picks][solvable][..., None])[..., 0]
    residual = np.abs(design @ coefficients[solvable].T - h[:, None])
    if residual.shape[1] == 0:
        inliers = np.ones(count, dtype=bool)
    else:
        scores = (residual < threshold).sum(axis=0)
        inliers = residual[:, int(np.argmax(scores))] < threshold
    for _ in range(2):
        solution = np.linalg.lstsq(design[inliers], h[inliers], rcond=None)[0]
        inliers = np.abs(design @ solution - h) < threshold
        if inliers.sum() < 3:
            break
    return solution, inliers


def _basket_boxes(length: float, width: float, height: float, thickness: float,
                  floor: float) -> tuple:
    """(centre, half extents) of the floor, the +x wall and the +y wall (basket frame, m);
    the -x and -y walls are their mirror images."""
    half_l, half_w = length / 2.0, width / 2.0
    wall_centre_z = (height - floor) / 2.0
    wall_half_z = (height + floor) / 2.0
    return (
        ((0.0, 0.0, -floor / 2.0), (half_l + thickness, half_w + thickness, floor / 2.0)),
        ((half_l + thickness / 2.0, 0.0, wall_centre_z),
         (thickness / 2.0, half_w + thickness, wall_half_z)),
        ((0.0, half_w + thickness / 2.0, wall_centre_z),
         (half_l, thickness / 2.0, wall_half_z)),
    )


def box_union_sdf(local: np.ndarray, length: float, width: float, height: float,
                  thickness: float, floor: float, gradient: bool = False):
    """Signed distance (m) of basket-frame points to the union of the floor and wall boxes;
    with ``gradient`` also its (N, 3) gradient with respect to the points."""
    # the basket is symmetric: fold x and y onto the positive side (walls x_pos and y_pos)
    x, y, z = np.abs(local[:, 0]), np.abs(local[:, 1]), local[:, 2]
    best = None
    best_q = None
    for (cx, cy, cz), (hx, hy, hz) in _basket_boxes(length, width, height, thickness, floor):
        qx = np.abs(x - cx) - hx
        qy = np.abs(y - cy) - hy
        qz = np.abs(z - cz) - hz
        outside = np.sqrt(np.maximum(qx, 0.0) ** 2 + np.maximum(qy, 0.0) ** 2
                          + np.maximum(qz, 0.0) ** 2)
        distance = outside + np.minimum(np.maximum(np.maximum(qx, qy), qz), 0.0)
        if best is None:
            best = distance
            if gradient:
                best_q = [qx, qy, qz, x - cx, y - cy, z - cz]
            continue
        closer = distance < best
        best = np.where(closer, distance, best)
        if gradient:
            best_q = [np.where(closer, new, old) for new, old in
                      zip((qx, qy, qz, x - cx, y - cy, z - cz), best_q)]
    if not gradient:
        return best
    q = np.column_stack(best_q[:3])
    offset_sign = np.sign(np.column_stack(best_q[3:]))
    positive = np.maximum(q, 0.0)
    length_out = np.linalg.norm(positive, axis=1)
    outside = length_out > 1e-12
    grad = np.zeros_like(q)
    grad[outside] = positive[outside] / length_out[outside, None]
    inside = ~outside
    grad[inside, np.argmax(q[inside], axis=1)] = 1.0
    grad *= offset_sign
    grad[:, 0] *= np.where(local[:, 0] < 0, -1.0, 1.0)  # unfold
    grad[:, 1] *= np.where(local[:, 1] < 0, -1.0, 1.0)
    return best, grad


def theil_sen_slope(x: np.ndarray, y: np.ndarray) -> float:
    """Median of the pairwise slopes of (x, y) samples (robust line slope)."""
    i, j = np.triu_indices(x.size, 1)
    run = x[j] - x[i]
    usable = np.abs(run) > 1e-12
    if not usable.any():
        return 0.0
    return float(np.median((y[j] - y[i])[usable] / run[usable]))


# ---------------------------------------------------------------------------------------------
# stages
# ---------------------------------------------------------------------------------------------
def validated_points(points: np.ndarray, settings: BasketDetectorSettings
                     ) -> Tuple[np.ndarray, np.ndarray]:
    """(finite (M, 3) float32 points, finite mask over the input); ValueError for bad input."""
    array = np.asarray(points)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f'the cloud must be an (N, 3) array of x, y, z, got shape {array.shape}')
    if array.shape[0] == 0:
        raise ValueError('the cloud is empty (0 points): nothing to detect')
    array = np.ascontiguousarray(array, dtype=np.float32)
    # a row sum is NaN or infinite exactly when a coordinate is (sums beyond 3e38 m aside)
    finite = np.isfinite(array[:, 0] + array[:, 1] + array[:, 2])
    count = int(finite.sum())
    if count == 0:
        raise ValueError(f'the cloud has no finite points ({array.shape[0]} points, all NaN '
                         'or infinite)')
    if count < settings.min_points:
        raise ValueError(f'the cloud has only {count} finite points; at least '
                         f'{settings.min_points} are needed to find a basket or table')
    return (array if count == array.shape[0] else array[finite]), finite


def strided_sample(points: np.ndarray, count: int) -> np.ndarray:
    """At most ``count`` points (a regular stride through the cloud), as float64."""
    stride = max(1, int(np.ceil(points.shape[0] / count)))
    return np.asarray(points[::stride], dtype=float)


def find_support_planes(sample: np.ndarray, settings: BasketDetectorSettings
                        ) -> List[Plane]:
    """Horizontal-ish planes (within ``max_support_tilt`` of world z) holding at least
    ``min_plane_fraction`` of the points, lowest first."""
    band = settings.support_band
    z = sample[:, 2]
    low, high = float(z.min()), float(z.max())
    bin_size = band / 2.0
    bins = max(1, int(np.ceil((high - low) / bin_size)) + 1)
    counts = np.bincount(((z - low) / bin_size).astype(np.int64), minlength=bins)
    window = np.convolve(counts, np.ones(5), mode='same')  # +-2 bins = +-band
    needed = settings.min_plane_fraction * z.size
    order = np.argsort(-window)
    planes: List[Plane] = []
    taken = np.zeros(bins, dtype=bool)
    suppress = max(1, int(round(3 * band / bin_size)))
    for peak in order:
        if window[peak] < needed:
            break
        if taken[peak]:
            continue
        taken[max(0, peak - suppress):peak + suppress + 1] = True
        height = low + (peak + 0.5) * bin_size
        inliers = np.abs(z - height) < band
        normal, offset = np.array([0.0, 0.0, 1.0]), height
        for _ in range(3):
            if inliers.sum() < 3:
                break
            chosen = np.flatnonzero(inliers)
            normal, offset = _fit_plane(sample[chosen[::max(1, chosen.size // 5000)]])
            inliers = np.abs(dot_rows(sample, normal) - offset) < band
        tilt = np.arccos(np.clip(normal[2], -1.0, 1.0))
        if tilt > settings.max_support_tilt or inliers.sum() < needed:
            continue
        if any(abs(p.offset - offset) < 2 * band and p.normal @ normal > 0.99 for p in planes):
            continue
        planes.append(Plane(normal, offset, float(inliers.mean())))
    planes.sort(key=lambda plane: plane.offset)
    return planes


@dataclass
class _Candidate:
    """A basket candidate during the fit (frame: z = basket up, x = long axis)."""

    rotation: np.ndarray
    origin: np.ndarray          # a point on the rim plane above the footprint centre
    half_outer: np.ndarray      # outer half length, half width of the footprint
    sides_seen: np.ndarray      # (4,) bool: outer rim edge measured on +x, -x, +y, -y
    rim_coverage: float = 0.0
    notes: List[str] = field(default_factory=list)


def _occupancy_components(uv: np.ndarray, cell: float) -> Tuple[np.ndarray, np.ndarray, int]:
    """Label the top-view occupancy grid of (N, 2) points: (label per point, component sizes
    in cells (index 0 = background), number of components)."""
    corner = uv.min(axis=0)
    ij = ((uv - corner) / cell).astype(np.int64)
    shape = tuple(ij.max(axis=0) + 1)
    grid = np.zeros(shape, dtype=bool)
    grid[ij[:, 0], ij[:, 1]] = True
    closed = ndimage.binary_closing(grid, structure=np.ones((3, 3)), iterations=2) | grid
    labels, count = ndimage.label(closed, structure=np.ones((3, 3)))
    sizes = np.bincount(labels[grid], minlength=count + 1)
    sizes[0] = 0
    return labels[ij[:, 0], ij[:, 1]], sizes, count


def _hull_rectangle(uv: np.ndarray, cell: float) -> Tuple[np.ndarray, float, np.ndarray]:
    """Min-area rectangle of the occupied cells (cells without an occupied neighbour, i.e.
    isolated noise, are ignored) of (N, 2) points."""
    corner = uv.min(axis=0)
    ij = ((uv - corner) / cell).astype(np.int64)
    grid = np.zeros(tuple(ij.max(axis=0) + 1), dtype=bool)
    grid[ij[:, 0], ij[:, 1]] = True
    neighbours = ndimage.convolve(grid.astype(np.int16), np.ones((3, 3), dtype=np.int16),
                                  mode='constant') - grid
    keep = grid & (neighbours >= 2)
    cells = np.argwhere(keep if keep.sum() >= 3 else grid)
    centres = corner + (cells + 0.5) * cell
    corners = np.concatenate([centres + np.array([sx, sy]) * cell / 2.0
                              for sx in (-1, 1) for sy in (-1, 1)])
    return min_area_rectangle(corners)


def _frame_from(normal: np.ndarray, angle: float, basis: Tuple[np.ndarray, np.ndarray]
                ) -> np.ndarray:
    """Rotation with z = normal and x at ``angle`` in the plane basis."""
    x_axis = np.cos(angle) * basis[0] + np.sin(angle) * basis[1]
    x_axis -= normal * (x_axis @ normal)
    x_axis /= np.linalg.norm(x_axis)
    return np.column_stack([x_axis, np.cross(normal, x_axis), normal])


def _rim_samples(local: np.ndarray, half_outer: np.ndarray, band: float, step: float = 0.01
                 ) -> Tuple[np.ndarray, np.ndarray, int]:
    """Highest point of every ``step`` bin along the footprint border (within ``band`` of the
    outer edge): (xy (K, 2), heights (K,), number of border bins)."""
    x, y, h = local[:, 0], local[:, 1], local[:, 2]
    half_l, half_w = half_outer
    bin_ids = []
    total = 0
    # side index s: 0 +x, 1 -x, 2 +y, 3 -y; coordinate along the side binned by ``step``
    sides = ((x, y, half_l, half_w), (-x, y, half_l, half_w),
             (y, x, half_w, half_l), (-y, x, half_w, half_l))
    ids = np.full(x.size, -1, dtype=np.int64)
    for side, (out, along, half_across, half_along) in enumerate(sides):
        in_band = (out > half_across - band) & (np.abs(along) < half_along - CORNER_GAP)
        bins = max(1, int(np.floor(2 * (half_along - CORNER_GAP) / step)))
        index = np.clip(((along + half_along - CORNER_GAP) / step).astype(np.int64), 0, bins - 1)
        ids = np.where(in_band & (ids < 0), total + index, ids)
        bin_ids.append(bins)
        total += bins
    chosen = ids >= 0
    if not chosen.any():
        return np.zeros((0, 2)), np.zeros(0), total
    ids_c, h_c = ids[chosen], h[chosen]
    order = np.lexsort((h_c, ids_c))
    ids_sorted = ids_c[order]
    last = np.r_[ids_sorted[1:] != ids_sorted[:-1], True]
    picked = np.flatnonzero(chosen)[order[last]]
    return local[picked, :2], h[picked], total


class _NotABasket(Exception):
    """A candidate that turned out not to be a basket (reason in the message)."""


def _side_edges(local: np.ndarray, half_outer: np.ndarray, step: float = 0.01
                ) -> Tuple[np.ndarray, float, int]:
    """Outer rim edge of each side from rim-layer points (basket-aligned ``local``, z = height
    above the rim plane). All the rim layer on a side's half counts, not only a band at the
    footprint's edge: something outside the basket (an object fallen next to it) may have
    stretched the footprint far beyond the rim.

    Per side: the outermost point of every ``step`` bin along it and the Theil-Sen slope of
    those; the yaw correction is the median over the sides (a side mostly hidden by objects
    has a wrong slope of its own). The edge is then the ``EDGE_BIN_QUANTILE`` percentile of
    the per-bin outermost points corrected for that common turn: above the median because
    depth sensors lose edge pixels and sparse bins miss the edge, below the maximum because
    objects lying over the rim or fallen next to the basket widen a few bins.
    Returns (edges (4,) outward distances for +x, -x, +y, -y (NaN when unseen), turn (rad,
    counter-clockwise), number of sides seen).
    """
    x, y = local[:, 0], local[:, 1]
    edges = np.full(4, np.nan)
    turns = np.full(4, np.nan)
    half_l, half_w = half_outer
    sides = ((x, y, half_l, half_w), (-x, y, half_l, half_w),
             (y, x, half_w, half_l), (-y, x, half_w, half_l))
    # an edge turned by d (counter-clockwise) has the slope -d on the +x and -y sides and +d
    # on the -x and +y sides
    turn_sign = np.array([-1.0, 1.0, 1.0, -1.0])
    selections = [None] * 4
    for side, (out, along, _, half_along) in enumerate(sides):
        usable = half_along - CORNER_GAP
        chosen = (out > 0.0) & (np.abs(along) < usable)
        if chosen.sum() < 10 or usable <= step:
            continue
        bins = np.clip(((along[chosen] + usable) / step).astype(np.int64), 0,
                       int(2 * usable / step))
        outermost = np.full(int(2 * usable / step) + 1, -np.inf)
        np.maximum.at(outermost, bins, out[chosen])
        filled = np.isfinite(outermost)
        if filled.sum() < 4:
            continue
        centres = (np.flatnonzero(filled) + 0.5) * step - usable
        values = outermost[filled]
        slope = theil_sen_slope(centres, values) if values.size >= 6 else 0.0
        turns[side] = turn_sign[side] * np.arctan(slope)
        selections[side] = chosen
    seen = int(np.isfinite(turns).sum())
    turn = float(np.nanmedian(turns)) if seen else 0.0
    for side, (out, along, _, half_along) in enumerate(sides):
        if selections[side] is None:
            continue
        chosen = selections[side]
        corrected = out[chosen] - turn_sign[side] * np.tan(turn) * along[chosen]
        usable = half_along - CORNER_GAP
        bins = np.clip(((along[chosen] + usable) / step).astype(np.int64), 0,
                       int(2 * usable / step))
        outermost = np.full(int(2 * usable / step) + 1, -np.inf)
        np.maximum.at(outermost, bins, corrected)
        edges[side] = float(np.percentile(outermost[np.isfinite(outermost)],
                                          EDGE_BIN_QUANTILE))
    return edges, turn, seen


def _fit_candidate(points: np.ndarray, support: Plane, component_uv: np.ndarray,
                   settings: BasketDetectorSettings, rng: np.random.Generator
                   ) -> _Candidate:
    """Tilt, yaw and footprint of one component (points above the support), iterated:
    rim plane by RANSAC through the highest point of each border bin, then the outer edges of
    the rim layer side by side (robust to objects lying over the rim)."""
    normal = support.normal
    basis = _plane_basis(normal)
    centre_2d, angle, half = _hull_rectangle(component_uv, settings.grid_cell)
    origin = normal * support.offset + centre_2d[0] * basis[0] + centre_2d[1] * basis[1]
    band = settings.max_wall_thickness + 0.04
    coverage = 0.0
    for iteration in range(3):
        rotation = _frame_from(normal, angle, basis)
        local = to_frame(points, origin, rotation)
        xy, heights, bins = _rim_samples(local, half, band)
        if xy.shape[0] < 6:
            raise _NotABasket('no rim: too few points along the border of the footprint')
        solution, inliers = _ransac_height_plane(xy, heights, 0.004, rng)
        coverage = float(inliers.sum()) / max(1, bins)
        local_normal = np.array([-solution[0], -solution[1], 1.0])
        local_normal /= np.linalg.norm(local_normal)
        normal = rotation @ local_normal
        tilt = float(np.arccos(np.clip(normal[2], -1, 1)))
        if tilt > settings.max_tilt + np.radians(3.0):
            raise _NotABasket(f'the rim is tilted {np.degrees(tilt):.1f} deg (at most '
                              f'{np.degrees(settings.max_tilt):.1f} accepted)')
        rim_point = origin + rotation @ np.array([0.0, 0.0, solution[2]])
        basis = _plane_basis(normal)
        rotation = _frame_from(normal, angle, basis)
        origin = rim_point
        local = to_frame(points, origin, rotation)
        rim_layer = local[np.abs(local[:, 2]) < 0.006]
        edges, turn, seen = _side_edges(rim_layer, half)
        if seen < 3:
            raise _NotABasket(f'the rim is seen on only {seen} sides')
        sides_seen = np.isfinite(edges)
        for axis, (plus, minus) in enumerate(((0, 1), (2, 3))):
            if np.isnan(edges[plus]):
                edges[plus] = 2 * half[axis] - edges[minus]
            if np.isnan(edges[minus]):
                edges[minus] = 2 * half[axis] - edges[plus]
        shift = np.array([(edges[0] - edges[1]) / 2.0, (edges[2] - edges[3]) / 2.0, 0.0])
        origin = origin + rotation @ shift
        half = np.array([(edges[0] + edges[1]) / 2.0, (edges[2] + edges[3]) / 2.0])
        angle += turn
    rotation = _frame_from(normal, angle, basis)
    if half[1] > half[0]:
        angle += np.pi / 2.0
        half = half[::-1]
        sides_seen = sides_seen[[2, 3, 1, 0]]
        rotation = _frame_from(normal, angle, basis)
    return _Candidate(rotation, origin, half, sides_seen, coverage)


def _estimate_floor_depth(local: np.ndarray, half_inner: np.ndarray, support: Plane,
                          candidate: _Candidate, settings: BasketDetectorSettings) -> float:
    """Depth (m) of the inner floor below the rim plane (first guess for the refinement).

    From the data: the lowest dense level inside the inner walls. From the support: the
    depth at which the lowest corner of the basket's underside would touch the support
    plane (the basket rests on it). Points far below that are the support itself, seen
    under the raised side of a tilted basket by an oblique camera: then the support wins.
    """
    rotation, origin = candidate.rotation, candidate.origin
    half = candidate.half_outer
    corners = np.array([origin + rotation @ [sx * half[0], sy * half[1], 0.0]
                        for sx in (-1, 1) for sy in (-1, 1)])
    along_normal = float(rotation[:, 2] @ support.normal)
    resting = float(support.height_of(corners).min()) / max(along_normal, 1e-3) \
        - settings.floor_thickness
    resting = max(settings.min_wall_height, resting)
    inside = ((np.abs(local[:, 0]) < half_inner[0] - 0.02)
              & (np.abs(local[:, 1]) < half_inner[1] - 0.02) & (local[:, 2] < -0.003))
    depths = -local[inside, 2]
    if depths.size < 30:
        return resting
    deepest = np.percentile(depths, 99.0)
    measured = float(np.median(depths[depths > deepest - 0.01]))
    if measured > resting + settings.floor_thickness + 0.01:
        return resting
    return measured


def _refine(points_local: np.ndarray, dims: np.ndarray, half_outer: np.ndarray,
            sides_seen: np.ndarray, settings: BasketDetectorSettings, fit_dims: bool,
            iterations: int = 12) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robust Gauss-Newton (iteratively reweighted, Cauchy weights) of the pose and, with
    ``fit_dims``, the inner length, width, wall height and wall thickness.

    Residuals: the signed distance of every point (floor frame, m) to the floor and wall
    boxes, and for every side seen the gap between the model's outer face and the measured
    outer rim edge (``half_outer``; these fix the wall thickness, which the inner faces alone
    cannot). ``dims`` = (L, W, H, t). Pose derivatives are analytic (SDF gradient), the
    dimension derivatives forward differences. Returns (rotation 3x3, translation (3,), dims
    (4,)) of the model in the frame of ``points_local``.
    """
    floor = settings.floor_thickness
    scale = settings.fit_scale
    edge_weight = 0.05 * points_local.shape[0]
    size = 10 if fit_dims else 6
    signs = np.array([1.0, -1.0, 1.0, -1.0])
    seen = np.flatnonzero(sides_seen)
    rotation, translation = np.eye(3), np.zeros(3)
    dims = np.asarray(dims, dtype=float).copy()
    step = 1e-4

    def edge_residuals(translation: np.ndarray, current: np.ndarray) -> np.ndarray:
        length, width, _, thickness = current
        outer = np.array([length, length, width, width]) / 2.0 + thickness
        shift = np.array([translation[0], translation[0], translation[1], translation[1]])
        return (outer + signs * shift - np.repeat(half_outer, 2))[seen]

    for _ in range(iterations):
        local = to_frame(points_local, translation, rotation)
        on_points, grad = box_union_sdf(local, *dims, floor, gradient=True)
        on_edges = edge_residuals(translation, dims)
        jacobian = np.zeros((on_points.size + on_edges.size, size))
        count = on_points.size
        # local' = R(w)^T (local - dt): d/d(dt) = -grad, d/dw = grad x local
        jacobian[:count, 0:3] = -grad
        jacobian[:count, 3:6] = np.cross(grad, local)
        # edges: the translation moves in the model frame, dt maps through the rotation
        for column in range(3):
            jacobian[count:, column] = (edge_residuals(translation + step * rotation[:, column],
                                                       dims) - on_edges) / step
        if fit_dims:
            for index in range(4):
                shifted = dims.copy()
                shifted[index] += step
                jacobian[:count, 6 + index] = (box_union_sdf(local, *shifted, floor)
                                               - on_points) / step
                jacobian[count:, 6 + index] = (edge_residuals(translation, shifted)
                                               - on_edges) / step
        weights = np.concatenate([1.0 / (1.0 + (on_points / scale) ** 2),
                                  edge_weight / (1.0 + (on_edges / 0.005) ** 2)])
        current = np.concatenate([on_points, on_edges])
        weighted = jacobian * weights[:, None]
        normal = jacobian.T @ weighted
        normal += 1e-3 * np.diag(np.diag(normal)) + 1e-9 * np.eye(size)
        delta = -np.linalg.solve(normal, weighted.T @ current)
        angle = float(np.linalg.norm(delta[3:6]))
        turn = rotation_about_axis(delta[3:6], angle) if angle > 1e-12 else np.eye(3)
        translation = translation + rotation @ delta[:3]
        rotation = rotation @ turn
        if fit_dims:
            dims = dims + delta[6:10]
        if np.abs(delta).max() < 5e-5:  # m and rad
            break
    return rotation, translation, dims


def _cavity_fraction(local: np.ndarray, half_inner: np.ndarray, cell: float,
                     depth_needed: float) -> float:
    """Share of the occupied inner cells whose highest point lies ``depth_needed`` below
    the rim plane (z = 0 of ``local``)."""
    inside = (np.abs(local[:, 0]) < half_inner[0] - 0.01) \
        & (np.abs(local[:, 1]) < half_inner[1] - 0.01)
    if inside.sum() < 10:
        return 0.0
    ij = ((local[inside, :2] + half_inner) / (4 * cell)).astype(np.int64)
    keys = ij[:, 0] * (ij[:, 1].max() + 1) + ij[:, 1]
    unique, inverse = np.unique(keys, return_inverse=True)
    top = np.full(unique.size, -np.inf)
    np.maximum.at(top, inverse, local[inside, 2])
    return float(np.mean(top < -depth_needed))


def _fit_basket_on_support(sample: np.ndarray, support: Plane,
                           settings: BasketDetectorSettings, rng: np.random.Generator
                           ) -> Tuple[Optional[BasketModel], List[str]]:
    """Try the components above one support plane; return the best basket and the reasons
    each rejected candidate gave."""
    heights = support.height_of(sample)
    above_mask = heights > 2.0 * settings.support_band
    reasons: List[str] = []
    if above_mask.sum() < 50:
        return None, [f'only {int(above_mask.sum())} sampled points stand above the plane at '
                      f'z = {support.height_at(0, 0):.3f} m']
    above = sample[above_mask]
    basis = _plane_basis(support.normal)
    uv = np.column_stack([dot_rows(above, basis[0]), dot_rows(above, basis[1])])
    labels, sizes, _ = _occupancy_components(uv, settings.grid_cell)
    min_cells = int(2 * settings.min_inner_size / settings.grid_cell)
    for component in np.argsort(-sizes)[:4]:
        if sizes[component] < min_cells:
            break
        members = labels == component
        try:
            candidate = _fit_candidate(above[members], support, uv[members], settings, rng)
            basket = _complete_basket(sample, support, candidate, settings)
        except _NotABasket as reason:
            reasons.append(str(reason))
            continue
        return basket, reasons
    if not reasons:
        reasons.append('nothing above the support plane is large enough to be a basket')
    return None, reasons


def _complete_basket(sample: np.ndarray, support: Plane, candidate: _Candidate,
                     settings: BasketDetectorSettings) -> BasketModel:
    """Check a candidate, estimate floor and dimensions, refine; raises _NotABasket."""
    if candidate.rim_coverage < settings.min_rim_coverage:
        raise _NotABasket(f'a rim is visible along only {100 * candidate.rim_coverage:.0f} % '
                          f'of the border (at least {100 * settings.min_rim_coverage:.0f} % '
                          'needed)')
    known = settings.known_dimensions
    thickness = settings.wall_thickness
    half_inner = candidate.half_outer - thickness
    if not known and (2 * half_inner[1] < settings.min_inner_size
                      or 2 * half_inner[0] > settings.max_inner_size):
        raise _NotABasket(f'a {2 * candidate.half_outer[0]:.3f} x '
                          f'{2 * candidate.half_outer[1]:.3f} m footprint is outside the basket '
                          f'sizes accepted ({settings.min_inner_size} - '
                          f'{settings.max_inner_size} m)')
    rotation, origin = candidate.rotation, candidate.origin
    local = to_frame(sample, origin, rotation)  # z = height above the rim plane
    in_footprint = ((np.abs(local[:, 0]) < candidate.half_outer[0] + 0.01)
                    & (np.abs(local[:, 1]) < candidate.half_outer[1] + 0.01))
    local = local[in_footprint]
    cavity = _cavity_fraction(local, half_inner, settings.grid_cell,
                              0.5 * settings.min_wall_height)
    if cavity < settings.min_cavity_fraction:
        raise _NotABasket(f'a flat {2 * candidate.half_outer[0]:.2f} x '
                          f'{2 * candidate.half_outer[1]:.2f} m top with no cavity '
                          f'({100 * cavity:.0f} % of its inside lies below its edge)')
    if known:
        depth = settings.wall_height
        dims = np.array([settings.inner_length, settings.inner_width, settings.wall_height])
    else:
        depth = _estimate_floor_depth(local, half_inner, support, candidate, settings)
        dims = np.array([2 * half_inner[0], 2 * half_inner[1], depth])
    # basket frame: origin on the inner floor
    floor_local = local - np.array([0.0, 0.0, -depth])
    sdf = box_union_sdf(floor_local, dims[0], dims[1], dims[2], thickness,
                        settings.floor_thickness)
    near = np.abs(sdf) < 0.02
    fit_points = floor_local[near]
    if fit_points.shape[0] > settings.refine_points:
        fit_points = fit_points[::int(np.ceil(fit_points.shape[0] / settings.refine_points))]
    if fit_points.shape[0] < 20:
        raise _NotABasket('too few points near the basket walls and floor to fit it')
    delta_rotation, delta_translation, dims = _refine(
        fit_points, np.append(dims, thickness), candidate.half_outer, candidate.sides_seen,
        settings, fit_dims=not known)
    rotation = rotation @ delta_rotation
    origin = origin + candidate.rotation @ (np.array([0.0, 0.0, -depth]) + delta_translation)
    length, width, height, thickness = (float(v) for v in dims)
    if not 0.0 < thickness <= settings.max_wall_thickness:
        raise _NotABasket(f'the fitted wall thickness {thickness * 1000:.1f} mm is outside '
                          f'(0, {settings.max_wall_thickness * 1000:.1f}] mm')
    if width > length:  # x along the long side
        rotation = rotation @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        length, width = width, length
    if rotation[2, 2] < 0:
        raise _NotABasket('the fitted basket is upside down')
    if not known and (width < settings.min_inner_size or length > settings.max_inner_size
                      or height < settings.min_wall_height):
        raise _NotABasket(f'the fitted basket ({length:.3f} x {width:.3f} x {height:.3f} m) is '
                          'outside the sizes accepted')
    tilt = float(np.arccos(np.clip(rotation[2, 2], -1.0, 1.0)))
    if tilt > settings.max_tilt:
        raise _NotABasket(f'the basket is tilted {np.degrees(tilt):.1f} deg (at most '
                          f'{np.degrees(settings.max_tilt):.1f} accepted)')
    return BasketModel(make_transform(rotation, origin), length, width, height, thickness,
                       settings.floor_thickness)


# ---------------------------------------------------------------------------------------------
# the public entry points
# ---------------------------------------------------------------------------------------------
def object_mask_in_basket(points: np.ndarray, basket: BasketModel, wall_margin,
                          floor_margin: float) -> np.ndarray:
    """Mask of (N, 3) world points (m) of objects in the basket.

    Below the rim: inside the inner walls less ``wall_margin`` (one value, or four for the
    +x, -x, +y, -y walls) and above the inner floor by more than ``floor_margin``. More than
    ``floor_margin`` above the rim there is no wall, so the whole inner outline counts
    (objects sticking out of the basket keep their tops). float32 arithmetic for speed.
    """
    margins = np.broadcast_to(np.asarray(wall_margin, dtype=np.float32), (4,))
    local = to_frame(np.asarray(points, dtype=np.float32), basket.pose[:3, 3],
                     basket.pose[:3, :3])
    x, y, height = local[:, 0], local[:, 1], local[:, 2]
    half_l = np.float32(basket.inner_length / 2.0)
    half_w = np.float32(basket.inner_width / 2.0)
    inside = height > floor_margin
    inside &= np.abs(x) < half_l
    inside &= np.abs(y) < half_w
    below_rim = height <= basket.wall_height + floor_margin
    near_wall = x >= half_l - margins[0]
    near_wall |= x <= margins[1] - half_l
    near_wall |= y >= half_w - margins[2]
    near_wall |= y <= margins[3] - half_w
    inside &= ~(below_rim & near_wall)
    return inside


def wall_margins_from_noise(local: np.ndarray, basket: BasketModel, floor_margin: float,
                            settings: BasketDetectorSettings) -> np.ndarray:
    """Margins (m) of the +x, -x, +y, -y inner walls: ``wall_margin``, or the median plus
    ``noise_factor`` robust standard deviations of the distances of the points within 1.5 cm
    of that wall's inner face when that is larger (capped at ``max_wall_margin``).
    ``local``: points in the basket frame."""
    x, y, height = local[:, 0], local[:, 1], local[:, 2]
    half_l, half_w = basket.inner_length / 2.0, basket.inner_width / 2.0
    level = (height > floor_margin) & (height < basket.wall_height - 0.005)
    margins = np.full(4, settings.wall_margin)
    for side, (inward, along, half_along) in enumerate((
            (half_l - x, y, half_w), (half_l + x, y, half_w),
            (half_w - y, x, half_l), (half_w + y, x, half_l))):
        near = level & (np.abs(inward) < 0.015) & (np.abs(along) < half_along - 0.01)
        if near.sum() < 100:
            continue
        distances = inward[near]
        median = float(np.median(distances))
        sigma = 1.4826 * float(np.median(np.abs(distances - median)))
        margins[side] = np.clip(median + settings.noise_factor * sigma, settings.wall_margin,
                                max(settings.wall_margin, settings.max_wall_margin))
    return margins


def floor_margin_from_noise(local: np.ndarray, basket: BasketModel,
                            settings: BasketDetectorSettings) -> float:
    """Margin (m) above the inner floor below which points count as floor: ``floor_margin``,
    or the median plus ``noise_factor`` robust standard deviations (1.4826 MAD) of the
    heights of the points within 1.5 cm of the floor when that is larger (capped at
    ``max_floor_margin``). ``local``: points in the basket frame."""
    near_floor = ((np.abs(local[:, 0]) < basket.inner_length / 2.0 - 0.01)
                  & (np.abs(local[:, 1]) < basket.inner_width / 2.0 - 0.01)
                  & (np.abs(local[:, 2]) < 0.015))
    if near_floor.sum() < 50:
        return settings.floor_margin
    heights = local[near_floor, 2]
    median = float(np.median(heights))
    sigma = 1.4826 * float(np.median(np.abs(heights - median)))
    margin = median + settings.noise_factor * sigma
    return float(np.clip(margin, settings.floor_margin,
                         max(settings.floor_margin, settings.max_floor_margin)))


def _plane_summary(planes: List[Plane]) -> str:
    return ', '.join(f'z = {p.height_at(0.0, 0.0):.3f} m ({100 * p.fraction:.0f} % of the '
                     'points)' for p in planes)


def detect_basket(points: np.ndarray, settings: BasketDetectorSettings) -> BasketDetection:
    """Find the basket (or, in table-top mode, the table) in an (N, 3) world-frame cloud (m).

    Raises ValueError with a message saying why for an empty cloud, a cloud with no finite
    points, no basket in view or two competing support planes.
    """
    timings: Dict[str, float] = {}
    started = time.perf_counter()
    finite_points, finite = validated_points(points, settings)
    sample = strided_sample(finite_points, settings.fit_points)
    planes = find_support_planes(sample, settings)
    timings['support'] = time.perf_counter() - started
    rng = np.random.default_rng(0)
    if settings.table_top:
        return _detect_table(points, finite_points, finite, sample, planes, settings, timings,
                             started)
    candidates = list(planes)  # lowest first: floor, then table, then the basket's own floor
    lowest = float(np.percentile(sample[:, 2], 1.0))
    candidates.append(Plane(np.array([0.0, 0.0, 1.0]), lowest, 0.0))
    reasons: List[str] = []
    basket = None
    chosen_support = None
    for support in candidates:
        basket, found_reasons = _fit_basket_on_support(sample, support, settings, rng)
        reasons.extend(found_reasons)
        if basket is not None:
            chosen_support = support
            break
    timings['fit'] = time.perf_counter() - started - timings['support']
    if basket is None:
        unique_reasons = list(dict.fromkeys(reasons))
        if len(planes) >= 2:
            raise ValueError(f'no basket in view but two planes: {_plane_summary(planes)}; '
                             f'candidates rejected: {"; ".join(unique_reasons[:3])}')
        raise ValueError('no basket in view: ' + '; '.join(unique_reasons[:3])
                         + (f' (support plane: {_plane_summary(planes)})' if planes else ''))
    cut_started = time.perf_counter()
    sample_local = to_frame(sample, basket.pose[:3, 3], basket.pose[:3, :3])
    floor_margin = floor_margin_from_noise(sample_local, basket, settings)
    wall_margins = wall_margins_from_noise(sample_local, basket, floor_margin, settings)
    mask = np.zeros(np.asarray(points).shape[0], dtype=bool)
    mask[np.flatnonzero(finite)] = object_mask_in_basket(
        finite_points, basket, wall_margins, floor_margin)
    timings['cut'] = time.perf_counter() - cut_started
    timings['total'] = time.perf_counter() - started
    message = (f'basket {basket.inner_length:.3f} x {basket.inner_width:.3f} x '
               f'{basket.wall_height:.3f} m (wall {basket.wall_thickness * 1000:.1f} mm) at '
               f'({basket.pose[0, 3]:.3f}, {basket.pose[1, 3]:.3f}, {basket.pose[2, 3]:.3f}) m; '
               f'{int(mask.sum())} object points (margins: floor {floor_margin * 1000:.1f} mm, '
               f'walls {", ".join(f"{m * 1000:.1f}" for m in wall_margins)} mm)')
    return BasketDetection(basket, mask, chosen_support, float(basket.pose[2, 3]), message,
                           timings, floor_margin, tuple(float(m) for m in wall_margins))


def _detect_table(points: np.ndarray, finite_points: np.ndarray, finite: np.ndarray,
                  sample: np.ndarray, planes: List[Plane], settings: BasketDetectorSettings,
                  timings: Dict[str, float], started: float) -> BasketDetection:
    """Table-top mode: the dominant support plane is removed, the points above it kept."""
    if not planes:
        raise ValueError('no table in view: no plane within '
                         f'{np.degrees(settings.max_support_tilt):.0f} deg of horizontal holds '
                         f'{100 * settings.min_plane_fraction:.0f} % of the points')
    by_size = sorted(planes, key=lambda plane: -plane.fraction)
    table = by_size[0]
    if len(by_size) > 1 and by_size[1].fraction > 0.5 * table.fraction:
        raise ValueError(f'two planes could be the table: {_plane_summary(by_size[:2])}; '
                         'crop the cloud to one table')
    mask = np.zeros(np.asarray(points).shape[0], dtype=bool)
    normal = table.normal.astype(np.float32)
    above = dot_rows(finite_points, normal) - np.float32(table.offset) > settings.table_margin
    mask[np.flatnonzero(finite)] = above
    if above.any():
        centre = finite_points[above].mean(axis=0)
    else:
        centre = finite_points.mean(axis=0)
    height = table.height_at(float(centre[0]), float(centre[1]))
    timings['total'] = time.perf_counter() - started
    message = (f'table-top mode: table plane at z = {height:.3f} m removed; '
               f'{int(mask.sum())} object points above it')
    return BasketDetection(None, mask, table, height, message, timings)
