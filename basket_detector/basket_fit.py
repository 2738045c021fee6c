"""Stages 2 to 5 for one support plane: the candidates above it, their plausibility (rim
coverage, sizes, a cavity: a box top or a table is not a basket), the first guess of the
floor depth and the refinement into a :class:`BasketModel` (world frame, metres).
"""
from __future__ import annotations

from typing import List, Optional, Tuple

import numpy as np

from bin_picking.basket_detector.geometry import dot_rows, plane_basis, to_frame
from bin_picking.basket_detector.refinement import box_union_sdf, refine
from bin_picking.basket_detector.rim_fit import (Candidate, NotABasket, fit_candidate,
                                                 occupancy_components)
from bin_picking.basket_detector.settings import BasketDetectorSettings
from bin_picking.basket_detector.support import CloudBoundsError, Plane
from bin_picking.basket_model import BasketModel
from bin_picking.transforms import make_transform


def fit_basket_on_support(sample: np.ndarray, support: Plane,
                          settings: BasketDetectorSettings, rng: np.random.Generator
                          ) -> Tuple[Optional[BasketModel], List[str]]:
    """Try the components above one support plane; return the best basket and the reasons
    each rejected candidate gave."""
    heights = support.height_of(sample)
    above_mask = heights > 2.0 * settings.support_band
    reasons: List[str] = []
    if above_mask.sum() < 50:
        return None, [f'only {int(above_mask.sum())} sampled points stand above the plane at '
                      f'z = {support.height_at(0, 0):.3f} m']
    above = sample[above_mask]
    basis = plane_basis(support.normal)
    uv = np.column_stack([dot_rows(above, basis[0]), dot_rows(above, basis[1])])
    span = uv.max(axis=0) - uv.min(axis=0)
    cells = float(np.prod(np.floor(span / settings.grid_cell) + 1.0))
    if cells > settings.max_grid_cells:
        raise CloudBoundsError(f'the points above the plane at z = {support.height_at(0, 0):.3f}'
                               f' m span {span[0]:.3g} x {span[1]:.3g} m: their top-view grid '
                               f'would hold {cells:.3g} cells, more than max_grid_cells = '
                               f'{settings.max_grid_cells}: crop the cloud')
    labels, sizes, _ = occupancy_components(uv, settings.grid_cell)
    min_cells = int(2 * settings.min_inner_size / settings.grid_cell)
    for component in np.argsort(-sizes)[:4]:
        if sizes[component] < min_cells:
            break
        members = labels == component
        try:
            candidate = fit_candidate(above[members], support, uv[members], settings, rng)
            basket = complete_basket(sample, support, candidate, settings)
        except NotABasket as reason:
            reasons.append(str(reason))
            continue
        return basket, reasons
    if not reasons:
        reasons.append('nothing above the support plane is large enough to be a basket')
    return None, reasons


