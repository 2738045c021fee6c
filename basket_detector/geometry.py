"""Small geometry helpers of the basket detector (pure numpy/scipy, world or basket frame,
metres): the minimum-area rectangle, frame changes and dot products without BLAS, plane fits
(least squares and RANSAC), the Theil-Sen slope and frames built from a plane normal."""
from __future__ import annotations

from typing import Tuple

import numpy as np
from scipy.spatial import ConvexHull, QhullError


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


def plane_basis(normal: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane perpendicular to ``normal`` (first one ~world x)."""
    reference = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0])
    first = reference - normal * (reference @ normal)
    first /= np.linalg.norm(first)
    return first, np.cross(normal, first)


def fit_plane(points: np.ndarray) -> Tuple[np.ndarray, float]:
    """Least-squares plane (unit normal with positive z, offset) through (N, 3) points."""
    centroid = points.mean(axis=0)
    centred = points - centroid
    normal = np.linalg.eigh(centred.T @ centred)[1][:, 0]
    if normal[2] < 0:
        normal = -normal
    return normal, float(normal @ centroid)


def ransac_height_plane(xy: np.ndarray, h: np.ndarray, threshold: float,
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


def theil_sen_slope(x: np.ndarray, y: np.ndarray) -> float:
    """Median of the pairwise slopes of (x, y) samples (robust line slope)."""
    i, j = np.triu_indices(x.size, 1)
    run = x[j] - x[i]
    usable = np.abs(run) > 1e-12
    if not usable.any():
        return 0.0
    return float(np.median((y[j] - y[i])[usable] / run[usable]))


def frame_from(normal: np.ndarray, angle: float, basis: Tuple[np.ndarray, np.ndarray]
               ) -> np.ndarray:
    """Rotation with z = normal and x at ``angle`` in the plane basis."""
    x_axis = np.cos(angle) * basis[0] + np.sin(angle) * basis[1]
    x_axis -= normal * (x_axis @ normal)
    x_axis /= np.linalg.norm(x_axis)
    return np.column_stack([x_axis, np.cross(normal, x_axis), normal])
