"""The score calibration `both` merges with: the fit, the merge and the command."""
import argparse
import json

import numpy as np
import pytest

from bin_picking.benchmarks import merge_calibration
from bin_picking.executive.settings import load_executive_settings
from bin_picking.executive.settings import merge_calibration as settings_calibration
from bin_picking.grasp import GraspCandidate
from bin_picking.planning import (calibrated_probability, fit_score_calibration, make_planner,
                                  merge_ranked, PlanResult)
from bin_picking.hand_geometry import hand_profile


def grasp(planner: str, score: float, x: float = 0.0) -> GraspCandidate:
    pose = np.eye(4)
    pose[0, 3] = x
    return GraspCandidate(pose=pose, opening_width=0.05, score=score, planner=planner,
                          finger_points=np.zeros((2, 3)))


def test_the_fit_recovers_a_known_logistic():
    rng = np.random.default_rng(3)
    scores = rng.uniform(-1.0, 2.0, 4000)
    true_offset, true_slope = -0.5, 2.0
    held = rng.random(4000) < 1.0 / (1.0 + np.exp(-(true_offset + true_slope * scores)))
    offset, slope = fit_score_calibration(scores, held)
    assert offset == pytest.approx(true_offset, abs=0.15)
    assert slope == pytest.approx(true_slope, abs=0.2)


def test_the_fit_stays_finite_when_outcomes_separate_and_refuses_useless_data():
    scores = np.linspace(0.0, 1.0, 20)
    offset, slope = fit_score_calibration(scores, scores > 0.5)
    assert np.isfinite(offset) and np.isfinite(slope) and slope > 0
    assert calibrated_probability(1.0, offset, slope) > 0.9 > 0.1 > \
        calibrated_probability(0.0, offset, slope)
    with pytest.raises(ValueError, match='at least 10'):
        fit_score_calibration([0.1, 0.2], [True, False])
    with pytest.raises(ValueError, match='same outcome'):
        fit_score_calibration(scores, np.ones(20, bool))
    with pytest.raises(ValueError, match='finite'):
        fit_score_calibration(np.r_[scores[:-1], np.nan], scores > 0.5)


def test_a_calibrated_merge_ranks_by_the_estimated_chance_of_holding():
    haf = PlanResult('haf', [grasp('haf', 1.0, 0.0), grasp('haf', 0.5, 0.1)])
    locomo = PlanResult('locomo', [grasp('locomo', 0.3, 0.2), grasp('locomo', 0.05, 0.3)])
    # uncalibrated: both planners' best grasps tie at 1.0 and HAF's goes first
    assert [g.planner for g in merge_ranked([haf, locomo])][:2] == ['haf', 'locomo']
    # HAF 1.0 -> 0.77, LoCoMo 0.3 -> 0.95, LoCoMo 0.05 -> 0.62, HAF 0.5 -> 0.52
    calibration = {'haf': (-1.0, 2.2), 'locomo': (0.0, 10.0)}
    merged = merge_ranked([haf, locomo], calibration=calibration)
    assert [(g.planner, g.score) for g in merged] == [
        ('locomo', 0.3), ('haf', 1.0), ('locomo', 0.05), ('haf', 0.5)]
    assert merged[0].details['merged_score'] == pytest.approx(
        calibrated_probability(0.3, 0.0, 10.0))
    # a planner's own order is kept even where its scores are not sorted
    unsorted = PlanResult('haf', [grasp('haf', 0.2), grasp('haf', 0.9)])
    values = [g.details['merged_score'] for g in merge_ranked([unsorted],
                                                              calibration=calibration)]
    assert values[0] >= values[1]
    # a planner without a calibration: the whole merge falls back to scores and ranks
    fallback = merge_ranked([haf, locomo], calibration={'haf': (-1.0, 2.2)})
    assert [g.planner for g in fallback][:2] == ['haf', 'locomo']


def test_the_executive_settings_carry_the_calibration_to_the_merge():
    off = load_executive_settings(merge_haf_calibration=[0.0, 0.0])
    assert settings_calibration(off) == {}
    on = load_executive_settings(merge_haf_calibration=[-1.0, 2.0],
                                 merge_locomo_calibration=[0.5, 9.0])
    assert settings_calibration(on) == {'haf': (-1.0, 2.0), 'locomo': (0.5, 9.0)}
    both = make_planner('both', hand_profile('pg70'))
    assert both.calibration == settings_calibration(load_executive_settings())


