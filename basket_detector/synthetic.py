"""Seeded synthetic basket scenes seen by a noisy top-view depth camera (pure numpy).

A basket (``BasketModel.boxes()``) on the floor (world z = 0), any yaw, tilted up to a
given angle, 0-10 box-shaped objects inside it, optional objects lying over the rim, and a
pinhole depth camera above it. Depth is ray-cast exactly against the boxes, then a
Kinect-like noise model is applied: axial noise growing with depth, 1/8-pixel disparity
steps, lateral jitter, holes at depth edges, random dropout and hole blobs.

Used by the unit tests and by ``bin-picking bench basket --synthetic``; the main benchmark
runs against the simulated cell (``bin_picking.robot_driver.sim_cell``). World frame, metres.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional

import numpy as np

from bin_picking.basket_model import BasketModel
from bin_picking.hand_geometry import OrientedBox
from bin_picking.transforms import make_transform, rot_z, rotation_about_axis

LABEL_NONE = -1
LABEL_FLOOR = 0
LABEL_BASKET = 1
LABEL_FIRST_OBJECT = 2


@dataclass
class SyntheticScene:
    """Points (world frame, m) with a ground-truth label per point.

    ``labels``: 0 floor, 1 basket, 2 + k object k. ``object_boxes[k]`` is object k.
    """

    points: np.ndarray
    labels: np.ndarray
    basket: BasketModel
    object_boxes: List[OrientedBox]
    camera_position: np.ndarray


def random_basket(rng: np.random.Generator, max_tilt: float = np.radians(10.0),
                  inner_length: Optional[float] = None, inner_width: Optional[float] = None,
                  wall_height: Optional[float] = None, wall_thickness: Optional[float] = None,
                  tilt: Optional[float] = None) -> BasketModel:
    """A basket of random (or given) size with any yaw and a tilt up to ``max_tilt`` rad
    (or exactly ``tilt``), resting with the lowest corner of its floor on the world floor
    (z = 0)."""
    length = inner_length if inner_length is not None else rng.uniform(0.30, 0.50)
    width = inner_width if inner_width is not None else rng.uniform(0.20, length - 0.04)
    height = wall_height if wall_height is not None else rng.uniform(0.08, 0.16)
    thickness = wall_thickness if wall_thickness is not None else rng.uniform(0.006, 0.02)
    axis_angle = rng.uniform(0, 2 * np.pi)
    tilt_axis = np.array([np.cos(axis_angle), np.sin(axis_angle), 0.0])
    tilt = rng.uniform(0.0, max_tilt) if tilt is None else tilt
    rotation = rotation_about_axis(tilt_axis, tilt) @ rot_z(rng.uniform(0, 2 * np.pi))
    centre = np.array([rng.uniform(0.45, 0.65), rng.uniform(-0.1, 0.1), 0.0])
    basket = BasketModel(make_transform(rotation, centre), length, width, height, thickness)
    lowest = min(box.corners()[:, 2].min() for box in basket.boxes())
    pose = basket.pose.copy()
    pose[2, 3] -= lowest
    return BasketModel(pose, length, width, height, thickness)


def _random_objects(rng: np.random.Generator, basket: BasketModel, object_count: int,
                    rim_occluders: int) -> List[OrientedBox]:
    """Boxes inside the basket (stacked on the floor or on each other) and boxes lying over
    the rim; built in the basket frame and returned in the world frame."""
    half_l, half_w = basket.inner_length / 2.0, basket.inner_width / 2.0
    boxes: List[OrientedBox] = []
    footprints = []  # (x, y, radius, top z) in the basket frame
    for index in range(object_count):
        size = np.sort(rng.uniform(0.03, 0.12, 3))[::-1]
        size = np.minimum(size, [2 * half_w - 0.01, 2 * half_w - 0.01, 0.12])
        lying = rng.random() < 0.7
        extents = (size[0], size[1], size[2]) if lying else (size[1], size[2], size[0])
        extents = np.minimum(extents, [2 * half_w - 0.01] * 2 + [0.15])
        yaw = rng.uniform(0, np.pi)
        corner_x = abs(extents[0] * np.cos(yaw)) + abs(extents[1] * np.sin(yaw))
        corner_y = abs(extents[0] * np.sin(yaw)) + abs(extents[1] * np.cos(yaw))
        room_x = max(0.0, half_l - corner_x / 2.0 - 0.001)
        room_y = max(0.0, half_w - corner_y / 2.0 - 0.001)
        x, y = rng.uniform(-room_x, room_x), rng.uniform(-room_y, room_y)
        radius = 0.5 * np.hypot(extents[0], extents[1])
        bottom = 0.0
        for fx, fy, fr, ftop in footprints:
            if np.hypot(x - fx, y - fy) < 0.6 * (radius + fr):
                bottom = max(bottom, ftop)
        footprints.append((x, y, radius, bottom + extents[2]))
        local = OrientedBox(f'object_{index}', (x, y, bottom + extents[2] / 2.0),
                            tuple(np.asarray(extents) / 2.0), tuple(map(tuple, rot_z(yaw))))
        boxes.append(local.transformed(basket.pose))
    thickness = basket.wall_thickness
    for index in range(rim_occluders):
        side = rng.integers(4)
        along = rng.uniform(0.05, 0.5 * (half_w if side >= 2 else half_l))
        across = rng.uniform(0.04, 0.09)
        height = rng.uniform(0.02, 0.05)
        lift = rng.uniform(0.003, 0.03)
        centre_z = basket.wall_height + lift + height / 2.0
        offset = rng.uniform(-across / 2.0, across / 2.0 - thickness)
        if side < 2:
            sign = -1.0 if side == 0 else 1.0
            slide = rng.uniform(-half_w + along / 2.0, half_w - along / 2.0) \
                if half_w > along / 2.0 else 0.0
            centre = (sign * (half_l + offset), slide, centre_z)
            half = (across / 2.0, along / 2.0, height / 2.0)
        else:
            sign = -1.0 if side == 2 else 1.0
            slide = rng.uniform(-half_l + along / 2.0, half_l - along / 2.0)
            centre = (slide, sign * (half_w + offset), centre_z)
            half = (along / 2.0, across / 2.0, height / 2.0)
        boxes.append(OrientedBox(f'rim_object_{index}', centre, half).transformed(basket.pose))
    return boxes


def _ray_boxes(origin: np.ndarray, directions: np.ndarray, boxes: List[OrientedBox]
               ) -> tuple:
    """Nearest hit distance along unit ``directions`` from ``origin`` and the index of the
    box hit (-1: none) for every ray (slab method, vectorised per box, no BLAS)."""
    count = directions.shape[0]
    nearest = np.full(count, np.inf)
    hit_index = np.full(count, -1, dtype=np.int32)
    columns = [directions[:, k] for k in range(3)]
    with np.errstate(divide='ignore', invalid='ignore'):
        for index, box in enumerate(boxes):
            rotation = np.asarray(box.rotation)
            origin_local = (origin - np.asarray(box.centre)) @ rotation
            half = np.asarray(box.half_extents)
            t_near = np.full(count, -np.inf)
            t_far = np.full(count, np.inf)
            for axis in range(3):
                d = (columns[0] * rotation[0, axis] + columns[1] * rotation[1, axis]
                     + columns[2] * rotation[2, axis])
                inverse = 1.0 / d
                t1 = (-half[axis] - origin_local[axis]) * inverse
                t2 = (half[axis] - origin_local[axis]) * inverse
                t_near = np.fmax(t_near, np.fmin(t1, t2))
                t_far = np.fmin(t_far, np.fmax(t1, t2))
            hit = (t_far >= t_near) & (t_near > 0) & (t_near < nearest)
            nearest[hit] = t_near[hit]
            hit_index[hit] = index
    return nearest, hit_index


def render_scene(rng: np.random.Generator, basket: BasketModel, objects: List[OrientedBox],
                 width: int = 640, height: int = 480, fov_vertical: float = np.radians(45.0),
                 camera_height: Optional[float] = None, camera_offset: float = 0.12,
                 noise: bool = True, hole_blobs: int = 4) -> SyntheticScene:
    """Ray-cast the basket, objects and floor from a camera above the basket, looking at the
    basket centre, then apply the noise model. Returns world-frame points and labels."""
    if camera_height is None:
        camera_height = rng.uniform(0.75, 1.05)
    target = basket.pose[:3, 3] + basket.pose[:3, 2] * basket.wall_height * 0.3
    offset = rng.uniform(-camera_offset, camera_offset, 2)
    position = np.array([target[0] + offset[0], target[1] + offset[1],
                         target[2] + camera_height])
    forward = target - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [np.cos(rng.uniform(0, 2 * np.pi)), 0.3, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    focal = height / (2.0 * np.tan(fov_vertical / 2.0))
    columns, rows = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rays_camera = np.stack([(columns - width / 2.0) / focal, (rows - height / 2.0) / focal,
                            np.ones_like(columns)], axis=-1).reshape(-1, 3)
    rays_camera /= np.linalg.norm(rays_camera, axis=1, keepdims=True)
    rotation = np.column_stack([right, down, forward])  # world_R_optical
    directions = np.column_stack([rays_camera[:, 0] * rotation[k, 0]
                                  + rays_camera[:, 1] * rotation[k, 1]
                                  + rays_camera[:, 2] * rotation[k, 2] for k in range(3)])
    scene_boxes = list(basket.boxes()) + list(objects)
    distance, hit = _ray_boxes(position, directions, scene_boxes)
    labels = np.where(hit < 0, LABEL_NONE,
                      np.where(hit < 5, LABEL_BASKET, hit - 5 + LABEL_FIRST_OBJECT))
    with np.errstate(divide='ignore', invalid='ignore'):
        floor_distance = np.where(directions[:, 2] < 0, -position[2] / directions[:, 2], np.inf)
    floor_hit = floor_distance < distance
    distance = np.where(floor_hit, floor_distance, distance)
    labels = np.where(floor_hit, LABEL_FLOOR, labels).astype(np.int32)
    depth = distance * rays_camera[:, 2]  # optical z
    valid = np.isfinite(depth) & (depth < 3.0)
    if noise:
        depth_image = np.where(valid, depth, np.nan).reshape(height, width)
        edges = np.zeros((height, width), dtype=bool)
        with np.errstate(invalid='ignore'):
            for axis in (0, 1):
                jump = np.abs(np.diff(depth_image, axis=axis)) > 0.015
                if axis == 0:
                    edges[1:] |= jump
                    edges[:-1] |= jump
                else:
                    edges[:, 1:] |= jump
                    edges[:, :-1] |= jump
        drop = edges.reshape(-1) & (rng.random(depth.size) < 0.7)
        drop |= rng.random(depth.size) < 0.02
        for _ in range(rng.integers(0, hole_blobs + 1)):
            centre = rng.uniform([0, 0], [width, height])
            radii = rng.uniform(4, 22, 2)
            drop |= ((((columns - centre[0]) / radii[0]) ** 2
                      + ((rows - centre[1]) / radii[1]) ** 2) < 1.0).reshape(-1)
        valid &= ~drop
        sigma = 0.0012 + 0.0019 * (depth - 0.4) ** 2
        depth = depth + rng.normal(0.0, 1.0, depth.size) * np.nan_to_num(sigma)
        step = depth ** 2 / (8.0 * focal * 0.075)  # 1/8 px disparity, 7.5 cm baseline
        depth = np.round(depth / step) * step
        jitter = rng.normal(0.0, 0.3, (depth.size, 2)) / focal
        rays_camera = rays_camera.copy()
        rays_camera[:, :2] = rays_camera[:, :2] / rays_camera[:, 2:3] + jitter
        rays_camera[:, 2] = 1.0
    else:
        rays_camera = rays_camera / rays_camera[:, 2:3]
    points_camera = rays_camera[valid] * depth[valid, None]
    points = (points_camera @ rotation.T + position).astype(np.float32)
    return SyntheticScene(points, labels[valid], basket, list(objects), position)


def random_scene(seed: int, object_count: Optional[int] = None,
                 rim_occluders: Optional[int] = None, max_tilt: float = np.radians(10.0),
                 width: int = 640, height: int = 480, noise: bool = True,
                 basket: Optional[BasketModel] = None) -> SyntheticScene:
    """One seeded random scene: basket (random or given), 0-10 objects, 0-2 rim objects."""
    rng = np.random.default_rng(seed)
    if basket is None:
        basket = random_basket(rng, max_tilt)
    if object_count is None:
        object_count = int(rng.integers(0, 11))
    if rim_occluders is None:
        rim_occluders = int(rng.integers(0, 3))
    objects = _random_objects(rng, basket, object_count, rim_occluders)
    return render_scene(rng, basket, objects, width=width, height=height, noise=noise)


# --- table-top scenes (table-top mode: which plane is the table) -----------------------------
@dataclass
class TableScene:
    """Points (world frame, m, float32) of a table-top scene and which of them lie on the
    table a user means (``on_table``); ``table_z``: that table's height (m)."""

    points: np.ndarray
    on_table: np.ndarray
    table_z: float


