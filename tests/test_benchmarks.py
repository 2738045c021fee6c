"""The protocol benchmarks: bookkeeping with a scripted fake world, then tiny real runs.

The fake world runs the executive's real loop core with scripted grasp outcomes, so the
termination rules (2 failures in a row for the pile, emptied basket), the counts, the Table
III per-object accounting and the Table IV failure classes can be checked exactly. The
real runs use the SimCell with the baseline planner on small scenes (a few seconds each).
"""
from __future__ import annotations

import json
from dataclasses import replace
from typing import Dict, List

import numpy as np
import pytest

from bin_picking.benchmarks import overrides, scenes, summaries
from bin_picking.benchmarks.scenes import scene_result, scene_specs, SceneSpec
from bin_picking.benchmarks.summaries import failure_class, summarise
from bin_picking.executive.feasibility import FeasibilityResult
from bin_picking.executive.loop import EmptyBasketLoop, ExecutionResult, Perception
from bin_picking.planning import PlanResult
from bin_picking.executive.records import AttemptLog, read_log
from bin_picking.executive.settings import load_executive_settings
from bin_picking.grasp import GraspCandidate, finger_points_of, grasp_pose
from bin_picking.outcomes import GraspPhase, NoGraspCause
from bin_picking.sim_pipeline import run_request

OBJECT_SIZE = 0.04


class ScriptedWorld:
    """Cubes of 4 cm in a row on a table at z = 0; grasp outcomes come from a script.

    The planner offers six grasps per remaining object (rolls 0.5 rad apart, so the loop's
    failure memory lets it retry the same object); a grasp aims at the nearest object.
    """

    def __init__(self, names: List[str], outcomes: List[str]) -> None:
        self.names = list(names)
        self.remaining = list(names)
        self.centres = {name: np.array([0.1 * i, 0.0, OBJECT_SIZE / 2])
                        for i, name in enumerate(names)}
        self.outcomes = list(outcomes)
        self.plan_calls: List[Dict] = []

    def perceive(self) -> Perception:
        clouds = []
        grid = np.arange(-OBJECT_SIZE / 2, OBJECT_SIZE / 2 + 1e-9, 0.004)
        gx, gy = np.meshgrid(grid, grid)
        for name in self.remaining:
            top = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, OBJECT_SIZE / 2)])
            clouds.append(top + self.centres[name])
        points = np.concatenate(clouds) if clouds else np.zeros((0, 3))
        return Perception(object_points=points, basket=None, support_height=0.0)

    def plan(self, planner: str, perception: Perception) -> PlanResult:
        grasps = []
        for name in self.remaining:
            for k in range(6):
                roll = 0.5 * k
                pose = grasp_pose(self.centres[name], (0, 0, -1),
                                  (np.cos(roll), np.sin(roll), 0))
                grasps.append(GraspCandidate(pose=pose, opening_width=0.06, score=1.0 - 0.1 * k,
                                             planner=planner,
                                             finger_points=finger_points_of(pose, 0.04)))
        self.plan_calls.append(dict(planner=planner, seconds=0.001, grasps=len(grasps),
                                    message='', points=len(perception.object_points)))
        return PlanResult(planner, grasps, planning_time=0.001)

    @staticmethod
    def check(grasp: GraspCandidate, perception: Perception) -> FeasibilityResult:
        return FeasibilityResult(True, grasp, 'feasible')

    def _target(self, grasp: GraspCandidate) -> str:
        return min(self.remaining,
                   key=lambda name: np.linalg.norm(self.centres[name] - grasp.position))

    def execute(self, grasp: GraspCandidate) -> ExecutionResult:
        outcome = self.outcomes.pop(0)
        target = self._target(grasp)
        if outcome == 'success':
            self.remaining.remove(target)
            return ExecutionResult('success', [target], 'held', 0.01)
        return ExecutionResult(outcome, [], 'scripted failure', 0.01)

    def identify(self, grasp: GraspCandidate, result: ExecutionResult) -> str:
        return self._target(grasp)

    def truth(self) -> Dict:
        return dict(objects_in_basket=len(self.remaining),
                    objects_removed=len(self.names) - len(self.remaining),
                    objects=list(self.remaining))


