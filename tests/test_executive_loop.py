"""The executive's loop core with fake perceive/plan/execute (no ROS, no simulator).

A seeded toy world of boxes in a basket: perceive samples their top faces, the fake planner
proposes top-down grasps at their centres, the fake driver succeeds or fails by rule. The
feasibility check is the real one (python-fcl against the basket and the observed cloud).
"""
from __future__ import annotations

from dataclasses import replace
from typing import Dict, List

import numpy as np
import pytest

from bin_picking.basket_model import BasketModel
from bin_picking.executive.feasibility import feasibility_from_settings, FeasibilityResult
from bin_picking.executive.loop import DriverFailure, EmptyBasketLoop, ExecutionResult
from bin_picking.executive.loop import Perception, PlannerUnavailable, RunRequest
from bin_picking.planning import merge_ranked, PlanResult
from bin_picking.executive.records import AttemptLog, read_log
from bin_picking.executive.settings import load_executive_settings
from bin_picking.grasp import finger_points_of, grasp_pose
from bin_picking.grasp import GraspCandidate
from bin_picking.hand_geometry import hand_profile
from bin_picking.transforms import make_transform

BASKET = BasketModel(pose=make_transform(translation=(0.5, 0.0, 0.02)), inner_length=0.40,
                     inner_width=0.30, wall_height=0.12, wall_thickness=0.01)
HAND = hand_profile('pg70')


class ToyWorld:
    """Boxes (name, centre x y, half size, height) standing on the basket floor."""

    def __init__(self, count: int, seed: int, hard: Dict[str, int] = None) -> None:
        rng = np.random.default_rng(seed)
        self.objects = {}
        slots = [(-0.12, -0.08), (0.0, -0.08), (0.12, -0.08), (-0.12, 0.08), (0.0, 0.08),
                 (0.12, 0.08)]
        for index in range(count):
            x, y = slots[index]
            self.objects[f'obj{index}'] = dict(
                centre=np.array([0.5 + x + rng.uniform(-0.01, 0.01),
                                 y + rng.uniform(-0.01, 0.01)]),
                half=0.02, height=rng.uniform(0.04, 0.07))
        self.hard = dict(hard or {})      # name -> failures before it can be grasped
        self.executed: List[GraspCandidate] = []
        self.perceptions = 0
        self.rng = rng

    def perceive(self) -> Perception:
        self.perceptions += 1
        clouds = []
        floor = BASKET.pose[2, 3]
        for obj in self.objects.values():
            grid = np.linspace(-obj['half'], obj['half'], 9)
            gx, gy = np.meshgrid(grid, grid)
            top = np.column_stack([gx.ravel() + obj['centre'][0], gy.ravel() + obj['centre'][1],
                                   np.full(gx.size, floor + obj['height'])])
            clouds.append(top + self.rng.normal(0, 0.0005, top.shape))
        points = np.concatenate(clouds) if clouds else np.zeros((0, 3))
        return Perception(object_points=points, basket=BASKET, support_height=floor,
                          duration=0.001)

    def grasp_for(self, name: str, planner: str, score: float, shift=(0.0, 0.0),
                  roll: float = 0.0) -> GraspCandidate:
        obj = self.objects[name]
        centre = np.array([obj['centre'][0] + shift[0], obj['centre'][1] + shift[1],
                           BASKET.pose[2, 3] + obj['height'] - 0.015])
        closing = np.array([np.cos(roll), np.sin(roll), 0.0])
        pose = grasp_pose(centre, (0, 0, -1), closing)
        return GraspCandidate(pose=pose, opening_width=0.06, score=score, planner=planner,
                              finger_points=finger_points_of(pose, 0.04), roll=roll)

    def plan(self, planner: str, perception: Perception) -> PlanResult:
        grasps = [self.grasp_for(name, planner, 10.0 - i)
                  for i, name in enumerate(sorted(self.objects))]
        return PlanResult(planner, grasps, '' if grasps else 'no points', planning_time=0.01)

    def target_of(self, grasp: GraspCandidate) -> str:
        best, name = 1e9, ''
        for key, obj in self.objects.items():
            distance = np.linalg.norm(grasp.position[:2] - obj['centre'])
            if distance < best:
                best, name = distance, key
        return name if best < 0.015 else ''

    def execute(self, grasp: GraspCandidate) -> ExecutionResult:
        self.executed.append(grasp)
        name = self.target_of(grasp)
        if not name:
            return ExecutionResult('empty_grasp', [], 'closed on nothing', 0.01)
        if self.hard.get(name, 0) > 0:
            self.hard[name] -= 1
            return ExecutionResult('slipped', [], f'{name} slipped', 0.01)
        del self.objects[name]
        return ExecutionResult('success', [name], 'lifted', 0.01)


def toy_settings(**overrides):
    """The executive's defaults without the arm's reachability check: the toy world has no
    arm (its basket reaches to 0.3 m from the arm base, inside the iiwa's smallest reach)."""
    return load_executive_settings(**dict(dict(check_reachability=False), **overrides))


def make_loop(world: ToyWorld, tmp_path, settings=None, **kwargs):
    settings = settings or toy_settings()
    check = feasibility_from_settings(settings, HAND, reachable=None)
    log = AttemptLog.new_run(tmp_path)
    feedback: List[dict] = []
    loop = EmptyBasketLoop(settings, world.perceive, kwargs.pop('plan', world.plan), check,
                           kwargs.pop('execute', world.execute), log, feedback=feedback.append,
                           identify=lambda grasp, result: world.target_of(grasp), **kwargs)
    return loop, feedback


def push_loop(settings, perceive, plan, execute, push, tmp_path) -> EmptyBasketLoop:
    """A loop over the given stand-ins whose recovery stage pushes with ``push`` (no
    reachability check)."""
    from bin_picking.executive.recovery import recovery_stages
    feasibility = feasibility_from_settings(settings, HAND, reachable=None)
    return EmptyBasketLoop(settings, perceive, plan, feasibility, execute,
                           AttemptLog.new_run(tmp_path),
                           recovery=recovery_stages(settings, HAND, feasibility, push))


def request(settings=None, **overrides) -> RunRequest:
    """A goal for one planner unless given (the default planner is both since issue 14;
    these tests count the calls of one planner, both is asked for where it is tested)."""
    settings = settings or toy_settings()
    overrides.setdefault('planner', 'locomo')
    return RunRequest.from_goal(settings, **overrides)


def test_empties_the_basket_and_logs_every_attempt(tmp_path):
    world = ToyWorld(3, seed=1)
    seen_on_disk = []

    def execute(grasp):
        # the previous attempt must already be on disk when the next motion starts
        seen_on_disk.append(sum(1 for r in read_log(loop.log.path) if r['type'] == 'attempt'))
        return world.execute(grasp)

    loop, feedback = make_loop(world, tmp_path, execute=execute)
    result = loop.run(request(planner='locomo'))
    assert result.stop_reason == 'emptied', result.message
    assert result.summary.basket_emptied
    assert result.summary.objects_removed == 3 and result.summary.objects_initial == 3
    assert result.summary.grasp_attempts == 3 and result.summary.grasp_failures == 0
    assert result.summary.first_try_successes == 3
    assert seen_on_disk == [0, 1, 2]
    records = read_log(result.log_file)
    assert [r['type'] for r in records] == ['run_start'] + ['attempt'] * 3 + ['run_end']
    for record in records[1:4]:
        assert record['outcome'] == 'success' and record['planner'] == 'locomo'
        assert set(record['timings']) >= {'perceive', 'plan', 'check', 'execute', 'verify'}
        assert record['held_objects'] == [record['object_name']]
    assert [r['objects_seen_left'] for r in records[1:4]] == [2, 1, 0]
    assert [f['attempt'] for f in feedback] == [1, 2, 3]
    # an extra capture confirmed the empty basket
    assert world.perceptions == 1 + 3 + 1


def test_failing_grasp_is_not_repeated(tmp_path):
    world = ToyWorld(2, seed=2, hard={'obj0': 100})

    def plan(planner, perception):
        grasps = []
        for name in sorted(world.objects):
            grasps.append(world.grasp_for(name, planner, 10.0))
            grasps.append(world.grasp_for(name, planner, 9.0, shift=(0.005, 0.0),
                                          roll=np.radians(3)))     # the same grasp, really
            grasps.append(world.grasp_for(name, planner, 8.0, shift=(0.01, 0.0),
                                          roll=np.radians(90)))    # a different one
        return PlanResult(planner, grasps)

    # the memory alone (no second try after the removal of obj1)
    loop, _ = make_loop(world, tmp_path, settings=toy_settings(retry_after_removal=False),
                        plan=plan)
    result = loop.run(request(planner='haf'))
    failed = [g for g in world.executed if world.target_of(g) == 'obj0']
    # obj0 offered 3 grasps, two of them the same: exactly 2 distinct tries, then nothing
    assert len(failed) == 2
    assert abs(failed[0].closing_axis @ failed[1].closing_axis) < 0.2
    assert result.stop_reason == 'no_grasps'
    assert 'already failed' in result.message
    assert result.summary.objects_removed == 1
    assert result.summary.failures_per_object == {'obj0': 2, 'obj1': 0}
    assert result.summary.tries_per_object == {'obj0': 2, 'obj1': 1}


