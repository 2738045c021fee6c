"""What the executive reads from an object cloud: is the basket empty, how many objects.

Object cloud: the (N, 3) points the basket detector left inside the basket above its floor
(world frame, m). Pure numpy/scipy.
"""
from __future__ import annotations

from typing import Optional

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


def count_objects(points: np.ndarray, voxel: float, min_points: int) -> int:
    """Estimated number of objects: connected components of the occupied ``voxel`` grid.

    26-connected voxels of size ``voxel`` m; components with fewer than ``min_points`` points
    are noise. Touching objects merge, so this is a lower bound in clutter.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    if points.shape[0] < max(1, min_points):
        return 0
    cells = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    shape = cells.max(axis=0) + 1
    if int(np.prod(shape)) > 50_000_000:
        raise ValueError(f'object cloud spans {shape.tolist()} voxels of {voxel} m: too large '
                         'to count objects (is the basket removed?)')
    grid = np.zeros(shape, dtype=np.int32)
    np.add.at(grid, (cells[:, 0], cells[:, 1], cells[:, 2]), 1)
    labels, _ = ndimage.label(grid > 0, structure=np.ones((3, 3, 3), dtype=bool))
    sizes = np.bincount(labels.ravel(), weights=grid.ravel())[1:]
    return int(np.count_nonzero(sizes >= min_points))