def run_scripted(tmp_path, protocol: str, names: List[str], outcomes: List[str],
                 max_consecutive_failures: int, index: int = 0):
    """One scene of ``protocol`` on the scripted world through the executive's loop."""
    world = ScriptedWorld(names, outcomes)
    settings = load_executive_settings(check_reachability=False)
    spec = SceneSpec(protocol, 'fake', index, seed=index, object_count=len(names),
                     object_set='scripted', table_top=True,
                     max_consecutive_failures=max_consecutive_failures)
    with AttemptLog(tmp_path / f'{protocol}_{index}.jsonl') as log:
        loop = EmptyBasketLoop(settings, world.perceive, world.plan, world.check,
                               world.execute, log, identify=world.identify, truth=world.truth)
        run = loop.run(run_request('fake', 40, max_consecutive_failures, 900.0))
    return scene_result(spec, names, run, loop.attempt_records, world.plan_calls), world


def test_failure_classes_follow_table_iv():
    assert failure_class('success') == ''
    assert failure_class('multiple_objects') == ''
    assert failure_class('empty_grasp') == 'bad or missing data'
    assert failure_class('unreachable') == 'path planning / reachability'
    assert failure_class('slipped') == 'unstable grasp'
    assert failure_class('collision_on_approach') == 'collision'


def test_pile_round_ends_after_two_consecutive_failures(tmp_path):
    outcomes = ['success', 'slipped', 'slipped', 'success', 'success']
    result, world = run_scripted(tmp_path, 'pile', ['a', 'b', 'c'], outcomes, 2)
    assert result.stop_reason == 'max_consecutive_failures'
    assert world.outcomes == ['success', 'success']          # the round stopped there
    summary = summarise('pile', 'fake', [result])
    assert summary['grasp_attempts'] == 3
    assert summary['grasp_failures'] == 2
    assert summary['objects_removed'] == 1
    assert summary['objects_total'] == 3
    assert summary['baskets_emptied'] == 0
    assert summary['declutter_rate'] == pytest.approx(1 / 3)
    assert summary['grasp_success_rate'] == pytest.approx(1 / 3)
    assert summary['failure_causes']['unstable grasp'] == 2
    assert summary['stop_reasons'] == {'max_consecutive_failures': 1}


def test_empty_basket_per_object_accounting(tmp_path):
    outcomes = ['success', 'empty_grasp', 'unreachable', 'success', 'collision_on_approach',
                'success']
    result, world = run_scripted(tmp_path, 'empty-basket', ['a', 'b', 'c'], outcomes, 8)
    assert result.stop_reason == 'emptied'
    assert not world.outcomes and not world.remaining
    summary = summarise('empty-basket', 'fake', [result])
    assert summary['objects_removed'] == 3
    assert summary['baskets_emptied'] == 1
    assert summary['grasp_attempts'] == 6
    assert summary['grasp_failures'] == 3
    assert summary['first_try_successes'] == 1              # only 'a' went on the first try
    per_object = summary['per_object']
    assert per_object['a'] == {'tries': 1, 'failures': 0, 'scenes': 1}
    # after b fails the loop turns to c first (failure memory's retry order), then b again
    assert per_object['b'] == {'tries': 2, 'failures': 1, 'scenes': 1}
    assert per_object['c'] == {'tries': 3, 'failures': 2, 'scenes': 1}
    assert summary['failure_causes'] == {'bad or missing data': 1,
                                         'path planning / reachability': 1,
                                         'unstable grasp': 0, 'collision': 1,
                                         'recovery push (no feasible grasp)': 0}
    assert [a['failure_class'] for a in result.attempts] == [
        '', 'bad or missing data', 'path planning / reachability', '', 'collision', '']
    assert summary['mean_planning_s'] == pytest.approx(0.001)
    assert summary['planning_calls'] == len(world.plan_calls)