def test_memory_allows_retries_up_to_the_limit(tmp_path):
    settings = toy_settings(max_failures_per_grasp=3)
    world = ToyWorld(1, seed=3, hard={'obj0': 2})
    loop, _ = make_loop(world, tmp_path, settings=settings)
    result = loop.run(request(settings))
    assert result.stop_reason == 'emptied'
    assert [r['outcome'] for r in loop.attempt_records] == ['slipped', 'slipped', 'success']
    assert result.summary.first_try_successes == 0
    assert result.summary.failures_per_object == {'obj0': 2}


def test_consecutive_failures_limit(tmp_path):
    world = ToyWorld(1, seed=4, hard={'obj0': 100})
    counter = iter(range(1000))

    def plan(planner, perception):   # a fresh, different grasp on the object every time
        k = next(counter)
        return PlanResult(planner, [world.grasp_for('obj0', planner, 1.0,
                                                    roll=np.radians(30 * k))])

    # the limit itself (not the per-object cap, which would leave obj0 after 3 failures)
    settings = toy_settings(max_failures_per_object=0)
    loop, _ = make_loop(world, tmp_path, settings=settings, plan=plan)
    result = loop.run(request(settings, max_consecutive_failures=4))
    assert result.stop_reason == 'max_consecutive_failures'
    assert result.summary.grasp_attempts == 4 and result.summary.grasp_failures == 4
    assert not result.summary.basket_emptied


def test_attempt_and_time_limits(tmp_path):
    world = ToyWorld(5, seed=5)
    loop, _ = make_loop(world, tmp_path)
    result = loop.run(request(max_attempts=2))
    assert result.stop_reason == 'max_attempts' and result.summary.grasp_attempts == 2
    assert result.summary.objects_removed == 2

    now = [0.0]

    def clock():
        now[0] += 1.0
        return now[0]

    world = ToyWorld(5, seed=5)
    loop, _ = make_loop(world, tmp_path, clock=clock)
    result = loop.run(request(time_limit=12.0))
    assert result.stop_reason == 'time_limit'
    assert 0 < result.summary.grasp_attempts < 5


def test_no_grasps_stops_the_run(tmp_path):
    world = ToyWorld(2, seed=6)
    loop, _ = make_loop(world, tmp_path,
                        plan=lambda planner, p: PlanResult(planner, [], 'no grasp found'))
    result = loop.run(request())
    assert result.stop_reason == 'no_grasps' and 'no grasp found' in result.message
    assert result.summary.grasp_attempts == 0
    settings = toy_settings()
    assert world.perceptions == 1 + settings.replan_captures   # fresh captures first


def test_a_fresh_capture_is_tried_before_giving_up(tmp_path):
    world = ToyWorld(2, seed=6)
    calls = []

    def flaky_plan(planner, perception):   # nothing on the first capture (noise, occlusion)
        calls.append(world.perceptions)
        if len(calls) == 1:
            return PlanResult(planner, [], 'no grasp found')
        return world.plan(planner, perception)

    # without planning the clusters alone first (that would succeed on the same capture)
    settings = toy_settings(focus_max_clusters=0)
    loop, feedback = make_loop(world, tmp_path, settings=settings, plan=flaky_plan)
    result = loop.run(request(settings))
    assert result.stop_reason == 'emptied'
    assert calls[:2] == [1, 2]
    assert feedback[0]['outcome'] == 'no_grasp'


def test_cancel_stops_after_the_current_motion(tmp_path):
    world = ToyWorld(3, seed=7)
    loop, _ = make_loop(world, tmp_path, should_stop=lambda: len(world.executed) >= 1)
    result = loop.run(request())
    assert result.stop_reason == 'canceled'
    assert len(world.executed) == 1 and result.summary.grasp_attempts == 1
    assert read_log(result.log_file)[-1]['type'] == 'run_end'


def test_planner_down_falls_back_and_says_so(tmp_path):
    world = ToyWorld(2, seed=8)

    def plan(planner, perception):
        if planner == 'haf':
            raise PlannerUnavailable('/haf_grasp_planner/plan_grasps did not answer in 5 s')
        return world.plan(planner, perception)

    loop, feedback = make_loop(world, tmp_path, plan=plan)
    result = loop.run(request(planner='haf', allow_fallback=True))
    assert result.stop_reason == 'emptied'
    assert all(r['planner'] == 'locomo' for r in loop.attempt_records)
    outcomes = [f['outcome'] for f in feedback]
    assert 'planner_unavailable' in outcomes and 'planner_fallback' in outcomes
    assert any('did not answer' in f['reason'] for f in feedback)

    world = ToyWorld(2, seed=8)
    loop, feedback = make_loop(world, tmp_path, plan=plan)
    result = loop.run(request(planner='haf', allow_fallback=False))
    assert result.stop_reason == 'error' and 'fallback is not allowed' in result.message
    assert world.executed == []

    world = ToyWorld(2, seed=8)
    loop, feedback = make_loop(world, tmp_path, plan=plan)
    result = loop.run(request(planner='both', allow_fallback=True))
    assert result.stop_reason == 'emptied'
    assert {r['planner'] for r in loop.attempt_records} == {'locomo'}


def test_driver_dying_ends_the_run_with_the_log_intact(tmp_path):
    world = ToyWorld(3, seed=9)

    def execute(grasp):
        if len(world.executed) == 1:
            raise DriverFailure('/robot_driver/execute_grasp did not answer within 120 s')
        return world.execute(grasp)

    loop, _ = make_loop(world, tmp_path, execute=execute)
    result = loop.run(request())
    assert result.stop_reason == 'error' and 'execute_grasp did not answer' in result.message
    records = read_log(result.log_file)
    assert [r['type'] for r in records] == ['run_start', 'attempt', 'event', 'run_end']
    assert records[1]['outcome'] == 'success'
    assert result.summary.objects_removed == 1


def test_both_planners_are_merged_and_re_ranked():
    world = ToyWorld(3, seed=10)
    haf = PlanResult('haf', [world.grasp_for(n, 'haf', s) for n, s in
                             (('obj0', 40.0), ('obj1', 38.0), ('obj2', 5.0))])
    locomo = PlanResult('locomo', [world.grasp_for(n, 'locomo', s) for n, s in
                                   (('obj2', 0.9), ('obj1', 0.2))])
    merged = merge_ranked([haf, locomo])
    assert len(merged) == 5
    assert [(g.planner, round(g.score, 1)) for g in merged[:2]] == [('haf', 40.0),
                                                                    ('locomo', 0.9)]
    values = [g.details['merged_score'] for g in merged]
    assert values == sorted(values, reverse=True) and 0 <= min(values) and max(values) <= 1
    assert merged[-1].planner == 'haf' and merged[-1].score == 5.0
    # equal merged scores: the planner that failed less in this run goes first
    tied = [PlanResult('haf', [world.grasp_for('obj0', 'haf', 40.0)]),
            PlanResult('locomo', [world.grasp_for('obj1', 'locomo', 0.9)])]
    assert [g.planner for g in merge_ranked(tied)] == ['haf', 'locomo']
    assert [g.planner for g in merge_ranked(tied, {'haf': 2})] == ['locomo', 'haf']
    both_failed = merge_ranked(tied, {'haf': 1, 'locomo': 1})
    assert [g.planner for g in both_failed] == ['haf', 'locomo']


def test_infeasible_hypothesis_is_varied_before_it_is_dropped(tmp_path):
    world = ToyWorld(1, seed=11)
    settings = toy_settings(check_reachability=True, reachability='driver')
    calls = []

    def reachable(pose, opening, distance):
        calls.append(pose)
        # the "arm" only reaches grasps rolled by at least 3 degrees from the x axis
        roll = np.degrees(np.arctan2(pose[1, 1], pose[0, 1]))
        return abs(roll) >= 3.0, 'no IK solution'

    check = feasibility_from_settings(settings, HAND, reachable)
    perception = world.perceive()
    result = check(world.grasp_for('obj0', 'haf', 1.0), perception)
    assert result.feasible and result.reason.startswith('feasible after varying')
    about_x, about_y, roll = result.offset
    assert abs(np.degrees(roll)) <= 7.5 + 1e-9 and abs(np.degrees(roll)) >= 3.7
    assert np.degrees(np.hypot(about_x, about_y)) <= 10 * np.sqrt(2) + 1e-9
    assert result.grasp.details['perturbation'] == pytest.approx(list(result.offset))
    assert np.allclose(result.grasp.position, world.grasp_for('obj0', 'haf', 1).position)
    assert 2 <= len(calls) <= settings.max_reachability_checks

    never = feasibility_from_settings(settings, HAND, lambda *a: (False, 'no IK solution'))
    result = never(world.grasp_for('obj0', 'haf', 1.0), perception)
    assert not result.feasible and 'unreachable' in result.reason
    assert result.reachability_checks == settings.max_reachability_checks

    # the loop drops an infeasible hypothesis and executes the next one
    world = ToyWorld(2, seed=12)
    blocked_name = sorted(world.objects)[0]

    def check_fn(grasp, perception):
        if world.target_of(grasp) == blocked_name:
            return FeasibilityResult(False, None, 'collision (palm hits basket:wall_x_neg)')
        return FeasibilityResult(True, grasp, 'feasible')

    loop = EmptyBasketLoop(settings, world.perceive, world.plan, check_fn, world.execute,
                           AttemptLog.new_run(tmp_path))
    result = loop.run(request())
    assert result.stop_reason == 'no_grasps'
    assert 'palm hits basket' in result.message
    assert len(world.executed) == 1
    assert result.summary.objects_removed == 1