def _plane_patch(rng: np.random.Generator, x: tuple, y: tuple, z: float,
                 holes: tuple = (), density: float = 40000.0) -> np.ndarray:
    """Points on a horizontal rectangle x[0]..x[1], y[0]..y[1] at height z (1.5 mm noise),
    ``density`` per m^2, without the rectangles ``holes`` ((x0, x1), (y0, y1)): occluded."""
    count = int(density * (x[1] - x[0]) * (y[1] - y[0]))
    points = np.column_stack([rng.uniform(*x, count), rng.uniform(*y, count),
                              z + rng.normal(0.0, 0.0015, count)])
    for (x0, x1), (y0, y1) in holes:
        points = points[~((points[:, 0] > x0) & (points[:, 0] < x1)
                          & (points[:, 1] > y0) & (points[:, 1] < y1))]
    return points


def _box_surface(rng: np.random.Generator, centre: tuple, size: tuple, bottom: float,
                 density: float = 40000.0) -> np.ndarray:
    """Points of the top and the four sides of an axis-aligned box standing at z = bottom
    (a camera above and a little oblique sees the sides at half the density of the top)."""
    (cx, cy), (sx, sy, sz) = centre, size
    parts = [_plane_patch(rng, (cx - sx / 2, cx + sx / 2), (cy - sy / 2, cy + sy / 2),
                          bottom + sz, density=density)]
    count = int(density * 0.5 * sz * (sx + sy) / 2)
    for axis in (0, 1):
        for sign in (-1.0, 1.0):
            side = np.empty((count, 3))
            side[:, axis] = centre[axis] + sign * size[axis] / 2
            other = 1 - axis
            side[:, other] = rng.uniform(centre[other] - size[other] / 2,
                                         centre[other] + size[other] / 2, count)
            side[:, 2] = rng.uniform(bottom, bottom + sz, count)
            parts.append(side)
    return np.concatenate(parts)