def test_summary_over_runs_and_report(tmp_path):
    first, _ = run_scripted(tmp_path, 'empty-basket', ['a', 'b'], ['success', 'success'], 8, 0)
    second, _ = run_scripted(tmp_path, 'empty-basket', ['a', 'c'],
                             ['slipped', 'success', 'success'], 8, 1)
    summary = summarise('empty-basket', 'fake', [first, second])
    for key in ('planner', 'runs', 'objects_total', 'objects_removed', 'baskets_emptied',
                'grasp_attempts', 'grasp_failures', 'first_try_successes', 'mean_planning_s'):
        assert key in summary
    assert summary['runs'] == 2 and summary['objects_total'] == 4
    assert summary['objects_removed'] == 4 and summary['baskets_emptied'] == 2
    assert summary['grasp_attempts'] == 5 and summary['grasp_failures'] == 1
    assert summary['first_try_successes'] == 3
    assert summary['per_object']['a'] == {'tries': 3, 'failures': 1, 'scenes': 2}
    assert [run['index'] for run in summary['per_run']] == [0, 1]
    from bin_picking.benchmarks import report
    summary['settings'] = dict(runs=2, objects=2, object_set='scripted', seed=0,
                               table_top=True, hand='pg70', camera='kinect', workers=1)
    text = report.markdown_report('empty-basket', [summary], {'haf': 'no model'}, 1.0)
    assert '| objects removed | 4/4 | 70/70 |' in text
    assert '| a | 1/3 |' in text
    assert 'haf: not run (no model)' in text
    png = report.plot_protocol('empty-basket', [summary, dict(summary, planner='other')],
                               tmp_path / 'plot.png')
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_recovery_pushes_are_failed_attempts_and_reported_apart(tmp_path):
    result, _ = run_scripted(tmp_path, 'empty-basket', ['a', 'b'], ['success', 'success'], 8)
    push = dict(result.attempts[0], kind='push', planner='recovery', outcome='pushed',
                failure_class=failure_class('pushed'), held_objects=[])
    result.attempts.insert(1, push)      # a push between the two grasps, as the loop logs it
    stopped = dict(push, outcome='collision_on_approach', phase='push',
                   failure_class=failure_class('collision_on_approach'))
    result.attempts.append(stopped)      # a push that met an object on its way: no grasp
    result.summary = dict(result.summary,
                          grasp_attempts=result.summary['grasp_attempts'] + 2,
                          grasp_failures=result.summary['grasp_failures'] + 2)
    summary = summarise('empty-basket', 'fake', [result])
    assert summary['grasp_attempts'] == 4 and summary['grasp_failures'] == 2
    assert summary['grasp_success_rate'] == pytest.approx(2 / 4)
    assert summary['recovery_pushes'] == 2
    assert summary['pushes_followed_by_a_removal'] == 1
    assert summary['failure_causes']['recovery push (no feasible grasp)'] == 2
    assert summary['failure_causes']['collision'] == 0 and not summary['collisions_with']
    assert summary['grasp_success_rate_without_pushes'] == pytest.approx(1.0)
    from bin_picking.benchmarks import report
    summary['settings'] = dict(runs=1, objects=2, object_set='scripted', seed=0,
                               table_top=True, hand='pg70', camera='kinect', workers=1)
    text = report.markdown_report('empty-basket', [summary], {}, 1.0)
    assert '| grasp success rate, pushes left out | 100.0 % |' in text
    assert '/ followed by a removal | 2 / 1 |' in text


def test_single_object_success_rate(tmp_path):
    results = []
    for index, outcome in enumerate(['success', 'slipped', 'success']):
        result, _ = run_scripted(tmp_path, 'single-object', ['duck'], [outcome], 1, index)
        result.spec = dict(result.spec, single_object='duck' if index < 2 else 'cube')
        results.append(result)
    summary = summarise('single-object', 'fake', results)
    assert summary['success_rate'] == pytest.approx(2 / 3)
    assert summary['per_object_success'] == {'duck': {'trials': 2, 'successes': 1},
                                             'cube': {'trials': 1, 'successes': 1}}


