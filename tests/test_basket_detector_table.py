"""Table-top mode picks the table a user means (issue 15 item 10): the plane the objects stand
on, the one given by a support height or a region; it refuses only an ambiguous choice, with
the candidates. Synthetic scenes from ``basket_detector.synthetic`` and every shared real
cloud (skipped with the reason when ../shared/data/haf_grasping_pcd is absent)."""
from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest

from bin_picking.basket_detector import synthetic
from bin_picking.basket_detector.detection import detect_basket, load_detector_settings


@pytest.fixture(scope='module')
def table_settings():
    return replace(load_detector_settings(), table_top=True)


# the two refused real scenes of the issue: 17 % / 10 % of the points at z = 0.045 / 0.004 m
# and 21 % / 17 % at 0.012 / 0.082 m (a big box top and the table)
@pytest.mark.parametrize('table_z, box_top_z', [(0.004, 0.045), (0.012, 0.082)])
def test_a_big_box_top_is_not_the_table(table_settings, table_z, box_top_z):
    scene = synthetic.table_with_a_big_box(1, table_z, box_top_z)
    detection = detect_basket(scene.points, table_settings)
    assert detection.support_height == pytest.approx(table_z, abs=0.003)
    assert not detection.object_mask[scene.on_table].any()
    assert detection.object_mask[~scene.on_table].mean() > 0.9  # the box top is kept
    rejected = detection.message.split('not the table:')[1]
    heights = [float(value) for value in re.findall(r'z = (-?[0-9.]+) m', rejected)]
    assert any(abs(height - box_top_z) < 0.003 for height in heights), detection.message


def test_the_table_not_the_floor_below_it(table_settings):
    scene = synthetic.table_above_a_floor(2)
    detection = detect_basket(scene.points, table_settings)
    assert detection.support_height == pytest.approx(0.0, abs=0.003)
    assert not detection.object_mask[scene.on_table].any()
    assert 'z = -0.700 m' in detection.message  # named as not the table


def test_two_tables_with_objects_are_ambiguous_and_named(table_settings):
    scene = synthetic.two_tables(3)
    with pytest.raises(ValueError, match='two planes could be the table') as refused:
        detect_basket(scene.points, table_settings)
    assert 'z = 0.000 m' in str(refused.value) and 'z = 0.300 m' in str(refused.value)


def test_a_support_height_picks_one_of_two_tables(table_settings):
    scene = synthetic.two_tables(3)
    upper = detect_basket(scene.points, table_settings, support_z=0.29)
    assert upper.support_height == pytest.approx(0.3, abs=0.003)
    assert 'support height z = 0.290 m' in upper.message
    assert upper.object_mask.sum() > 0 and not upper.object_mask[scene.on_table].any()
    with pytest.raises(ValueError, match=r'no plane at the support height z = 0\.150 m'):
        detect_basket(scene.points, table_settings, support_z=0.15)


def test_a_region_picks_one_of_two_tables_and_bounds_the_objects(table_settings):
    scene = synthetic.two_tables(3)
    region = (-0.6, -0.1, -0.3, 0.3)
    lower = detect_basket(scene.points, table_settings, region=region)
    assert lower.support_height == pytest.approx(0.0, abs=0.003)
    objects = scene.points[lower.object_mask]
    assert objects.shape[0] > 500
    assert np.all(objects[:, 0] <= -0.1)  # nothing of the other table and its object
    assert np.all(objects[:, 2] > 0.005)


def test_a_bad_region_or_support_height_is_refused(table_settings):
    scene = synthetic.two_tables(3)
    with pytest.raises(ValueError, match='region must be'):
        detect_basket(scene.points, table_settings, region=(0.1, -0.1, 0.0, 0.2))
    with pytest.raises(ValueError, match='support height must be a finite'):
        detect_basket(scene.points, table_settings, support_z=float('nan'))


def test_two_empty_planes_are_still_ambiguous(table_settings):
    rng = np.random.default_rng(4)
    floor = np.column_stack([rng.uniform(-0.6, 0.6, (40000, 2)), rng.normal(0, 0.002, 40000)])
    slab = np.column_stack([rng.uniform(-0.25, 0.25, (30000, 2)),
                            0.3 + rng.normal(0, 0.002, 30000)])
    points = np.concatenate([floor[np.abs(floor[:, :2]).max(axis=1) > 0.25], slab])
    with pytest.raises(ValueError, match='two planes could be the table and nothing stands'):
        detect_basket(points, table_settings)


def test_a_cloud_of_one_object_has_no_table(table_settings):
    with pytest.raises(ValueError, match='no table in view.*top of an object'):
        detect_basket(synthetic.object_only(5), table_settings)


# --- every shared real cloud -------------------------------------------------------------------
REAL_CLOUDS = {
    # file: world z of the table chosen, or the start of the refusal
    'table1_mult_obj.pcd': 0.01,     # Kinect table scene, table at z = 0 (tilted ~2 deg)
    'pcd2.pcd': 0.043,               # one object on what is left of the table
    'pcd1.pcd': 'no table in view',  # object points only: a box top is no table
}


def _read(path) -> np.ndarray:
    open3d = pytest.importorskip('open3d')
    return np.asarray(open3d.io.read_point_cloud(str(path)).points, dtype=np.float32)


@pytest.mark.parametrize('name', sorted(REAL_CLOUDS))
def test_table_top_mode_on_the_real_clouds(table_settings, haf_pcd_dir, name):
    points = _read(haf_pcd_dir / name)
    expected = REAL_CLOUDS[name]
    if isinstance(expected, str):
        with pytest.raises(ValueError, match=expected):
            detect_basket(points, table_settings)
        return
    detection = detect_basket(points, table_settings)
    assert detection.support_height == pytest.approx(expected, abs=0.01), detection.message
    assert 'chosen as' in detection.message
    height = detection.support.height_of(points.astype(float))
    assert np.all(height[detection.object_mask] > table_settings.table_margin)
    assert detection.object_mask.mean() > 0.2


def test_no_shared_cloud_is_refused_as_ambiguous(table_settings, haf_pcd_dir):
    """Every cloud in the folder (the synthetic box shapes too) is either served or refused
    with a reason that is not an ambiguity: no real cloud is 'two planes could be the table'."""
    names = sorted(path.name for path in haf_pcd_dir.glob('*.pcd'))
    assert set(REAL_CLOUDS) <= set(names)
    outcomes = {}
    for name in names:
        try:
            outcomes[name] = detect_basket(_read(haf_pcd_dir / name), table_settings).message
        except ValueError as error:
            outcomes[name] = f'refused: {error}'
    ambiguous = {name: text for name, text in outcomes.items() if 'could be' in text}
    assert not ambiguous, ambiguous
    unexplained = {name: text for name, text in outcomes.items() if text.startswith('refused')
                   and not re.search(r'no table in view|finite points', text)}
    assert not unexplained, unexplained
