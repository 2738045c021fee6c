"""A rectangular basket as plain geometry: floor and four walls as boxes (world frame, m).

The same boxes build the simulated basket (visual shape = collision shape), serve as the
obstacle in collision checks and are what the basket detector estimates.
Basket frame: origin at the centre of the inner floor surface, x along the inner length,
y along the inner width, z up out of the basket.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List

import numpy as np

from bin_picking.hand_geometry import OrientedBox
from bin_picking.transforms import transform_points


@dataclass(frozen=True)
class BasketModel:
    """Basket pose (4x4 world_T_basket) and inner dimensions, metres."""

    pose: np.ndarray
    inner_length: float
    inner_width: float
    wall_height: float
    wall_thickness: float
    floor_thickness: float = 0.01

    def boxes(self) -> List[OrientedBox]:
        """Floor and four walls as OrientedBoxes in the world frame.

        The floor lies below z = 0 of the basket frame; the walls stand on the outside of the
        inner rectangle, from the floor's underside up to ``wall_height``.
        """
        length, width, t = self.inner_length, self.inner_width, self.wall_thickness
        height, floor = self.wall_height, self.floor_thickness
        wall_z = (height - floor) / 2.0
        wall_half_z = (height + floor) / 2.0
        local = [
            OrientedBox('floor', (0.0, 0.0, -floor / 2.0),
                        (length / 2.0 + t, width / 2.0 + t, floor / 2.0)),
            OrientedBox('wall_x_neg', (-(length + t) / 2.0, 0.0, wall_z),
                        (t / 2.0, width / 2.0 + t, wall_half_z)),
            OrientedBox('wall_x_pos', ((length + t) / 2.0, 0.0, wall_z),
                        (t / 2.0, width / 2.0 + t, wall_half_z)),
            OrientedBox('wall_y_neg', (0.0, -(width + t) / 2.0, wall_z),
                        (length / 2.0, t / 2.0, wall_half_z)),
            OrientedBox('wall_y_pos', (0.0, (width + t) / 2.0, wall_z),
                        (length / 2.0, t / 2.0, wall_half_z)),
        ]
        return [box.transformed(self.pose) for box in local]

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points expressed in the basket frame."""
        rotation, origin = self.pose[:3, :3], self.pose[:3, 3]
        return (np.asarray(points, dtype=float).reshape(-1, 3) - origin) @ rotation

    def inside_mask(self, points: np.ndarray, margin: float = 0.0,
                    max_height: float = np.inf) -> np.ndarray:
        """Mask of world points inside the inner volume (shrunk by ``margin`` m), above the
        floor by more than ``margin`` and below ``max_height`` m above the floor."""
        local = self.to_local(points)
        return ((np.abs(local[:, 0]) < self.inner_length / 2.0 - margin)
                & (np.abs(local[:, 1]) < self.inner_width / 2.0 - margin)
                & (local[:, 2] > margin) & (local[:, 2] < max_height))

    def rim_corners(self) -> np.ndarray:
        """(4, 3) world coordinates of the inner rim corners."""
        half_l, half_w = self.inner_length / 2.0, self.inner_width / 2.0
        height = self.wall_height
        local = np.array([[-half_l, -half_w, height], [half_l, -half_w, height],
                          [half_l, half_w, height], [-half_l, half_w, height]])
        return transform_points(self.pose, local)