def test_bad_goal_values_are_refused():
    settings = toy_settings()
    with pytest.raises(ValueError, match='unknown planner'):
        RunRequest.from_goal(settings, planner='gpd')
    with pytest.raises(ValueError, match='>= 0'):
        RunRequest.from_goal(settings, time_limit=-1.0)
    filled = RunRequest.from_goal(settings, planner='both', max_attempts=3)
    assert filled.max_attempts == 3
    assert filled.max_consecutive_failures == settings.max_consecutive_failures
    assert replace(filled, planner='haf').planner == 'haf'


def test_both_planners_are_asked_at_the_same_time(tmp_path):
    import time as time_module
    world = ToyWorld(1, seed=13)

    def slow_plan(planner, perception):
        time_module.sleep(0.3)
        return world.plan(planner, perception)

    loop, _ = make_loop(world, tmp_path, plan=slow_plan)
    result = loop.run(request(planner='both'))
    assert result.stop_reason == 'emptied'
    record = loop.attempt_records[0]
    assert 0.3 <= record['timings']['plan'] < 0.55
    assert set(record['timings']['planner_core']) == {'haf', 'locomo'}


def test_both_ranks_by_the_chance_of_holding_in_the_basket(tmp_path):
    """Issue 14, session 7: by default `both` ranks the two planners' grasps by the chance
    that they hold in the basket (merge_haf_calibration / merge_locomo_calibration, fitted
    on household-train basket runs, docs/executive.md), not by relative score and rank,
    which put HAF's best first as often as LoCoMo's. A LoCoMo grasp of a usual score (0.15)
    goes before a HAF grasp of HAF's median score (0.5), a weak LoCoMo grasp (0.03) after
    it. (The plain merge: HAF's 0.5 and LoCoMo's 0.15 tie at 1.0 and HAF goes first.)"""
    world = ToyWorld(3, seed=3)
    scores = {'haf': {'obj0': 0.5}, 'locomo': {'obj1': 0.15, 'obj2': 0.03}}

    def plan(planner, perception):
        return PlanResult(planner, [world.grasp_for(name, planner, score)
                                    for name, score in scores[planner].items()
                                    if name in world.objects])

    # session 7's score-only calibration (the default from session 8 also weighs features:
    # test_both_weighs_hafs_pad_contact_and_locomos_contact_width)
    settings = toy_settings(merge_haf_calibration=[-0.4894, 1.7832],
                            merge_locomo_calibration=[-1.6215, 26.1226],
                            merge_haf_features=[], merge_locomo_features=[])
    loop, _ = make_loop(world, tmp_path, settings=settings, plan=plan)
    result = loop.run(request(settings, planner='both'))
    assert result.stop_reason == 'emptied', result.message
    assert [(r['planner'], r['object_name']) for r in loop.attempt_records] == [
        ('locomo', 'obj1'), ('haf', 'obj0'), ('locomo', 'obj2')]
    merged = [r['merged_score'] for r in loop.attempt_records]
    assert 0.0 < merged[2] < merged[1] < merged[0] <= 1.0


def test_after_a_failure_another_object_goes_first_then_another_roll(tmp_path):
    """Issue 14: no near-identical retry on the object that just failed while other
    objects or other rolls are left (the planner ranks obj0's grasps first throughout)."""
    world = ToyWorld(2, seed=2, hard={'obj0': 1})

    def plan(planner, perception):
        grasps = []
        for name in sorted(world.objects):
            grasps.append(world.grasp_for(name, planner, 10.0))
            grasps.append(world.grasp_for(name, planner, 9.5,
                                          roll=np.radians(25)))     # not blocked, but close
            grasps.append(world.grasp_for(name, planner, 5.0, roll=np.radians(90)))
        grasps.sort(key=lambda g: -g.score)
        return PlanResult(planner, grasps)

    loop, _ = make_loop(world, tmp_path, plan=plan)
    result = loop.run(request(planner='haf'))
    assert result.stop_reason == 'emptied', result.message
    sequence = [(world_name, round(float(np.degrees(g.roll)))) for world_name, g in
                zip([r['object_name'] for r in loop.attempt_records], world.executed)]
    # obj0 fails; obj1 next (other object); then obj0 again, at its other roll
    assert sequence == [('obj0', 0), ('obj1', 0), ('obj0', 90)]


class TopOnlyPlanner:
    """A planner that ranks the whole cloud and returns only its best grasp: the tallest
    object seen in the cloud it is given (as HAF's and LoCoMo's short lists do when one
    object dominates them)."""

    def __init__(self, world: ToyWorld) -> None:
        self.world = world
        self.clouds: List[int] = []

    def __call__(self, planner: str, perception: Perception) -> PlanResult:
        points = perception.object_points
        self.clouds.append(len(points))
        seen = [name for name, obj in self.world.objects.items()
                if np.any(np.max(np.abs(points[:, :2] - obj['centre']), axis=1)
                          <= obj['half'] + 0.002)]
        if not seen:
            return PlanResult(planner, [], 'no points', planning_time=0.01)
        tallest = max(seen, key=lambda name: self.world.objects[name]['height'])
        return PlanResult(planner, [self.world.grasp_for(tallest, planner, 1.0)], '',
                          planning_time=0.01)


@pytest.mark.parametrize('focus', [0, 4])
def test_objects_the_planners_leave_off_their_list_are_planned_alone(tmp_path, focus):
    """Issue 14 (household-train basket, seed 101): the planners' short list held only the
    object that had failed, and the run ended with four objects left. With
    focus_max_clusters the loop plans each object cluster alone and takes the others."""
    world = ToyWorld(3, seed=4)
    tallest = max(world.objects, key=lambda name: world.objects[name]['height'])
    world.hard = {tallest: 100}                  # never held
    planner = TopOnlyPlanner(world)
    settings = toy_settings(focus_max_clusters=focus, max_recoveries=0,
                            retry_after_removal=False)
    loop, feedback = make_loop(world, tmp_path, settings=settings, plan=planner)
    result = loop.run(request(settings))
    assert result.stop_reason == 'no_grasps', result.message
    if focus == 0:          # the old loop: the repeat is blocked, nothing else is proposed
        assert result.summary.objects_removed == 0
        assert set(world.objects) == {'obj0', 'obj1', 'obj2'}
        return
    assert set(world.objects) == {tallest}, result.message
    assert result.summary.objects_removed == 2
    assert result.summary.grasp_failures == 1           # the one failure, never repeated
    assert min(planner.clouds) < max(planner.clouds)    # clusters were planned alone
    records = [r for r in read_log(loop.log.path) if r['type'] == 'attempt']
    assert all(r['feasibility']['focused_points'] > 0 for r in records[1:])
    events = [r['event'] for r in read_log(loop.log.path) if r['type'] == 'event']
    assert 'focused_plan' in events


@pytest.mark.parametrize('radius', [0.0, 0.2])
def test_objects_lying_at_the_drop_off_are_not_picked_again(tmp_path, radius):
    """Household-train pile (seed 103): a removed object bounced from the drop-off into the
    camera's view and the loop failed on it twice. Points within drop_off_ignore_radius of
    the drop-off are left out of every perception, so the run ends emptied."""
    world = ToyWorld(1, seed=2)
    floor = BASKET.pose[2, 3]
    settings = toy_settings(drop_off_ignore_radius=radius, max_recoveries=0)
    drop = np.asarray(settings.motion_drop_off_position)[:2] + [0.03, 0.02]
    grid = np.linspace(-0.02, 0.02, 9)
    gx, gy = np.meshgrid(grid, grid)
    removed_object = np.column_stack([gx.ravel() + drop[0], gy.ravel() + drop[1],
                                      np.full(gx.size, floor + 0.03)])
    planned_near_drop = []

    def perceive():
        seen = world.perceive()
        return Perception(object_points=np.vstack([seen.object_points, removed_object]),
                          basket=None, support_height=floor, duration=0.001)

    def plan(planner, perception):
        near = np.linalg.norm(perception.object_points[:, :2] - drop, axis=1) < 0.05
        planned_near_drop.append(bool(near.any()))
        return world.plan(planner, perception)

    loop = EmptyBasketLoop(settings, perceive, plan,
                           feasibility_from_settings(settings, HAND, reachable=None),
                           world.execute, AttemptLog.new_run(tmp_path))
    result = loop.run(request(settings))
    assert result.summary.objects_removed == 1
    if radius == 0.0:       # the removed object's points keep the run going
        assert result.stop_reason == 'no_grasps' and all(planned_near_drop)
    else:
        assert result.stop_reason == 'emptied', result.message
        assert not any(planned_near_drop)
        assert result.summary.objects_initial == 1


