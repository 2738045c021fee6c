"""Single-view completion: the hidden side walls of a 2.5-D (height-map) view of the scene.

Pure numpy/scipy, no ROS. The cloud's frame must have z up (gravity along -z), as the
PlanGrasps service specifies.

LoCoMo pairs two observed contacts whose normals oppose; the paper stitched six views so
both sides of an object were seen. A single camera above a table or basket sees the top of
an object and at most the sides facing it, so most opposite contacts are missing. Under the
same assumption as a height map (HAF), everything below an observed top surface, down to its
surroundings is solid: where the height drops by more than ``min_step`` between
neighbouring cells, a vertical wall of points is added under the lowest point observed in
the higher cell (its silhouette), from the lower height up to that point. Cells nobody observed (shadows,
holes, a removed table) are at the support height when the request gives it, else at the
lowest height seen within ``floor_window`` cells around. Where the top cell also holds
points down at the lower height, the camera saw that wall and nothing is added; tops that are not part of a
surface (fewer than 3 of their 8 neighbour cells observed) add nothing either. The added
points are used like observed ones for features, pairing and collision checks (they make the
collision check more cautious, never less).
"""
from __future__ import annotations

from typing import Optional

import numpy as np
from scipy import ndimage


def height_map(points: np.ndarray, cell: float, lowest_xy: bool = False):
    """Max and min z per (x, y) cell: (max (nx, ny), min (nx, ny), origin (2,)), NaN where
    no point falls; with ``lowest_xy`` also the (x, y) of each cell's lowest point
    (nx, ny, 2)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    origin = points[:, :2].min(axis=0)
    index = np.floor((points[:, :2] - origin) / cell).astype(np.intp)
    dims = index.max(axis=0) + 1
    flat = index[:, 0] * dims[1] + index[:, 1]
    order = np.lexsort((points[:, 2], flat))
    flat_sorted = flat[order]
    z_sorted = points[order, 2]
    first = np.r_[True, flat_sorted[1:] != flat_sorted[:-1]]
    last = np.r_[flat_sorted[1:] != flat_sorted[:-1], True]
    highest = np.full(int(dims[0] * dims[1]), np.nan)
    lowest = np.full(int(dims[0] * dims[1]), np.nan)
    highest[flat_sorted[last]] = z_sorted[last]
    lowest[flat_sorted[first]] = z_sorted[first]
    result = (highest.reshape(tuple(dims)), lowest.reshape(tuple(dims)), origin)
    if not lowest_xy:
        return result
    where = np.full((int(dims[0] * dims[1]), 2), np.nan)
    where[flat_sorted[first]] = points[order[first], :2]
    return result + (where.reshape(tuple(dims) + (2,)),)


def hidden_walls(points: np.ndarray, cell: float, min_step: float = 0.01,
                 floor_window: int = 15, max_points: int = 400_000,
                 floor_height: Optional[float] = None) -> np.ndarray:
    """Points (M, 3) on the vertical walls a height map of ``points`` implies (z up, m).

    ``cell``: grid size and the vertical spacing of the wall points (m). Walls are added
    between 4-neighbour cells whose heights differ by more than ``min_step`` m, from the
    lower cell's height up to the lowest point observed in the higher cell (the part of the
    step the camera did not see). ``floor_height``: z (m) of the table or basket floor the
    objects stand on, if known: cells without points are at that height (a cloud whose
    table was removed, shadows), so walls reach down to the support; otherwise unobserved
    cells take the lowest height seen within ``floor_window`` cells.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if points.shape[0] < 3:
        return np.zeros((0, 3))
    heights, lowest, origin, lowest_at = height_map(points, cell, lowest_xy=True)
    empty = np.isnan(heights)
    if empty.all():
        return np.zeros((0, 3))
    # only tops that belong to an observed surface (3 of their 8 neighbours seen) make walls
    seen_around = ndimage.convolve((~empty).astype(np.int32), np.ones((3, 3), np.int32),
                                   mode='constant') - (~empty)
    surface = ~empty & (seen_around >= 3)
    if floor_height is not None:
        floor = np.full_like(heights, float(floor_height))
    else:
        floor = ndimage.minimum_filter(np.where(empty, np.inf, heights), size=floor_window,
                                       mode='nearest')
    filled = np.where(empty, floor, heights)
    walls = []
    budget = max_points
    for axis in (0, 1):
        high = filled
        low = np.roll(filled, -1, axis=axis)
        valid = np.ones_like(filled, dtype=bool)
        if axis == 0:
            valid[-1, :] = False
        else:
            valid[:, -1] = False
        valid &= np.isfinite(high) & np.isfinite(low)
        for top, bottom, sign in ((high, low, 1.0), (low, high, -1.0)):
            # a wall where ``top`` (this cell, or its +axis neighbour for sign -1) stands
            # above its neighbour; only observed tops make walls
            observed = surface if sign > 0 else np.roll(surface, -1, axis=axis)
            top_lowest = lowest if sign > 0 else np.roll(lowest, -1, axis=axis)
            top_at = lowest_at if sign > 0 else np.roll(lowest_at, -1, axis=axis)
            step = np.zeros_like(filled)
            usable = valid & observed
            step[usable] = top[usable] - bottom[usable]
            # the camera saw the top cell down to its lowest point: the wall fills the gap
            # below it (a wall the camera saw has points low in the top cell: no gap)
            gap = np.zeros_like(filled)
            gap[usable] = np.minimum(top_lowest[usable], top[usable]) - bottom[usable]
            ix, iy = np.nonzero((step > min_step) & (gap >= cell))
            if ix.size == 0:
                continue
            counts = np.floor(gap[ix, iy] / cell).astype(np.intp) + 1
            total = int(counts.sum())
            if total > budget:
                break
            budget -= total
            cell_x = np.repeat(ix, counts)
            cell_y = np.repeat(iy, counts)
            level = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
            z = np.repeat(bottom[ix, iy], counts) + level * cell
            # under the top cell's lowest observed point (its silhouette), across the cell
            # border: the wall stays where the camera last saw the object, not up to a
            # cell outside it (which made small objects a cell wider on each side)
            x = np.repeat(top_at[ix, iy, 0], counts)
            y = np.repeat(top_at[ix, iy, 1], counts)
            walls.append(np.column_stack([x, y, z]))
    return np.concatenate(walls) if walls else np.zeros((0, 3))
