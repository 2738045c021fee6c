"""Point-cloud features for LoCoMo: voxel down-sampling, normals and the zero-moment shift.

Pure numpy/scipy, no ROS. Every function works in the frame of the points it is given
(metres); nothing assumes a particular frame except that the viewpoint is in the same one.

The zero-moment shift of a point X (Adjigble et al. 2018, eq. 1-2) is the centroid of the
points within the ball B_rho(X) minus X. It is returned both as a vector and in the point's
own (normal, tangential) coordinates ``(n_par, n_perp)``: ``n_par`` = shift . normal (signed,
normal oriented towards the viewpoint, so a convex surface has ``n_par < 0``) and ``n_perp`` =
length of the shift's component in the tangent plane (>= 0). A plane gives (0, 0) away from
its border; a sphere of radius R gives ``n_par = -rho**2 / (4 R)`` (the centroid of a
spherical cap lies half the cap height below the pole).

All neighbourhoods come from one ``cKDTree.query_pairs`` call (C code returning index
arrays) and are reduced with ``np.bincount``: no Python loop over points.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np
from scipy.spatial import cKDTree


@dataclass
class PointFeatures:
    """Per-point features of a (down-sampled) cloud, all arrays of length N.

    points: (N, 3) m; weights: (N,) raw points each point stands for; normals: (N, 3) unit,
    towards the viewpoint (zero where invalid); valid: (N,) bool, normal and shift defined;
    shift: (N, 3) zero-moment shift vector, m; shift_normal / shift_tangential: (N,) m, the
    shift in the point's (normal, tangential) coordinates; neighbours: (N,) points in B_rho.
    """

    points: np.ndarray
    weights: np.ndarray
    normals: np.ndarray
    valid: np.ndarray
    shift: np.ndarray
    shift_normal: np.ndarray
    shift_tangential: np.ndarray
    neighbours: np.ndarray
    vertical: Optional[np.ndarray] = None   # (N,) bool: on a hidden (vertical) wall, if known


def voxel_downsample(points: np.ndarray, voxel_size: float
                     ) -> Tuple[np.ndarray, np.ndarray]:
    """Centroids (M, 3) of the points in each occupied cube of ``voxel_size`` m, and counts.

    The order of the output follows the lexicographic order of the voxel indices, so the
    result does not depend on the order of the input points.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if voxel_size <= 0:
        raise ValueError(f'voxel size must be positive, got {voxel_size}')
    if points.shape[0] == 0:
        return points.copy(), np.zeros(0, dtype=np.int64)
    keys = np.floor((points - points.min(axis=0)) / voxel_size).astype(np.int64)
    dims = keys.max(axis=0) + 1
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    centroids = np.empty((counts.shape[0], 3))
    for axis in range(3):
        centroids[:, axis] = np.bincount(inverse, weights=points[:, axis],
                                         minlength=counts.shape[0]) / counts
    return centroids, counts


def neighbour_pairs(points: np.ndarray, radius: float, tree: Optional[cKDTree] = None
                    ) -> np.ndarray:
    """(P, 2) int array of the unordered index pairs (i < j) closer than ``radius`` m."""
    tree = cKDTree(points) if tree is None else tree
    return tree.query_pairs(radius, output_type='ndarray')


def _pair_sums(pairs: np.ndarray, n: int, values: np.ndarray) -> np.ndarray:
    """For each point, the sum of ``values`` (N, k) over itself and its paired neighbours."""
    first, second = pairs[:, 0], pairs[:, 1]
    sums = values.copy()
    columns = np.ascontiguousarray(values.T)     # one row per column: np.take gathers
    for column in range(values.shape[1]):
        sums[:, column] += np.bincount(first, weights=np.take(columns[column], second),
                                       minlength=n)
        sums[:, column] += np.bincount(second, weights=np.take(columns[column], first),
                                       minlength=n)
    return sums