@pytest.mark.parametrize('retry', [False, True])
def test_a_failed_grasp_is_tried_again_once_the_pile_has_changed(tmp_path, retry):
    """Household-train basket (seed 101): a grasp slipped, a neighbour was then removed,
    and the run ended on the blocked repeat. With retry_after_removal the failure from
    before the removal no longer blocks; a second failure would."""
    world = ToyWorld(2, seed=8)
    first, second = sorted(world.objects)
    world.hard = {first: 1}                      # fails once, then holds

    def plan(planner, perception):               # the first object's one grasp, first
        return world.plan(planner, perception)

    settings = toy_settings(retry_after_removal=retry, max_recoveries=0)
    loop, feedback = make_loop(world, tmp_path, settings=settings, plan=plan)
    result = loop.run(request(settings))
    outcomes = [r['outcome'] for r in read_log(loop.log.path) if r['type'] == 'attempt']
    assert outcomes[:2] == ['slipped', 'success']
    if not retry:
        assert result.stop_reason == 'no_grasps' and set(world.objects) == {first}
        return
    assert result.stop_reason == 'emptied', result.message
    assert outcomes == ['slipped', 'success', 'success']
    events = [r['event'] for r in read_log(loop.log.path) if r['type'] == 'event']
    assert 'retry_after_removal' in events


def test_a_retry_that_fails_again_blocks_for_good(tmp_path):
    world = ToyWorld(2, seed=8)
    first, second = sorted(world.objects)
    world.hard = {first: 100}                    # never held
    settings = toy_settings(max_recoveries=0)
    loop, feedback = make_loop(world, tmp_path, settings=settings)
    result = loop.run(request(settings))
    outcomes = [r['outcome'] for r in read_log(loop.log.path) if r['type'] == 'attempt']
    assert outcomes == ['slipped', 'success', 'slipped'], outcomes
    assert result.stop_reason == 'no_grasps'


@pytest.mark.parametrize('per_object', [0, 3])
def test_an_object_that_keeps_failing_is_left_after_a_few_tries(tmp_path, per_object):
    """Household-train basket, HAF (seed 201): one rod slipped 7 times in 8 attempts, each
    grasp a little different (another roll), so the memory of exact repeats never blocked
    it. With max_failures_per_object 3 the rod is left after 3 failures (until an object
    is removed)."""
    world = ToyWorld(1, seed=9)
    name = next(iter(world.objects))
    world.hard = {name: 100}
    calls = []

    def plan(planner, perception):              # another roll every time (0.37 rad apart)
        calls.append(1)
        return PlanResult(planner, [world.grasp_for(name, planner, 1.0,
                                                    roll=0.37 * len(calls))])

    settings = toy_settings(max_failures_per_object=per_object, max_recoveries=0)
    loop, feedback = make_loop(world, tmp_path, settings=settings, plan=plan)
    result = loop.run(request(settings))
    if per_object == 0:     # tried until the consecutive-failure limit
        assert result.stop_reason == 'max_consecutive_failures'
        assert result.summary.grasp_failures == settings.max_consecutive_failures
    else:
        assert result.stop_reason == 'no_grasps', result.message
        assert result.summary.grasp_failures == 3
        assert 'already failed' in result.message


def _two_objects_scene(tmp_path, hard_along, soft_x: float, box_slips: int = 0):
    """A bar (16 x 4 cm, a bowl's rim stands for it) whose grasps all slip, at 5-15 cm apart
    along it, and a 6 x 4 cm box from ``soft_x`` - 1.5 cm whose grasp at ``soft_x`` holds;
    the bar's grasp ranks first in every plan; the box's first ``box_slips`` grasps slip.
    Returns the executed grasps' x, the run's result and the settings."""
    floor = BASKET.pose[2, 3]
    xs, ys = np.meshgrid(np.linspace(-0.08, 0.08, 41), np.linspace(-0.02, 0.02, 11))
    bar = np.column_stack([xs.ravel() + 0.5, ys.ravel(), np.full(xs.size, floor + 0.05)])
    bx, by = np.meshgrid(np.linspace(-0.03, 0.03, 16), np.linspace(-0.02, 0.02, 11))
    box = np.column_stack([bx.ravel() + soft_x + 0.015, by.ravel(),
                           np.full(bx.size, floor + 0.05)])
    state = dict(box_left=True, box_slips=box_slips)
    executed = []

    def perceive():
        points = np.concatenate([bar, box]) if state['box_left'] else bar.copy()
        return Perception(object_points=points, basket=BASKET, support_height=floor,
                          duration=0.001)

    def pose_at(x):
        return grasp_pose((x, 0.0, floor + 0.035), (0, 0, -1), (0, 1, 0))

    def plan(planner, perception):
        x = 0.5 + hard_along[len(executed) % len(hard_along)]
        grasps = [GraspCandidate(pose=pose_at(x), opening_width=0.06, score=1.0,
                                 planner=planner, finger_points=finger_points_of(pose_at(x),
                                                                                 0.04))]
        if state['box_left']:
            # another place on the box after each of its slips (beyond failure_radius)
            box_pose = pose_at(soft_x + 0.016 * (box_slips - state['box_slips']))
            grasps.append(GraspCandidate(pose=box_pose, opening_width=0.06, score=0.5,
                                         planner=planner,
                                         finger_points=finger_points_of(box_pose, 0.04)))
        return PlanResult(planner, grasps)

    def execute(grasp):
        executed.append(float(grasp.pose[0, 3]))
        on_box = grasp.pose[0, 3] > soft_x - 1e-6
        if on_box and state['box_slips'] > 0:
            state['box_slips'] -= 1
        elif on_box:
            state['box_left'] = False
            return ExecutionResult('success', ['box'], 'held', 0.01)
        return ExecutionResult('slipped', [], 'slipped', 0.01)

    settings = toy_settings(max_recoveries=0)
    loop = EmptyBasketLoop(settings, perceive, plan,
                           feasibility_from_settings(settings, HAND, reachable=None),
                           execute, AttemptLog.new_run(tmp_path))
    return executed, loop.run(request(settings)), settings


def test_failures_along_a_large_object_count_for_that_object(tmp_path):
    """Household-train HAF basket (seed 200): grasps on a bowl's rim failed 8 times, the TCPs
    5-15 cm apart, so no radius around one failure covered the next. Failures in the same
    object cluster count together: after max_failures_per_object of them the cluster's
    grasps go after every other object's (here a box 4 cm from the bar, ranked lower)."""
    along = [-0.06, 0.0, 0.06, -0.03, 0.03, -0.07, 0.07, 0.015, -0.015, 0.045]
    executed, result, settings = _two_objects_scene(tmp_path, along, 0.63)
    limit = settings.max_failures_per_object
    assert limit == 3
    assert executed[limit] == pytest.approx(0.63), executed      # the box, then the bar
    assert all(x < 0.6 for x in executed[:limit])


def test_objects_that_touch_are_not_blocked_by_each_other(tmp_path):
    """Two objects touching (5 mm apart) make one cluster: three failures in it (one on the
    bar, two on the box 1.6 cm apart) must not block the box, whose next grasp holds (the review of
    max_failures_per_object found that they did: the run stopped with no_grasps and the
    box left)."""
    along = [-0.004, 0.0, 0.004]               # one spot of the bar
    executed, result, settings = _two_objects_scene(tmp_path, along, 0.600, box_slips=2)
    assert result.summary.objects_removed == 1, (executed, result.message)