def _scene(table: np.ndarray, others: list, table_z: float) -> TableScene:
    points = np.concatenate([table] + others).astype(np.float32)
    on_table = np.zeros(points.shape[0], dtype=bool)
    on_table[:table.shape[0]] = True
    return TableScene(points, on_table, table_z)


def table_with_a_big_box(seed: int, table_z: float, box_top_z: float) -> TableScene:
    """A table (54 cm square at table_z) with a 40 cm box on it whose top (box_top_z) holds
    more points than the table left in view (as in the real scenes where the box top is the
    largest plane), and two smaller objects."""
    rng = np.random.default_rng(seed)
    table = _plane_patch(rng, (-0.27, 0.27), (-0.27, 0.27), table_z,
                         holes=(((-0.26, 0.14), (-0.26, 0.14)),
                                ((0.16, 0.24), (0.16, 0.24)), ((-0.23, -0.17), (0.18, 0.24))))
    others = [_box_surface(rng, (-0.06, -0.06), (0.4, 0.4, box_top_z - table_z), table_z),
              _box_surface(rng, (0.2, 0.2), (0.08, 0.08, 0.12), table_z),
              _box_surface(rng, (-0.2, 0.21), (0.06, 0.06, 0.07), table_z)]
    return _scene(table, others, table_z)


