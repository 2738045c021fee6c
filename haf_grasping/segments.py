"""Objects seen from above the support, for the centre-of-mass rule of the HAF planner.

A grasp holds when the object's centre of mass lies near the line between the pads: the
torque of its weight about that line is resisted only by the friction of two small pad
patches (a corner pinch of a wide box, a chord across a bowl's rim, the far end of an L
bracket all slip). The planner knows only the observed cloud, so it estimates the centre of
mass of the grasped object from the cloud: the points are binned into a top view over the
support plane (frame S: z_S = the support's normal, metres above it), neighbouring cells are
one object when their heights differ by at most a jump, and every object's centre is the
centroid of its cells weighted by their height above the support (the centre of the solid
that fills the seen top down to the support). Pure numpy/scipy, no ROS.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from bin_picking.transforms import frame_from_axes


@dataclass
class ObjectSegments:
    """Top view of the observed objects over the support plane.

    ``world_r_s``: 3x3, frame S (z_S = support normal); ``origin``: (3,) a point of the
    support plane (world, m), the origin of S; ``corner``: S-frame x, y (m) of cell (0, 0)'s
    corner; ``cell``: m; ``labels``: (nx, ny) int, 0 = no object, else 1 + object index;
    ``centres``: (n, 2) S-frame x, y (m) of each object's height-weighted centroid;
    ``cells``: (n,) cells per object; ``tops``: (n,) highest point per object (m above the
    support).
    """

    world_r_s: np.ndarray
    origin: np.ndarray
    corner: Tuple[float, float]
    cell: float
    labels: np.ndarray
    centres: np.ndarray
    cells: np.ndarray
    tops: np.ndarray

    def to_plane(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points (m) -> (N, 2) S-frame x, y (m) on the support plane."""
        return ((np.asarray(points, dtype=float).reshape(-1, 3) - self.origin)
                @ self.world_r_s)[:, :2]

    def object_at(self, points: np.ndarray) -> int:
        """Index of the object most of the cells under ``points`` ((N, 3) world, m) belong
        to, -1 when none of them holds an object."""
        xy = self.to_plane(points)
        i = np.floor((xy[:, 0] - self.corner[0]) / self.cell).astype(np.int64)
        j = np.floor((xy[:, 1] - self.corner[1]) / self.cell).astype(np.int64)
        nx, ny = self.labels.shape
        inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        found = self.labels[i[inside], j[inside]]
        found = found[found > 0]
        if not len(found):
            return -1
        return int(np.bincount(found).argmax()) - 1

    def centre_offsets(self, pose: np.ndarray, width: float,
                       samples: int = 9) -> Optional[Tuple[float, float, int]]:
        """Where the grasped object's centre lies relative to a grasp.

        ``pose``: 4x4 grasp pose (world; +y closing, +z approach), ``width``: closed width
        (m). The grasped object is the one under most of ``samples`` points on the closing
        line between the pads. Returns (distance of its centre from the closing line, m;
        distance along the closing line from the TCP, m; object index), both measured on the
        support plane, or None when no object lies under the closing line.
        """
        tcp, closing = pose[:3, 3], pose[:3, 1]
        line = tcp + np.linspace(-width / 2.0, width / 2.0, samples)[:, None] * closing
        index = self.object_at(line)
        if index < 0:
            return None
        centre = self.centres[index]
        tcp_xy = self.to_plane(tcp)[0]
        direction = (closing @ self.world_r_s)[:2]
        norm = float(np.linalg.norm(direction))
        offset = centre - tcp_xy
        if norm < 1e-6:
            # closing along the support normal: the line is a point on the plane
            return float(np.linalg.norm(offset)), 0.0, index
        direction = direction / norm
        along = float(offset @ direction)
        across = float(abs(offset[0] * direction[1] - offset[1] * direction[0]))
        return across, abs(along), index


def _shifted(values: np.ndarray, di: int, dj: int, fill: float) -> np.ndarray:
    """``values`` moved so that result[i, j] = values[i + di, j + dj] (``fill`` outside)."""
    result = np.full_like(values, fill)
    nx, ny = values.shape
    if abs(di) >= nx or abs(dj) >= ny:
        return result       # moved off the grid (a slice end would wrap round)
    src_i = slice(max(0, di), nx + min(0, di))
    src_j = slice(max(0, dj), ny + min(0, dj))
    dst_i = slice(max(0, -di), nx + min(0, -di))
    dst_j = slice(max(0, -dj), ny + min(0, -dj))
    result[dst_i, dst_j] = values[src_i, src_j]
    return result


def crease_cells(heights: np.ndarray, depth: float, span: int) -> np.ndarray:
    """Cells at the bottom of a narrow valley of the top view ``heights`` ((nx, ny) m, -inf
    where nothing is observed): along some grid direction (x, y or a diagonal) the cells k
    steps to both sides (1 <= k <= ``span``) are both at least ``depth`` m higher. Where two
    convex objects touch (a lying cone against a mug, a pen beside a box) their tops meet in
    such a crease; a single convex top has none, and a flat floor wider than 2 ``span``
    cells (a bowl's inside) neither. Returns an (nx, ny) bool mask; none when depth <= 0 or
    span < 1."""
    crease = np.zeros(heights.shape, dtype=bool)
    if depth <= 0 or span < 1:
        return crease
    occupied = np.isfinite(heights)
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        for k in range(1, span + 1):
            ahead = _shifted(heights, k * di, k * dj, -np.inf)
            behind = _shifted(heights, -k * di, -k * dj, -np.inf)
            with np.errstate(invalid='ignore'):
                crease |= occupied & (np.minimum(ahead, behind) - heights >= depth)
    return crease