# --- session 5: the other planner first; a push instead of a fourth grasp on one object ---
@pytest.mark.parametrize('other_first', [False, True])
def test_both_tries_the_other_planners_grasp_on_an_object_that_just_failed(
        tmp_path, other_first):
    """Issue 14 item 4 ("other roll, other planner"): a LoCoMo grasp on obj0 slips; LoCoMo's
    other roll of it ranks above HAF's grasp of it in the merge. With
    failure_other_planner_first the HAF grasp goes first (without, LoCoMo's other roll)."""
    world = ToyWorld(1, seed=2, hard={'obj0': 1})
    floor = BASKET.pose[2, 3]
    wall = grasp_pose((0.5 + 0.2, 0.1, floor + 0.05), (0, 0, -1), (0, 1, 0))

    def plan(planner, perception):
        if planner == 'haf':        # its best is in the wall (refused), then obj0
            grasps = [GraspCandidate(pose=wall, opening_width=0.06, score=10.0,
                                     planner='haf', finger_points=finger_points_of(wall, 0.04)),
                      world.grasp_for('obj0', 'haf', 1.0, roll=np.radians(45))]
        else:
            grasps = [world.grasp_for('obj0', 'locomo', 1.0),
                      world.grasp_for('obj0', 'locomo', 0.99, roll=np.radians(90))]
            for grasp in grasps:    # a usual width: the merge (session 8) weighs it
                grasp.details = dict(contact_width=0.04)
        return PlanResult(planner, [g for g in grasps if world.objects])

    settings = toy_settings(failure_other_planner_first=other_first, max_recoveries=0)
    loop, _ = make_loop(world, tmp_path, settings=settings, plan=plan)
    result = loop.run(request(settings, planner='both'))
    assert result.stop_reason == 'emptied', result.message
    planners = [r['planner'] for r in loop.attempt_records]
    assert planners == ['locomo', 'haf' if other_first else 'locomo'], planners


def _bar_scene(tmp_path, settings):
    """A bar (16 x 4 cm) in the middle of the basket whose grasps, 5-15 cm apart along it
    (a bowl's rim stands for it: beyond failure_near_radius, in one cluster), all slip
    until the bar has been pushed; then a grasp holds. The push stages are the real design
    and checks on the cloud; the push execution is the toy's (it disturbs the bar)."""
    floor = BASKET.pose[2, 3]
    xs, ys = np.meshgrid(np.linspace(-0.08, 0.08, 41), np.linspace(-0.02, 0.02, 11))
    bar = np.column_stack([xs.ravel() + 0.5, ys.ravel(), np.full(xs.size, floor + 0.05)])
    along = [-0.06, 0.0, 0.06, -0.03, 0.03, -0.07, 0.07, 0.015, -0.015, 0.045]
    state = dict(present=True, pushed=0, tries=0)

    def perceive():
        return Perception(object_points=bar.copy() if state['present'] else np.zeros((0, 3)),
                          basket=BASKET, support_height=floor, duration=0.001)

    def plan(planner, perception):
        if not state['present']:
            return PlanResult(planner, [], 'no points')
        x = 0.5 + along[state['tries'] % len(along)]
        pose = grasp_pose((x, 0.0, floor + 0.035), (0, 0, -1), (0, 1, 0))
        return PlanResult(planner, [GraspCandidate(pose=pose, opening_width=0.06, score=1.0,
                                                   planner=planner,
                                                   finger_points=finger_points_of(pose,
                                                                                  0.04))])

    def execute(grasp):
        state['tries'] += 1
        if state['pushed']:
            state['present'] = False
            return ExecutionResult('success', ['bar'], 'held', 0.01)
        return ExecutionResult('slipped', [], 'slipped', 0.01)

    def push(candidate):
        state['pushed'] += 1
        return ExecutionResult('pushed', [], 'pushed: bar', 0.01, touched_objects=['bar'])

    loop = push_loop(settings, perceive, plan, execute, push, tmp_path)
    return loop.run(request(settings)), loop, state


def test_an_object_that_failed_three_times_is_pushed_before_a_fourth_grasp(tmp_path):
    """Household-train HAF basket: one object failed 26 of 28 times across runs, the runs
    ended at 8 failures in a row (its grasps spread over a large object, so none was
    blocked: the cluster only goes last, and nothing else was left). With
    push_after_object_failures 3 the loop pushes it after its third failure (a disturbance
    changes its pose; the push is an attempt) and the next grasp holds here; without it the
    bar is grasped again until its grasps come within failure_near_radius of 3 failures."""
    settings = toy_settings(push_after_object_failures=0, replan_captures=0)
    result, loop, state = _bar_scene(tmp_path / 'off', settings)
    outcomes = [r['outcome'] for r in loop.attempt_records]
    assert outcomes[:5] == ['slipped'] * 5, outcomes    # a 4th and 5th grasp on the bar
    settings = toy_settings(push_after_object_failures=3, replan_captures=0)
    result, loop, state = _bar_scene(tmp_path / 'on', settings)
    assert result.stop_reason == 'emptied', result.message
    outcomes = [r['outcome'] for r in loop.attempt_records]
    assert outcomes == ['slipped'] * 3 + ['pushed', 'success'], outcomes
    push = loop.attempt_records[3]
    assert push['kind'] == 'push' and push['trigger'] == 'object_failures'
    assert np.linalg.norm(np.array(push['push']['cluster_centroid'])[:2] - [0.5, 0.0]) < 0.01
    assert result.summary.grasp_attempts == 5


@pytest.mark.parametrize('other_first', [False, True])
def test_both_sends_a_planner_that_failed_on_an_object_after_the_other_on_it(
        tmp_path, other_first):
    """Household-train both, seed 502: five HAF grasps on one compound slipped in a row,
    each new one more than failure_near_radius from the failures (so not a retry by the
    memory's tiers) and ranked above LoCoMo's grasp on it, which took it at last. With
    failure_other_planner_first the planner that failed on the object (its cluster) goes
    after the other one there. (The plain merge, which ranks HAF's grasp first here: the
    calibrated default of session 7 would rank LoCoMo's first and test nothing.)"""
    floor = BASKET.pose[2, 3]
    xs, ys = np.meshgrid(np.linspace(-0.08, 0.08, 41), np.linspace(-0.02, 0.02, 11))
    bar = np.column_stack([xs.ravel() + 0.5, ys.ravel(), np.full(xs.size, floor + 0.05)])
    along = [-0.06, 0.0, 0.06, -0.03, 0.03]
    state = dict(present=True, haf_tries=0)
    wall = grasp_pose((0.5 + 0.2, 0.1, floor + 0.05), (0, 0, -1), (0, 1, 0))

    def candidate(pose, score, planner):
        return GraspCandidate(pose=pose, opening_width=0.06, score=score, planner=planner,
                              finger_points=finger_points_of(pose, 0.04))

    def perceive():
        return Perception(object_points=bar.copy() if state['present'] else np.zeros((0, 3)),
                          basket=BASKET, support_height=floor, duration=0.001)

    def plan(planner, perception):
        if not state['present']:
            return PlanResult(planner, [], 'no points')
        if planner == 'haf':
            x = 0.5 + along[state['haf_tries'] % len(along)]
            return PlanResult(planner, [candidate(grasp_pose((x, 0.0, floor + 0.035),
                                                             (0, 0, -1), (0, 1, 0)), 1.0,
                                                  'haf')])
        pose = grasp_pose((0.57, 0.0, floor + 0.035), (0, 0, -1), (0, 1, 0))
        return PlanResult(planner, [candidate(wall, 10.0, 'locomo'),      # refused
                                    candidate(pose, 1.0, 'locomo')])

    def execute(grasp):
        if grasp.planner == 'haf':
            state['haf_tries'] += 1
            return ExecutionResult('slipped', [], 'slipped', 0.01)
        state['present'] = False
        return ExecutionResult('success', ['bar'], 'held', 0.01)

    settings = toy_settings(failure_other_planner_first=other_first, max_recoveries=0,
                            replan_captures=0, merge_haf_calibration=[0.0, 0.0])
    loop = EmptyBasketLoop(settings, perceive, plan,
                           feasibility_from_settings(settings, HAND, reachable=None),
                           execute, AttemptLog.new_run(tmp_path))
    result = loop.run(request(settings, planner='both'))
    planners = [r['planner'] for r in loop.attempt_records]
    if other_first:
        assert planners == ['haf', 'locomo'], planners
        assert result.stop_reason == 'emptied'
    else:
        assert planners[:3] == ['haf', 'haf', 'haf'], planners


