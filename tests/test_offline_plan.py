"""``bin-picking plan``: offline planning on cloud files, JSON + PNG outputs, bad input."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bin_picking.cli import main
from bin_picking.offline_plan import load_cloud, prepare_cloud

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


def synthetic_table_scene(seed: int = 0, spacing: float = 0.003) -> np.ndarray:
    """A 40 x 40 cm table at z = 0 with a 5 x 4 x 6 cm box (yaw 0.4 rad) at (-0.08, 0.02)
    and a 2.5 cm radius, 7 cm tall cylinder at (0.09, -0.03); 1 mm noise (m, z up)."""
    rng = np.random.default_rng(seed)
    grid = np.arange(-0.2, 0.2, spacing)
    gx, gy = np.meshgrid(grid, grid)
    table = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    yaw = 0.4
    rotation = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    local = (table[:, :2] - [-0.08, 0.02]) @ rotation
    under_box = np.all(np.abs(local) <= [0.025 + spacing, 0.02 + spacing], axis=1)
    under_cylinder = np.linalg.norm(table[:, :2] - [0.09, -0.03], axis=1) <= 0.025 + spacing
    table = table[~under_box & ~under_cylinder]
    faces = []
    half = np.array([0.025, 0.02, 0.03])
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        u, v = np.meshgrid(np.arange(-half[others[0]], half[others[0]] + 1e-9, spacing),
                           np.arange(-half[others[1]], half[others[1]] + 1e-9, spacing))
        for sign in (-1.0, 1.0):
            if axis == 2 and sign < 0:
                continue                       # the bottom face is on the table
            face = np.zeros((u.size, 3))
            face[:, others[0]], face[:, others[1]] = u.ravel(), v.ravel()
            face[:, axis] = sign * half[axis]
            faces.append(face)
    box = np.concatenate(faces)
    box[:, :2] = box[:, :2] @ rotation.T
    box += [-0.08, 0.02, 0.03]
    angles = np.arange(0, 2 * np.pi, spacing / 0.025)
    heights = np.arange(0, 0.07 + 1e-9, spacing)
    ga, gh = np.meshgrid(angles, heights)
    side = np.column_stack([0.09 + 0.025 * np.cos(ga.ravel()),
                            -0.03 + 0.025 * np.sin(ga.ravel()), gh.ravel()])
    radius = np.sqrt(rng.uniform(0, 0.025 ** 2, 250))
    angle = rng.uniform(0, 2 * np.pi, 250)
    lid = np.column_stack([0.09 + radius * np.cos(angle), -0.03 + radius * np.sin(angle),
                           np.full(250, 0.07)])
    points = np.concatenate([table, box, side, lid])
    return points + rng.normal(0.0, 0.001, points.shape)


@pytest.fixture
def scene_file(tmp_path):
    path = tmp_path / 'scene.npy'
    np.save(path, synthetic_table_scene().astype(np.float32))
    return path


def test_load_and_prepare_synthetic_cloud(scene_file):
    points = load_cloud(scene_file)
    assert points.shape[1] == 3 and points.shape[0] > 15000
    objects, basket, support, message = prepare_cloud(points, 'table')
    assert basket is None
    assert abs(support) < 0.005
    assert objects[:, 2].min() > 0.004                    # the table plane is gone
    assert 'table' in message
    unchanged, _, support_none, _ = prepare_cloud(points, 'none')
    assert unchanged.shape == points.shape and support_none < 0.0


@pytest.mark.parametrize('planner', ['baseline', 'locomo'])
def test_plan_command_on_synthetic_npy(scene_file, tmp_path, planner):
    out = tmp_path / 'out'
    code = main(['plan', str(scene_file), '--planner', planner, '--remove', 'table',
                 '--out-dir', str(out), '--max-grasps', '5'])
    assert code == 0
    report = json.loads((out / f'scene_{planner}.json').read_text())
    assert report['planner'] == planner and report['removal'] == 'table'
    grasps = report['grasps']
    assert 1 <= len(grasps) <= 5
    assert [g['rank'] for g in grasps] == list(range(1, len(grasps) + 1))
    for grasp in grasps:
        fingers = np.asarray(grasp['finger_points'])
        position = np.asarray(grasp['position'])
        on_box = np.linalg.norm(position[:2] - [-0.08, 0.02]) < 0.05
        on_cylinder = np.linalg.norm(position[:2] - [0.09, -0.03]) < 0.05
        assert on_box or on_cylinder, f'grasp at {position} is on neither object'
        assert 0.0 < position[2] < 0.09
        assert np.allclose(fingers.mean(axis=0), position, atol=0.01)
        assert grasp['opening_width'] <= 0.068 + 1e-6          # PG70 stroke
    assert (out / f'scene_{planner}.png').read_bytes()[:8] == PNG_MAGIC


def test_plan_command_rejects_bad_input(tmp_path, capsys):
    text_file = tmp_path / 'cloud.txt'
    text_file.write_text('1 2 3\n')
    assert main(['plan', str(text_file), '--planner', 'baseline']) == 1
    assert 'unknown cloud format' in capsys.readouterr().err
    flat = tmp_path / 'flat.npy'
    np.save(flat, np.zeros(10))
    assert main(['plan', str(flat), '--planner', 'baseline']) == 1
    assert 'expected an (N, 3)' in capsys.readouterr().err
    empty = tmp_path / 'nan.npy'
    np.save(empty, np.full((5, 3), np.nan))
    assert main(['plan', str(empty)]) == 1
    assert 'no finite points' in capsys.readouterr().err
    assert main(['plan', str(tmp_path / 'missing.pcd')]) == 1
    assert 'no such file' in capsys.readouterr().err


def test_plan_command_on_the_real_kinect_table_scene(haf_pcd_dir, tmp_path):
    cloud = haf_pcd_dir / 'table1_mult_obj.pcd'
    out = tmp_path / 'real'
    code = main(['plan', str(cloud), '--planner', 'baseline', '--remove', 'table',
                 '--out-dir', str(out)])
    assert code == 0
    report = json.loads((out / 'table1_mult_obj_baseline.json').read_text())
    assert report['input_points'] > 100000
    assert 10000 < report['object_points'] < report['input_points']
    assert report['grasps'] and all(g['position'][2] > report['support_height']
                                    for g in report['grasps'])
    assert (out / 'table1_mult_obj_baseline.png').read_bytes()[:8] == PNG_MAGIC


# every real cloud of the shared folder with --remove table (issue 15 item 10): the table
# scene and the cloud with part of its table left plan, the object-only cloud is refused
# with the reason and what to do instead
REAL_TABLE_CLOUDS = {'table1_mult_obj.pcd': 0, 'pcd2.pcd': 0, 'pcd1.pcd': 1}


@pytest.mark.parametrize('name', sorted(REAL_TABLE_CLOUDS))
def test_remove_table_on_every_real_cloud(haf_pcd_dir, tmp_path, capsys, name):
    out = tmp_path / 'real'
    code = main(['plan', str(haf_pcd_dir / name), '--planner', 'baseline', '--remove', 'table',
                 '--out-dir', str(out)])
    printed = capsys.readouterr()
    assert code == REAL_TABLE_CLOUDS[name], printed
    assert 'could be the table' not in printed.out + printed.err
    if code == 1:
        assert 'no table in view' in printed.err and '--remove none' in printed.err
        return
    report = json.loads((out / f'{Path(name).stem}_baseline.json').read_text())
    assert 'chosen as' in report['removal_message']
    assert report['grasps'] and all(g['position'][2] > report['support_height']
                                    for g in report['grasps'])


def test_remove_table_with_a_support_height_or_a_region(tmp_path, capsys):
    from bin_picking.basket_detector import synthetic
    scene = synthetic.two_tables(3)
    cloud = tmp_path / 'two_tables.npy'
    np.save(cloud, scene.points)
    out = tmp_path / 'out'
    assert main(['plan', str(cloud), '--planner', 'baseline', '--remove', 'table',
                 '--out-dir', str(out)]) == 1
    assert '--support-z Z or --region' in capsys.readouterr().err
    assert main(['plan', str(cloud), '--planner', 'baseline', '--remove', 'table',
                 '--support-z', '0.3', '--out-dir', str(out)]) == 0
    upper = json.loads((out / 'two_tables_baseline.json').read_text())
    assert upper['support_height'] == pytest.approx(0.3, abs=0.005)
    assert main(['plan', str(cloud), '--planner', 'baseline', '--remove', 'table',
                 '--region', '-0.6', '-0.1', '-0.3', '0.3', '--out-dir', str(out)]) == 0
    lower = json.loads((out / 'two_tables_baseline.json').read_text())
    assert lower['support_height'] == pytest.approx(0.0, abs=0.005)
    assert all(g['position'][0] < -0.1 for g in lower['grasps'])


@pytest.mark.parametrize('planner', ['haf', 'locomo'])
def test_papers_planners_on_the_real_kinect_table_scene(haf_pcd_dir, tmp_path, planner):
    from bin_picking.planning import available_planners
    from bin_picking.hand_geometry import hand_profile
    why = available_planners([planner], hand_profile('pg70'))[planner]
    if why:
        pytest.skip(f'{planner} is not available here: {why}')
    out = tmp_path / planner
    code = main(['plan', str(haf_pcd_dir / 'table1_mult_obj.pcd'), '--planner', planner,
                 '--remove', 'table', '--out-dir', str(out)])
    report = json.loads((out / f'table1_mult_obj_{planner}.json').read_text())
    assert code == 0, report['message']
    assert report['grasps']
    assert all(g['position'][2] > report['support_height'] for g in report['grasps'])
    assert (out / f'table1_mult_obj_{planner}.png').read_bytes()[:8] == PNG_MAGIC


@pytest.fixture
def analytic_haf_model(tmp_path, monkeypatch):
    """A one-feature HAF model written by hand (not trained): the mean height of the window
    centre minus the mean height under both fingers, an RBF 'SVM' with one support vector
    that is positive for a centre 1.2 to 7.8 cm above the finger regions. It stands in for
    the trained model so the HAF planner and its pictures can be exercised here."""
    from bin_picking.haf_grasping.features import FeatureSet, MAX_REGIONS
    from bin_picking.haf_grasping.svm import HafModel
    regions = np.zeros((1, MAX_REGIONS, 4), dtype=np.int16)
    weights = np.zeros((1, MAX_REGIONS))
    regions[0, 0], weights[0, 0] = (4, 5, 10, 9), 1.0 / 24       # centre, 6 x 4 cells
    regions[0, 1], weights[0, 1] = (4, 0, 10, 3), -0.5 / 18      # under the -y finger
    regions[0, 2], weights[0, 2] = (4, 11, 10, 14), -0.5 / 18    # under the +y finger
    model = HafModel(features=FeatureSet(regions, weights, np.array(['designed'])),
                     scale=np.array([1.0 / 0.03]), offset=np.zeros(1),
                     support_vectors=np.array([[1.5]]), dual_coef=np.array([1.0]),
                     intercept=-0.3, gamma=1.0, metadata={'analytic_test_model': True})
    path = tmp_path / 'analytic_haf_model.npz'
    model.save(path)
    monkeypatch.setenv('BIN_PICKING_HAF_MODEL', str(path))
    return path


def test_haf_plan_and_pictures_with_an_analytic_model(scene_file, tmp_path,
                                                      analytic_haf_model):
    out = tmp_path / 'haf'
    code = main(['plan', str(scene_file), '--planner', 'haf', '--remove', 'table',
                 '--out-dir', str(out), '--max-grasps', '5'])
    report = json.loads((out / 'scene_haf.json').read_text())
    assert code == 0, report['message']
    assert report['timings_s']['planner_svm'] >= 0.0
    for grasp in report['grasps']:
        position = np.asarray(grasp['position'])
        assert (np.linalg.norm(position[:2] - [-0.08, 0.02]) < 0.05
                or np.linalg.norm(position[:2] - [0.09, -0.03]) < 0.05)
    picture = out / 'scene_haf.png'
    assert picture.read_bytes()[:8] == PNG_MAGIC
    assert picture.stat().st_size > 20000          # three panels, not an empty figure
