"""Stages 2 and 3 of the basket detector: a basket candidate above one support plane.

Stage 2, footprint: the points above the support in a top-view occupancy grid, closed and
labelled; the minimum-area rectangle of a component's occupied cells is the first footprint.
Stage 3, rim: the highest point of every 1 cm bin along the footprint's border, a RANSAC
plane through them (objects hiding part of the rim are outliers) gives the tilt and the rim
height; the outer rim edges of the four sides (:func:`side_edges`) give the yaw and the
footprint, re-measured looking along the rim normal (three rounds). Frames: world in, the
candidate's frame (z = rim normal, x = long side, origin on the rim plane) out; metres.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Tuple

import numpy as np
from scipy import ndimage

from bin_picking.basket_detector.geometry import (frame_from, min_area_rectangle, plane_basis,
                                                  ransac_height_plane, theil_sen_slope,
                                                  to_frame)
from bin_picking.basket_detector.settings import BasketDetectorSettings
from bin_picking.basket_detector.support import Plane

CORNER_GAP = 0.01  # m, the ends of each side left out when its rim edge is measured
EDGE_BIN_QUANTILE = 85.0  # percentile of the per-bin outermost rim points taken as the edge


class NotABasket(Exception):
    """A candidate that turned out not to be a basket (reason in the message)."""


@dataclass
class Candidate:
    """A basket candidate during the fit (frame: z = basket up, x = long axis)."""

    rotation: np.ndarray
    origin: np.ndarray          # a point on the rim plane above the footprint centre
    half_outer: np.ndarray      # outer half length, half width of the footprint
    sides_seen: np.ndarray      # (4,) bool: outer rim edge measured on +x, -x, +y, -y
    rim_coverage: float = 0.0
    notes: List[str] = field(default_factory=list)


def occupancy_components(uv: np.ndarray, cell: float) -> Tuple[np.ndarray, np.ndarray, int]:
    """Label the top-view occupancy grid of (N, 2) points: (label per point, component sizes
    in cells (index 0 = background), number of components)."""
    corner = uv.min(axis=0)
    ij = ((uv - corner) / cell).astype(np.int64)
    shape = tuple(ij.max(axis=0) + 1)
    grid = np.zeros(shape, dtype=bool)
    grid[ij[:, 0], ij[:, 1]] = True
    closed = ndimage.binary_closing(grid, structure=np.ones((3, 3)), iterations=2) | grid
    labels, count = ndimage.label(closed, structure=np.ones((3, 3)))
    sizes = np.bincount(labels[grid], minlength=count + 1)
    sizes[0] = 0
    return labels[ij[:, 0], ij[:, 1]], sizes, count


def hull_rectangle(uv: np.ndarray, cell: float) -> Tuple[np.ndarray, float, np.ndarray]:
    """Min-area rectangle of the occupied cells (cells without an occupied neighbour, i.e.
    isolated noise, are ignored) of (N, 2) points."""
    corner = uv.min(axis=0)
    ij = ((uv - corner) / cell).astype(np.int64)
    grid = np.zeros(tuple(ij.max(axis=0) + 1), dtype=bool)
    grid[ij[:, 0], ij[:, 1]] = True
    neighbours = ndimage.convolve(grid.astype(np.int16), np.ones((3, 3), dtype=np.int16),
                                  mode='constant') - grid
    keep = grid & (neighbours >= 2)
    cells = np.argwhere(keep if keep.sum() >= 3 else grid)
    centres = corner + (cells + 0.5) * cell
    corners = np.concatenate([centres + np.array([sx, sy]) * cell / 2.0
                              for sx in (-1, 1) for sy in (-1, 1)])
    return min_area_rectangle(corners)


def rim_samples(local: np.ndarray, half_outer: np.ndarray, band: float, step: float = 0.01
                ) -> Tuple[np.ndarray, np.ndarray, int]:
    """Highest point of every ``step`` bin along the footprint border (within ``band`` of the
    outer edge): (xy (K, 2), heights (K,), number of border bins)."""
    x, y, h = local[:, 0], local[:, 1], local[:, 2]
    half_l, half_w = half_outer
    bin_ids = []
    total = 0
    # side index s: 0 +x, 1 -x, 2 +y, 3 -y; coordinate along the side binned by ``step``
    sides = ((x, y, half_l, half_w), (-x, y, half_l, half_w),
             (y, x, half_w, half_l), (-y, x, half_w, half_l))
    ids = np.full(x.size, -1, dtype=np.int64)
    for side, (out, along, half_across, half_along) in enumerate(sides):
        in_band = (out > half_across - band) & (np.abs(along) < half_along - CORNER_GAP)
        bins = max(1, int(np.floor(2 * (half_along - CORNER_GAP) / step)))
        index = np.clip(((along + half_along - CORNER_GAP) / step).astype(np.int64), 0, bins - 1)
        ids = np.where(in_band & (ids < 0), total + index, ids)
        bin_ids.append(bins)
        total += bins
    chosen = ids >= 0
    if not chosen.any():
        return np.zeros((0, 2)), np.zeros(0), total
    ids_c, h_c = ids[chosen], h[chosen]
    order = np.lexsort((h_c, ids_c))
    ids_sorted = ids_c[order]
    last = np.r_[ids_sorted[1:] != ids_sorted[:-1], True]
    picked = np.flatnonzero(chosen)[order[last]]
    return local[picked, :2], h[picked], total


def side_edges(local: np.ndarray, half_outer: np.ndarray, step: float = 0.01
               ) -> Tuple[np.ndarray, float, int]:
    """Outer rim edge of each side from rim-layer points (basket-aligned ``local``, z = height
    above the rim plane). All the rim layer on a side's half counts, not only a band at the
    footprint's edge: something outside the basket (an object fallen next to it) may have
    stretched the footprint far beyond the rim.

    Per side: the outermost point of every ``step`` bin along it and the Theil-Sen slope of
    those; the yaw correction is the median over the sides (a side mostly hidden by objects
    has a wrong slope of its own). The edge is then the ``EDGE_BIN_QUANTILE`` percentile of
    the per-bin outermost points corrected for that common turn: above the median because
    depth sensors lose edge pixels and sparse bins miss the edge, below the maximum because
    objects lying over the rim or fallen next to the basket widen a few bins.
    Returns (edges (4,) outward distances for +x, -x, +y, -y (NaN when unseen), turn (rad,
    counter-clockwise), number of sides seen).
    """
    x, y = local[:, 0], local[:, 1]
    edges = np.full(4, np.nan)
    turns = np.full(4, np.nan)
    half_l, half_w = half_outer
    sides = ((x, y, half_l, half_w), (-x, y, half_l, half_w),
             (y, x, half_w, half_l), (-y, x, half_w, half_l))
    # an edge turned by d (counter-clockwise) has the slope -d on the +x and -y sides and +d
    # on the -x and +y sides
    turn_sign = np.array([-1.0, 1.0, 1.0, -1.0])
    selections = [None] * 4
    for side, (out, along, _, half_along) in enumerate(sides):
        usable = half_along - CORNER_GAP
        chosen = (out > 0.0) & (np.abs(along) < usable)
        if chosen.sum() < 10 or usable <= step:
            continue
        bins = np.clip(((along[chosen] + usable) / step).astype(np.int64), 0,
                       int(2 * usable / step))
        outermost = np.full(int(2 * usable / step) + 1, -np.inf)
        np.maximum.at(outermost, bins, out[chosen])
        filled = np.isfinite(outermost)
        if filled.sum() < 4:
            continue
        centres = (np.flatnonzero(filled) + 0.5) * step - usable
        values = outermost[filled]
        slope = theil_sen_slope(centres, values) if values.size >= 6 else 0.0
        turns[side] = turn_sign[side] * np.arctan(slope)
        selections[side] = chosen
    seen = int(np.isfinite(turns).sum())
    turn = float(np.nanmedian(turns)) if seen else 0.0
    for side, (out, along, _, half_along) in enumerate(sides):
        if selections[side] is None:
            continue
        chosen = selections[side]
        corrected = out[chosen] - turn_sign[side] * np.tan(turn) * along[chosen]
        usable = half_along - CORNER_GAP
        bins = np.clip(((along[chosen] + usable) / step).astype(np.int64), 0,
                       int(2 * usable / step))
        outermost = np.full(int(2 * usable / step) + 1, -np.inf)
        np.maximum.at(outermost, bins, corrected)
        edges[side] = float(np.percentile(outermost[np.isfinite(outermost)],
                                          EDGE_BIN_QUANTILE))
    return edges, turn, seen


def fit_candidate(points: np.ndarray, support: Plane, component_uv: np.ndarray,
                  settings: BasketDetectorSettings, rng: np.random.Generator
                  ) -> Candidate:
    """Tilt, yaw and footprint of one component (points above the support), iterated:
    rim plane by RANSAC through the highest point of each border bin, then the outer edges of
    the rim layer side by side (robust to objects lying over the rim)."""
    normal = support.normal
    basis = plane_basis(normal)
    centre_2d, angle, half = hull_rectangle(component_uv, settings.grid_cell)
    origin = normal * support.offset + centre_2d[0] * basis[0] + centre_2d[1] * basis[1]
    band = settings.max_wall_thickness + 0.04
    coverage = 0.0
    for iteration in range(3):
        rotation = frame_from(normal, angle, basis)
        local = to_frame(points, origin, rotation)
        xy, heights, bins = rim_samples(local, half, band)
        if xy.shape[0] < 6:
            raise NotABasket('no rim: too few points along the border of the footprint')
        solution, inliers = ransac_height_plane(xy, heights, 0.004, rng)
        coverage = float(inliers.sum()) / max(1, bins)
        local_normal = np.array([-solution[0], -solution[1], 1.0])
        local_normal /= np.linalg.norm(local_normal)
        normal = rotation @ local_normal
        tilt = float(np.arccos(np.clip(normal[2], -1, 1)))
        if tilt > settings.max_tilt + np.radians(3.0):
            raise NotABasket(f'the rim is tilted {np.degrees(tilt):.1f} deg (at most '
                             f'{np.degrees(settings.max_tilt):.1f} accepted)')
        rim_point = origin + rotation @ np.array([0.0, 0.0, solution[2]])
        basis = plane_basis(normal)
        rotation = frame_from(normal, angle, basis)
        origin = rim_point
        local = to_frame(points, origin, rotation)
        rim_layer = local[np.abs(local[:, 2]) < 0.006]
        edges, turn, seen = side_edges(rim_layer, half)
        if seen < 3:
            raise NotABasket(f'the rim is seen on only {seen} sides')
        sides_seen = np.isfinite(edges)
        for axis, (plus, minus) in enumerate(((0, 1), (2, 3))):
            if np.isnan(edges[plus]):
                edges[plus] = 2 * half[axis] - edges[minus]
            if np.isnan(edges[minus]):
                edges[minus] = 2 * half[axis] - edges[plus]
        shift = np.array([(edges[0] - edges[1]) / 2.0, (edges[2] - edges[3]) / 2.0, 0.0])
        origin = origin + rotation @ shift
        half = np.array([(edges[0] + edges[1]) / 2.0, (edges[2] + edges[3]) / 2.0])
        angle += turn
    rotation = frame_from(normal, angle, basis)
    if half[1] > half[0]:
        angle += np.pi / 2.0
        half = half[::-1]
        sides_seen = sides_seen[[2, 3, 1, 0]]
        rotation = frame_from(normal, angle, basis)
    return Candidate(rotation, origin, half, sides_seen, coverage)