# --- session 6: a push forgets only the pushed cluster's failures; the push trigger counts
# --- the failures on the grasp's own object, of every planner ---
def _boxes_scene(tmp_path, settings, boxes, plan_grasps, grasp_holds, planner='locomo'):
    """Boxes (name -> centre x, y, half size x, y, m) 5 cm tall on the basket floor; the
    fake planner proposes ``plan_grasps(state)`` -> [(planner, name, dx, roll, score)]
    (a top-down grasp dx m along x from the box's centre); ``grasp_holds(state, name,
    planner)`` says whether a grasp on ``name`` holds. The push stages are the real design
    and checks on the cloud; the push execution is the toy's (it records the pushed
    cluster's centroid in ``state['pushed']``). Returns (result, loop, state)."""
    floor = BASKET.pose[2, 3]
    state = dict(present=set(boxes), executed=[], pushed=[], tries={})

    def top(name):
        x, y, hx, hy = boxes[name]
        gx, gy = np.meshgrid(np.linspace(x - hx, x + hx, int(hx * 500) + 1),
                             np.linspace(y - hy, y + hy, int(hy * 500) + 1))
        return np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, floor + 0.05)])

    def perceive():
        clouds = [top(name) for name in sorted(state['present'])]
        return Perception(object_points=np.concatenate(clouds) if clouds
                          else np.zeros((0, 3)), basket=BASKET, support_height=floor,
                          duration=0.001)

    def plan(which, perception):
        grasps = []
        for owner, name, dx, roll, score in plan_grasps(state):
            if owner != which or name not in state['present']:
                continue
            x, y = boxes[name][:2]
            pose = grasp_pose((x + dx, y, floor + 0.035), (0, 0, -1),
                              (np.sin(roll), np.cos(roll), 0.0))
            grasp = GraspCandidate(pose=pose, opening_width=0.06, score=score, planner=which,
                                   finger_points=finger_points_of(pose, 0.04), roll=roll)
            grasp.details['object'] = name
            grasps.append(grasp)
        return PlanResult(which, grasps, '' if grasps else 'nothing')

    def execute(grasp):
        names = [n for n in state['present']
                 if abs(grasp.position[0] - boxes[n][0]) <= boxes[n][2] + 0.005
                 and abs(grasp.position[1] - boxes[n][1]) <= boxes[n][3] + 0.005]
        name = names[0] if names else ''
        state['executed'].append(name)
        state['tries'][(name, grasp.planner)] = state['tries'].get((name, grasp.planner), 0) + 1
        if name and grasp_holds(state, name, grasp.planner):
            state['present'].discard(name)
            return ExecutionResult('success', [name], 'held', 0.01)
        return ExecutionResult('slipped', [], 'slipped', 0.01)

    def push(candidate):
        state['pushed'].append(np.asarray(candidate.cluster_centroid)[:2].copy())
        state['executed'].append('push')
        return ExecutionResult('pushed', [], 'pushed', 0.01)

    loop = push_loop(settings, perceive, plan, execute, push, tmp_path)
    return loop.run(request(settings, planner=planner)), loop, state


def _no_repeat(k):
    """(dx m, roll rad) of the k-th grasp on a box: none repeats an earlier one (farther
    than failure_radius or failure_angle), all lie within failure_near_radius."""
    return ((-0.016, 0.0, 0.016)[k], 0.0) if k < 3 else (0.0, 0.5 * (k - 2))


def test_a_push_forgets_the_failures_on_the_pushed_object_only(tmp_path):
    """Review finding (session 5): after a push every object's failures were forgotten
    (``since = max(last removal, last push)``), so an object that had failed 3 times (and
    was skipped for it) was grasped again right after a push of another object. Here box
    a slips at every grasp; box b (nearer a wall) slips until it has been pushed. After
    a's 3 failures and b's 3 (both skipped for it: no feasible grasp) b is pushed, and the
    next grasp is b's (a's failures still count), not a 4th on a."""
    boxes = dict(a=(0.40, 0.0, 0.03, 0.02), b=(0.62, 0.0, 0.03, 0.02))

    def plan_grasps(state):
        k_a = state['tries'].get(('a', 'locomo'), 0)
        k_b = state['tries'].get(('b', 'locomo'), 0)
        grasps = [('locomo', 'a') + _no_repeat(k_a) + (2.0,)]
        if k_a >= 3:        # the planner offers b only once a has failed 3 times
            grasps.append(('locomo', 'b') + _no_repeat(k_b) + (1.0,))
        return grasps

    def holds(state, name, planner):
        return name == 'b' and bool(state['pushed'])

    settings = toy_settings(replan_captures=0, failure_other_planner_first=False)
    result, loop, state = _boxes_scene(tmp_path, settings, boxes, plan_grasps, holds)
    executed = state['executed']
    assert executed[:7] == ['a'] * 3 + ['b'] * 3 + ['push'], executed
    assert np.linalg.norm(state["pushed"][0] - [0.62, 0.0]) < 0.01, state["pushed"]
    assert executed[7] == 'b', executed      # before: 'a' (its failures were forgotten)
    assert loop.attempt_records[7]['outcome'] == 'success'


def test_an_untried_neighbour_touching_a_failing_object_is_grasped_not_pushed(tmp_path):
    """Review finding (session 5): the push trigger took the larger of the near-radius
    count and the cluster count, and touching objects share a cluster: after 3 failures on
    box a, the first grasp on its untried neighbour b (6 cm away, touching it) was turned
    into a push. Now the grasp's own spot must have failed: b is grasped (and holds)."""
    boxes = dict(a=(0.47, 0.0, 0.03, 0.02), b=(0.53, 0.0, 0.03, 0.02))

    def plan_grasps(state):
        k_a = state['tries'].get(('a', 'locomo'), 0)
        grasps = [('locomo', 'a') + _no_repeat(k_a) + (2.0,)]
        if k_a >= 3:        # the planner offers b only once a has failed 3 times
            grasps.append(('locomo', 'b', 0.005, 0.0, 1.0))
        return grasps

    def holds(state, name, planner):
        return name == 'b'

    settings = toy_settings(replan_captures=0, failure_other_planner_first=False)
    result, loop, state = _boxes_scene(tmp_path, settings, boxes, plan_grasps, holds)
    executed = state['executed']
    assert executed[:4] == ['a', 'a', 'a', 'b'], executed     # before: a, a, a, push
    assert loop.attempt_records[3]['outcome'] == 'success'


def test_failures_of_both_planners_on_one_object_add_up_to_the_push(tmp_path):
    """Review finding (session 5): with failure_other_planner_first the push trigger
    counted only the chosen planner's failures, so HAF and LoCoMo failing in turn on one
    object (2 + 2) never reached 3. Now every planner's failures count, once the chosen
    grasp's planner has failed there too: after H, L, H the next grasp is a push."""
    boxes = dict(bar=(0.50, 0.0, 0.08, 0.02))

    def plan_grasps(state):
        k_h = state['tries'].get(('bar', 'haf'), 0)
        k_l = state['tries'].get(('bar', 'locomo'), 0)
        return [('haf', 'bar', -0.06 + 0.02 * k_h, 0.0, 1.0),
                ('locomo', 'bar', 0.06 - 0.02 * k_l, 0.0, 1.0)]

    def holds(state, name, planner):
        return bool(state['pushed'])

    settings = toy_settings(replan_captures=0, failure_other_planner_first=True)
    result, loop, state = _boxes_scene(tmp_path, settings, boxes, plan_grasps, holds,
                                       planner='both')
    planners = [r['planner'] for r in loop.attempt_records]
    outcomes = [r['outcome'] for r in loop.attempt_records]
    assert outcomes == ['slipped'] * 3 + ['pushed', 'success'], (planners, outcomes)
    assert len(set(planners[:3])) == 2, planners        # both planners failed on it
    assert result.stop_reason == 'emptied', result.message


def _moving_bar_scene(tmp_path, settings):
    """The bar of _bar_scene (grasps 3-12 cm apart along it, all slip), which every push
    moves 3 cm across (+y): the fresh capture shows it moved."""
    floor = BASKET.pose[2, 3]
    xs, ys = np.meshgrid(np.linspace(-0.08, 0.08, 41), np.linspace(-0.02, 0.02, 11))
    along = [-0.06, 0.0, 0.06, -0.03, 0.03, 0.06, 0.0, -0.05, 0.05, -0.015, 0.015]
    state = dict(y=-0.03, tries=0)

    def perceive():
        bar = np.column_stack([xs.ravel() + 0.5, ys.ravel() + state['y'],
                               np.full(xs.size, floor + 0.05)])
        return Perception(object_points=bar, basket=BASKET, support_height=floor,
                          duration=0.001)

    def plan(planner, perception):
        x = 0.5 + along[state['tries'] % len(along)]
        pose = grasp_pose((x, state['y'], floor + 0.035), (0, 0, -1), (0, 1, 0))
        return PlanResult(planner, [GraspCandidate(pose=pose, opening_width=0.06, score=1.0,
                                                   planner=planner,
                                                   finger_points=finger_points_of(pose,
                                                                                  0.04))])

    def execute(grasp):
        state['tries'] += 1
        return ExecutionResult('slipped', [], 'slipped', 0.01)

    def push(candidate):
        state['y'] += 0.03
        return ExecutionResult('pushed', [], 'pushed: bar', 0.01, touched_objects=['bar'])

    loop = push_loop(settings, perceive, plan, execute, push, tmp_path)
    return loop.run(request(settings)), loop


@pytest.mark.parametrize('most', [0, 1])
def test_an_object_a_push_moved_that_fails_again_is_not_pushed_again(tmp_path, most):
    """Household-train both seed 100 and HAF seed 502: a box (a compound) failed 3 times,
    was pushed 6-7 cm, failed 3 times again and was pushed again, and failed again (each
    push an attempt that removed nothing). With max_pushes_per_object 1 the second push
    for its failures is skipped (event push_skipped) and its grasp goes ahead (a push when
    no grasp is feasible at all is not affected)."""
    settings = toy_settings(replan_captures=0, max_pushes_per_object=most,
                            max_consecutive_failures=10)
    result, loop = _moving_bar_scene(tmp_path, settings)
    outcomes = [r['outcome'] for r in loop.attempt_records]
    assert outcomes[:4] == ['slipped'] * 3 + ['pushed'], outcomes
    targeted = [r['attempt'] for r in loop.attempt_records
                if r.get('trigger') == 'object_failures']
    if most:
        assert outcomes[4:8] == ['slipped'] * 4 and targeted == [4], (outcomes, targeted)
        events = [r['event'] for r in read_log(loop.log.path) if r['type'] == 'event']
        assert 'push_skipped' in events, events
    else:
        assert outcomes[4:8] == ['slipped'] * 3 + ['pushed'], outcomes


