"""The basket detector's pure core on seeded synthetic depth scenes (no ROS, no pybullet).

Scenes come from ``bin_picking.basket_detector.synthetic``: a basket ray-cast from its boxes
as a top-view depth camera sees it (any yaw, tilt up to 10 degrees, 0-10 objects, boxes lying
over the rim, axial noise, disparity steps, jitter, holes). Accuracy bounds are the issue's:
position < 1 cm, yaw < 2 deg, dimensions < 1 cm, >= 98 % object points kept (over the
scenes), >= 99 % basket points removed.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from bin_picking.basket_detector import synthetic
from bin_picking.basket_detector.benchmark import point_fractions, scene_errors
from bin_picking.basket_detector.cut import object_mask_in_basket
from bin_picking.basket_detector.detection import (BasketDetectorSettings, detect_basket,
                                                   load_detector_settings)
from bin_picking.basket_detector.geometry import min_area_rectangle, to_frame
from bin_picking.basket_detector.refinement import box_union_sdf
from bin_picking.basket_model import BasketModel
from bin_picking.settings import SettingsError
from bin_picking.transforms import make_transform, rot_z


@pytest.fixture(scope='module')
def settings() -> BasketDetectorSettings:
    return load_detector_settings()


def _score(scene: synthetic.SyntheticScene, detection) -> dict:
    errors = scene_errors(scene.basket, detection.basket)
    errors.update(point_fractions(scene.points, scene.labels >= synthetic.LABEL_FIRST_OBJECT,
                                  scene.labels == synthetic.LABEL_BASKET, scene.basket,
                                  detection.object_mask))
    return errors


def _assert_within_bounds(errors: dict, seed: int) -> None:
    assert errors['position_error_m'] < 0.01, (seed, errors)
    assert errors['yaw_error_deg'] < 2.0, (seed, errors)
    assert errors['dimension_error_m'] < 0.01, (seed, errors)
    assert errors['basket_points_removed'] >= 0.99, (seed, errors)


@pytest.mark.parametrize('seed', [3, 11, 17, 23, 42, 57])
def test_random_scenes_within_the_issue_bounds(settings, seed):
    scene = synthetic.random_scene(seed, width=480, height=360)
    detection = detect_basket(scene.points, settings)
    assert detection.basket_found
    errors = _score(scene, detection)
    _assert_within_bounds(errors, seed)
    if errors['object_points'] > 0:
        assert errors['object_points_kept'] >= 0.97, (seed, errors)
    # the object cloud is exactly the masked input points, in the basket, above its floor
    local = detection.basket.to_local(scene.points[detection.object_mask])
    assert np.all(local[:, 2] > settings.floor_margin)
    assert np.all(np.abs(local[:, 0]) < detection.basket.inner_length / 2.0)


def test_object_points_kept_over_many_scenes(settings):
    kept, total = 0, 0
    for seed in range(100, 106):
        scene = synthetic.random_scene(seed, width=400, height=300)
        errors = _score(scene, detect_basket(scene.points, settings))
        if errors['object_points']:
            kept += errors['object_points_kept'] * errors['object_points']
            total += errors['object_points']
    assert total > 1000
    assert kept / total >= 0.98


def test_empty_basket_tilted_ten_degrees(settings):
    basket = synthetic.random_basket(np.random.default_rng(5), tilt=np.radians(10.0))
    assert np.degrees(np.arccos(basket.pose[2, 2])) == pytest.approx(10.0)
    scene = synthetic.random_scene(8, object_count=0, rim_occluders=0, width=480, height=360,
                                   basket=basket)
    detection = detect_basket(scene.points, settings)
    errors = _score(scene, detection)
    _assert_within_bounds(errors, 8)
    assert errors['tilt_error_deg'] < 1.0
    assert detection.object_mask.sum() < 0.002 * scene.points.shape[0]


def test_known_dimensions_fit_only_the_pose(settings):
    scene = synthetic.random_scene(31, width=480, height=360)
    truth = scene.basket
    known = replace(settings, known_dimensions=True, inner_length=truth.inner_length,
                    inner_width=truth.inner_width, wall_height=truth.wall_height,
                    wall_thickness=truth.wall_thickness)
    detection = detect_basket(scene.points, known)
    assert detection.basket.inner_length == truth.inner_length
    assert detection.basket.wall_thickness == truth.wall_thickness
    errors = _score(scene, detection)
    _assert_within_bounds(errors, 31)


def test_basket_frame_conventions(settings):
    scene = synthetic.random_scene(12, width=400, height=300)
    basket = detect_basket(scene.points, settings).basket
    rotation = basket.pose[:3, :3]
    assert np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-9)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    assert rotation[2, 2] > np.cos(np.radians(11.0))  # z up out of the basket
    assert basket.inner_length >= basket.inner_width  # x along the long side


def test_nan_points_are_masked_out_and_the_mask_fits_the_input(settings):
    scene = synthetic.random_scene(4, width=400, height=300)
    points = scene.points.copy()
    points[::50] = np.nan
    detection = detect_basket(points, settings)
    assert detection.object_mask.shape == (points.shape[0],)
    assert not detection.object_mask[::50].any()
    assert detection.object_mask.sum() > 0


# --- table-top mode ----------------------------------------------------------------------------
def _table_scene(seed: int, table_z: float = 0.0) -> tuple:
    rng = np.random.default_rng(seed)
    table = rng.uniform([-0.3, -0.3], [0.3, 0.3], (60000, 2))
    table = np.column_stack([table, table_z + rng.normal(0, 0.0015, 60000)])
    objects = []
    for _ in range(4):
        centre = rng.uniform([-0.2, -0.2], [0.2, 0.2])
        size = rng.uniform(0.03, 0.08, 3)
        top = rng.uniform(-0.5, 0.5, (3000, 2)) * size[:2] + centre
        objects.append(np.column_stack([top, np.full(3000, table_z + size[2])]))
    objects = np.concatenate(objects)
    return np.concatenate([table, objects]).astype(np.float32), table.shape[0]


def test_table_top_mode_removes_only_the_support_plane(settings):
    points, table_count = _table_scene(2, table_z=0.05)
    detection = detect_basket(points, replace(settings, table_top=True))
    assert not detection.basket_found
    assert detection.support_height == pytest.approx(0.05, abs=0.002)
    assert detection.object_mask[:table_count].mean() < 0.001
    assert detection.object_mask[table_count:].mean() == 1.0


def test_table_top_mode_on_the_real_kinect_table(settings, haf_pcd_dir):
    open3d = pytest.importorskip('open3d')
    cloud = open3d.io.read_point_cloud(str(haf_pcd_dir / 'table1_mult_obj.pcd'))
    points = np.asarray(cloud.points, dtype=np.float32)
    detection = detect_basket(points, replace(settings, table_top=True))
    # the README's "table at z = 0" holds to about 2 cm: the real table is tilted ~2 degrees
    assert detection.support_height == pytest.approx(0.0, abs=0.02)
    assert detection.support.normal[2] > np.cos(np.radians(4.0))
    height = detection.support.height_of(points.astype(float))
    assert np.all(height[detection.object_mask] > settings.table_margin)
    on_table = np.abs(height) < 0.004
    assert on_table.mean() > 0.4
    assert not detection.object_mask[on_table].any()
    assert 0.2 < detection.object_mask.mean() < 0.5  # the objects on the table


# --- bad input ---------------------------------------------------------------------------------
def test_empty_cloud_is_refused_with_a_reason(settings):
    with pytest.raises(ValueError, match='empty'):
        detect_basket(np.zeros((0, 3), dtype=np.float32), settings)


def test_all_nan_cloud_is_refused(settings):
    with pytest.raises(ValueError, match='no finite points'):
        detect_basket(np.full((1000, 3), np.nan, dtype=np.float32), settings)


def test_wrong_shape_is_refused(settings):
    with pytest.raises(ValueError, match=r'\(N, 3\)'):
        detect_basket(np.zeros((100, 4)), settings)


def test_too_few_points_are_refused(settings):
    with pytest.raises(ValueError, match='only 10 finite points'):
        detect_basket(np.random.default_rng(0).random((10, 3)), settings)


def test_floor_without_basket_says_no_basket(settings):
    rng = np.random.default_rng(1)
    floor = np.column_stack([rng.uniform(-0.5, 0.5, (50000, 2)), rng.normal(0, 0.002, 50000)])
    with pytest.raises(ValueError, match='no basket in view'):
        detect_basket(floor, settings)


def test_scattered_objects_on_a_floor_are_not_a_basket(settings):
    points, _ = _table_scene(7)
    with pytest.raises(ValueError, match='no basket in view'):
        detect_basket(points, settings)


def _two_planes(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    floor = np.column_stack([rng.uniform(-0.6, 0.6, (40000, 2)), rng.normal(0, 0.002, 40000)])
    slab = np.column_stack([rng.uniform(-0.25, 0.25, (30000, 2)),
                            0.3 + rng.normal(0, 0.002, 30000)])
    return np.concatenate([floor[np.abs(floor[:, :2]).max(axis=1) > 0.25], slab])


def test_two_planes_and_no_basket_says_two_planes(settings):
    with pytest.raises(ValueError, match='two planes'):
        detect_basket(_two_planes(3), settings)


def test_table_top_mode_with_two_planes_says_two_planes(settings):
    with pytest.raises(ValueError, match='two planes'):
        detect_basket(_two_planes(4), replace(settings, table_top=True))


def test_settings_come_from_the_yaml_and_are_validated():
    settings = load_detector_settings()
    assert settings.frame_id == 'world'
    assert load_detector_settings(table_top=True).table_top
    with pytest.raises(SettingsError, match='wall_margin'):
        load_detector_settings(wall_margin=-0.01)


# --- helpers -----------------------------------------------------------------------------------
def test_min_area_rectangle_of_a_rotated_rectangle():
    rng = np.random.default_rng(0)
    local = rng.uniform([-0.2, -0.1], [0.2, 0.1], (2000, 2))
    local = np.vstack([local, [[-0.2, -0.1], [0.2, -0.1], [0.2, 0.1], [-0.2, 0.1]]])
    angle = 0.7
    rotation = rot_z(angle)[:2, :2]
    points = local @ rotation.T + [0.5, -0.3]
    centre, found_angle, half = min_area_rectangle(points)
    assert np.allclose(centre, [0.5, -0.3], atol=1e-6)
    assert np.allclose(half, [0.2, 0.1], atol=1e-6)
    assert abs(np.sin(found_angle - angle)) < 1e-6


def test_to_frame_matches_the_matrix_product():
    rng = np.random.default_rng(2)
    points = rng.normal(size=(500, 3))
    rotation = rot_z(0.4) @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    origin = np.array([0.1, -0.2, 0.3])
    assert np.allclose(to_frame(points, origin, rotation), (points - origin) @ rotation)


def test_box_union_sdf_values_and_gradient():
    dims = (0.4, 0.3, 0.1, 0.01, 0.01)
    points = np.array([[0.0, 0.0, 0.05],     # inside the basket, 5 cm above the floor
                       [0.205, 0.0, 0.05],   # in the middle of the +x wall
                       [0.0, -0.3, 0.05],    # 14 cm outside the -y wall
                       [0.1, 0.1, 0.15]])    # 5 cm above and 5 cm in from the +y rim
    distance = box_union_sdf(points, *dims)
    assert distance == pytest.approx([0.05, -0.005, 0.14, np.hypot(0.05, 0.05)], abs=1e-9)
    rng = np.random.default_rng(4)
    points = rng.uniform([-0.3, -0.25, -0.05], [0.3, 0.25, 0.2], (400, 3))
    distance, gradient = box_union_sdf(points, *dims, gradient=True)
    step = 1e-6
    for axis in range(3):
        shifted = points.copy()
        shifted[:, axis] += step
        numeric = (box_union_sdf(shifted, *dims) - distance) / step
        assert np.median(np.abs(numeric - gradient[:, axis])) < 1e-4
        assert np.mean(np.abs(numeric - gradient[:, axis]) < 1e-3) > 0.97  # kinks aside


def test_object_mask_keeps_tops_above_the_rim_next_to_the_walls():
    basket = BasketModel(make_transform(rot_z(0.3), [0.5, 0.0, 0.01]), 0.4, 0.3, 0.1, 0.01)
    local = np.array([[0.199, 0.0, 0.05],    # against the wall, below the rim: cut
                      [0.199, 0.0, 0.13],    # against the wall, above the rim: kept
                      [0.15, 0.0, 0.003],    # on the floor: cut
                      [0.15, 0.0, 0.03],     # object: kept
                      [0.205, 0.0, 0.13]])   # over the wall: not in the basket
    world = local @ basket.pose[:3, :3].T + basket.pose[:3, 3]
    mask = object_mask_in_basket(world.astype(np.float32), basket, 0.003, 0.006)
    assert mask.tolist() == [False, True, False, True, False]


def test_a_300k_point_cloud_is_fast(settings):
    scene = synthetic.random_scene(9, width=640, height=480)
    assert scene.points.shape[0] > 250000
    detect_basket(scene.points, settings)  # warm-up
    times = []
    for _ in range(3):
        started = time.perf_counter()
        detect_basket(scene.points, settings)
        times.append(time.perf_counter() - started)
    # the issue's target is 0.2 s on 2 cores; the bound here leaves room for a loaded machine
    assert min(times) < 0.4, times
