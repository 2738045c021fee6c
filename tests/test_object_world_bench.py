"""Per-family benchmark figures, and a generated object set through the benchmark's scene
runner in the simulated cell (no ROS)."""
from __future__ import annotations

import pytest

from bin_picking import object_world
from bin_picking.benchmarks import report, scenes, summaries
from bin_picking.benchmarks.families import family_rows, per_family
from bin_picking.benchmarks.scenes import SceneResult, SceneSpec
from bin_picking.benchmarks.summaries import summarise


def _attempt(outcome: str, target: str, held=()):
    return dict(attempt=0, planner='fake', outcome=outcome,
                failure_class=summaries.failure_class(outcome), object_name=target,
                held_objects=list(held), score=1.0, tilt=0.0, position=[], feasibility='',
                reason='', plan_s=0.0, execute_s=0.0)


def _result(placed, attempts, removed, single=''):
    failures = sum(a['outcome'] not in ('success', 'multiple_objects') for a in attempts)
    summary = dict(objects_removed=removed, basket_emptied=removed == len(placed),
                   grasp_attempts=len(attempts), grasp_failures=failures,
                   first_try_successes=0, tries_per_object={}, failures_per_object={})
    spec = dict(index=0, seed=0, single_object=single)
    return SceneResult(spec=spec, objects_placed=list(placed), summary=summary,
                       stop_reason='emptied' if removed == len(placed) else 'no_grasps',
                       message='', attempts=attempts, plan_calls=[])


def test_per_family_counts_objects_removals_and_attempts():
    first = _result(['mug/mug_000', 'mug/mug_001', 'rod/rod_000'],
                    [_attempt('slipped', 'mug/mug_000'),
                     _attempt('success', 'mug/mug_000', ['mug/mug_000']),
                     _attempt('multiple_objects', 'rod/rod_000',
                              ['rod/rod_000', 'mug/mug_001'])], 3)
    second = _result(['rod/rod_001', 'duck'],
                     [_attempt('collision_on_approach', 'rod/rod_001'),
                      _attempt('empty_grasp', 'rod/rod_001')], 0)
    families = per_family('pile', [first, second])
    assert families['mug'] == dict(objects=2, removed=2, attempts=2, failures=1,
                                   grasp_success_rate=0.5)
    assert families['rod'] == dict(objects=2, removed=1, attempts=3, failures=2,
                                   grasp_success_rate=pytest.approx(1 / 3))
    assert families['duck']['objects'] == 1 and families['duck']['attempts'] == 0
    summary = summarise('pile', 'fake', [first, second])
    assert summary['per_family'] == families
    rows = family_rows([summary], single=False)
    assert ['mug', '2/2, 50 % (1/2)'] in rows
    assert ['duck', '0/1, - (0/0)'] in rows


def test_per_family_single_object_success_and_report():
    results = [_result(['cone/cone_000'], [_attempt('success', 'cone/cone_000',
                                                    ['cone/cone_000'])], 1, 'cone/cone_000'),
               _result(['cone/cone_001'], [_attempt('slipped', 'cone/cone_001')], 0,
                       'cone/cone_001'),
               _result(['ring/ring_000'], [], 0, 'ring/ring_000')]
    summary = summarise('single-object', 'fake', results)
    assert summary['per_family']['cone']['success_rate'] == pytest.approx(0.5)
    assert summary['per_family']['ring'] == dict(objects=1, removed=0, attempts=0, failures=0,
                                                 trials=1, successes=0,
                                                 grasp_success_rate=0.0, success_rate=0.0)
    summary['settings'] = dict(runs=1, objects=3, object_set='household-eval', seed=0,
                               table_top=True, hand='pg70', camera='kinect', workers=1)
    text = report.markdown_report('single-object', [summary], {}, 1.0)
    assert 'Per family, first-grasp success' in text
    assert '| cone | 50 % (1/2) |' in text
    assert '| ring | 0 % (0/1) |' in text


def test_a_generated_set_runs_through_the_benchmark_in_the_cell(tmp_path):
    folder = tmp_path / 'objects'
    object_world.generate_set(folder, ['box', 'mug'], 1, seed=4, split='eval')
    spec = SceneSpec('empty-basket', 'baseline', 0, 2, object_count=2,
                     object_set=str(folder), table_top=False, max_attempts=2,
                     log_directory=str(tmp_path / 'logs'))
    result = scenes.run_scene(spec)
    assert not result.error
    assert len(result.objects_placed) == 2
    assert set(result.objects_placed) <= {'box/box_000', 'mug/mug_000'}
    summary = summarise('empty-basket', 'baseline', [result])
    assert set(summary['per_family']) <= {'box', 'mug'}
    assert sum(v['objects'] for v in summary['per_family'].values()) == 2
