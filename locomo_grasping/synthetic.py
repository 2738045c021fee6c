"""Seeded synthetic clouds for tests and examples: planes, boxes, cylinders, spheres.

Pure numpy. Surfaces are sampled on a regular grid (``spacing`` m) as a multi-view scan would
see them (every face but the one resting on the table), optionally with Gaussian noise.
World frame, z up, metres.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
from scipy.spatial import cKDTree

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


def tub(size: Sequence[float], wall: float, spacing: float) -> np.ndarray:
    """Surface of an open rectangular container standing on z = 0 (outer size x, y, z;
    walls and floor ``wall`` m thick): outer and inner walls, rim, inner floor (m)."""
    sx, sy, sz = size
    outer = box((sx, sy, sz), spacing, centre=(0.0, 0.0, sz / 2))
    outer = outer[outer[:, 2] < sz - 1e-9]                 # no lid
    inner_size = (sx - 2 * wall, sy - 2 * wall, sz - wall)
    inner = box(inner_size, spacing, centre=(0.0, 0.0, wall + inner_size[2] / 2),
                bottom=True)
    inner = inner[inner[:, 2] < sz - 1e-9]
    rim = _grid(sx, sy, spacing)
    rim = rim[(np.abs(rim[:, 0]) > sx / 2 - wall) | (np.abs(rim[:, 1]) > sy / 2 - wall)]
    return np.concatenate([outer, inner, np.column_stack([rim, np.full(len(rim), sz)])])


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


def cone(base_radius: float, height: float, spacing: float,
         centre: Sequence[float] = (0, 0, 0)) -> np.ndarray:
    """Lateral surface of an upright cone standing on its base at z = ``centre`` z (m)."""
    slant = float(np.hypot(base_radius, height))
    points = []
    for t in np.arange(0.0, slant + 1e-9, spacing):
        radius = base_radius * (1.0 - t / slant)
        count = max(1, int(np.ceil(2 * np.pi * radius / spacing)))
        angles = np.arange(count) * 2 * np.pi / count
        z = height * t / slant
        points.append(np.column_stack([radius * np.cos(angles), radius * np.sin(angles),
                                       np.full(count, z)]))
    return np.concatenate(points) + np.asarray(centre, dtype=float)


def top_view(points: np.ndarray, spacing: float) -> np.ndarray:
    """What a camera far above sees of ``points`` (m, z up): in each ``spacing`` m square
    of the (x, y) plane only the highest point (an orthographic single view, like the
    cell's Kinect over a table: tops and nothing under them)."""
    points = np.asarray(points, dtype=np.float64)
    cells = np.floor(points[:, :2] / spacing).astype(np.int64)
    order = np.lexsort((-points[:, 2], cells[:, 1], cells[:, 0]))
    sorted_cells = cells[order]
    first = np.r_[True, np.any(sorted_cells[1:] != sorted_cells[:-1], axis=1)]
    return points[order[first]]


def single_view_on_table(shape: str, size: float, spacing: float = 0.003,
                         noise: float = 0.0005, seed: int = 0, yaw: float = 0.3,
                         table_cut: float = 0.008) -> dict:
    """A small household shape on a 30 x 30 cm table at z = 0, seen from straight above,
    with the table removed as the cell's detector does (every point up to ``table_cut`` m
    above the table; 0 keeps the table).

    ``shape``: 'sphere' (radius ``size``), 'lying_cylinder' (radius ``size``, 10 cm long,
    axis along x rotated by ``yaw``), 'cone' (upright, base radius ``size``, height
    2.5 x ``size``), 'can' (upright cylinder of radius ``size``, 6 cm tall, closed) or
    'tub' (an open rectangular container 8 x 10 cm, 4 cm tall, walls and floor ``size``
    thick, not rotated; 'width' is then the wall thickness). Returns {'points', 'object'
    (the object's visible points), 'width' (the object's graspable width across, m),
    'height' (its top, m)}.
    """
    dense = spacing / 3
    if shape == 'sphere':
        count = int(4 * np.pi * size ** 2 / dense ** 2)
        body = sphere(size, count, seed=seed, centre=(0.0, 0.0, size))
        width, top = 2 * size, 2 * size
    elif shape == 'lying_cylinder':
        body = cylinder(size, 0.10, dense, centre=(0.0, 0.0, size), lying=True, yaw=yaw)
        width, top = 2 * size, 2 * size
    elif shape == 'cone':
        body = cone(size, 2.5 * size, dense)
        width, top = 2 * size, 2.5 * size
    elif shape == 'can':
        body = cylinder(size, 0.06, dense, centre=(0.0, 0.0, 0.03))
        width, top = 2 * size, 0.06
    elif shape == 'tub':
        body = tub((0.08, 0.10, 0.04), size, dense)
        width, top = size, 0.04
    else:
        raise ValueError(f'unknown shape {shape!r}')
    table = plane(0.3, 0.3, dense)
    seen = top_view(np.concatenate([table, body]), spacing)
    on_object = seen[:, 2] > 0.5 * spacing
    points = with_noise(seen, noise, seed) if noise > 0 else seen
    if table_cut > 0:
        points = points[points[:, 2] > table_cut]
    return {'points': points, 'object': points[points[:, 2] > 0.5 * spacing], 'width': width,
            'height': top}


def basket_wall_scene(shape: str, size: float, wall_gap: float, spacing: float = 0.003,
                      noise: float = 0.0005, seed: int = 0, floor_cut: float = 0.005,
                      stray_per_dm2: float = 15.0) -> dict:
    """An object lying along the +y wall of a basket (inner 40 x 30 cm, walls 10 cm tall and
    8 mm thick, floor at z = 0, basket frame = world frame), seen from straight above with
    the floor removed up to ``floor_cut`` m, as the cell's basket detector leaves it: a
    sparse seeded scatter of floor points survives just above the cut (``stray_per_dm2``
    per square decimetre, up to 2 mm above it; the household-train basket clouds have
    10-20 per dm^2 at 5-6 mm above the floor).

    ``shape``: 'box' (10 cm along the wall, ``size`` m across it, 4 cm tall) or
    'lying_cylinder' (radius ``size``, 10 cm long, axis along the wall). Its side facing the
    wall is ``wall_gap`` m from the wall's inner face (y = 0.15). Returns {'points',
    'basket' (:class:`bin_picking.basket_model.BasketModel`), 'wall_y' (0.15), 'centre'
    (the object's centre, m), 'width' (across the wall, m), 'height' (its top, m)}."""
    from bin_picking.basket_model import BasketModel
    from bin_picking.transforms import make_transform
    wall_y = 0.15
    dense = spacing / 3
    if shape == 'box':
        centre = np.array([0.0, wall_y - wall_gap - size / 2, 0.02])
        body = box((0.10, size, 0.04), dense, centre=centre)
        top = 0.04
    elif shape == 'lying_cylinder':
        centre = np.array([0.0, wall_y - wall_gap - size, size])
        body = cylinder(size, 0.10, dense, centre=centre, lying=True)
        top = 2 * size
    else:
        raise ValueError(f'unknown shape {shape!r}')
    floor = plane(0.4, 0.3, dense)
    seen = top_view(np.concatenate([floor, body]), spacing)
    points = with_noise(seen, noise, seed) if noise > 0 else seen
    if floor_cut > 0:
        points = points[points[:, 2] > floor_cut]
    rng = np.random.default_rng(seed + 1000)
    count = int(round(stray_per_dm2 * 0.4 * 0.3 * 100))
    stray = np.column_stack([rng.uniform(-0.2, 0.2, count), rng.uniform(-0.15, 0.15, count),
                             floor_cut + rng.uniform(0.0, 0.002, count)])
    # only where the camera sees the floor (not under the object)
    covered = cKDTree(body[:, :2]).query(stray[:, :2], k=1)[0] < spacing
    points = np.vstack([points, stray[~covered]])
    basket = BasketModel(pose=make_transform(translation=(0.0, 0.0, 0.0)), inner_length=0.4,
                         inner_width=0.3, wall_height=0.10, wall_thickness=0.008)
    width = size if shape == 'box' else 2 * size
    return {'points': points, 'basket': basket, 'wall_y': wall_y, 'centre': centre,
            'width': width, 'height': top}
