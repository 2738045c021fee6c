"""What the executive reads from an object cloud: is the basket empty, how many objects.

Object cloud: the (N, 3) points the basket detector left inside the basket above its floor
(world frame, m). Pure numpy/scipy.
"""
from __future__ import annotations

from typing import List, Optional

import numpy as np
from scipy import ndimage

from bin_picking.basket_model import BasketModel


def points_above_support(points: np.ndarray, support_height: float, height: float,
                         basket: Optional[BasketModel] = None) -> np.ndarray:
    """The object points more than ``height`` m above the support.

    With a basket the height is measured in the basket frame (above its inner floor) and only
    points inside its inner volume count; without one, above the world plane z =
    ``support_height``.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    if basket is not None:
        above = basket.to_local(points)[:, 2] > height
        return points[basket.inside_mask(points, margin=0.0) & above]
    return points[points[:, 2] > support_height + height]


def basket_is_empty(points: np.ndarray, support_height: float, height: float,
                    tolerance: int, basket: Optional[BasketModel] = None) -> bool:
    """True when at most ``tolerance`` object points lie ``height`` m above the floor."""
    return points_above_support(points, support_height, height, basket).shape[0] <= tolerance


def object_clusters(points: np.ndarray, voxel: float, min_points: int) -> List[np.ndarray]:
    """Point clusters (index arrays into ``points``, largest first): connected components of
    the occupied ``voxel`` m grid (26-connected) with at least ``min_points`` points; smaller
    components are noise, non-finite points belong to none. Raises ValueError when the cloud
    spans more than 50 million voxels."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    valid = np.flatnonzero(np.isfinite(points).all(axis=1))
    if len(valid) < max(1, min_points):
        return []
    cells = np.floor((points[valid] - points[valid].min(axis=0)) / voxel).astype(np.int64)
    shape = cells.max(axis=0) + 1
    if int(np.prod(shape)) > 50_000_000:
        raise ValueError(f'object cloud spans {shape.tolist()} voxels of {voxel} m: too large '
                         'to count objects (is the basket removed?)')
    grid = np.zeros(shape, dtype=bool)
    grid[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    labels, _ = ndimage.label(grid, structure=np.ones((3, 3, 3), dtype=bool))
    point_labels = labels[cells[:, 0], cells[:, 1], cells[:, 2]]
    groups = [valid[point_labels == label] for label in np.unique(point_labels)]
    groups = [group for group in groups if len(group) >= min_points]
    return sorted(groups, key=len, reverse=True)


def count_objects(points: np.ndarray, voxel: float, min_points: int) -> int:
    """Estimated number of objects: the :func:`object_clusters` of the cloud.

    Touching objects merge, so this is a lower bound in clutter.
    """
    return len(object_clusters(points, voxel, min_points))
