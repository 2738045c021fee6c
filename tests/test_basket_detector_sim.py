"""The basket detector on clouds of the real simulated cell (pybullet, Kinect noise model):
a tilted, turned basket with settled objects and a box lying over the rim, and a table-top
scene. Ground truth from SceneState.basket and CaptureResult.point_body_ids."""
from __future__ import annotations

import argparse

import numpy as np
import pytest

from bin_picking.basket_detector.benchmark import _CellScenes, run_scene
from bin_picking.basket_detector.detection import load_detector_settings


@pytest.fixture(scope='module')
def cell_scenes():
    """One simulated cell; ``scenes(table_top)`` sets the kind of the next scenes."""
    pytest.importorskip('pybullet')
    args = argparse.Namespace(max_tilt_deg=10.0, max_objects=8, rim_objects=2, table_top=False)
    scenes = _CellScenes(args)

    def kind(table_top: bool) -> _CellScenes:
        args.table_top = table_top
        return scenes

    yield kind
    scenes.close()


@pytest.mark.parametrize('seed', [7, 19])
def test_basket_scene_of_the_simulated_cell(cell_scenes, seed):
    record = run_scene(cell_scenes(False), seed, load_detector_settings(), known=False)
    assert record['success'], record['message']
    assert record['position_error_m'] < 0.01, record
    assert record['yaw_error_deg'] < 2.0, record
    assert record['dimension_error_m'] < 0.01, record
    assert record['object_points_kept'] >= 0.97, record
    assert record['basket_points_removed'] >= 0.99, record
    assert record['points'] > 250000


def test_table_top_scene_of_the_simulated_cell(cell_scenes):
    record = run_scene(cell_scenes(True), 3, load_detector_settings(), known=False)
    assert record['success'], record['message']
    assert record['support_height_error_m'] < 0.003, record
    assert record['object_points_kept'] >= 0.98, record
    assert record['basket_points_removed'] >= 0.99, record  # the table's points


def test_known_dimensions_in_the_simulated_cell(cell_scenes):
    record = run_scene(cell_scenes(False), 11, load_detector_settings(), known=True)
    assert record['success'], record['message']
    assert record['dimension_error_m'] == pytest.approx(0.0, abs=1e-12)
    assert record['position_error_m'] < 0.01 and record['yaw_error_deg'] < 2.0, record
    assert np.isfinite(record['tilt_error_deg'])
