"""Basket detection (the HAF paper's ``DetectAndDeleteBox``): find the basket in a scene cloud,
keep it as an obstacle (a BasketModel) and cut out the points of the objects inside it.

Pure numpy/scipy, no rclpy. Input: an (N, 3) scene cloud in the world frame (metres, z up):
basket + objects + floor or table. Output: a :class:`BasketDetection` with the basket
(pose = centre of the inner floor, x along the long side, z up out of the basket), its inner
length, width, wall height and wall thickness, and a mask of the object points (inside the
basket, above its floor, with floor, walls and rim removed).

Method (every stage vectorised, on a strided subsample of ``fit_points`` points; only the
final cut touches every point):

1. Support planes: peaks of the height histogram, refined by least squares (floor, table, or
   the basket's own floor when nothing else is in view).
2. For a support plane (lowest first): points above it, a top-view occupancy grid, its
   connected components; the minimum-area rectangle of a component's convex hull is the
   first footprint of a basket candidate.
3. The rim: the highest point of every 1 cm bin along the footprint's border, a RANSAC plane
   through them (tolerates objects that hide part of the rim) gives the basket's tilt and
   rim height; the outer rim edges of the four sides (see :func:`_side_edges`) give the yaw
   and the footprint, re-measured looking along the rim normal (three rounds).
4. Plausibility: sizes in range, rim visible along ``min_rim_coverage`` of the border, a
   cavity (a box top or a table is not a basket).
5. Refinement: robust (Cauchy) least squares of the signed distance of the points near the
   model to the floor and wall boxes, over the pose (6) and, for unknown dimensions, inner
   length, width, wall height and wall thickness (the thickness through the outer rim
   edges).
6. Cut: points inside the inner walls (less ``wall_margin``) and above the floor by more
   than ``floor_margin`` or, when the floor is noisier, ``noise_factor`` robust standard
   deviations of its points (sensor noise grows with the square of the distance); the same
   for each wall (a wall seen face-on by an oblique camera is noisier across its face).

The stages live in their own modules: 1 in ``support``, 2 and 3 in ``rim_fit``, 4 and the
per-support loop in ``basket_fit``, 5 in ``refinement``, 6 in ``cut``; the helpers in
``geometry``, the parameters in ``settings``. This module holds the entry point.

Table-top mode removes only the support plane. Bad input raises ValueError with a message
saying what is wrong (empty cloud, no basket in view, two planes, ...).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from bin_picking.basket_detector.basket_fit import fit_basket_on_support
from bin_picking.basket_detector.cut import (floor_margin_from_noise, object_mask_in_basket,
                                             wall_margins_from_noise)
from bin_picking.basket_detector.geometry import to_frame
from bin_picking.basket_detector.settings import (NODE_NAME, BasketDetectorSettings,
                                                  load_detector_settings)
from bin_picking.basket_detector.support import (CloudBoundsError, Plane, find_support_planes,
                                                 plane_summary, strided_sample,
                                                 validated_points)
from bin_picking.basket_detector.table_top import remove_table
from bin_picking.basket_model import BasketModel

__all__ = ['NODE_NAME', 'BasketDetection', 'BasketDetectorSettings', 'CloudBoundsError',
           'detect_basket', 'load_detector_settings']


@dataclass
class BasketDetection:
    """Result of :func:`detect_basket` (world frame, metres).

    ``object_mask`` is a boolean mask over the input points (NaN points are False).
    ``support_height``: world z of the basket's inner floor centre, or of the table plane
    below the objects' centroid in table-top mode.
    """

    basket: Optional[BasketModel]
    object_mask: np.ndarray
    support: Optional[Plane]
    support_height: float
    message: str
    timings: Dict[str, float] = field(default_factory=dict)
    floor_margin: float = 0.0   # m, the margin above the floor (or table) that was cut
    wall_margins: Tuple[float, ...] = ()  # m, margins of the +x, -x, +y, -y inner walls

    @property
    def basket_found(self) -> bool:
        """True when a basket was fitted (False in table-top mode)."""
        return self.basket is not None


def detect_basket(points: np.ndarray, settings: BasketDetectorSettings,
                  support_z: Optional[float] = None,
                  region: Optional[Sequence[float]] = None) -> BasketDetection:
    """Find the basket (or, in table-top mode, the table) in an (N, 3) world-frame cloud (m).

    Table-top mode only: ``support_z`` (world z, m) names the table's height, ``region``
    ((x_min, x_max, y_min, y_max), world m) where the objects of interest are; without them
    the table is the plane the objects stand on (see ``table_top``).

    Raises ValueError with a message saying why for an empty cloud, a cloud outside the input
    bounds (CloudBoundsError), a cloud with no finite points, no basket in view, or no table
    or an ambiguous one in table-top mode.
    """
    timings: Dict[str, float] = {}
    started = time.perf_counter()
    finite_points, finite = validated_points(points, settings)
    sample = strided_sample(finite_points, settings.fit_points)
    planes = find_support_planes(sample, settings)
    timings['support'] = time.perf_counter() - started
    rng = np.random.default_rng(0)
    if settings.table_top:
        table, above, height, message = remove_table(finite_points, sample, planes, settings,
                                                     support_z, region)
        mask = np.zeros(np.asarray(points).shape[0], dtype=bool)
        mask[np.flatnonzero(finite)] = above
        timings['total'] = time.perf_counter() - started
        return BasketDetection(None, mask, table, height, message, timings)
    candidates = list(planes)  # lowest first: floor, then table, then the basket's own floor
    lowest = float(np.percentile(sample[:, 2], 1.0))
    candidates.append(Plane(np.array([0.0, 0.0, 1.0]), lowest, 0.0))
    reasons: List[str] = []
    basket = None
    chosen_support = None
    for support in candidates:
        basket, found_reasons = fit_basket_on_support(sample, support, settings, rng)
        reasons.extend(found_reasons)
        if basket is not None:
            chosen_support = support
            break
    timings['fit'] = time.perf_counter() - started - timings['support']
    if basket is None:
        unique_reasons = list(dict.fromkeys(reasons))
        if len(planes) >= 2:
            raise ValueError(f'no basket in view but two planes: {plane_summary(planes)}; '
                             f'candidates rejected: {"; ".join(unique_reasons[:3])}')
        raise ValueError('no basket in view: ' + '; '.join(unique_reasons[:3])
                         + (f' (support plane: {plane_summary(planes)})' if planes else ''))
    cut_started = time.perf_counter()
    sample_local = to_frame(sample, basket.pose[:3, 3], basket.pose[:3, :3])
    floor_margin = floor_margin_from_noise(sample_local, basket, settings)
    wall_margins = wall_margins_from_noise(sample_local, basket, floor_margin, settings)
    mask = np.zeros(np.asarray(points).shape[0], dtype=bool)
    mask[np.flatnonzero(finite)] = object_mask_in_basket(
        finite_points, basket, wall_margins, floor_margin)
    timings['cut'] = time.perf_counter() - cut_started
    timings['total'] = time.perf_counter() - started
    message = (f'basket {basket.inner_length:.3f} x {basket.inner_width:.3f} x '
               f'{basket.wall_height:.3f} m (wall {basket.wall_thickness * 1000:.1f} mm) at '
               f'({basket.pose[0, 3]:.3f}, {basket.pose[1, 3]:.3f}, {basket.pose[2, 3]:.3f}) m; '
               f'{int(mask.sum())} object points (margins: floor {floor_margin * 1000:.1f} mm, '
               f'walls {", ".join(f"{m * 1000:.1f}" for m in wall_margins)} mm)')
    return BasketDetection(basket, mask, chosen_support, float(basket.pose[2, 3]), message,
                           timings, floor_margin, tuple(float(m) for m in wall_margins))
