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
    """Distance (m) from each cube of a voxel grid to the nearest cube holding a point.

    Built once per plan with ``scipy.ndimage.distance_transform_edt``; a query is one array
    gather. Distances are between cube centres, so they are exact to about one cube
    diagonal; callers that need exact answers re-check the final result on the raw points.
    Queries outside the grid clip to its border, which holds no point.
    """

    def __init__(self, points: np.ndarray, voxel_size: float, lower: np.ndarray,
                 upper: np.ndarray, max_cells: int = 40_000_000):
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if voxel_size <= 0:
            raise ValueError('distance grid voxel size must be positive')
        self.voxel_size = float(voxel_size)
        self.origin = np.asarray(lower, dtype=np.float64) - voxel_size
        dims = np.floor((np.asarray(upper) + voxel_size - self.origin) / voxel_size
                        ).astype(int) + 1
        if int(np.prod(dims)) > max_cells:
            raise ValueError(f'the planning volume {np.round(np.asarray(upper) - lower, 2)} m '
                             f'would need {int(np.prod(dims))} cubes of '
                             f'{voxel_size * 1000:.1f} mm; use a search region')
        self.dims = dims
        empty = np.ones(tuple(dims), dtype=bool)
        index = np.floor((points - self.origin) / voxel_size).astype(np.intp)
        inside = np.all((index >= 1) & (index < dims - 1), axis=1)
        index = index[inside]
        empty[index[:, 0], index[:, 1], index[:, 2]] = False
        if empty.all():
            self.distance = np.full(int(np.prod(dims)), np.inf, dtype=np.float32)
        else:
            self.distance = ndimage.distance_transform_edt(
                empty, sampling=voxel_size).astype(np.float32).ravel()
        self._scale = np.float32(1.0 / voxel_size)
        self._origin32 = self.origin.astype(np.float32)
        self._high = (dims - 1).astype(np.int32)
        self._strides = np.array([dims[1] * dims[2], dims[2], 1], dtype=np.int64)

    def query(self, points: np.ndarray) -> np.ndarray:
        """Distance (float32, m) to the nearest observed cube at points (..., 3)."""
        scaled = (points - self._origin32) * self._scale
        flat = (scaled[..., 0].astype(np.int64) * self._strides[0]
                + scaled[..., 1].astype(np.int64) * self._strides[1]
                + scaled[..., 2].astype(np.int64))
        np.clip(flat, 0, self.distance.size - 1, out=flat)
        return self.distance[flat]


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
        clear[start:start + count] = grid.query(world).min(axis=0) > radius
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