def segment_objects(points: np.ndarray, support_point: np.ndarray,
                    support_normal: np.ndarray, cell: float, min_height: float,
                    max_jump: float, crease_depth: float = 0.0,
                    crease_span: int = 0) -> ObjectSegments:
    """Objects of the observed ``points`` ((N, 3) world, m; objects only, no basket walls)
    seen from above the support plane through ``support_point`` with unit normal
    ``support_normal``.

    Cells of ``cell`` m hold the highest point above the plane; cells at least
    ``min_height`` m up are object cells, and two of them that touch (8-neighbourhood) are
    one object when their heights differ by at most ``max_jump`` m. With ``crease_depth``
    > 0 m and ``crease_span`` >= 1 cells, the bottoms of narrow valleys
    (:func:`crease_cells`: where touching objects meet with no height jump) join nothing
    at first; afterwards each takes the object of its nearest-height neighbour within
    ``max_jump`` (else it stays an object of its own). Raises ValueError for a non-positive
    cell or jump.
    """
    if not (cell > 0 and math.isfinite(cell)) or not (max_jump > 0 and math.isfinite(max_jump)):
        raise ValueError(f'segment cell ({cell} m) and height jump ({max_jump} m) must be '
                         'positive and finite')
    normal = np.asarray(support_normal, dtype=float)
    normal = normal / np.linalg.norm(normal)
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    world_r_s = frame_from_axes(normal, np.cross(normal, helper))
    origin = np.asarray(support_point, dtype=float).reshape(3)
    local = (np.asarray(points, dtype=float).reshape(-1, 3) - origin) @ world_r_s
    local = local[local[:, 2] >= min_height]
    empty = ObjectSegments(world_r_s, origin, (0.0, 0.0), cell, np.zeros((1, 1), np.int64),
                           np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros(0))
    if not len(local):
        return empty
    corner = np.floor(local[:, :2].min(axis=0) / cell) * cell - cell
    index = np.floor((local[:, :2] - corner) / cell).astype(np.int64)
    shape = tuple(int(v) for v in index.max(axis=0) + 2)
    flat = np.full(shape[0] * shape[1], -np.inf)
    np.maximum.at(flat, index[:, 0] * shape[1] + index[:, 1], local[:, 2])
    heights = flat.reshape(shape)
    occupied = np.isfinite(heights)
    crease = crease_cells(heights, crease_depth, crease_span)
    joins = occupied & ~crease
    cell_ids = -np.ones(shape, dtype=np.int64)
    cell_ids[occupied] = np.arange(int(occupied.sum()))
    flat_heights = np.where(occupied, heights, 0.0)
    rows, cols = [], []
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = (slice(0, shape[0] - di), slice(max(0, -dj), shape[1] - max(0, dj)))
        b = (slice(di, shape[0]), slice(max(0, dj), shape[1] - max(0, -dj)))
        joined = joins[a] & joins[b] & (np.abs(flat_heights[a] - flat_heights[b]) <= max_jump)
        rows.append(cell_ids[a][joined])
        cols.append(cell_ids[b][joined])
    count = int(occupied.sum())
    rows_all, cols_all = np.concatenate(rows), np.concatenate(cols)
    if crease.any():
        # each crease cell joins its nearest-height non-crease neighbour within max_jump
        best = np.full(shape, np.inf)
        partner = -np.ones(shape, dtype=np.int64)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                if di == 0 and dj == 0:
                    continue
                other = _shifted(np.where(joins, flat_heights, -np.inf), di, dj, -np.inf)
                other_id = _shifted(cell_ids.astype(float), di, dj, -1.0).astype(np.int64)
                gap = np.abs(other - flat_heights)
                better = crease & np.isfinite(other) & (gap <= max_jump) & (gap < best)
                best[better] = gap[better]
                partner[better] = other_id[better]
        linked = partner >= 0
        rows_all = np.concatenate([rows_all, cell_ids[linked]])
        cols_all = np.concatenate([cols_all, partner[linked]])
    graph = coo_matrix((np.ones(len(rows_all)), (rows_all, cols_all)), shape=(count, count))
    n, component = connected_components(graph, directed=False)
    labels = np.zeros(shape, dtype=np.int64)
    labels[occupied] = component + 1
    ii, jj = np.nonzero(occupied)
    h = heights[occupied]
    xy = np.column_stack([corner[0] + (ii + 0.5) * cell, corner[1] + (jj + 0.5) * cell])
    weight_sum = np.bincount(component, weights=h, minlength=n)
    centres = np.column_stack([np.bincount(component, weights=h * xy[:, 0], minlength=n),
                               np.bincount(component, weights=h * xy[:, 1], minlength=n)])
    centres = centres / np.maximum(weight_sum, 1e-12)[:, None]
    tops = np.full(n, -np.inf)
    np.maximum.at(tops, component, h)
    return ObjectSegments(world_r_s, origin, (float(corner[0]), float(corner[1])), cell,
                          labels, centres, np.bincount(component, minlength=n), tops)