def test_scene_specs_seeds_and_limits():
    specs = scene_specs('empty-basket', 'baseline', 3, 7, 10, 'default', False)
    assert [s.seed for s in specs] == [10, 11, 12]
    assert all(s.object_count == 7 and s.max_consecutive_failures == 8 for s in specs)
    pile = scene_specs('pile', 'haf', 2, 5, 0, 'default', True)
    assert all(s.max_consecutive_failures == 2 and s.table_top for s in pile)
    single = scene_specs('single-object', 'locomo', 5, 3, 0, 'primitives', True)
    names = sorted({s.single_object for s in single})
    assert len(single) == 15 and len(names) == 3
    assert all(s.max_attempts == 1 and s.object_count == 1 for s in single)
    assert len({s.seed for s in single}) == 15
    with pytest.raises(ValueError, match='unknown protocol'):
        scene_specs('heap', 'haf', 1, 1, 0, 'default', True)
    with pytest.raises(ValueError, match='at least 1'):
        scene_specs('pile', 'haf', 0, 5, 0, 'default', True)


def test_run_scenes_keeps_the_order_of_the_specs():
    specs = scene_specs('pile', 'baseline', 4, 5, 0, 'cube', True)

    def runner(spec):
        return None, f'scene {spec.index}'
    seen = []
    results = scenes.run_scenes(specs, 1, lambda d, t, r: seen.append(d), runner)
    assert [message for _, message in results] == [f'scene {i}' for i in range(4)]
    assert seen == [1, 2, 3, 4]


# --- real runs in the simulated cell (baseline planner, small scenes) ----------------------
def tiny_spec(tmp_path, index: int, seed: int) -> SceneSpec:
    return SceneSpec('empty-basket', 'baseline', index, seed, object_count=2,
                     object_set='cube', table_top=False, max_attempts=6,
                     log_directory=str(tmp_path / 'logs'))


def test_tiny_real_run_in_the_sim_cell(tmp_path):
    result = scenes.run_scene(tiny_spec(tmp_path, 0, 0))
    summary = result.summary
    assert len(result.objects_placed) == 2
    assert summary['ground_truth'] is True
    assert summary['grasp_attempts'] == len(result.attempts) <= 6
    removed_by_attempts = sum(len(a['held_objects']) for a in result.attempts
                              if a['outcome'] in ('success', 'multiple_objects'))
    assert summary['objects_removed'] == removed_by_attempts
    assert result.stop_reason in ('emptied', 'no_grasps', 'max_attempts',
                                  'max_consecutive_failures')
    assert summary['basket_emptied'] == (summary['objects_removed'] == 2)
    assert result.plan_calls and all(c['planner'] == 'baseline' for c in result.plan_calls)
    records = read_log(summary['log_file'])
    assert records[0]['type'] == 'run_start' and records[-1]['type'] == 'run_end'
    assert sum(r['type'] == 'attempt' for r in records) == summary['grasp_attempts']


def test_workers_give_the_same_results(tmp_path):
    specs = [tiny_spec(tmp_path / 'one', 0, 3), tiny_spec(tmp_path / 'one', 1, 4)]
    serial = scenes.run_scenes(specs, workers=1)
    parallel = scenes.run_scenes([replace(s, log_directory=str(tmp_path / 'two'))
                                  for s in specs], workers=2)
    for (a, _), (b, _) in zip(serial, parallel):
        first, second = a.comparable(), b.comparable()
        first['spec'].pop('log_directory')
        second['spec'].pop('log_directory')
        assert first == second


