"""Stage 6 of the basket detector, the cut: which points are objects in the basket.

Points inside the inner walls (less a wall margin) and above the inner floor by more than a
floor margin; each margin at least its setting, more when that surface's points are noisier
(sensor noise grows with the square of the distance; a wall seen face-on by an oblique camera
is noisier across its face). World or basket frame as stated per function; metres.
"""
from __future__ import annotations

import numpy as np

from bin_picking.basket_detector.geometry import to_frame
from bin_picking.basket_detector.settings import BasketDetectorSettings
from bin_picking.basket_model import BasketModel


def object_mask_in_basket(points: np.ndarray, basket: BasketModel, wall_margin,
                          floor_margin: float) -> np.ndarray:
    """Mask of (N, 3) world points (m) of objects in the basket.

    Below the rim: inside the inner walls less ``wall_margin`` (one value, or four for the
    +x, -x, +y, -y walls) and above the inner floor by more than ``floor_margin``. More than
    ``floor_margin`` above the rim there is no wall, so the whole inner outline counts
    (objects sticking out of the basket keep their tops). float32 arithmetic for speed.
    """
    margins = np.broadcast_to(np.asarray(wall_margin, dtype=np.float32), (4,))
    local = to_frame(np.asarray(points, dtype=np.float32), basket.pose[:3, 3],
                     basket.pose[:3, :3])
    x, y, height = local[:, 0], local[:, 1], local[:, 2]
    half_l = np.float32(basket.inner_length / 2.0)
    half_w = np.float32(basket.inner_width / 2.0)
    inside = height > floor_margin
    inside &= np.abs(x) < half_l
    inside &= np.abs(y) < half_w
    below_rim = height <= basket.wall_height + floor_margin
    near_wall = x >= half_l - margins[0]
    near_wall |= x <= margins[1] - half_l
    near_wall |= y >= half_w - margins[2]
    near_wall |= y <= margins[3] - half_w
    inside &= ~(below_rim & near_wall)
    return inside


def wall_margins_from_noise(local: np.ndarray, basket: BasketModel, floor_margin: float,
                            settings: BasketDetectorSettings) -> np.ndarray:
    """Margins (m) of the +x, -x, +y, -y inner walls: ``wall_margin``, or the median plus
    ``noise_factor`` robust standard deviations of the distances of the points within 1.5 cm
    of that wall's inner face when that is larger (capped at ``max_wall_margin``).
    ``local``: points in the basket frame."""
    x, y, height = local[:, 0], local[:, 1], local[:, 2]
    half_l, half_w = basket.inner_length / 2.0, basket.inner_width / 2.0
    level = (height > floor_margin) & (height < basket.wall_height - 0.005)
    margins = np.full(4, settings.wall_margin)
    for side, (inward, along, half_along) in enumerate((
            (half_l - x, y, half_w), (half_l + x, y, half_w),
            (half_w - y, x, half_l), (half_w + y, x, half_l))):
        near = level & (np.abs(inward) < 0.015) & (np.abs(along) < half_along - 0.01)
        if near.sum() < 100:
            continue
        distances = inward[near]
        median = float(np.median(distances))
        sigma = 1.4826 * float(np.median(np.abs(distances - median)))
        margins[side] = np.clip(median + settings.noise_factor * sigma, settings.wall_margin,
                                max(settings.wall_margin, settings.max_wall_margin))
    return margins


def floor_margin_from_noise(local: np.ndarray, basket: BasketModel,
                            settings: BasketDetectorSettings) -> float:
    """Margin (m) above the inner floor below which points count as floor: ``floor_margin``,
    or the median plus ``noise_factor`` robust standard deviations (1.4826 MAD) of the
    heights of the points within 1.5 cm of the floor when that is larger (capped at
    ``max_floor_margin``). ``local``: points in the basket frame."""
    near_floor = ((np.abs(local[:, 0]) < basket.inner_length / 2.0 - 0.01)
                  & (np.abs(local[:, 1]) < basket.inner_width / 2.0 - 0.01)
                  & (np.abs(local[:, 2]) < 0.015))
    if near_floor.sum() < 50:
        return settings.floor_margin
    heights = local[near_floor, 2]
    median = float(np.median(heights))
    sigma = 1.4826 * float(np.median(np.abs(heights - median)))
    margin = median + settings.noise_factor * sigma
    return float(np.clip(margin, settings.floor_margin,
                         max(settings.floor_margin, settings.max_floor_margin)))
