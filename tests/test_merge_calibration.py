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


# --- session 8: a logistic of the score and named grasp features --------------------------
def feature_grasp(planner: str, score: float, x: float = 0.0, z: float = 0.05,
                  **details) -> GraspCandidate:
    """A straight-down grasp (approach -z) at (x, 0, z) m with ``details``."""
    pose = np.diag([1.0, -1.0, -1.0, 1.0])
    pose[:3, 3] = (x, 0.0, z)
    return GraspCandidate(pose=pose, opening_width=0.05, score=score, planner=planner,
                          finger_points=np.zeros((2, 3)), details=dict(details))


def test_the_feature_fit_recovers_a_known_weight_and_reduces_to_the_score_fit():
    from bin_picking.planning import fit_feature_calibration
    rng = np.random.default_rng(8)
    scores = rng.uniform(-1.0, 2.0, 4000)
    short = (rng.random(4000) < 0.4).astype(float)
    missing = np.where(rng.random(4000) < 0.1, np.nan, short)   # NaN counts 0
    logits = -0.5 + 2.0 * scores - 2.5 * np.nan_to_num(missing)
    held = rng.random(4000) < 1.0 / (1.0 + np.exp(-logits))
    offset, slope, weights = fit_feature_calibration(scores, missing[:, None], held)
    assert (offset, slope) == (pytest.approx(-0.5, abs=0.2), pytest.approx(2.0, abs=0.25))
    assert weights == (pytest.approx(-2.5, abs=0.3),)
    # no feature columns: the score-only fit; a constant column: weight 0
    assert fit_feature_calibration(scores, np.zeros((4000, 0)), held)[:2] == \
        pytest.approx(fit_score_calibration(scores, held))
    assert fit_feature_calibration(scores, np.ones((4000, 1)), held)[2] == (0.0,)


def test_grasp_features_read_the_planners_details_and_the_fingertip_clearance():
    from bin_picking.planning import grasp_features
    haf = feature_grasp('haf', 1.0, z=0.05, contact_length=0.0015, rim_grasp=False,
                        closed_width=0.03)
    features = grasp_features(haf, rank=2, support_height=0.01)
    assert features['rank'] == 2 and features['short_contact'] == 1.0
    assert features['contact_length_mm'] == pytest.approx(1.5)
    assert features['contact_shortfall_mm'] == pytest.approx(8.5)
    assert np.isnan(grasp_features(feature_grasp('haf', 1.0, contact_length=float('nan')))[
        'contact_shortfall_mm'])
    assert features['tcp_clearance_mm'] == pytest.approx(40.0)
    # straight down: the fingertips are 20 mm below the TCP
    assert features['fingertip_clearance_mm'] == pytest.approx(20.0)
    assert features['low_fingertips'] == 0.0 and features['rim_grasp'] == 0.0
    locomo = feature_grasp('locomo', 0.2, z=0.035, C=(0.3, 0.5), contact_width=0.04)
    features = grasp_features(locomo, rank=0, support_height=0.01)
    assert features['min_contact_probability'] == pytest.approx(0.3)
    assert features['contact_probability_product'] == pytest.approx(0.15)
    assert features['low_fingertips'] == 1.0 and np.isnan(features['short_contact'])
    assert np.isnan(grasp_features(locomo)['fingertip_clearance_mm'])   # no support height


def test_a_feature_calibration_sends_a_short_contact_haf_grasp_after_locomo():
    from bin_picking.planning import FeatureCalibration
    haf = PlanResult('haf', [feature_grasp('haf', 1.0, 0.0, contact_length=0.001),
                             feature_grasp('haf', 0.8, 0.1, contact_length=0.01)])
    locomo = PlanResult('locomo', [feature_grasp('locomo', 0.2, 0.2)])
    score_only = {'haf': (0.0, 2.0), 'locomo': (0.0, 5.0)}     # HAF 0.88, LoCoMo 0.73
    assert [g.planner for g in merge_ranked([haf, locomo], calibration=score_only)][0] == \
        'haf'
    with_contact = dict(score_only, haf=FeatureCalibration(0.0, 2.0, ('short_contact',),
                                                           (-3.0,)))
    merged = merge_ranked([haf, locomo], calibration=with_contact)
    # HAF's best has a short contact (0.27) and goes after LoCoMo's (0.73) and after HAF's
    # second, whose long contact keeps its score's estimate (0.83)
    assert [(g.planner, g.score) for g in merged] == [
        ('haf', 0.8), ('locomo', 0.2), ('haf', 1.0)]
    assert [g.details['planner_rank'] for g in merged] == [1, 0, 0]
    assert merged[0].details['merged_score'] == pytest.approx(1 / (1 + np.exp(-1.6)))
    # the score's part keeps the planner's order: a lower-ranked grasp with a higher score
    # gets the estimate of the score above it (plus its own features)
    unsorted = PlanResult('haf', [feature_grasp('haf', 0.2, 0.0, contact_length=0.01),
                                  feature_grasp('haf', 0.9, 0.1, contact_length=0.01)])
    values = [g.details['merged_score'] for g in merge_ranked(
        [unsorted, locomo], calibration=with_contact) if g.planner == 'haf']
    assert values == [pytest.approx(1 / (1 + np.exp(-0.4)))] * 2