def table_above_a_floor(seed: int) -> TableScene:
    """A table at z = 0 with two objects, and more floor (z = -0.7 m) in view in front of
    and beside it than table."""
    rng = np.random.default_rng(seed)
    floor = [_plane_patch(rng, (-1.2, 1.2), (-1.5, -0.45), -0.7, density=20000.0),
             _plane_patch(rng, (0.5, 1.2), (-0.45, 0.6), -0.7, density=20000.0)]
    table = _plane_patch(rng, (-0.4, 0.4), (-0.4, 0.4), 0.0,
                         holes=(((0.0, 0.1), (0.0, 0.1)), ((-0.3, -0.2), (-0.2, -0.05))))
    objects = [_box_surface(rng, (0.05, 0.05), (0.1, 0.1, 0.12), 0.0),
               _box_surface(rng, (-0.25, -0.125), (0.1, 0.15, 0.06), 0.0)]
    return _scene(table, floor + objects, 0.0)


def two_tables(seed: int) -> TableScene:
    """Two tables side by side (z = 0 at x < 0, z = 0.3 m at x > 0), one object on each;
    ``on_table`` marks the lower one."""
    rng = np.random.default_rng(seed)
    lower = _plane_patch(rng, (-0.6, -0.1), (-0.3, 0.3), 0.0,
                         holes=(((-0.4, -0.3), (-0.05, 0.05)),))
    upper = _plane_patch(rng, (0.1, 0.6), (-0.3, 0.3), 0.3, holes=(((0.3, 0.4), (-0.05, 0.05)),))
    objects = [_box_surface(rng, (-0.35, 0.0), (0.05, 0.04, 0.06), 0.0, density=100000.0),
               _box_surface(rng, (0.35, 0.0), (0.05, 0.04, 0.06), 0.3, density=100000.0)]
    return _scene(lower, [upper] + objects, 0.0)


def object_only(seed: int) -> np.ndarray:
    """One box (20 x 15 x 10 cm, standing at z = 0.05 m) and nothing else: a cloud cropped
    to the object, as haf_grasping's pcd1 (float32, world m)."""
    rng = np.random.default_rng(seed)
    return _box_surface(rng, (0.0, 0.0), (0.2, 0.15, 0.1), 0.05,
                        density=200000.0).astype(np.float32)