def estimate_normals(points: np.ndarray, radius: float, viewpoint: np.ndarray,
                     weights: Optional[np.ndarray] = None, min_neighbours: int = 5,
                     pairs: Optional[np.ndarray] = None, min_flatness: float = 0.05
                     ) -> Tuple[np.ndarray, np.ndarray]:
    """Unit normals (N, 3) by weighted PCA over the ball of ``radius`` m, and a valid mask.

    Normals point towards ``viewpoint`` (3,) (same frame as the points). A normal is invalid
    (zero, mask False) with fewer than ``min_neighbours`` points in the ball (the point
    itself counts) or when the neighbourhood is a line rather than a surface (second largest
    covariance eigenvalue below ``min_flatness`` times the largest). ``pairs`` may be given
    precomputed (from :func:`neighbour_pairs` with a radius >= ``radius``).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = points.shape[0]
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=bool)
    weights = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    pairs = neighbour_pairs(points, radius) if pairs is None else pairs
    if pairs.shape[0]:
        gap = points[pairs[:, 0]] - points[pairs[:, 1]]
        pairs = pairs[np.einsum('ij,ij->i', gap, gap) <= radius * radius]
    centred = points - points.mean(axis=0)
    x, y, z = centred.T
    moments = np.column_stack([np.ones(n), x, y, z, x * x, y * y, z * z, x * y, x * z,
                               y * z]) * weights[:, None]
    sums = _pair_sums(pairs, n, moments)
    total = sums[:, 0]
    mean = sums[:, 1:4] / total[:, None]
    second = sums[:, 4:10] / total[:, None]
    covariance = np.empty((n, 3, 3))
    covariance[:, 0, 0] = second[:, 0] - mean[:, 0] ** 2
    covariance[:, 1, 1] = second[:, 1] - mean[:, 1] ** 2
    covariance[:, 2, 2] = second[:, 2] - mean[:, 2] ** 2
    covariance[:, 0, 1] = covariance[:, 1, 0] = second[:, 3] - mean[:, 0] * mean[:, 1]
    covariance[:, 0, 2] = covariance[:, 2, 0] = second[:, 4] - mean[:, 0] * mean[:, 2]
    covariance[:, 1, 2] = covariance[:, 2, 1] = second[:, 5] - mean[:, 1] * mean[:, 2]
    eigenvalues, eigenvectors = np.linalg.eigh(covariance)
    normals = eigenvectors[:, :, 0]
    count = np.ones(n, dtype=np.int64)
    if pairs.shape[0]:
        count += np.bincount(pairs[:, 0], minlength=n) + np.bincount(pairs[:, 1], minlength=n)
    valid = (count >= min_neighbours) & (eigenvalues[:, 1] > min_flatness * eigenvalues[:, 2]) \
        & (eigenvalues[:, 2] > 0)
    towards = np.asarray(viewpoint, dtype=np.float64).reshape(3) - points
    flip = np.einsum('ij,ij->i', normals, towards) < 0
    normals[flip] *= -1.0
    normals[~valid] = 0.0
    return normals, valid


def zero_moment_shift(points: np.ndarray, normals: np.ndarray, rho: float,
                      weights: Optional[np.ndarray] = None,
                      pairs: Optional[np.ndarray] = None
                      ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Zero-moment shift (eq. 1-2): centroid of the points in B_rho(X) minus X, for every X.

    Returns ``(shift (N, 3), n_par (N,), n_perp (N,), neighbour counts (N,))``; ``n_par`` and
    ``n_perp`` are the shift's components along the point's unit normal and in its tangent
    plane (m). ``weights`` (N,) weight each point (raw points per voxel after
    down-sampling); ``pairs`` may be precomputed with a radius >= ``rho``.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = points.shape[0]
    weights = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    pairs = neighbour_pairs(points, rho) if pairs is None else pairs
    if pairs.shape[0]:
        gap = points[pairs[:, 0]] - points[pairs[:, 1]]
        pairs = pairs[np.einsum('ij,ij->i', gap, gap) <= rho * rho]
    origin = points.mean(axis=0) if n else np.zeros(3)
    centred = points - origin
    sums = _pair_sums(pairs, n, np.column_stack([weights, centred * weights[:, None]]))
    centroid = sums[:, 1:4] / sums[:, :1]
    shift = centroid - centred
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    along = np.einsum('ij,ij->i', shift, normals)
    tangential = np.linalg.norm(shift - along[:, None] * normals, axis=1)
    count = np.ones(n, dtype=np.int64)
    if pairs.shape[0]:
        count += np.bincount(pairs[:, 0], minlength=n) + np.bincount(pairs[:, 1], minlength=n)
    return shift, along, tangential, count


def compute_features(points: np.ndarray, weights: Optional[np.ndarray], rho: float,
                     normal_radius: float, viewpoint: np.ndarray,
                     min_neighbours: int = 5, free_space_reach: float = 0.0,
                     voxel_size: float = 0.004,
                     vertical: Optional[np.ndarray] = None) -> PointFeatures:
    """Normals (towards ``viewpoint``) and zero-moment shifts of ``points`` in one pass.

    One neighbour search at max(rho, normal_radius) m serves both. Points without a valid
    normal keep ``valid`` False (their shift is still computed but meaningless). With
    ``free_space_reach`` > 0, normals are then flipped where :func:`orient_by_free_space`
    finds them pointing into an object (grid of ``voxel_size`` m). ``vertical``: (N,) bool,
    points known to lie on a vertical surface (hidden walls, z up): their normals are made
    horizontal (:func:`level_normals`) before the shifts are computed.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    weights = np.ones(points.shape[0]) if weights is None else np.asarray(weights, float)
    pairs = neighbour_pairs(points, max(rho, normal_radius))
    normals, valid = estimate_normals(points, normal_radius, viewpoint, weights,
                                      min_neighbours, pairs)
    if free_space_reach > 0:
        normals = orient_by_free_space(points, normals, valid, voxel_size, free_space_reach)
    if vertical is not None:
        normals = level_normals(normals, valid & np.asarray(vertical, dtype=bool))
    shift, along, tangential, count = zero_moment_shift(points, normals, rho, weights, pairs)
    return PointFeatures(points=points, weights=weights, normals=normals, valid=valid,
                         shift=shift, shift_normal=along, shift_tangential=tangential,
                         neighbours=count,
                         vertical=None if vertical is None else np.asarray(vertical, bool))


