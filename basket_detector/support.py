"""Stage 1 of the basket detector: the input cloud checked and subsampled, and the support
planes (floor, table, or the basket's own floor when nothing else is in view) found as peaks
of the height histogram refined by least squares. World frame, z up, metres.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Tuple

import numpy as np

from bin_picking.basket_detector.geometry import dot_rows, fit_plane
from bin_picking.basket_detector.settings import BasketDetectorSettings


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


class CloudBoundsError(ValueError):
    """The cloud is outside the input bounds (too many points, too large or too small a span,
    a grid too large): the message says which bound and what the cloud holds."""


def validated_points(points: np.ndarray, settings: BasketDetectorSettings
                     ) -> Tuple[np.ndarray, np.ndarray]:
    """(finite (M, 3) float32 points, finite mask over the input) of an (N, 3) world-frame
    cloud (m); ValueError for bad input, CloudBoundsError when it is outside the bounds
    (``max_points``, ``max_extent``, ``min_extent``, ``max_grid_cells``), checked before
    anything is allocated from its size."""
    array = np.asarray(points)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f'the cloud must be an (N, 3) array of x, y, z, got shape {array.shape}')
    if array.shape[0] == 0:
        raise ValueError('the cloud is empty (0 points): nothing to detect')
    if array.shape[0] > settings.max_points:
        raise CloudBoundsError(f'the cloud has {array.shape[0]} points, more than max_points = '
                               f'{settings.max_points}: downsample it first')
    if not (np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)):
        raise ValueError(f'the cloud must hold numbers (x, y, z in m), got dtype {array.dtype}')
    with np.errstate(over='ignore', invalid='ignore'):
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
    finite_points = array if count == array.shape[0] else array[finite]
    check_extent(finite_points, settings)
    return finite_points, finite


def check_extent(points: np.ndarray, settings: BasketDetectorSettings) -> None:
    """Raise CloudBoundsError when the span of the (N, 3) finite points (m, world frame) is
    beyond ``max_extent``, below ``min_extent`` in x-y, or would need a top-view grid of more
    than ``max_grid_cells`` cells of ``grid_cell``."""
    # column by column: a reduction along axis 0 of an (N, 3) array is several times slower
    low = np.array([float(points[:, axis].min()) for axis in range(3)])
    high = np.array([float(points[:, axis].max()) for axis in range(3)])
    span = high - low
    spans = ' x '.join(f'{value:.3g}' for value in span)
    if span.max() > settings.max_extent:
        if span.max() / 1000.0 <= settings.max_extent:
            cause = ('it looks like millimetres: the detector needs metres')
        else:
            cause = ('values this large are garbage: coordinates near +-3e38, or the bytes '
                     'read in the wrong order (check is_bigendian of the PointCloud2)')
        raise CloudBoundsError(f'the cloud spans {spans} m (x, y, z), more than max_extent = '
                               f'{settings.max_extent} m: {cause}')
    if max(span[0], span[1]) < settings.min_extent:
        if not span.any():
            where = ', '.join(f'{value:.6g}' for value in low)
            raise CloudBoundsError(f'all {points.shape[0]} finite points of the cloud are '
                                   f'identical (at {where} m): nothing to detect')
        raise CloudBoundsError(f'the cloud spans only {spans} m (x, y, z), less than '
                               f'min_extent = {settings.min_extent} m in x-y: it cannot hold a '
                               'basket or table (are the coordinates in metres?)')
    cells = (np.floor(span[0] / settings.grid_cell) + 1.0) \
        * (np.floor(span[1] / settings.grid_cell) + 1.0)
    if cells > settings.max_grid_cells:
        raise CloudBoundsError(f'the cloud spans {span[0]:.3g} x {span[1]:.3g} m in x-y: its '
                               f'top-view grid of {settings.grid_cell * 1000:.1f} mm cells '
                               f'would hold {cells:.3g} cells, more than max_grid_cells = '
                               f'{settings.max_grid_cells}: crop the cloud or use a coarser '
                               'grid_cell')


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
    # at least the 5 bins of the window below (a perfectly flat cloud has one bin of data)
    bins = max(5, int(np.ceil((high - low) / bin_size)) + 1)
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
            normal, offset = fit_plane(sample[chosen[::max(1, chosen.size // 5000)]])
            inliers = np.abs(dot_rows(sample, normal) - offset) < band
        tilt = np.arccos(np.clip(normal[2], -1.0, 1.0))
        if tilt > settings.max_support_tilt or inliers.sum() < needed:
            continue
        if any(abs(p.offset - offset) < 2 * band and p.normal @ normal > 0.99 for p in planes):
            continue
        planes.append(Plane(normal, offset, float(inliers.mean())))
    planes.sort(key=lambda plane: plane.offset)
    return planes


def plane_summary(planes: List[Plane]) -> str:
    return ', '.join(f'z = {p.height_at(0.0, 0.0):.3f} m ({100 * p.fraction:.0f} % of the '
                     'points)' for p in planes)
