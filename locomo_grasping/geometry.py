"""Vectorised geometry for the LoCoMo planner: box samples, occupancy grid, box-box tests.

Pure numpy/scipy, no ROS. Poses are batches of rotations (H, 3, 3) and translations (H, 3)
mapping grasp-frame coordinates to the cloud frame (metres).
"""
from __future__ import annotations

from typing import Sequence, Tuple

import numpy as np
from scipy import ndimage

from bin_picking.hand_geometry import OrientedBox


def sphere_cover(centre: Sequence[float], half_extents: Sequence[float], spacing: float
                 ) -> Tuple[np.ndarray, float]:
    """Centres (S, 3) and one radius (m) of spheres that together cover an axis-aligned box.

    The box is cut into cells no longer than ``spacing`` m along each axis; every point of a
    cell lies within the returned radius (half the cell diagonal) of the cell's centre.
    """
    axes, cell = [], []
    for c, h in zip(centre, half_extents):
        count = max(1, int(np.ceil(2 * h / spacing)))
        step = 2 * h / count
        axes.append(c - h + step * (np.arange(count) + 0.5))
        cell.append(step)
    grid = np.meshgrid(*axes, indexing='ij')
    centres = np.column_stack([g.ravel() for g in grid])
    return centres, 0.5 * float(np.linalg.norm(cell))


def inscribed_spheres(centre: Sequence[float], half_extents: Sequence[float]
                      ) -> Tuple[np.ndarray, float]:
    """Centres (S, 3) and radius (m) of spheres inside an axis-aligned box, along its long
    axes every radius: a point within the radius of a centre is certainly in the box."""
    radius = float(min(half_extents))
    axes = []
    for c, h in zip(centre, half_extents):
        free = h - radius
        count = max(1, int(np.ceil(2 * free / max(radius, 1e-9))) + 1) if free > 1e-9 else 1
        axes.append(np.linspace(c - free, c + free, count))
    grid = np.meshgrid(*axes, indexing='ij')
    return np.column_stack([g.ravel() for g in grid]), radius


class DistanceGrid:
    """Nearest observed point for every cube of a voxel grid: distance queries by one gather.

    Built once per plan: the points' cubes, the centroid of the points in each, and (with
    ``scipy.ndimage.distance_transform_edt``'s feature transform) for every cube the centroid
    of the nearest occupied cube. A query returns the exact distance from the query point to
    that centroid: within about half a cube diagonal of the true nearest-point distance
    (callers that need exact answers re-check their final result on the raw points).
    Queries outside the grid are clipped to its border cubes.
    """

    MAX_CELLS = 16_000_000      # float32 cube indices stay exact below 2**24

    def __init__(self, points: np.ndarray, voxel_size: float, lower: np.ndarray,
                 upper: np.ndarray, max_cells: int = MAX_CELLS):
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if voxel_size <= 0:
            raise ValueError('distance grid voxel size must be positive')
        lower = np.asarray(lower, dtype=np.float64)
        upper = np.maximum(np.asarray(upper, dtype=np.float64), lower)
        self.voxel_size = float(voxel_size)
        self.origin = lower
        dims = np.floor((upper - lower) / voxel_size).astype(int) + 1
        if int(np.prod(dims)) > max_cells:
            raise ValueError(f'the planning volume {np.round(upper - lower, 2).tolist()} m '
                             f'would need {int(np.prod(dims))} cubes of '
                             f'{voxel_size * 1000:.1f} mm; use a search region')
        self.dims = dims
        self._scale = np.float32(1.0 / voxel_size)
        self._origin32 = self.origin.astype(np.float32)
        self._strides = np.array([dims[1] * dims[2], dims[2], 1], dtype=np.int64)
        self._strides_f32 = self._strides.astype(np.float32)    # exact below 2**24 cubes
        self._high = (dims - 1).astype(np.float32)
        index = np.floor((points - lower) / voxel_size).astype(np.int64)
        inside = np.all((index >= 0) & (index < dims), axis=1)
        cells = int(np.prod(dims))
        if not inside.any():
            self.nearest = np.full((cells, 3), np.float32(1e6), dtype=np.float32)
            return
        flat = index[inside] @ self._strides
        count = np.bincount(flat, minlength=cells).astype(np.float64)
        occupied = count > 0
        centroid = np.zeros((cells, 3))
        for axis in range(3):
            centroid[:, axis] = np.bincount(flat, weights=points[inside, axis], minlength=cells)
        centroid[occupied] /= count[occupied, None]
        feature = ndimage.distance_transform_edt(
            ~occupied.reshape(tuple(dims)), return_distances=False, return_indices=True)
        nearest_cell = np.ravel_multi_index(tuple(feature.reshape(3, -1)), tuple(dims))
        self.nearest = centroid[nearest_cell].astype(np.float32)

    def squared_distance(self, points: np.ndarray) -> np.ndarray:
        """Squared distance (float32, m^2) to the nearest observed point at points (..., 3)."""
        scaled = (points - self._origin32) * self._scale
        np.clip(scaled, 0, self._high, out=scaled)
        np.floor(scaled, out=scaled)
        flat = (scaled @ self._strides_f32).astype(np.int64)
        gap = self.nearest[flat] - points
        return np.einsum('...i,...i->...', gap, gap)

    def query(self, points: np.ndarray) -> np.ndarray:
        """Distance (float32, m) to the nearest observed point at points (..., 3)."""
        return np.sqrt(self.squared_distance(points))


