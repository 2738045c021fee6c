"""Hostile and degenerate clouds get a refusal that says what is wrong with the input
(issue 12 items 4 and 6), checked before anything is allocated from the cloud's size; the
same clouds through the node are in test_basket_detector_node.py."""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from bin_picking.basket_detector import synthetic
from bin_picking.basket_detector.detection import (CloudBoundsError, detect_basket,
                                                   load_detector_settings)


@pytest.fixture(scope='module')
def settings():
    return load_detector_settings()


@pytest.fixture(scope='module')
def scene_points() -> np.ndarray:
    points = synthetic.random_scene(3, width=320, height=240).points
    return points[np.isfinite(points).all(axis=1)]


@pytest.fixture(params=[False, True], ids=['basket', 'table_top'])
def any_mode(request, settings):
    return replace(settings, table_top=request.param)


def test_a_cloud_in_millimetres_is_refused_before_a_huge_grid(any_mode, scene_points):
    started = time.perf_counter()
    with pytest.raises(CloudBoundsError, match='more than max_extent.*millimetres'):
        detect_basket(scene_points * 1000.0, any_mode)
    assert time.perf_counter() - started < 1.0


def test_the_grid_is_bounded_even_within_max_extent(settings, scene_points):
    fine = replace(settings, grid_cell=0.001, max_grid_cells=100000)
    with pytest.raises(CloudBoundsError, match='more than max_grid_cells = 100000'):
        detect_basket(scene_points * 3.0, fine)


def test_too_many_points_are_refused_with_the_bound(settings):
    small = replace(settings, max_points=1000)
    with pytest.raises(CloudBoundsError, match='2000 points, more than max_points = 1000'):
        detect_basket(np.random.default_rng(0).random((2000, 3)), small)


def test_all_points_identical(any_mode):
    points = np.tile(np.float32([0.1, 0.2, 0.3]), (20000, 1))
    with pytest.raises(CloudBoundsError, match='all 20000 finite points .* identical'):
        detect_basket(points, any_mode)


def test_micrometre_scale(any_mode, scene_points):
    with pytest.raises(CloudBoundsError, match='less than min_extent .* in metres'):
        detect_basket(scene_points * 1e-6, any_mode)


@pytest.mark.parametrize('values', ['pm3e38', 'byteswapped'])
def test_garbage_coordinates(any_mode, scene_points, values):
    if values == 'pm3e38':
        signs = np.random.default_rng(1).random((20000, 3)) < 0.5
        points = np.where(signs, -3e38, 3e38).astype(np.float32)
    else:  # little-endian float32 bytes read as big-endian (a wrong is_bigendian)
        points = scene_points.astype('<f4').view('>f4').astype(np.float32)
    with pytest.raises(CloudBoundsError, match='garbage.*is_bigendian'):
        detect_basket(points, any_mode)


def test_a_flat_plane_only(settings):
    rng = np.random.default_rng(2)
    plane = np.column_stack([rng.uniform(-0.5, 0.5, (20000, 2)),
                             np.zeros(20000)]).astype(np.float32)
    with pytest.raises(ValueError, match='no basket in view: only 0 sampled points stand'):
        detect_basket(plane, settings)
    table = detect_basket(plane, replace(settings, table_top=True))
    assert table.support_height == pytest.approx(0.0, abs=1e-6)
    assert table.object_mask.sum() == 0 and '0 object points' in table.message


def test_a_few_far_points_are_dropped_as_non_finite_not_refused(settings, scene_points):
    """Rows whose coordinates overflow float32 sums (|x + y + z| > 3.4e38) count as
    non-finite: the rest of the cloud is served."""
    points = np.vstack([scene_points, np.float32([[3e38, 3e38, 3e38], [-3e38, -3e38, -3e38]])])
    detection = detect_basket(points, settings)
    assert detection.basket_found
    assert not detection.object_mask[-2:].any()


def test_non_numeric_points_are_refused(settings):
    with pytest.raises(ValueError, match='must hold numbers'):
        detect_basket(np.full((1000, 3), 'a'), settings)