def level_normals(normals: np.ndarray, which: np.ndarray, min_level: float = 0.2
                  ) -> np.ndarray:
    """Normals (N, 3) with those of ``which`` (N,) bool projected onto the horizontal plane
    and normalised (z up): the normal of a vertical surface, whatever a PCA ball that also
    held the object's top said. Normals within asin(min_level) of vertical are kept (no
    horizontal direction to keep)."""
    normals = np.array(normals, dtype=np.float64, copy=True).reshape(-1, 3)
    index = np.flatnonzero(which)
    level = normals[index].copy()
    level[:, 2] = 0.0
    norm = np.linalg.norm(level, axis=1)
    keep = norm >= min_level
    normals[index[keep]] = level[keep] / norm[keep, None]
    return normals


def tangent_bases(normals: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Two unit tangent vectors (N, 3) each, t1 x t2 = normal, chosen deterministically.

    t1 is horizontal (normal x world z) unless the normal is (nearly) vertical, then it is
    normal x world x.
    """
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    reference = np.zeros_like(normals)
    vertical = np.abs(normals[:, 2]) > 0.9
    reference[~vertical, 2] = 1.0
    reference[vertical, 0] = 1.0
    first = np.cross(normals, reference)
    norm = np.linalg.norm(first, axis=1, keepdims=True)
    first = np.divide(first, norm, out=np.zeros_like(first), where=norm > 1e-12)
    second = np.cross(normals, first)
    return first, second


_FACE_NEIGHBOURS = np.array([[0, 0, 0], [-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0],
                             [0, 0, -1], [0, 0, 1]], dtype=np.intp)


def dilated_occupancy(cells: np.ndarray, dims: Sequence[int]) -> np.ndarray:
    """Boolean grid of shape ``dims`` (3 ints) with each of the integer ``cells`` (N, 3) and
    its six face neighbours set: ``scipy.ndimage.binary_dilation`` of the occupied cells by
    its default (face-connected) structure, computed on the occupied cells only instead of
    over the whole grid (the same grid; the cells' neighbours must lie inside ``dims``, as
    in :func:`orient_by_free_space`, whose grid keeps a margin around the points)."""
    dims = tuple(int(d) for d in dims)
    occupied = np.zeros(dims, dtype=bool)
    cells = np.asarray(cells, dtype=np.intp).reshape(-1, 3)
    if cells.shape[0] == 0:
        return occupied
    flat = np.unique(np.ravel_multi_index(tuple(cells.T), dims))
    strides = np.array([dims[1] * dims[2], dims[2], 1], dtype=np.intp)
    occupied.ravel()[(flat[:, None] + _FACE_NEIGHBOURS @ strides).ravel()] = True
    return occupied


def orient_by_free_space(points: np.ndarray, normals: np.ndarray, valid: np.ndarray,
                         voxel_size: float, reach: float, skip: int = 3) -> np.ndarray:
    """Flip normals that point into an object: a visibility test on the cloud's voxel grid.

    For each valid normal, rays from the point along +n and -n are marched in half steps of
    ``voxel_size`` m from ``skip`` steps out to ``reach`` m through the occupied cubes
    (dilated by one). When the ray along +n meets
    another observed cube and the ray along -n meets none, the point's outside is on the -n
    side (a complete or stitched scan: the ray along +n crossed the object to its far face),
    so the normal is flipped. Otherwise it is kept (single views: the far side of an object
    is not observed and both rays are free). Returns the new (N, 3) normals.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.array(normals, dtype=np.float64, copy=True).reshape(-1, 3)
    index = np.flatnonzero(valid)
    steps = int(np.floor(reach / voxel_size))
    if index.size == 0 or steps <= skip:
        return normals
    origin = points.min(axis=0) - (steps + 2) * voxel_size
    cells = np.floor((points - origin) / voxel_size).astype(np.intp)
    dims = cells.max(axis=0) + steps + 3
    # one cube of dilation and half-cube steps: a ray cannot slip through a thin surface
    occupied = dilated_occupancy(cells, dims)
    flat_occupied = occupied.ravel()
    distances = voxel_size * np.arange(skip, steps + 0.5, 0.5)

    def blocked(direction_sign: float, rows: np.ndarray) -> np.ndarray:
        rays = points[rows, None, :] + direction_sign * distances[None, :, None] \
            * normals[rows, None, :]
        ray_cells = np.floor((rays - origin) / voxel_size).astype(np.intp)
        np.clip(ray_cells, 0, dims - 1, out=ray_cells)
        flat = np.ravel_multi_index(tuple(np.moveaxis(ray_cells, -1, 0)), occupied.shape)
        return flat_occupied[flat].any(axis=1)

    # the ray along -n only for the points whose ray along +n is blocked (each point's
    # rays are its own: the same flips as testing both rays of every point)
    ahead = index[blocked(1.0, index)]
    flip = ahead[~blocked(-1.0, ahead)] if ahead.size else ahead
    normals[flip] *= -1.0
    return normals