def test_bench_command_writes_json_markdown_and_png(tmp_path):
    from bin_picking.cli import main
    out = tmp_path / 'pile'
    code = main(['bench', 'pile', '--planner', 'baseline', '--runs', '1', '--objects', '2',
                 '--object-set', 'cube', '--out', str(out), '--quiet'])
    assert code == 0
    summary = json.loads((out / 'pile_baseline.json').read_text())
    for key in ('planner', 'runs', 'objects_total', 'objects_removed', 'baskets_emptied',
                'grasp_attempts', 'grasp_failures', 'first_try_successes', 'mean_planning_s',
                'declutter_rate', 'failure_causes', 'machine'):
        assert key in summary
    assert summary['planner'] == 'baseline' and summary['objects_total'] == 2
    assert '| declutter rate |' in (out / 'pile.md').read_text()
    assert (out / 'pile.png').read_bytes()[:4] == b'\x89PNG'


def test_unfinished_scene_causes(tmp_path):
    cause = summaries.unfinished_cause
    assert cause('no_grasps', NoGraspCause.PLANNER_FOUND_NONE) == 'planner found no grasp'
    assert cause('no_grasps', 'only_repeats') == \
        'no feasible grasp (only repeats of failed grasps)'
    assert cause('no_grasps', NoGraspCause.UNREACHABLE) == 'no feasible grasp (reachability)'
    assert cause('no_grasps', NoGraspCause.COLLISION) == 'no feasible grasp (collision check)'
    assert cause('max_attempts') == 'attempt limit'
    result, _ = run_scripted(tmp_path, 'pile', ['a', 'b'], ['slipped', 'slipped'], 2)
    summary = summarise('pile', 'fake', [result])
    assert summary['scenes_left_unfinished'] == {'failures in a row limit': 1}


def test_a_run_without_feasible_grasps_carries_its_cause(tmp_path):
    world = ScriptedWorld(['a'], [])
    settings = load_executive_settings(check_reachability=False, replan_captures=0)

    def refuse(grasp, perception):
        from bin_picking.outcomes import FeasibilityRejection
        return FeasibilityResult(False, None, 'unreachable: no IK', 1, 1,
                                 rejections=['unreachable: no IK'],
                                 rejection_kinds=[FeasibilityRejection.UNREACHABLE])
    spec = SceneSpec('pile', 'fake', 0, seed=0, object_count=1, object_set='scripted',
                     table_top=True)
    with AttemptLog(tmp_path / 'refused.jsonl') as log:
        loop = EmptyBasketLoop(settings, world.perceive, world.plan, refuse, world.execute,
                               log, identify=world.identify, truth=world.truth)
        run = loop.run(run_request('fake', 40, 2, 900.0))
    assert run.stop_reason == 'no_grasps' and run.no_grasp_cause is NoGraspCause.UNREACHABLE
    result = scene_result(spec, ['a'], run, loop.attempt_records, world.plan_calls)
    summary = summarise('pile', 'fake', [result])
    assert summary['scenes_left_unfinished'] == {'no feasible grasp (reachability)': 1}


def test_a_crashed_scene_is_counted_apart_and_strict_aborts(tmp_path, monkeypatch):
    def broken(spec):
        raise ZeroDivisionError('a bug in a core')
    monkeypatch.setattr(scenes, 'run_scene', broken)
    specs = scene_specs('pile', 'baseline', 2, 1, 0, 'cube', True)
    outcomes = scenes.run_scenes(specs, 1)
    crashed = [result for result, _ in outcomes]
    assert all(result.crashed for result in crashed)
    assert 'ZeroDivisionError: a bug in a core' in crashed[0].error
    assert 'Traceback' in crashed[0].error
    good, _ = run_scripted(tmp_path, 'pile', ['a'], ['success'], 2)
    summary = summarise('pile', 'baseline', crashed + [good])
    assert summary['scenes_crashed'] == 2 and summary['runs'] == 1
    assert summary['objects_total'] == 1 and summary['objects_removed'] == 1
    assert summary['crashed_scenes'][0]['seed'] == 0
    with pytest.raises(ZeroDivisionError):
        scenes.run_scenes(specs, 1, runner=scenes.run_job_strict)


