"""Table-top mode of the basket detector: which support plane is the table, and its removal.

A real cloud of a table often holds more than one large horizontal plane: the tops of boxes
on the table, the floor beside it, a second table. The table a user means is the plane the
objects stand on, so every support plane (world frame, z up, metres) is rated on the strided
sample:

- its footprint: the top-view cells (:func:`footprint_cell`) of its inlier points, opened (a
  plane also cuts thin rings out of the sides of objects: not surface), closed and with holes
  filled (objects hide the table under them);
- the object points *on* it: points in no plane whose nearest plane below them, with them in
  its footprint, is this one (objects on a box top count for the box top, not the table);
- the object points *below* it, inside its footprint: a table hides what is under it, so a
  plane with more points below than on it is the top of an object, not a support.

Choice, unless the caller names a support height (the plane nearest to it) or a region (only
the object points inside it count): the plane with the most object points on it. A rival
with at least half as many is no rival when one of the two lies over the other (a box on the
table: the lower one is the support); two planes side by side with objects on both (two
tables), or two empty planes of similar size, are ambiguous and refused with the candidates.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np
from scipy import ndimage

from bin_picking.basket_detector.geometry import dot_rows
from bin_picking.basket_detector.settings import BasketDetectorSettings
from bin_picking.basket_detector.support import Plane

MAX_FOOTPRINT_CELL = 0.02  # m, coarsest cell of the plane footprints
SPACING_CELLS = 2.5        # footprint cell over the mean point spacing
MIN_SURFACE_CELLS = 9      # fewest footprint cells of a plane that can be the table
MIN_OBJECT_SHARE = 0.002   # fewer object points on every plane (noise): nothing stands on any
RIVAL_SHARE = 0.5      # a plane with this share of the best plane's object points is a rival
OVERLAP_SHARE = 0.5    # share of the higher footprint over the lower one: one is on the other
SUPPORT_Z_TOLERANCE = 0.02  # m, a plane this close to a given support height is that support


@dataclass(frozen=True)
class SupportRating:
    """One support plane rated as the table (counts of sampled points)."""

    plane: Plane
    height: float       # world z (m) of the plane under the objects' x-y centroid
    objects_on: int     # object points resting on it
    points_below: int   # object points below it inside its footprint
    surface_cells: int  # cells of its footprint (0: only cuts through the sides of objects)

    @property
    def can_be_table(self) -> bool:
        """A surface with no more points under it than on it (else: the top of an object,
        or a plane that only cuts through the sides of objects)."""
        return self.surface_cells >= MIN_SURFACE_CELLS \
            and self.points_below <= max(self.objects_on, 10)

    def describe(self, sample_size: int) -> str:
        """'z = 0.004 m (10 % of the points, 35 % on it, 1 % below it)': shares of the
        sample in the plane, of object points on it and below it."""
        text = (f'z = {self.height:.3f} m ({100 * self.plane.fraction:.0f} % of the points, '
                f'{100 * self.objects_on / max(1, sample_size):.0f} % on it')
        if self.points_below:
            text += f', {100 * self.points_below / max(1, sample_size):.0f} % below it'
        if self.surface_cells < MIN_SURFACE_CELLS:
            text += ', no surface'
        return text + ')'


def in_region(points: np.ndarray, region: Sequence[float]) -> np.ndarray:
    """Mask of the (N, 3) world points (m) inside the x-y box (x_min, x_max, y_min, y_max)."""
    x_min, x_max, y_min, y_max = (float(v) for v in region)
    return ((points[:, 0] >= x_min) & (points[:, 0] <= x_max)
            & (points[:, 1] >= y_min) & (points[:, 1] <= y_max))


def footprint_cell(sample: np.ndarray, settings: BasketDetectorSettings) -> float:
    """Cell (m) of the footprint grids: ``SPACING_CELLS`` times the mean spacing of the
    sample's points over its x-y box, within [``grid_cell``, ``MAX_FOOTPRINT_CELL``] (a
    sparse cloud needs coarser cells to be closed, a small object finer ones)."""
    span = sample[:, :2].max(axis=0) - sample[:, :2].min(axis=0)
    spacing = float(np.sqrt(max(span[0] * span[1], 1e-12) / sample.shape[0]))
    return float(np.clip(SPACING_CELLS * spacing, settings.grid_cell, MAX_FOOTPRINT_CELL))


def _footprints(sample: np.ndarray, in_plane: np.ndarray, cell: float
                ) -> Tuple[np.ndarray, np.ndarray]:
    """(filled footprint grids (P, I, J) bool, cell index (N, 2) of every sample point)."""
    corner = sample[:, :2].min(axis=0)
    ij = ((sample[:, :2] - corner) / cell).astype(np.int64)
    shape = tuple(ij.max(axis=0) + 1)
    grids = np.zeros((in_plane.shape[0],) + shape, dtype=bool)
    for index, inliers in enumerate(in_plane):
        grid = grids[index]
        grid[ij[inliers, 0], ij[inliers, 1]] = True
        # opening first: the thin rings where the plane cuts through the sides of objects
        # are not surface; closing then bridges the gaps of the sensor, holes are filled
        grid = ndimage.binary_opening(grid, structure=np.ones((3, 3)))
        grid |= ndimage.binary_closing(grid, structure=np.ones((3, 3)), iterations=2)
        grids[index] = ndimage.binary_fill_holes(grid)
    return grids, ij


def rate_supports(sample: np.ndarray, planes: Sequence[Plane],
                  settings: BasketDetectorSettings,
                  region: Optional[Sequence[float]] = None
                  ) -> Tuple[List[SupportRating], np.ndarray]:
    """Rate every plane (lowest first) as the table on the (N, 3) world sample (m).

    ``region``: (x_min, x_max, y_min, y_max) world m; only object points inside it count.
    Returns (ratings in the order of ``planes``, filled footprint grids (P, I, J)).
    """
    band = settings.support_band
    heights = np.stack([plane.height_of(sample) for plane in planes])
    in_plane = np.abs(heights) < band
    objects = ~in_plane.any(axis=0)
    if region is not None:
        objects &= in_region(sample, region)
    # heights are given under the objects (their x-y centroid), as the removal reports them
    reference = sample[objects] if objects.any() else sample
    centre = tuple(float(v) for v in reference[:, :2].mean(axis=0))
    grids, ij = _footprints(sample, in_plane, footprint_cell(sample, settings))
    resting = np.full(sample.shape[0], -1)
    below = []
    for index in range(len(planes)):  # lowest first: the last plane below a point wins
        inside = grids[index][ij[:, 0], ij[:, 1]] & objects
        resting[inside & (heights[index] > band)] = index
        below.append(int((inside & (heights[index] < -band)).sum()))
    ratings = [SupportRating(plane, plane.height_at(*centre), int((resting == index).sum()),
                             below[index], int(grids[index].sum()))
               for index, plane in enumerate(planes)]
    return ratings, grids


def _one_over_the_other(grids: np.ndarray, lower: int, higher: int) -> bool:
    """True when most of the higher plane's footprint lies over the lower one's."""
    top = grids[higher]
    return bool((top & grids[lower]).sum() >= OVERLAP_SHARE * max(1, top.sum()))


def choose_table(sample: np.ndarray, planes: Sequence[Plane], settings: BasketDetectorSettings,
                 support_z: Optional[float] = None,
                 region: Optional[Sequence[float]] = None) -> Tuple[Plane, str]:
    """The table plane among ``planes`` (lowest first) and a sentence on the choice.

    ``support_z``: world z (m) of the table the user means: the plane nearest to it (within
    ``SUPPORT_Z_TOLERANCE``). ``region``: see :func:`rate_supports`. Raises ValueError with
    the candidates when there is no plane, none near ``support_z``, only tops of objects, or
    the choice is ambiguous.
    """
    if support_z is not None and not np.isfinite(support_z):
        raise ValueError(f'the support height must be a finite z in m, got {support_z}')
    if region is not None:
        bounds = np.asarray(region, dtype=float)
        if bounds.shape != (4,) or not np.isfinite(bounds).all() \
                or bounds[0] >= bounds[1] or bounds[2] >= bounds[3]:
            raise ValueError('the region must be (x_min, x_max, y_min, y_max) in m with '
                             f'min < max, got {list(region)}')
    if not planes:
        raise ValueError('no table in view: no plane within '
                         f'{np.degrees(settings.max_support_tilt):.0f} deg of horizontal holds '
                         f'{100 * settings.min_plane_fraction:.0f} % of the points')
    ratings, grids = rate_supports(sample, planes, settings, region)
    size = sample.shape[0]

    def listing(indices) -> str:
        return '; '.join(ratings[i].describe(size) for i in indices)

    everything = range(len(ratings))
    if support_z is not None:
        distances = [abs(r.height - float(support_z)) for r in ratings]
        nearest = int(np.argmin(distances))
        if distances[nearest] > SUPPORT_Z_TOLERANCE:
            raise ValueError(f'no plane at the support height z = {float(support_z):.3f} m '
                             f'(within {SUPPORT_Z_TOLERANCE * 100:.0f} cm); the planes are: '
                             f'{listing(everything)}')
        return ratings[nearest].plane, (f'the plane nearest to the given support height '
                                        f'z = {float(support_z):.3f} m: '
                                        f'{ratings[nearest].describe(size)}')
    supports = [i for i in everything if ratings[i].can_be_table]
    if not supports:
        raise ValueError('no table in view: every plane has more points below it than on it '
                         '(the top of an object) or no surface (a cut through the sides of '
                         f'objects): {listing(everything)}; a cloud of objects only needs no '
                         'table removal')
    best = max(supports, key=lambda i: (ratings[i].objects_on, -i))
    if ratings[best].objects_on < max(10, MIN_OBJECT_SHARE * size):
        # nothing on any plane (only the tails of the sensor noise): the largest, if clear
        best = max(supports, key=lambda i: ratings[i].plane.fraction)
        rivals = [i for i in supports if i != best
                  and ratings[i].plane.fraction > RIVAL_SHARE * ratings[best].plane.fraction]
        if rivals:
            raise ValueError(f'two planes could be the table and nothing stands on either: '
                             f'{listing([best] + rivals)}; give the support height or a '
                             'region, or crop the cloud to one table')
        reason = 'the largest plane, with nothing on any plane'
    else:
        rivals = [i for i in supports if i != best
                  and ratings[i].objects_on >= RIVAL_SHARE * ratings[best].objects_on]
        stacked = [i for i in rivals if _one_over_the_other(grids, min(i, best), max(i, best))]
        apart = [i for i in rivals if i not in stacked]
        if apart:
            raise ValueError(f'two planes could be the table, side by side with objects on '
                             f'both: {listing([best] + apart)}; give the support height or a '
                             'region, or crop the cloud to one table')
        if stacked and min(stacked) < best:
            best = min(stacked)
            reason = 'the lowest plane under the objects (the others lie on it)'
        else:
            reason = 'the plane the objects stand on'
    others = [i for i in everything if i != best]
    message = f'{reason}: {ratings[best].describe(size)}'
    if others:
        message += f'; not the table: {listing(others)}'
    return ratings[best].plane, message


def remove_table(finite_points: np.ndarray, sample: np.ndarray, planes: Sequence[Plane],
                 settings: BasketDetectorSettings, support_z: Optional[float] = None,
                 region: Optional[Sequence[float]] = None
                 ) -> Tuple[Plane, np.ndarray, float, str]:
    """(table plane, object mask over ``finite_points``, table z (m) under the objects'
    centroid, message) of table-top mode: the points more than ``table_margin`` above the
    chosen table plane are the objects (world frame), inside ``region`` when it is given."""
    table, choice = choose_table(sample, planes, settings, support_z, region)
    normal = table.normal.astype(np.float32)
    above = dot_rows(finite_points, normal) - np.float32(table.offset) > settings.table_margin
    if region is not None:
        above &= in_region(finite_points, region)
    centre = finite_points[above].mean(axis=0) if above.any() else finite_points.mean(axis=0)
    height = table.height_at(float(centre[0]), float(centre[1]))
    message = (f'table-top mode: table plane at z = {height:.3f} m removed; '
               f'{int(above.sum())} object points above it; chosen as {choice}')
    return table, above, height, message