def test_feature_settings_old_pairs_and_the_cross_check():
    from bin_picking.planning import FeatureCalibration
    from bin_picking.settings import SettingsError
    chosen = load_executive_settings(merge_haf_features=['short_contact', 'rank'],
                                     merge_haf_calibration=[-0.5, 1.8, -2.0, -0.1])
    assert settings_calibration(chosen)['haf'] == FeatureCalibration(
        -0.5, 1.8, ('short_contact', 'rank'), (-2.0, -0.1))
    # features named but 2 values: the score alone (so a running node can change one at a time)
    names_only = load_executive_settings(merge_haf_features=['short_contact'],
                                         merge_haf_calibration=[-0.5, 1.8])
    assert settings_calibration(names_only)['haf'] == tuple(names_only.merge_haf_calibration)
    assert settings_calibration(load_executive_settings(
        merge_locomo_calibration=[0.0, 0.0], merge_locomo_features=['rank'])) == {}
    with pytest.raises(SettingsError, match='takes 2'):
        load_executive_settings(merge_haf_calibration=[0.0, 1.0, 2.0, 3.0])
    with pytest.raises(SettingsError, match='must be one of'):
        load_executive_settings(merge_haf_features=['no_such_feature'])
    with pytest.raises(SettingsError, match='twice'):
        load_executive_settings(merge_haf_features=['rank', 'rank'],
                                merge_haf_calibration=[0.0, 1.0, 2.0, 3.0])


def test_the_command_fits_features_and_judges_them_on_held_out_runs(tmp_path, capsys):
    rng = np.random.default_rng(9)

    def runs(name: str, count: int):
        attempts = []
        for planner in ('haf', 'locomo'):
            for score in rng.uniform(0.0, 1.0, count):
                short = float(rng.random() < 0.5)
                held = rng.random() < 1.0 / (1.0 + np.exp(-(3.0 * score - 3.0 * short)))
                record = attempt(planner, float(score), 'success' if held else 'slipped')
                record['features'] = {'short_contact': short, 'rank': None}
                attempts.append(record)
        (tmp_path / name).mkdir()
        (tmp_path / name / 'empty-basket_haf_scenes.json').write_text(
            json.dumps([scene('household-train', attempts)]))
    runs('fit', 300)
    runs('held', 200)
    args = argparse.Namespace(results=[str(tmp_path / 'fit')], json=True,
                              haf_features='short_contact', locomo_features='',
                              hold_out=[str(tmp_path / 'held')])
    assert merge_calibration.run(args) == 0
    fits = json.loads(capsys.readouterr().out)
    assert fits['haf']['features'] == ['short_contact'] and fits['haf']['weights'][0] < -1.5
    assert fits['locomo']['features'] == [] and fits['locomo']['weights'] == []
    held_out = fits['haf']['held_out']
    assert held_out['with_features']['log_loss'] < held_out['score_only']['log_loss']
    assert held_out['with_features']['auc'] > held_out['score_only']['auc']
    args.json = False
    assert merge_calibration.run(args) == 0
    out = capsys.readouterr().out
    assert 'merge_haf_features: [short_contact]' in out and 'held out' in out
    assert 'merge_locomo_features' not in out
    args.haf_features = 'nonsense'
    assert merge_calibration.run(args) == 2
    assert 'unknown features' in capsys.readouterr().out