def test_setting_overrides_are_parsed_and_validated():
    parsed = overrides.parse_overrides(['executive.hand_padding=0.003',
                                        'cell.basket_tilt=[0.1, 0.0]', 'detector.table_top=true'])
    assert parsed == (('executive', 'hand_padding', 0.003), ('cell', 'basket_tilt', (0.1, 0.0)),
                      ('detector', 'table_top', True))
    overrides.validate_overrides(parsed)
    with pytest.raises(ValueError, match='section.field=value'):
        overrides.parse_overrides(['hand_padding=0.003'])
    with pytest.raises(ValueError, match='unknown section'):
        overrides.parse_overrides(['robot.speed=1'])
    with pytest.raises(ValueError, match='no_such_field'):
        overrides.validate_overrides(overrides.parse_overrides(['executive.no_such_field=1']))
    with pytest.raises(ValueError, match='outside its range'):
        overrides.validate_overrides(overrides.parse_overrides(['executive.hand_padding=5']))


def test_table_obstacle_rejects_fingertips_below_the_table():
    from bin_picking.executive.feasibility import feasibility_from_settings
    from bin_picking.hand_geometry import hand_profile
    from bin_picking.outcomes import FeasibilityRejection
    hand = hand_profile('pg70')
    plain = feasibility_from_settings(
        load_executive_settings(check_reachability=False, table_obstacle=False), hand, None)
    aware = feasibility_from_settings(
        load_executive_settings(check_reachability=False, table_obstacle=True), hand, None)
    world = ScriptedWorld(['a'], [])
    perception = world.perceive()                   # a 4 cm cube on a table at z = 0

    def grasp_at(tcp_z: float) -> GraspCandidate:
        pose = grasp_pose((0.0, 0.0, tcp_z), (0, 0, -1), (1, 0, 0))
        return GraspCandidate(pose=pose, opening_width=0.06, score=1.0, planner='test',
                              finger_points=finger_points_of(pose, 0.04))
    low = grasp_at(hand.pad_length / 2 - 0.004)     # fingertips 4 mm into the table
    assert plain(low, perception).feasible          # the cloud alone does not see the table
    result = aware(low, perception)
    assert not result.feasible
    assert set(result.rejection_kinds) <= {FeasibilityRejection.COLLISION_TABLE,
                                           FeasibilityRejection.CLOSES_ON_BASKET}
    assert FeasibilityRejection.COLLISION_TABLE in result.rejection_kinds
    assert aware(grasp_at(0.025), perception).feasible


def test_collision_kinds_from_the_attempt_fields():
    kind = summaries.collision_kind
    assert kind(GraspPhase.APPROACH, ['random_urdfs/852']) == 'an object'
    assert kind('approach', ['random_urdfs/557', 'table']) == 'table'
    assert kind('approach', ['basket']) == 'basket'
    assert kind(GraspPhase.PRE_GRASP, ['basket', 'table']) == \
        'robot in collision at the pre-grasp pose'
    assert kind('', []) == 'unknown'


def test_grasps_that_close_on_the_basket_are_recognised():
    from bin_picking.hand_geometry import hand_profile
    from bin_picking.robot_driver.sim_cell import basket_of, load_cell_settings
    hand = hand_profile('pg70')
    basket = basket_of(load_cell_settings())
    rim = basket.rim_corners()
    wall_top = (rim[0] + rim[1]) / 2.0                  # middle of one rim edge
    inward = basket.pose[:3, 3] - wall_top
    inward[2] = 0.0
    inward /= np.linalg.norm(inward)
    across_wall = grasp_pose(wall_top - [0, 0, 0.01], (0, 0, -1), inward)
    assert scenes.closes_on_basket(across_wall, 0.06, hand, basket)
    centre = grasp_pose(basket.pose[:3, 3] + [0, 0, 0.05], (0, 0, -1), inward)
    assert not scenes.closes_on_basket(centre, 0.06, hand, basket)
