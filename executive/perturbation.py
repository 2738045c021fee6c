"""Variations of a grasp pose when it is infeasible (HAF paper, section III-E).

The paper varies the approach vector by up to +-10 degrees and the roll by up to +-7.5
degrees before dropping a hypothesis. Here a variation keeps the TCP where it is and
rotates the grasp frame about it: the approach (+z) tilts about the grasp's own x and y
axes, the roll turns the frame about the approach. Poses are 4x4 world_T_grasp, angles rad.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np

from bin_picking.transforms import rot_x, rot_y, rot_z


def perturbation_offsets(max_approach: float, max_roll: float, steps: int,
                         max_variations: int) -> np.ndarray:
    """(K, 3) angle offsets (about grasp x, about grasp y, roll about z), rad, smallest first.

    A regular grid with ``steps`` values per side of each angle (``2 * steps + 1`` values in
    [-max, +max]); ordered by the normalised size of the change, so the original pose (0, 0,
    0) comes first and the corners of the grid last; cut to ``max_variations`` rows.
    Raises ValueError for negative limits or counts.
    """
    if max_approach < 0 or max_roll < 0 or steps < 0 or max_variations < 1:
        raise ValueError('perturbation limits must be >= 0 and max_variations >= 1, got '
                         f'approach {max_approach}, roll {max_roll}, steps {steps}, '
                         f'max_variations {max_variations}')
    fractions = np.linspace(-1.0, 1.0, 2 * steps + 1) if steps > 0 else np.zeros(1)
    approach = np.unique(fractions * max_approach)
    roll = np.unique(fractions * max_roll)
    grid = np.stack(np.meshgrid(approach, approach, roll, indexing='ij'), axis=-1).reshape(-1, 3)
    scale = np.array([max_approach or 1.0, max_approach or 1.0, max_roll or 1.0])
    size = np.linalg.norm(grid / scale, axis=1)
    # stable order: by size, then prefer roll-only changes, then lexicographic
    order = np.lexsort((grid[:, 2], grid[:, 1], grid[:, 0],
                        np.abs(grid[:, 0]) + np.abs(grid[:, 1]), np.round(size, 9)))
    return grid[order][:max_variations]


def perturbed_poses(pose: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(K, 4, 4) poses: ``pose`` rotated about its own TCP by each row of ``offsets``.

    Row (a, b, r): world_T_grasp @ Rx(a) @ Ry(b) @ Rz(r), so the TCP stays put, the approach
    tilts by a about x and b about y, and the closing axis turns by r about the new approach.
    """
    pose = np.asarray(pose, dtype=float)
    offsets = np.asarray(offsets, dtype=float).reshape(-1, 3)
    poses = np.repeat(pose[None], offsets.shape[0], axis=0)
    for index, (about_x, about_y, roll) in enumerate(offsets):
        poses[index, :3, :3] = pose[:3, :3] @ rot_x(about_x) @ rot_y(about_y) @ rot_z(roll)
    return poses


def angles_between(pose_a: np.ndarray, pose_b: np.ndarray) -> Tuple[float, float]:
    """(approach angle, roll angle) between two grasp poses, rad.

    The roll angle compares the closing axes projected on the plane normal to ``pose_a``'s
    approach, ignoring the sign (a parallel-jaw grasp is symmetric under a half turn).
    """
    za, zb = pose_a[:3, 2], pose_b[:3, 2]
    approach = float(np.arccos(np.clip(za @ zb, -1.0, 1.0)))
    ya = pose_a[:3, 1]
    yb = pose_b[:3, 1] - za * float(pose_b[:3, 1] @ za)
    norm = np.linalg.norm(yb)
    if norm < 1e-9:
        return approach, float(np.pi / 2)
    roll = float(np.arccos(np.clip(abs(ya @ yb) / norm, 0.0, 1.0)))
    return approach, roll