def test_haf_grasps_carry_the_pad_contact_estimate_when_asked_with_the_penalty_off():
    """The feature calibration of `both` can weigh HAF's pad-contact estimate
    (contact_shortfall_mm): with report_contact_length HAF makes it also with
    short_contact_penalty 0 (shipped), and the scores are those of the planner without the
    estimate (shipped: report_contact_length false, no estimate, the same scores)."""
    from bin_picking.haf_grasping.planner import HafPlanner
    from bin_picking.haf_grasping.settings import load_haf_settings
    from bin_picking.haf_grasping.svm import HafModel, default_model_path
    from bin_picking.planning import grasp_features, PlanRequest
    from test_haf_centre_of_mass import box_points
    model = HafModel.load(default_model_path())
    points = box_points((0.05, 0.12, 0.06), 0.0, 0.003, 0)
    answers = {}
    for label, overrides in (('reported', dict(report_contact_length=True)),
                             ('no estimate', {})):
        settings = load_haf_settings(hand_profile='pg70', time_budget=600.0, **overrides)
        assert settings.short_contact_penalty == 0.0
        planner = HafPlanner(settings, model=model)
        answers[label] = planner.plan(PlanRequest(points=points, support_height=0.0,
                                                  opening=planner.hand.max_opening)).grasps
    assert answers['reported']
    assert [g.score for g in answers['reported']] == [g.score for g in answers['no estimate']]
    estimates = [grasp_features(g)['contact_length_mm'] for g in answers['reported']]
    assert all(np.isfinite(estimates)), estimates
    assert all(np.isnan(g.details['contact_length']) for g in answers['no estimate'])


def _haf_contact_feature_without_estimate(executive, haf) -> bool:
    """Whether the merge weighs a HAF pad-contact feature that HAF does not compute
    (neither report_contact_length nor the penalty on, or no contact length at all)."""
    contact = {'contact_length_mm', 'short_contact', 'contact_shortfall_mm'}
    if not (contact & set(executive.merge_haf_features)
            and len(executive.merge_haf_calibration) > 2):
        return False
    return not (haf.min_contact_length > 0
                and (haf.report_contact_length or haf.short_contact_penalty > 0))


def test_a_shipped_haf_contact_feature_has_its_estimate_made():
    """A merge that weighs a HAF pad-contact feature needs HAF to make the estimate
    (report_contact_length or the penalty on; b286a3e): a missing feature counts 0, so
    without it every HAF grasp would be estimated as touching along the pads (session 9).
    The check flags such a pair of configurations, and the shipped pair passes it."""
    from bin_picking.haf_grasping.settings import load_haf_settings
    weighed = load_executive_settings(merge_haf_features=['contact_shortfall_mm'],
                                      merge_haf_calibration=[1.0, 1.0, -0.2])
    assert _haf_contact_feature_without_estimate(
        weighed, load_haf_settings(report_contact_length=False, short_contact_penalty=0.0))
    assert not _haf_contact_feature_without_estimate(
        weighed, load_haf_settings(report_contact_length=True))
    assert not _haf_contact_feature_without_estimate(load_executive_settings(),
                                                     load_haf_settings())


def test_the_default_merge_weighs_locomos_contact_width():
    """Issue 14, session 9: the default merge of `both` is the refit on the current planners
    (LoCoMo with its finger margin; docs/executive.md, session 9): HAF's score alone, LoCoMo's
    score with its contact width (LoCoMo's misses are narrow grasps of rods). A wide LoCoMo
    grasp (score 0.15, 45 mm: 0.96) before HAF's best (1.0: 0.89) before a weak but wide
    LoCoMo grasp (0.05, 40 mm: 0.85) before HAF's second (0.5: 0.69) before a narrow LoCoMo
    grasp (5 mm; below its planner's 0.05 in rank: 0.33). Session 7's score-only calibration
    ran HAF's 0.5 (0.60) before LoCoMo's 0.05 (0.42)."""
    calibration = settings_calibration(load_executive_settings())
    assert calibration['locomo'].features == ('contact_width_mm',)
    haf = PlanResult('haf', [feature_grasp('haf', 1.0, 0.0), feature_grasp('haf', 0.5, 0.1)])
    locomo = PlanResult('locomo', [feature_grasp('locomo', 0.15, 0.2, contact_width=0.045),
                                   feature_grasp('locomo', 0.05, 0.3, contact_width=0.040),
                                   feature_grasp('locomo', 0.15, 0.4, contact_width=0.005)])
    merged = merge_ranked([haf, locomo], calibration=calibration)
    assert [(g.planner, g.details['planner_rank']) for g in merged] == [
        ('locomo', 0), ('haf', 0), ('locomo', 1), ('haf', 1), ('locomo', 2)]
    estimates = [g.details['merged_score'] for g in merged]
    assert estimates == [pytest.approx(v, abs=0.01) for v in (0.963, 0.885, 0.851, 0.692, 0.330)]