@pytest.mark.parametrize('most', [0, 1])
def test_an_object_pushed_clear_of_the_walls_without_a_grasp_is_not_pushed_again(
        tmp_path, most):
    """Household-train LoCoMo seeds 501 and 502: no grasp was feasible on a ring (a
    compound) 7 cm from the walls; a push moved it 6-7 cm, still nothing was feasible, and
    it was pushed again at once (each push an attempt, the run ended the same). With
    max_pushes_per_object 1 that second push is left out and the run ends (no_grasps)."""
    floor = BASKET.pose[2, 3]
    state = dict(centre=np.array([0.5, 0.0]), pushes=0)
    grid = np.linspace(-0.02, 0.02, 11)
    gx, gy = np.meshgrid(grid, grid)

    def perceive():
        top = np.column_stack([gx.ravel() + state['centre'][0], gy.ravel() + state['centre'][1],
                               np.full(gx.size, floor + 0.05)])
        return Perception(object_points=top, basket=BASKET, support_height=floor,
                          duration=0.001)

    def plan(planner, perception):
        return PlanResult(planner, [], 'nothing')

    def push(candidate):
        state['pushes'] += 1
        state['centre'] = state['centre'] + 0.03 * np.asarray(candidate.direction)[:2]
        return ExecutionResult('pushed', [], 'pushed: box', 0.01, touched_objects=['box'])

    settings = toy_settings(replan_captures=0, max_pushes_per_object=most)
    loop = push_loop(settings, perceive, plan, lambda grasp: None, push, tmp_path)
    result = loop.run(request(settings))
    if most:
        assert state['pushes'] == 1 and result.stop_reason == 'no_grasps', result.message
        events = [r['event'] for r in read_log(loop.log.path) if r['type'] == 'event']
        assert 'push_skipped' in events, events
    else:
        assert state['pushes'] >= 2, (state, result.message)   # pushed again


@pytest.mark.parametrize('focus', [False, True])
def test_the_other_objects_are_planned_alone_before_a_failed_object_again(tmp_path, focus):
    """Household-train HAF seed 502: a compound failed 13 times, the last 8 in a row (the
    run's limit), while a rod and a cylinder were never tried: the planner's list on the
    whole cloud held only the compound's grasps (each 3-12 cm from the others, so the
    failure memory only sent them last). Here a bar's grasps on the whole cloud all slip and
    a box is proposed only when it is planned alone; with focus_before_failed_object the
    loop plans the other clusters alone once the bar has failed max_failures_per_object (3)
    times, and the box is taken; without it the bar is grasped until the limit."""
    floor = BASKET.pose[2, 3]
    xs, ys = np.meshgrid(np.linspace(-0.08, 0.08, 41), np.linspace(-0.02, 0.02, 11))
    bar = np.column_stack([xs.ravel() + 0.5, ys.ravel() - 0.06, np.full(xs.size, floor + 0.05)])
    bx, by = np.meshgrid(np.linspace(-0.02, 0.02, 11), np.linspace(-0.02, 0.02, 11))
    box = np.column_stack([bx.ravel() + 0.5, by.ravel() + 0.08, np.full(bx.size, floor + 0.05)])
    along = [-0.06, 0.0, 0.06, -0.03, 0.03, -0.07, 0.07, 0.015, -0.015, 0.045]
    state = dict(box=True, tries=0, executed=[])

    def perceive():
        points = np.concatenate([bar, box]) if state['box'] else bar.copy()
        return Perception(object_points=points, basket=BASKET, support_height=floor,
                          duration=0.001, objects_seen=2 if state['box'] else 1)

    def candidate(planner, centre, closing):
        pose = grasp_pose(centre, (0, 0, -1), closing)
        return GraspCandidate(pose=pose, opening_width=0.06, score=1.0, planner=planner,
                              finger_points=finger_points_of(pose, 0.04))

    def plan(planner, perception):
        points = perception.object_points
        if state['box'] and len(points) and float(points[:, 1].min()) > 0.0:  # the box alone
            return PlanResult(planner, [candidate(planner, (0.5, 0.08, floor + 0.035),
                                                  (1, 0, 0))])
        x = 0.5 + along[state['tries'] % len(along)]
        return PlanResult(planner, [candidate(planner, (x, -0.06, floor + 0.035), (0, 1, 0))])

    def execute(grasp):
        state['tries'] += 1
        if grasp.position[1] > 0.0:
            state['box'] = False
            state['executed'].append('box')
            return ExecutionResult('success', ['box'], 'held', 0.01)
        state['executed'].append('bar')
        return ExecutionResult('slipped', [], 'slipped', 0.01)

    settings = toy_settings(replan_captures=0, focus_before_failed_object=focus,
                            max_consecutive_failures=5)
    check = feasibility_from_settings(settings, HAND, reachable=None)
    loop = EmptyBasketLoop(settings, perceive, plan, check, execute,
                           AttemptLog.new_run(tmp_path))
    loop.run(request(settings))
    executed = state['executed']
    if focus:
        assert executed[:4] == ['bar'] * 3 + ['box'], executed
        assert loop.attempt_records[3]['feasibility']['focused_before_failed_object']
    else:
        assert 'box' not in executed and executed[:5] == ['bar'] * 5, executed


@pytest.mark.parametrize('focus', [False, True])
def test_another_object_is_pushed_before_a_failed_object_again(tmp_path, focus):
    """The same bar and box, but the box has no grasp, even planned alone, until it has
    been pushed (an object at a wall; HAF seed 502's rod and cylinder had none planned
    alone). With focus_before_failed_object, once the bar has failed 3 times and nothing
    on the others is feasible, the box is pushed (a recovery push, trigger
    failed_object_others; not the bar) and then taken; without it the bar is grasped until
    the limit (push_after_object_failures off here: no push of the bar itself)."""
    floor = BASKET.pose[2, 3]
    xs, ys = np.meshgrid(np.linspace(-0.08, 0.08, 41), np.linspace(-0.02, 0.02, 11))
    bar = np.column_stack([xs.ravel() + 0.5, ys.ravel() - 0.06, np.full(xs.size, floor + 0.05)])
    bx, by = np.meshgrid(np.linspace(-0.02, 0.02, 11), np.linspace(-0.02, 0.02, 11))
    box = np.column_stack([bx.ravel() + 0.5, by.ravel() + 0.08, np.full(bx.size, floor + 0.05)])
    along = [-0.06, 0.0, 0.06, -0.03, 0.03, -0.07, 0.07, 0.015, -0.015, 0.045]
    state = dict(box=True, pushed=[], tries=0, executed=[])

    def perceive():
        points = np.concatenate([bar, box]) if state['box'] else bar.copy()
        return Perception(object_points=points, basket=BASKET, support_height=floor,
                          duration=0.001)

    def candidate(planner, centre, closing):
        pose = grasp_pose(centre, (0, 0, -1), closing)
        return GraspCandidate(pose=pose, opening_width=0.06, score=1.0, planner=planner,
                              finger_points=finger_points_of(pose, 0.04))

    def plan(planner, perception):
        points = perception.object_points
        if state['box'] and len(points) and float(points[:, 1].min()) > 0.0:  # the box alone
            if not any(c[1] > 0.0 for c in state['pushed']):
                return PlanResult(planner, [], 'nothing')
            return PlanResult(planner, [candidate(planner, (0.5, 0.08, floor + 0.035),
                                                  (1, 0, 0))])
        x = 0.5 + along[state['tries'] % len(along)]
        return PlanResult(planner, [candidate(planner, (x, -0.06, floor + 0.035), (0, 1, 0))])

    def execute(grasp):
        state['tries'] += 1
        if grasp.position[1] > 0.0:
            state['box'] = False
            state['executed'].append('box')
            return ExecutionResult('success', ['box'], 'held', 0.01)
        state['executed'].append('bar')
        return ExecutionResult('slipped', [], 'slipped', 0.01)

    def push(candidate):
        state['pushed'].append(np.asarray(candidate.cluster_centroid)[:2].copy())
        state['executed'].append('push')
        return ExecutionResult('pushed', [], 'pushed', 0.01)

    settings = toy_settings(replan_captures=0, focus_before_failed_object=focus,
                            max_consecutive_failures=5, push_after_object_failures=0)
    loop = push_loop(settings, perceive, plan, execute, push, tmp_path)
    loop.run(request(settings))
    executed = state['executed']
    if focus:
        assert executed[:5] == ['bar'] * 3 + ['push', 'box'], executed
        assert np.linalg.norm(state['pushed'][0] - [0.5, 0.08]) < 0.01, state['pushed']
        assert loop.attempt_records[3]['trigger'] == 'failed_object_others'
    else:
        assert 'box' not in executed and executed[:5] == ['bar'] * 5, executed