def complete_basket(sample: np.ndarray, support: Plane, candidate: Candidate,
                    settings: BasketDetectorSettings) -> BasketModel:
    """Check a candidate, estimate floor and dimensions, refine; raises NotABasket."""
    if candidate.rim_coverage < settings.min_rim_coverage:
        raise NotABasket(f'a rim is visible along only {100 * candidate.rim_coverage:.0f} % '
                         f'of the border (at least {100 * settings.min_rim_coverage:.0f} % '
                         'needed)')
    known = settings.known_dimensions
    thickness = settings.wall_thickness
    half_inner = candidate.half_outer - thickness
    if not known and (2 * half_inner[1] < settings.min_inner_size
                      or 2 * half_inner[0] > settings.max_inner_size):
        raise NotABasket(f'a {2 * candidate.half_outer[0]:.3f} x '
                         f'{2 * candidate.half_outer[1]:.3f} m footprint is outside the basket '
                         f'sizes accepted ({settings.min_inner_size} - '
                         f'{settings.max_inner_size} m)')
    rotation, origin = candidate.rotation, candidate.origin
    local = to_frame(sample, origin, rotation)  # z = height above the rim plane
    in_footprint = ((np.abs(local[:, 0]) < candidate.half_outer[0] + 0.01)
                    & (np.abs(local[:, 1]) < candidate.half_outer[1] + 0.01))
    local = local[in_footprint]
    cavity = cavity_fraction(local, half_inner, settings.grid_cell,
                             0.5 * settings.min_wall_height)
    if cavity < settings.min_cavity_fraction:
        raise NotABasket(f'a flat {2 * candidate.half_outer[0]:.2f} x '
                         f'{2 * candidate.half_outer[1]:.2f} m top with no cavity '
                         f'({100 * cavity:.0f} % of its inside lies below its edge)')
    if known:
        depth = settings.wall_height
        dims = np.array([settings.inner_length, settings.inner_width, settings.wall_height])
    else:
        depth = estimate_floor_depth(local, half_inner, support, candidate, settings)
        dims = np.array([2 * half_inner[0], 2 * half_inner[1], depth])
    # basket frame: origin on the inner floor
    floor_local = local - np.array([0.0, 0.0, -depth])
    sdf = box_union_sdf(floor_local, dims[0], dims[1], dims[2], thickness,
                        settings.floor_thickness)
    near = np.abs(sdf) < 0.02
    fit_points = floor_local[near]
    if fit_points.shape[0] > settings.refine_points:
        fit_points = fit_points[::int(np.ceil(fit_points.shape[0] / settings.refine_points))]
    if fit_points.shape[0] < 20:
        raise NotABasket('too few points near the basket walls and floor to fit it')
    delta_rotation, delta_translation, dims = refine(
        fit_points, np.append(dims, thickness), candidate.half_outer, candidate.sides_seen,
        settings, fit_dims=not known)
    rotation = rotation @ delta_rotation
    origin = origin + candidate.rotation @ (np.array([0.0, 0.0, -depth]) + delta_translation)
    length, width, height, thickness = (float(v) for v in dims)
    if not 0.0 < thickness <= settings.max_wall_thickness:
        raise NotABasket(f'the fitted wall thickness {thickness * 1000:.1f} mm is outside '
                         f'(0, {settings.max_wall_thickness * 1000:.1f}] mm')
    if width > length:  # x along the long side
        rotation = rotation @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        length, width = width, length
    if rotation[2, 2] < 0:
        raise NotABasket('the fitted basket is upside down')
    if not known and (width < settings.min_inner_size or length > settings.max_inner_size
                      or height < settings.min_wall_height):
        raise NotABasket(f'the fitted basket ({length:.3f} x {width:.3f} x {height:.3f} m) is '
                         'outside the sizes accepted')
    tilt = float(np.arccos(np.clip(rotation[2, 2], -1.0, 1.0)))
    if tilt > settings.max_tilt:
        raise NotABasket(f'the basket is tilted {np.degrees(tilt):.1f} deg (at most '
                         f'{np.degrees(settings.max_tilt):.1f} accepted)')
    return BasketModel(make_transform(rotation, origin), length, width, height, thickness,
                       settings.floor_thickness)


def estimate_floor_depth(local: np.ndarray, half_inner: np.ndarray, support: Plane,
                         candidate: Candidate, settings: BasketDetectorSettings) -> float:
    """Depth (m) of the inner floor below the rim plane (first guess for the refinement).

    From the data: the lowest dense level inside the inner walls. From the support: the
    depth at which the lowest corner of the basket's underside would touch the support
    plane (the basket rests on it). Points far below that are the support itself, seen
    under the raised side of a tilted basket by an oblique camera: then the support wins.
    """
    rotation, origin = candidate.rotation, candidate.origin
    half = candidate.half_outer
    corners = np.array([origin + rotation @ [sx * half[0], sy * half[1], 0.0]
                        for sx in (-1, 1) for sy in (-1, 1)])
    along_normal = float(rotation[:, 2] @ support.normal)
    resting = float(support.height_of(corners).min()) / max(along_normal, 1e-3) \
        - settings.floor_thickness
    resting = max(settings.min_wall_height, resting)
    inside = ((np.abs(local[:, 0]) < half_inner[0] - 0.02)
              & (np.abs(local[:, 1]) < half_inner[1] - 0.02) & (local[:, 2] < -0.003))
    depths = -local[inside, 2]
    if depths.size < 30:
        return resting
    deepest = np.percentile(depths, 99.0)
    measured = float(np.median(depths[depths > deepest - 0.01]))
    if measured > resting + settings.floor_thickness + 0.01:
        return resting
    return measured


def cavity_fraction(local: np.ndarray, half_inner: np.ndarray, cell: float,
                    depth_needed: float) -> float:
    """Share of the occupied inner cells whose highest point lies ``depth_needed`` below
    the rim plane (z = 0 of ``local``)."""
    inside = (np.abs(local[:, 0]) < half_inner[0] - 0.01) \
        & (np.abs(local[:, 1]) < half_inner[1] - 0.01)
    if inside.sum() < 10:
        return 0.0
    ij = ((local[inside, :2] + half_inner) / (4 * cell)).astype(np.int64)
    keys = ij[:, 0] * (ij[:, 1].max() + 1) + ij[:, 1]
    unique, inverse = np.unique(keys, return_inverse=True)
    top = np.full(unique.size, -np.inf)
    np.maximum.at(top, inverse, local[inside, 2])
    return float(np.mean(top < -depth_needed))
