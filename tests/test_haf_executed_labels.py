"""HAF training labels from executed grasps (no ROS): trials from a saved state, geometric
pre-labels, a scene's examples, the scoring command and the shipped model."""
from __future__ import annotations

import json

import numpy as np
import pytest

from bin_picking.haf_grasping.dataset import LabelRules, scene_truth
from bin_picking.haf_grasping.dataset_executed import (EXECUTED, GEOMETRIC_COLLISION,
                                                       GEOMETRIC_EMPTY, OUTCOMES, SOURCES,
                                                       SceneTrials, TrialRules,
                                                       executed_scene_examples,
                                                       geometric_prelabel)
from bin_picking.haf_grasping.geometry import HafGeometry
from bin_picking.haf_grasping.settings import load_haf_settings
from bin_picking.robot_driver.sim_cell import SimCell, load_cell_settings
from bin_picking.transforms import make_transform, rot_y, rot_z

TOP_DOWN = rot_y(np.pi)      # grasp z = world -z, grasp y = world y


@pytest.fixture(scope='module')
def hand_cell():
    """A floating-hand cell with the pg70 hand (no arm), as haf-dataset uses."""
    with SimCell(load_cell_settings(floating_hand=True, hand_profile='pg70')) as cell:
        yield cell


@pytest.fixture(scope='module')
def geometry():
    return HafGeometry(load_haf_settings(hand_profile='pg70'))


def _cube_at_basket_centre(cell, yaw: float) -> np.ndarray:
    cell.reset(seed=3, object_count=1, object_set='cube')
    floor = cell.basket.pose
    pose = make_transform(floor[:3, :3] @ rot_z(yaw), floor[:3, 3] + floor[:3, 2] * 0.0251)
    cell.set_object_pose('cube_small', pose)
    return cell.object_pose(cell.body_of('cube_small'))


def test_trials_label_a_grasp_through_the_box_success_and_one_beside_it_a_failure(
        hand_cell, geometry):
    yaw = 0.4
    cube = _cube_at_basket_centre(hand_cell, yaw)
    truth = scene_truth(hand_cell, LabelRules(), np.random.default_rng(0))
    middle = make_transform(rot_z(yaw) @ TOP_DOWN, cube[:3, 3] + [0, 0, 0.0])
    beside = middle.copy()
    beside[:3, 3] += 0.06 * middle[:3, 0]          # along the finger width, off the cube
    opening = geometry.opening_for(0.0)
    trials = SceneTrials(hand_cell)
    try:
        first = trials.run(middle, opening, 0.07)
        assert first.outcome == 'success', first.message
        # the cube was carried out; the next trial starts from the captured scene again
        missed = trials.run(beside, opening, 0.07)
        assert missed.outcome != 'success'
        assert missed.outcome == 'empty_grasp', missed.message
        again = trials.run(middle, opening, 0.07)
        assert again.outcome == 'success', again.message
    finally:
        trials.close()
    body = hand_cell.body_of('cube_small')
    assert not hand_cell.removed[body]
    np.testing.assert_allclose(hand_cell.object_pose(body)[:3, 3], cube[:3, 3], atol=1e-6)
    # the geometric pre-labels: the middle needs a trial, beside is certainly empty, a
    # finger inside the cube certainly collides
    objects = truth.body >= 0
    rules = TrialRules()
    assert geometric_prelabel(geometry, middle, opening, truth.points, objects,
                              rules) == EXECUTED
    assert geometric_prelabel(geometry, beside, opening, truth.points, objects,
                              rules) == GEOMETRIC_EMPTY
    on_top = middle.copy()
    on_top[:3, 3] += (opening / 2 + geometry.hand.finger_thickness / 2) * middle[:3, 1]
    assert geometric_prelabel(geometry, on_top, opening, truth.points, objects,
                              rules) == GEOMETRIC_COLLISION


def test_scene_examples_are_labelled_by_trials_or_certain_geometry(hand_cell, geometry):
    rules = TrialRules(trials_per_roll=3, geometric_per_roll=2, refused_per_roll=2)
    examples = executed_scene_examples(hand_cell, geometry, 11, 1, rules,
                                       object_count_range=(1, 2), table_top_fraction=0.0)
    count = len(examples['labels'])
    assert count >= 2
    assert examples['windows'].shape == (count, 14, 14)
    executed = examples['sources'] == SOURCES.index('executed')
    assert 1 <= int(executed.sum()) <= 3
    assert len(examples['trial_seconds']) == int(executed.sum())
    names = [OUTCOMES[k] for k in examples['outcomes']]
    for label, source, name in zip(examples['labels'], examples['sources'], names):
        assert label == (name == 'success')
        if source == EXECUTED:
            assert name in ('success', 'empty_grasp', 'collision_on_approach', 'slipped',
                            'multiple_objects', 'unreachable')
        else:
            assert name == SOURCES[source] and label == 0
    # the scene is left as captured: every object still in the basket, none removed
    assert all(not removed for removed in hand_cell.removed.values())