@pytest.mark.parametrize('renewed', [0, 1])
def test_a_removal_renews_the_recovery_pushes(tmp_path, renewed):
    """Household-train LoCoMo seed 101: its three pushes were spent (one on a cone that
    was then taken), and the run ended with recoveries_exhausted on a mug at a wall that a
    push had not yet freed. Here neither box has a grasp until it has been pushed; with
    max_recoveries 1 the first push frees one box, it is taken, and the run ends on the
    other (recoveries_exhausted); with recoveries_per_removal 1 the removal gives one more
    push, which frees the other box, and the basket is emptied."""
    boxes = dict(a=(0.40, 0.0, 0.02, 0.02), b=(0.60, 0.0, 0.02, 0.02))

    def plan_grasps(state):
        return [('locomo', name, 0.0, 0.0, 1.0) for name in sorted(boxes)
                if any(np.linalg.norm(c - boxes[name][:2]) < 0.01 for c in state['pushed'])]

    def holds(state, name, planner):
        return True

    settings = toy_settings(replan_captures=0, max_recoveries=1,
                            recoveries_per_removal=renewed)
    result, loop, state = _boxes_scene(tmp_path, settings, boxes, plan_grasps, holds)
    executed = state['executed']
    if renewed:
        assert result.stop_reason == 'emptied', result.message
        assert executed[0] == 'push' and executed[2] == 'push', executed
        assert sorted(executed[1::2]) == ['a', 'b'], executed
        events = [r for r in read_log(loop.log.path) if r.get('event') == 'recovery']
        assert 'renewed after a removal' in events[-1]['reason'], events[-1]
    else:
        assert result.stop_reason == 'recoveries_exhausted', result.message
        assert len(executed) == 2 and executed[0] == 'push', executed


def test_renewed_pushes_need_a_removal_after_them(tmp_path):
    """A regression guard (it passes on the code before recoveries_per_removal too): with
    no removal after the run's pushes (nothing becomes graspable) the run still stops after
    max_recoveries pushes (recoveries_exhausted), not one push after another."""
    boxes = dict(a=(0.40, 0.0, 0.02, 0.02), b=(0.60, 0.0, 0.02, 0.02))
    settings = toy_settings(replan_captures=0, max_recoveries=2, recoveries_per_removal=1)
    result, loop, state = _boxes_scene(tmp_path, settings, boxes, lambda state: [],
                                       lambda state, name, planner: True)
    assert state['executed'] == ['push', 'push'], state['executed']
    assert result.stop_reason == 'recoveries_exhausted', result.message


def test_renewed_pushes_are_counted_since_the_latest_removal(tmp_path):
    """recoveries_per_removal 1 allows one push after each removal, not one push after
    another once any removal happened: the first push frees one box (taken), the renewed
    push after that removal frees nothing, and the run then stops (recoveries_exhausted)
    with two boxes left, although pushes of them would still be feasible."""
    boxes = dict(a=(0.35, 0.0, 0.02, 0.02), b=(0.50, 0.0, 0.02, 0.02),
                 c=(0.65, 0.0, 0.02, 0.02))

    def plan_grasps(state):
        if not state['pushed']:
            return []
        first = state['pushed'][0]
        return [('locomo', name, 0.0, 0.0, 1.0) for name in sorted(boxes)
                if np.linalg.norm(first - boxes[name][:2]) < 0.01]

    settings = toy_settings(replan_captures=0, max_recoveries=1, recoveries_per_removal=1)
    result, loop, state = _boxes_scene(tmp_path, settings, boxes, plan_grasps,
                                       lambda state, name, planner: True)
    executed = state['executed']
    assert executed[0] == 'push' and executed[1] in boxes and executed[2:] == ['push'], \
        executed
    assert len(state['present']) == 2, state['present']
    assert result.stop_reason == 'recoveries_exhausted', result.message


def test_attempt_records_carry_the_grasp_features_of_the_merge(tmp_path):
    """Session 8: every executed grasp's record holds the named features the calibration of
    `both` can weigh (bin_picking.planning.grasp_features; JSON: NaN as null), among them
    its rank within its own planner and the fingertips' clearance above the support."""
    from bin_picking.planning import GRASP_FEATURES
    world = ToyWorld(2, seed=3)

    def plan(planner, perception):
        return PlanResult(planner, [world.grasp_for(name, planner, 1.0 - 0.1 * i)
                                    for i, name in enumerate(sorted(world.objects))])

    settings = toy_settings()
    loop, _ = make_loop(world, tmp_path, settings=settings, plan=plan)
    loop.run(request(settings, planner='haf'))
    features = loop.attempt_records[0]['features']
    assert set(features) == set(GRASP_FEATURES)
    assert features['rank'] == 0 and features['fingertip_clearance_mm'] is not None
    assert features['short_contact'] is None        # not a HAF grasp with a contact estimate
    from bin_picking.benchmarks.scenes import _compact_attempt
    assert _compact_attempt(loop.attempt_records[0])['features'] == features


@pytest.mark.parametrize('planner', ['locomo', 'both'])
def test_the_merge_features_reorder_only_a_merge_of_both(tmp_path, planner):
    """Session 9: the shipped calibration of `both` weighs LoCoMo's contact width. Merged
    with HAF's grasps (`both`) a wide LoCoMo grasp goes before LoCoMo's higher-scored narrow
    one; LoCoMo asked alone keeps its own order (the fit was made and A/B-tested for
    `both`; on household-train LoCoMo alone it removed fewer objects)."""
    world = ToyWorld(3, seed=3)
    planned = {'haf': [('obj2', 0.2, {})],
               'locomo': [('obj0', 0.30, dict(contact_width=0.006)),
                          ('obj1', 0.25, dict(contact_width=0.045))]}

    def plan(which, perception):
        grasps = []
        for name, score, details in planned[which]:
            if name in world.objects:
                grasp = world.grasp_for(name, which, score)
                grasp.details = dict(details)
                grasps.append(grasp)
        return PlanResult(which, grasps)

    settings = toy_settings(merge_locomo_features=['contact_width_mm'],
                            merge_locomo_calibration=[-1.6429, 11.6822, 0.0700],
                            merge_haf_calibration=[-0.4183, 2.4561])
    loop, _ = make_loop(world, tmp_path, settings=settings, plan=plan)
    loop.run(request(settings, planner=planner))
    names = [r['object_name'] for r in loop.attempt_records]
    if planner == 'both':
        assert names[:2] == ['obj1', 'obj0'], names
    else:
        assert names == ['obj0', 'obj1'], names


def test_both_weighs_hafs_pad_contact_and_locomos_contact_width(tmp_path):
    """Issue 14, session 8: with session 8's fit (declared, off by default: docs/executive.md)
    `both` estimates the chance of holding from each grasp's score and one feature per planner:
    HAF's pad-contact estimate below 10 mm (contact_shortfall_mm) and LoCoMo's contact
    width. A wide LoCoMo grasp (45 mm, 0.91) before HAF's long-contact grasp (score 0.5,
    0.87) before HAF's best-scored one that touches at a point (1.0, 0.69) before a narrow
    LoCoMo grasp (8 mm, 0.59). Session 7's score-only calibration ran LoCoMo's two first
    (0.91 each) and HAF's point contact before its long contact."""
    world = ToyWorld(4, seed=3)
    planned = {'haf': [('obj0', 1.0, dict(contact_length=0.0005)),
                       ('obj1', 0.5, dict(contact_length=0.012))],
               'locomo': [('obj2', 0.15, dict(contact_width=0.045)),
                          ('obj3', 0.15, dict(contact_width=0.008))]}

    def plan(planner, perception):
        grasps = []
        for name, score, details in planned[planner]:
            if name in world.objects:
                grasp = world.grasp_for(name, planner, score)
                grasp.details = dict(details)
                grasps.append(grasp)
        return PlanResult(planner, grasps)

    settings = toy_settings(merge_haf_features=['contact_shortfall_mm'],
                            merge_haf_calibration=[1.2752, 1.3166, -0.1888],
                            merge_locomo_features=['contact_width_mm'],
                            merge_locomo_calibration=[-0.4316, 2.4537, 0.0529])
    loop, _ = make_loop(world, tmp_path, settings=settings, plan=plan)
    result = loop.run(request(settings, planner='both'))
    assert result.stop_reason == 'emptied', result.message
    assert [r['object_name'] for r in loop.attempt_records] == ['obj2', 'obj1', 'obj0', 'obj3']
    merged = [r['merged_score'] for r in loop.attempt_records]
    assert merged == sorted(merged, reverse=True)
