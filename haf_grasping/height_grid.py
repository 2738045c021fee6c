"""Height grids and integral images (accumulated height grids) for HAF (pure numpy).

A height grid discretises a point cloud expressed in a *grid frame* G: z_G points up, against
the approach direction of the hand (z_G = -approach), y_G is the hand's closing direction and
x_G = y_G x z_G. Cell (i, j) covers x in [x0 + i * cell, x0 + (i + 1) * cell) and y in
[y0 + j * cell, y0 + (j + 1) * cell) and holds the highest z_G of the points falling in it,
minus the height of the support (the basket floor or table) at that cell: metres above the
support.

Cells with no returns are *unknown*, not zero. The original implementation set them to 0, which
makes a hole in an object's top surface (the taped milk package of the paper's Fig. 10) look like
free space for a finger. Here unknown cells are filled as follows (``fill_unknown_cells``):

- an unknown cell with known cells on both sides along x or along y within ``fill_radius``
  cells is *enclosed by data*: it takes the lower of the two bounding heights (the higher of
  the x and y results when both axes enclose it). A taped patch or a dropout in an object's
  top thus keeps the object's height, and a shadow band between an object and the floor takes
  the floor's height;
- every other unknown cell (far from any data, e.g. around an object-only cloud) is the
  support: height 0.

The integral image ``AH`` of a grid has one extra leading row and column of zeros:
``AH[i, j] = sum(H[:i, :j])``, so the sum over cells [i0, i1) x [j0, j1) is
``AH[i1, j1] - AH[i0, j1] - AH[i1, j0] + AH[i0, j0]``: four look-ups for every region.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Tuple

import numpy as np


@dataclass
class HeightGrid:
    """A height grid in a grid frame G (metres).

    heights: (nx, ny) float32, metres above the support with unknown cells filled.
    known: (nx, ny) bool, True where at least one point fell into the cell.
    raw: (nx, ny) float32, highest point above the support, NaN where unknown.
    origin: (x0, y0) of the corner of cell (0, 0) in G, m. cell_size: m.
    """

    heights: np.ndarray
    known: np.ndarray
    raw: np.ndarray
    origin: Tuple[float, float]
    cell_size: float

    @property
    def shape(self) -> Tuple[int, int]:
        """(nx, ny) cells."""
        return self.heights.shape

    def vertex_xy(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """(N, 2) G-frame x, y (m) of the grid vertices (corners) with indices i, j."""
        return np.column_stack([self.origin[0] + np.asarray(i) * self.cell_size,
                                self.origin[1] + np.asarray(j) * self.cell_size])


def raw_height_grid(points_g: np.ndarray, origin: Tuple[float, float], cell_size: float,
                    shape: Tuple[int, int], support_z: float = 0.0) -> np.ndarray:
    """(nx, ny) float32 grid of the highest point per cell above ``support_z``, NaN if empty.

    ``points_g``: (N, 3) points in the grid frame (m). Points outside the grid are ignored.
    Heights are z_G - support_z (may be negative for points below the support).
    """
    nx, ny = shape
    points_g = np.asarray(points_g)
    i = np.floor((points_g[:, 0] - origin[0]) / cell_size).astype(np.int64)
    j = np.floor((points_g[:, 1] - origin[1]) / cell_size).astype(np.int64)
    inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
    flat = np.full(nx * ny, -np.inf, dtype=np.float32)
    np.maximum.at(flat, i[inside] * ny + j[inside],
                  (points_g[inside, 2] - support_z).astype(np.float32))
    flat[np.isneginf(flat)] = np.nan
    return flat.reshape(nx, ny)


def _nearest_known_along(values: np.ndarray, known: np.ndarray, axis: int, step: int,
                         radius: int) -> np.ndarray:
    """For every cell, the value of the nearest known cell in direction ``step`` (+1/-1)
    along ``axis`` within ``radius`` cells (the cell itself excluded); NaN if none."""
    found = np.full(values.shape, np.nan, dtype=np.float32)
    n = values.shape[axis]
    for distance in range(1, radius + 1):
        if distance >= n:
            break
        if step > 0:
            src = [slice(None)] * 2
            dst = [slice(None)] * 2
            src[axis], dst[axis] = slice(distance, None), slice(None, n - distance)
        else:
            src = [slice(None)] * 2
            dst = [slice(None)] * 2
            src[axis], dst[axis] = slice(None, n - distance), slice(distance, None)
        candidate = np.where(known[tuple(src)], values[tuple(src)], np.nan)
        target = found[tuple(dst)]
        empty = np.isnan(target)
        target[empty] = candidate[empty]
    return found


def fill_unknown_cells(raw: np.ndarray, fill_radius: int) -> np.ndarray:
    """Fill the NaN cells of a raw height grid (see the module docstring); returns float32.

    Unknown cells enclosed by data within ``fill_radius`` cells along x or y get the lower of
    the two bounding heights; all other unknown cells get 0 (the support).
    """
    known = ~np.isnan(raw)
    filled = np.where(known, raw, 0.0).astype(np.float32)
    if known.all() or fill_radius <= 0 or not known.any():
        return filled
    estimates = []
    for axis in (0, 1):
        before = _nearest_known_along(raw, known, axis, -1, fill_radius)
        after = _nearest_known_along(raw, known, axis, +1, fill_radius)
        both = ~np.isnan(before) & ~np.isnan(after)
        estimates.append(np.where(both, np.minimum(before, after), np.nan))
    enclosed = np.fmax(estimates[0], estimates[1])
    use = ~known & ~np.isnan(enclosed)
    filled[use] = enclosed[use]
    return filled


def make_height_grid(points_g: np.ndarray, origin: Tuple[float, float], cell_size: float,
                     shape: Tuple[int, int], support_z=0.0,
                     fill_radius: int = 2) -> HeightGrid:
    """Height grid of ``points_g`` (grid frame, m) above the support.

    ``support_z``: z_G of the support, a scalar or one value per cell (nx, ny) (a tilted
    support plane). Negative heights (points below the support) are clipped to 0; unknown
    cells are filled with :func:`fill_unknown_cells`.
    """
    if cell_size <= 0 or not np.isfinite(cell_size):
        raise ValueError(f'grid cell size must be positive, got {cell_size}')
    raw = raw_height_grid(points_g, origin, cell_size, shape, 0.0) - np.asarray(
        support_z, dtype=np.float32)
    raw = np.where(np.isnan(raw), np.nan, np.maximum(raw, 0.0)).astype(np.float32)
    heights = fill_unknown_cells(raw, fill_radius)
    return HeightGrid(heights=heights, known=~np.isnan(raw), raw=raw,
                      origin=(float(origin[0]), float(origin[1])), cell_size=float(cell_size))


def integral_image(grid: np.ndarray) -> np.ndarray:
    """Accumulated height grid AH (nx + 1, ny + 1), float64: AH[i, j] = sum(grid[:i, :j])."""
    grid = np.asarray(grid, dtype=np.float64)
    accumulated = np.zeros((grid.shape[0] + 1, grid.shape[1] + 1), dtype=np.float64)
    np.cumsum(np.cumsum(grid, axis=0), axis=1, out=accumulated[1:, 1:])
    return accumulated


def region_sum(accumulated: np.ndarray, i0, j0, i1, j1):
    """Sum of the grid over cells [i0, i1) x [j0, j1) from its integral image (4 look-ups).

    Indices may be integer arrays of one shape (vectorised over many regions/positions).
    """
    return (accumulated[i1, j1] - accumulated[i0, j1] - accumulated[i1, j0]
            + accumulated[i0, j0])