def _dataset(path, windows, labels, reasons, sources, hand='pg70'):
    metadata = {'hand': hand, 'reasons': list(OUTCOMES), 'object_set': 'test'}
    np.savez_compressed(path, windows=windows.astype(np.float32),
                        labels=labels.astype(np.uint8), reasons=reasons.astype(np.int8),
                        sources=sources.astype(np.int8),
                        scenes=np.arange(len(labels), dtype=np.int32) // 10,
                        rolls=np.zeros(len(labels)), metadata=np.array(json.dumps(metadata)))


def test_score_command_reports_the_balanced_accuracy(tmp_path, capsys):
    from bin_picking.cli import main
    from bin_picking.haf_grasping.svm import HafModel, default_model_path
    model = HafModel.load(default_model_path())
    rng = np.random.default_rng(5)
    windows = np.zeros((200, 14, 14), np.float32)
    heights = rng.uniform(0.01, 0.08, size=200)
    for n in range(200):
        i0, j0 = rng.integers(2, 7, size=2)
        windows[n, i0:i0 + rng.integers(4, 8), j0:j0 + rng.integers(3, 6)] = heights[n]
    matrix = model.features.window_matrix().astype(np.float32)
    predicted = model.decision_function(model.scaled(windows.reshape(200, -1) @ matrix)) > 0
    assert 0 < predicted.sum() < 200
    labels = predicted.astype(int)
    # every predicted negative turned into a positive label on the odd examples: the true
    # negative rate stays 1, the true positive rate is the share of true positives
    flip = (~predicted) & (np.arange(200) % 2 == 1)
    labels[flip] = 1
    expected_tpr = predicted.sum() / labels.sum()
    sources = np.where(np.arange(200) < 150, EXECUTED, GEOMETRIC_EMPTY)
    reasons = np.where(labels == 1, 0, OUTCOMES.index('slipped'))
    path = tmp_path / 'scored.npz'
    _dataset(path, windows, labels, reasons, sources)
    out = tmp_path / 'score.json'
    assert main(['haf-score', '--dataset', str(path), '--all-candidates',
                 '--json', str(out)]) == 0
    result = json.loads(out.read_text())
    assert result['examples'] == 200
    assert result['true_negative_rate'] == pytest.approx(1.0)
    assert result['true_positive_rate'] == pytest.approx(expected_tpr)
    assert result['balanced_accuracy'] == pytest.approx((1.0 + expected_tpr) / 2)
    assert result['per_label_source']['executed']['count'] == 150
    assert result['accuracy_per_outcome']['slipped']['accuracy'] == pytest.approx(1.0)
    assert json.loads(capsys.readouterr().out) == result
    # a file that is not a dataset: a message, exit code 2
    bad = tmp_path / 'bad.npz'
    np.savez(bad, something=np.zeros(2))
    assert main(['haf-score', '--dataset', str(bad)]) == 2


@pytest.mark.parametrize('name', ['haf_model.npz', 'haf_model_executed.npz'])
def test_shipped_models_load_and_classify(name):
    from bin_picking.haf_grasping.svm import HafModel, default_model_path
    model = HafModel.load(default_model_path().with_name(name))
    assert len(model.features) == 300
    assert model.support_vectors.shape[1] == 300
    window = np.zeros((1, 14, 14), np.float32)
    window[0, 4:10, 5:9] = 0.04
    matrix = model.features.window_matrix().astype(np.float32)
    value = model.decision_function(model.scaled(window.reshape(1, -1) @ matrix))
    assert value.shape == (1,) and np.isfinite(value[0])
    assert model.metadata['svm']['cv_grouped_by'] == 'scene'
    if name == 'haf_model_executed.npz':
        roles = {d['role'] for d in model.metadata['datasets']}
        assert roles == {'train', 'test'}
        assert {d['labels'] for d in model.metadata['datasets']} == {'executed'}
        assert 'household-eval' not in {d['object_set'] for d in model.metadata['datasets']}


def test_train_refuses_the_evaluation_split(tmp_path, capsys):
    from bin_picking.cli import main
    windows = np.zeros((20, 14, 14), np.float32)
    labels = np.arange(20) % 2
    path = tmp_path / 'eval.npz'
    _dataset(path, windows, labels, labels * 0, np.zeros(20))
    data = dict(np.load(path))
    meta = json.loads(str(data['metadata']))
    meta['object_set'] = 'household-eval'
    data['metadata'] = np.array(json.dumps(meta))
    np.savez_compressed(path, **data)
    assert main(['haf-train', '--dataset', str(path), '--output',
                 str(tmp_path / 'model.npz'), '--check-scenes', '0', '--quiet']) == 2
    assert 'evaluation split' in capsys.readouterr().err
    assert not (tmp_path / 'model.npz').exists()