def test_executive_overrides_reach_the_merge_of_both_in_every_protocol():
    # `bench single-object|pile --set executive.merge_*` used to be ignored there: the
    # in-process `both` read config/executive.yaml only
    from bin_picking.benchmarks.overrides import parse_overrides
    from bin_picking.benchmarks.scenes import _planner_for, SceneSpec
    hand = hand_profile('pg70')
    off = make_planner('both', hand, overrides={'executive': {
        'merge_haf_calibration': (0.0, 0.0)}})
    assert off.calibration == {}
    chosen = make_planner('both', hand, overrides={'executive': {
        'merge_haf_calibration': (-1.0, 2.0), 'merge_locomo_calibration': (0.5, 9.0)}})
    assert chosen.calibration == {'haf': (-1.0, 2.0), 'locomo': (0.5, 9.0)}
    for protocol, table_top in (('single-object', True), ('pile', True)):
        spec = SceneSpec(protocol, 'both', 0, seed=0, object_count=1, object_set='cube',
                         table_top=table_top, overrides=parse_overrides(
                             ['executive.merge_locomo_calibration=[0, 0]']))
        assert _planner_for(spec, hand).calibration == {}


def scene(object_set: str, attempts):
    return dict(spec=dict(object_set=object_set), attempts=attempts)


def attempt(planner: str, score: float, outcome: str, kind: str = 'grasp'):
    return dict(planner=planner, score=score, outcome=outcome, kind=kind)


def test_only_executed_grasps_are_trials_and_the_evaluation_split_is_refused():
    trials = merge_calibration.executed_trials([scene('household-train', [
        attempt('haf', 1.0, 'success'), attempt('haf', 0.2, 'slipped'),
        attempt('haf', 0.3, 'unreachable'), attempt('locomo', 0.1, 'collision_in_transit'),
        attempt('locomo', 0.2, 'pushed', kind='push'),
        attempt('locomo', 0.4, 'multiple_objects'), attempt('locomo', 0.1, 'empty_grasp')])])
    assert trials == {'haf': [(1.0, True), (0.2, False)],
                      'locomo': [(0.4, True), (0.1, False)]}
    with pytest.raises(merge_calibration.CalibrationDataError, match='evaluation split'):
        merge_calibration.executed_trials([scene('household-eval', [])])


def test_the_command_prints_the_config_lines(tmp_path, capsys):
    rng = np.random.default_rng(5)
    attempts = []
    for planner, slope in (('haf', 3.0), ('locomo', 8.0)):
        for score in rng.uniform(0.0, 1.0, 60):
            held = rng.random() < 1.0 / (1.0 + np.exp(-(slope * score - 1.0)))
            attempts.append(attempt(planner, float(score), 'success' if held else 'slipped'))
    (tmp_path / 'run').mkdir()
    (tmp_path / 'run' / 'empty-basket_both_scenes.json').write_text(
        json.dumps([scene('household-train', attempts)]))
    args = argparse.Namespace(results=[str(tmp_path)], json=False)
    assert merge_calibration.run(args) == 0
    out = capsys.readouterr().out
    assert 'merge_haf_calibration: [' in out and 'merge_locomo_calibration: [' in out
    (tmp_path / 'eval_scenes.json').write_text(json.dumps([scene('household-eval', [])]))
    args = argparse.Namespace(results=[str(tmp_path / 'eval_scenes.json')], json=False)
    assert merge_calibration.run(args) == 2
    assert 'evaluation split' in capsys.readouterr().out


def test_the_command_refuses_a_fit_the_settings_would_refuse(tmp_path, capsys):
    rng = np.random.default_rng(6)
    inverted = [attempt('haf', float(s), 'success' if s < 0.5 else 'slipped')
                for s in rng.uniform(0.0, 1.0, 40)]
    flat = [attempt('locomo', float(s), 'success' if s > 5e-5 else 'slipped')
            for s in rng.uniform(0.0, 1e-4, 40)]
    for name, attempts in (('inverted', inverted), ('flat', flat)):
        good = [attempt('haf' if name == 'flat' else 'locomo', float(s),
                        'success' if rng.random() < s else 'slipped')
                for s in rng.uniform(0.0, 1.0, 60)]
        path = tmp_path / f'{name}_scenes.json'
        path.write_text(json.dumps([scene('household-train', attempts + good)]))
        args = argparse.Namespace(results=[str(path)], json=False)
        assert merge_calibration.run(args) == 2
        out = capsys.readouterr().out
        assert ('invert' in out) if name == 'inverted' else ('range' in out), out