def spheres_clear(grid: DistanceGrid, rotations: np.ndarray, translations: np.ndarray,
                  centres: np.ndarray, radius: float, chunk: int = 1024) -> np.ndarray:
    """For each pose (H), whether all spheres (grasp-frame centres (S, 3), one radius) are
    farther than ``radius`` from every observed point. ``translations`` (H, 3) are added
    after the rotation; the transform of all centres is one matrix product (BLAS)."""
    clear = np.ones(rotations.shape[0], dtype=bool)
    centres = np.asarray(centres, dtype=np.float32)
    for start in range(0, rotations.shape[0], chunk):
        rot = rotations[start:start + chunk].astype(np.float32)
        count = rot.shape[0]
        world = (centres @ rot.reshape(count * 3, 3).T).reshape(centres.shape[0], count, 3)
        world += translations[start:start + chunk].astype(np.float32)[None, :, :]
        clear[start:start + count] = grid.squared_distance(world).min(axis=0) > radius ** 2
    return clear


def boxes_overlap(centres: np.ndarray, rotations: np.ndarray, half_extents: Sequence[float],
                  box: OrientedBox) -> np.ndarray:
    """Separating-axis test of H oriented boxes (centres (H, 3), rotations (H, 3, 3), one set
    of half extents) against one OrientedBox; True where they overlap."""
    half_a = np.asarray(half_extents, dtype=np.float64)
    rotation_b = np.asarray(box.rotation, dtype=np.float64)
    half_b = np.asarray(box.half_extents, dtype=np.float64)
    gap = np.asarray(box.centre, dtype=np.float64) - centres                 # (H, 3)
    axes_a = np.transpose(rotations, (0, 2, 1))                              # (H, 3, 3) rows
    axes_b = np.broadcast_to(rotation_b.T, axes_a.shape)                     # rows
    cross = np.cross(axes_a[:, :, None, :], axes_b[:, None, :, :]).reshape(-1, 9, 3)
    axes = np.concatenate([axes_a, axes_b, cross], axis=1)                   # (H, 15, 3)
    norm = np.linalg.norm(axes, axis=2)
    usable = norm > 1e-9
    axes = np.divide(axes, norm[..., None], out=np.zeros_like(axes), where=usable[..., None])
    radius_a = np.abs(np.einsum('hkj,hij->hki', axes, axes_a)) @ half_a
    radius_b = np.abs(np.einsum('hkj,ij->hki', axes, rotation_b.T)) @ half_b
    distance = np.abs(np.einsum('hkj,hj->hk', axes, gap))
    separated = usable & (distance > radius_a + radius_b)
    return ~separated.any(axis=1)
