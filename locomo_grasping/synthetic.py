"""Seeded synthetic clouds for tests and examples: planes, boxes, cylinders, spheres.

Pure numpy. Surfaces are sampled on a regular grid (``spacing`` m) as a multi-view scan would
see them (every face but the one resting on the table), optionally with Gaussian noise.
World frame, z up, metres.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from bin_picking.transforms import rot_z


def _grid(a: float, b: float, spacing: float) -> np.ndarray:
    """Points (M, 2) of a centred a x b rectangle sampled every ``spacing`` m."""
    u = np.arange(-a / 2, a / 2 + 1e-9, spacing)
    v = np.arange(-b / 2, b / 2 + 1e-9, spacing)
    uu, vv = np.meshgrid(u - u.mean(), v - v.mean(), indexing='ij')
    return np.column_stack([uu.ravel(), vv.ravel()])


def plane(size_x: float, size_y: float, spacing: float, z: float = 0.0,
          centre: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """A horizontal rectangle at height ``z`` (m) centred on ``centre`` (x, y)."""
    uv = _grid(size_x, size_y, spacing)
    return np.column_stack([uv[:, 0] + centre[0], uv[:, 1] + centre[1],
                            np.full(len(uv), z)])


def box(size: Sequence[float], spacing: float, centre: Sequence[float] = (0, 0, 0),
        yaw: float = 0.0, bottom: bool = False) -> np.ndarray:
    """Surface of a box (size x, y, z) standing on z = centre z - size z / 2, rotated by yaw."""
    sx, sy, sz = size
    faces = []
    top = _grid(sx, sy, spacing)
    faces.append(np.column_stack([top, np.full(len(top), sz / 2)]))
    if bottom:
        faces.append(np.column_stack([top, np.full(len(top), -sz / 2)]))
    side_x = _grid(sy, sz, spacing)
    for sign in (-1, 1):
        faces.append(np.column_stack([np.full(len(side_x), sign * sx / 2), side_x]))
    side_y = _grid(sx, sz, spacing)
    for sign in (-1, 1):
        faces.append(np.column_stack([side_y[:, 0], np.full(len(side_y), sign * sy / 2),
                                      side_y[:, 1]]))
    points = np.unique(np.round(np.concatenate(faces), 9), axis=0)
    return points @ rot_z(yaw).T + np.asarray(centre, dtype=float)


def cylinder(radius: float, height: float, spacing: float,
             centre: Sequence[float] = (0, 0, 0), lying: bool = False, yaw: float = 0.0,
             cap: bool = True) -> np.ndarray:
    """Surface of a cylinder about z (upright) or about x (``lying``), centre at ``centre``."""
    angles = np.arange(0, 2 * np.pi, spacing / radius)
    heights = np.arange(-height / 2, height / 2 + 1e-9, spacing)
    aa, hh = np.meshgrid(angles, heights, indexing='ij')
    side = np.column_stack([radius * np.cos(aa.ravel()), radius * np.sin(aa.ravel()),
                            hh.ravel()])
    parts = [side]
    if cap:
        disc = _grid(2 * radius, 2 * radius, spacing)
        disc = disc[np.linalg.norm(disc, axis=1) < radius - spacing / 2]
        caps = [height / 2] if not lying else [-height / 2, height / 2]
        for z in caps:
            parts.append(np.column_stack([disc, np.full(len(disc), z)]))
    points = np.concatenate(parts)
    if lying:
        points = points[:, [2, 1, 0]] * np.array([1.0, 1.0, -1.0])
    return points @ rot_z(yaw).T + np.asarray(centre, dtype=float)


def sphere(radius: float, count: int, seed: int = 0,
           centre: Sequence[float] = (0, 0, 0)) -> np.ndarray:
    """``count`` points uniformly on a sphere (seeded)."""
    rng = np.random.default_rng(seed)
    directions = rng.normal(size=(count, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return radius * directions + np.asarray(centre, dtype=float)


def with_noise(points: np.ndarray, sigma: float, seed: int = 0) -> np.ndarray:
    """``points`` plus isotropic Gaussian noise of ``sigma`` m (seeded)."""
    rng = np.random.default_rng(seed)
    return points + rng.normal(scale=sigma, size=points.shape)


def table_scene(spacing: float = 0.003, noise: float = 0.0, seed: int = 0,
                hole_margin: Optional[float] = None) -> dict:
    """A 40 x 40 cm table with a 5 x 4 x 6 cm box and an upright 2.5 cm-radius cylinder.

    Returns {'points', 'table', 'box', 'cylinder'} with each part's points and the ground
    truth (box centre/size/yaw, cylinder centre/radius). Table points under the objects are
    removed (``hole_margin`` m around them, default one spacing).
    """
    margin = spacing if hole_margin is None else hole_margin
    box_size, box_centre, box_yaw = (0.05, 0.04, 0.06), (-0.08, 0.02, 0.03), 0.4
    cyl_radius, cyl_height, cyl_centre = 0.025, 0.07, (0.09, -0.03, 0.035)
    table = plane(0.4, 0.4, spacing)
    local = (table[:, :2] - box_centre[:2]) @ rot_z(box_yaw)[:2, :2]
    under_box = np.all(np.abs(local) <= np.array(box_size[:2]) / 2 + margin, axis=1)
    under_cyl = np.linalg.norm(table[:, :2] - cyl_centre[:2], axis=1) <= cyl_radius + margin
    table = table[~under_box & ~under_cyl]
    box_points = box(box_size, spacing, box_centre, box_yaw)
    cyl_points = cylinder(cyl_radius, cyl_height, spacing, cyl_centre)
    points = np.concatenate([table, box_points, cyl_points])
    if noise > 0:
        points = with_noise(points, noise, seed)
    return {'points': points, 'table': table, 'box': box_points, 'cylinder': cyl_points,
            'box_centre': np.array(box_centre), 'box_size': np.array(box_size),
            'box_yaw': box_yaw, 'cylinder_centre': np.array(cyl_centre),
            'cylinder_radius': cyl_radius}
