"""Recovery pushes (issue 14 item 4): designed from the cloud, checked, run by the loop.

- the push design on a seeded synthetic cloud: the cluster nearest a wall is pushed away
  from it, the hand starts behind it on the wall side with the fingertips above the floor;
- the real collision checks (python-fcl, the executive's CollisionScene): no push behind an
  object flush against the wall, a push that fits when there is a gap;
- the loop with fake stages in a toy world: a push when nothing is graspable, recorded as
  an attempt (outcome ``pushed``) with a feedback event, then the grasp; a bounded number
  of pushes and the stop reason ``recoveries_exhausted``; ``max_recoveries: 0`` stops with
  ``no_grasps`` as before;
- review fixes: a push check that raises is a rejection (loop), the chosen check's reason
  is recorded, the design settings are used; the real cell refuses invalid push requests
  before anything moves, and a push stopped by a wall rises from where it stopped.
"""
from __future__ import annotations

from typing import List

import numpy as np
import pytest

from bin_picking.basket_model import BasketModel
from bin_picking.executive.feasibility import feasibility_from_settings
from bin_picking.executive.loop import EmptyBasketLoop, ExecutionResult, Perception
from bin_picking.executive.loop import RunRequest
from bin_picking.executive.records import AttemptLog, read_log
from bin_picking.executive.recovery import push_candidates, push_settings_from
from bin_picking.executive.recovery import recovery_stages
from bin_picking.executive.settings import load_executive_settings
from bin_picking.grasp import finger_points_of, grasp_pose, GraspCandidate
from bin_picking.hand_geometry import hand_profile
from bin_picking.planning import PlanResult
from bin_picking.transforms import make_transform

FLOOR = 0.02
BASKET = BasketModel(pose=make_transform(translation=(0.5, 0.0, FLOOR)), inner_length=0.40,
                     inner_width=0.30, wall_height=0.10, wall_thickness=0.01)
HAND = hand_profile('pg70')
WALL_X = 0.5 + 0.20          # inner face of the +x wall, world m


def box_cloud(centre_xy, half: float, height: float, seed: int = 0) -> np.ndarray:
    """Top face and the four sides of an upright box on the floor, 2 mm noise-free grid
    with 0.5 mm noise (world m)."""
    rng = np.random.default_rng(seed)
    grid = np.arange(-half, half + 1e-9, 0.004)
    gx, gy = np.meshgrid(grid, grid)
    top = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, height)])
    zs = np.arange(0.004, height, 0.004)
    sides = []
    for fixed in (-half, half):
        gz, gs = np.meshgrid(zs, grid)
        sides.append(np.column_stack([np.full(gz.size, fixed), gs.ravel(), gz.ravel()]))
        sides.append(np.column_stack([gs.ravel(), np.full(gz.size, fixed), gz.ravel()]))
    points = np.vstack([top] + sides)
    points[:, :2] += centre_xy
    points[:, 2] += FLOOR
    return points + rng.normal(0, 0.0005, points.shape)


def settings(**overrides):
    return load_executive_settings(**dict(dict(check_reachability=False, replan_captures=0),
                                          **overrides))


def test_the_cluster_nearest_a_wall_is_pushed_away_from_it():
    near_wall = box_cloud((WALL_X - 0.02 - 0.03, 0.0), 0.02, 0.05, seed=1)   # 3 cm gap
    middle = box_cloud((0.45, 0.05), 0.025, 0.07, seed=2)
    candidates = push_candidates(np.vstack([middle, near_wall]), BASKET, FLOOR, HAND,
                                 push_settings_from(settings()))
    assert candidates
    first = candidates[0]
    assert first.wall == 'wall_x_pos' and abs(first.wall_gap - 0.03) < 0.005
    assert first.kind == 'from_wall'
    np.testing.assert_allclose(first.direction, [-1.0, 0.0, 0.0], atol=1e-9)
    # behind the cluster (between it and the wall), the fingertips 8 mm - 3 cm above the floor
    assert WALL_X - 0.03 < first.pose[0, 3] < WALL_X
    tips = first.pose[:3, 3] + first.pose[:3, 2] * HAND.pad_length / 2.0
    assert FLOOR + 0.008 - 1e-6 <= tips[2] <= FLOOR + 0.03 + 1e-6
    assert first.pose[2, 2] < 0      # approach down
    np.testing.assert_allclose(first.pose[:3, :3].T @ first.pose[:3, :3], np.eye(3),
                               atol=1e-9)
    assert abs(np.linalg.det(first.pose[:3, :3]) - 1.0) < 1e-9
    # tilted variants lean the palm away from the wall (towards -x)
    tilted = [c for c in candidates if c.tilt > 0 and c.wall == 'wall_x_pos'
              and c.kind in ('from_wall', 'to_centre')]
    assert tilted and all(c.pose[0, 2] > 0 for c in tilted)    # approach leans to the wall
    # a push already done from the same place in the same direction is not proposed again
    again = push_candidates(np.vstack([middle, near_wall]), BASKET, FLOOR, HAND,
                            push_settings_from(settings()),
                            done=[(c.pose[:3, 3], c.direction) for c in candidates])
    assert not again


def test_the_collision_check_refuses_a_push_with_no_room_behind_the_object():
    """Only the pushes away from the wall and to the centre (recovery_wall_pushes off, the
    design before session 5): nothing fits behind a box flush against the wall."""
    s = settings(recovery_wall_pushes=False, recovery_high_pushes=False)
    feasibility = feasibility_from_settings(s, HAND, reachable=None)
    stages = recovery_stages(s, HAND, feasibility, execute=lambda push: None)
    flush = Perception(object_points=box_cloud((WALL_X - 0.02 - 0.001, 0.0), 0.02, 0.05),
                       basket=BASKET, support_height=FLOOR)
    verdicts = [stages.check(c, flush) for c in stages.design(flush, [])]
    assert verdicts and not any(v.feasible for v in verdicts)
    assert any('wall_x_pos' in v.reason for v in verdicts)
    roomy = Perception(object_points=box_cloud((WALL_X - 0.02 - 0.05, 0.0), 0.02, 0.05),
                       basket=BASKET, support_height=FLOOR)
    verdicts = [stages.check(c, roomy) for c in stages.design(roomy, [])]
    assert any(v.feasible for v in verdicts), [v.reason for v in verdicts]


class WallWorld:
    """One box near the +x wall; the fake planner finds a grasp only once the box is more
    than ``graspable_gap`` m from every wall; a push moves the box along the push when it
    starts behind it (the toy's physics)."""

    def __init__(self, gap: float, graspable_gap: float = 0.06) -> None:
        self.centre = np.array([WALL_X - 0.02 - gap, 0.0])
        self.graspable_gap = graspable_gap
        self.present = True
        self.pushes: List = []

    def gap(self) -> float:
        return WALL_X - 0.02 - self.centre[0]

    def perceive(self) -> Perception:
        points = box_cloud(self.centre, 0.02, 0.05) if self.present else np.zeros((0, 3))
        return Perception(object_points=points, basket=BASKET, support_height=FLOOR,
                          duration=0.001)

    def plan(self, planner: str, perception: Perception) -> PlanResult:
        if not self.present or self.gap() < self.graspable_gap:
            return PlanResult(planner, [], 'all hypotheses collide with the wall')
        centre = np.array([self.centre[0], self.centre[1], FLOOR + 0.035])
        pose = grasp_pose(centre, (0, 0, -1), (0, 1, 0))
        return PlanResult(planner, [GraspCandidate(pose=pose, opening_width=0.06, score=1.0,
                                                   planner=planner,
                                                   finger_points=finger_points_of(pose, 0.04))])

    def execute(self, grasp) -> ExecutionResult:
        self.present = False
        return ExecutionResult('success', ['box'], 'lifted', 0.01)

    def push(self, push) -> ExecutionResult:
        self.pushes.append(push)
        along = float(np.dot(self.centre - push.pose[:2, 3], push.direction[:2]))
        if 0 < along < 0.05:                  # starts behind the box, pushes it
            self.centre = self.centre + push.direction[:2] * (push.distance - along + 0.02)
            return ExecutionResult('pushed', [], 'pushed: box', 0.01, touched_objects=['box'])
        return ExecutionResult('pushed', [], 'pushed: nothing moved', 0.01)


def run_world(world: WallWorld, tmp_path, s, stuck: bool = False):
    feasibility = feasibility_from_settings(s, HAND, reachable=None)
    execute_push = (lambda push: ExecutionResult('pushed', [], 'nothing moved', 0.01)) \
        if stuck else world.push
    recovery = recovery_stages(s, HAND, feasibility, execute_push) \
        if s.max_recoveries > 0 else None
    feedback: List[dict] = []
    log = AttemptLog.new_run(tmp_path)
    loop = EmptyBasketLoop(s, world.perceive, world.plan, feasibility, world.execute, log,
                           feedback=feedback.append, recovery=recovery)
    result = loop.run(RunRequest.from_goal(s, 'locomo'))
    log.close()
    return result, feedback, read_log(result.log_file)


def test_the_loop_pushes_when_nothing_is_graspable_then_grasps(tmp_path):
    world = WallWorld(gap=0.045)
    result, feedback, records = run_world(world, tmp_path, settings())
    assert result.stop_reason == 'emptied', result.message
    attempts = [r for r in records if r['type'] == 'attempt']
    assert [a['outcome'] for a in attempts] == ['pushed', 'success']
    assert attempts[0]['kind'] == 'push' and attempts[0]['planner'] == 'recovery'
    assert attempts[0]['push']['wall'] == 'wall_x_pos'
    assert [a['attempt'] for a in attempts] == [1, 2]
    assert any(f.get('event') == 'recovery' for f in feedback)
    assert [f['outcome'] for f in feedback if not f.get('event')] == ['pushed', 'success']
    assert result.summary.grasp_attempts == 2       # the push counts as an attempt
    assert result.summary.outcomes == {'pushed': 1, 'success': 1}
    assert 'unknown' not in result.summary.tries_per_object


def test_pushes_are_bounded_and_the_run_stops_when_they_are_used_up(tmp_path):
    # never graspable; max_pushes_per_object 0: push the box again although the first push
    # moved it clear of the wall (here the bound is tested)
    world = WallWorld(gap=0.045, graspable_gap=1.0)
    result, feedback, records = run_world(world, tmp_path, settings(max_recoveries=2,
                                                                    max_pushes_per_object=0))
    assert result.stop_reason == 'recoveries_exhausted', result.message
    assert 'recovery pushes' in result.message
    attempts = [r for r in records if r['type'] == 'attempt']
    assert [a['kind'] for a in attempts] == ['push', 'push']
    assert result.summary.grasp_attempts == 2
    # pushes that moved nothing are not repeated identically
    world = WallWorld(gap=0.045, graspable_gap=1.0)
    result, _, records = run_world(world, tmp_path / 'stuck',
                                   settings(max_recoveries=3, max_pushes_per_object=0),
                                   stuck=True)
    pushes = [r['push'] for r in records if r['type'] == 'attempt']
    starts = {(round(p['pose'][0][3], 3), round(p['pose'][1][3], 3), p['tilt'])
              for p in pushes}
    assert len(starts) == len(pushes)


def test_no_recovery_when_switched_off(tmp_path):
    world = WallWorld(gap=0.045)
    result, feedback, records = run_world(world, tmp_path, settings(max_recoveries=0))
    assert result.stop_reason == 'no_grasps'
    assert not [r for r in records if r['type'] == 'attempt']
    assert not any(f.get('event') == 'recovery' for f in feedback)


# --- the real cell (in process) ------------------------------------------------------------
UNREACHABLE_DROP_OFF = dict(
    # the executive's own motion plan of every pick ends at a drop-off out of the arm's
    # reach, so no grasp is feasible; pushes do not go to the drop-off (real checks, real
    # planner, real cell: only this one setting of the executive is changed)
    motion_drop_off_position=(1.9, 1.9, 0.25), max_recoveries=1, replan_captures=0,
    max_candidates=2, max_variations=1)


@pytest.mark.slow
def test_in_process_the_arm_pushes_an_object_when_no_grasp_is_feasible(tmp_path):
    from bin_picking.robot_driver.sim_cell import load_cell_settings, SimCell
    from bin_picking.sim_pipeline import run_in_process
    s = load_executive_settings(**UNREACHABLE_DROP_OFF)
    with SimCell(load_cell_settings()) as cell:
        cell.reset(3, 3, 'cube')
        before = [o.pose[:3, 3].copy() for o in cell.scene_state().objects]
        result = run_in_process(cell, RunRequest.from_goal(s, 'locomo'), tmp_path, s)
        state = cell.scene_state()
        after = [o.pose[:3, 3].copy() for o in state.objects]
    assert result.stop_reason == 'recoveries_exhausted', result.message
    records = read_log(result.log_file)
    attempts = [r for r in records if r['type'] == 'attempt']
    assert len(attempts) == 1 and attempts[0]['kind'] == 'push', attempts
    assert attempts[0]['outcome'] == 'pushed' and attempts[0]['phase'] == 'push'
    assert attempts[0]['touched_objects'], attempts[0]['reason']
    assert attempts[0]['timings']['motion']['push'] > 0
    assert any(r.get('event') == 'recovery' for r in records)
    assert result.summary.grasp_attempts == 1 and state.objects_removed == 0
    shifts = [float(np.linalg.norm(a - b)) for a, b in zip(after, before)]
    assert max(shifts) > 0.01, shifts          # ground truth: an object really moved


# --- review fixes: checks that raise, the recorded reason, the new settings ---------------
def test_a_push_check_that_raises_is_a_rejection_not_an_aborted_run(tmp_path):
    """A ValueError from the push check of one candidate refuses that candidate (as
    _choose does for grasp hypotheses); the next candidate is checked and pushed, and the
    attempt record carries the chosen check's own reason."""
    from bin_picking.executive.recovery import PushCheck, RecoveryStages
    s = settings(max_recoveries=1)
    world = WallWorld(gap=0.045)
    feasibility = feasibility_from_settings(s, HAND, reachable=None)
    real = recovery_stages(s, HAND, feasibility, world.push)

    def design(perception, done, target=None):  # the most tilted first: only the upright fits
        return sorted(real.design(perception, done, target), key=lambda c: -c.tilt)

    def check(candidate, perception):
        if candidate.tilt == max(s.recovery_max_tilt, 0.0):
            raise ValueError('the pose of this candidate is not a rigid transform')
        verdict = real.check(candidate, perception)
        return PushCheck(verdict.feasible, f'checked by the test: {verdict.reason}',
                         verdict.rejection)

    loop = EmptyBasketLoop(s, world.perceive, world.plan, feasibility, world.execute,
                           AttemptLog.new_run(tmp_path),
                           recovery=RecoveryStages(design, check, world.push))
    result = loop.run(RunRequest.from_goal(s, 'locomo'))
    loop.log.close()
    assert result.stop_reason == 'emptied', result.message
    push = [r for r in read_log(result.log_file) if r['type'] == 'attempt'][0]
    assert push['kind'] == 'push'
    assert push['feasibility']['reason'] == 'checked by the test: collision-free'
    assert 'invalid push candidate: the pose of this candidate' in \
        push['feasibility']['rejections'][0]


def test_push_checks_that_all_raise_end_the_run_with_no_grasps(tmp_path):
    from bin_picking.executive.recovery import RecoveryStages
    s = settings(max_recoveries=1)
    world = WallWorld(gap=0.045, graspable_gap=1.0)
    feasibility = feasibility_from_settings(s, HAND, reachable=None)
    real = recovery_stages(s, HAND, feasibility, world.push)

    def check(candidate, perception):
        raise ValueError('no basket frame')

    records: List[dict] = []
    loop = EmptyBasketLoop(s, world.perceive, world.plan, feasibility, world.execute,
                           AttemptLog.new_run(tmp_path), feedback=records.append,
                           recovery=RecoveryStages(real.design, check, world.push))
    result = loop.run(RunRequest.from_goal(s, 'locomo'))
    loop.log.close()
    assert result.stop_reason == 'no_grasps', result.message
    assert not world.pushes
    events = [r for r in read_log(result.log_file) if r.get('event') == 'no_feasible_push']
    assert events and 'invalid push candidate: no basket frame' in events[0]['reason']


def test_the_push_design_settings_are_used():
    points = np.vstack([box_cloud((WALL_X - 0.02 - 0.03, 0.0), 0.02, 0.05, seed=1),
                        box_cloud((0.4, 0.08), 0.02, 0.01, seed=2),
                        box_cloud((0.45, -0.08), 0.02, 0.03, seed=3)])
    all_three = push_candidates(points, BASKET, FLOOR, HAND, push_settings_from(settings()))
    assert len({tuple(np.round(c.cluster_centroid, 3)) for c in all_three}) == 3
    one = push_candidates(points, BASKET, FLOOR, HAND,
                          push_settings_from(settings(recovery_max_clusters=1)))
    assert len({tuple(np.round(c.cluster_centroid, 3)) for c in one}) == 1
    low = [c for c in all_three if c.details['cluster_height'] < 0.015]
    assert low and all(abs(c.details['push_height'] - 0.008) < 1e-9 for c in low)
    higher = push_candidates(points, BASKET, FLOOR, HAND, push_settings_from(
        settings(recovery_min_push_height=0.012)))
    low = [c for c in higher if c.details['cluster_height'] < 0.015]
    assert low and all(abs(c.details['push_height'] - 0.012) < 1e-9 for c in low)


# --- review fixes: the cell's push (real SimCell) -------------------------------------------
@pytest.fixture(scope='module')
def arm_cell():
    from bin_picking.robot_driver.sim_cell import load_cell_settings, SimCell
    with SimCell(load_cell_settings()) as cell:
        cell.reset(3, 1, 'cube')
        yield cell


def wall_push_pose(cell, x: float) -> np.ndarray:
    """Top-down push start at world x (m) on the basket's centre line, fingertips 2 cm over
    the floor, +x of the hand along world +x (towards the far wall)."""
    from bin_picking.executive.recovery import push_pose
    floor = float(cell.basket.pose[2, 3])
    start = np.array([x, float(cell.basket.pose[1, 3]), floor + 0.02
                      + cell.hand.pad_length / 2.0])
    return push_pose(start, np.array([1.0, 0.0, 0.0]), 0.0)


@pytest.mark.parametrize('direction, distance, message', [
    ((np.nan, 0.0, 0.0), 0.05, 'push direction must be 3 finite numbers'),
    ((np.inf, 1.0, 0.0), 0.05, 'push direction must be 3 finite numbers'),
    ((0.0, 0.0, 0.0), 0.05, 'push direction is the zero vector'),
    ((1e-300, 0.0, -1.0), 0.05, '(almost) vertical'),
    ((0.1, 0.0, -1.0), 0.05, '(almost) vertical'),
    ((1.0, 0.0, 0.0), 0.0, 'push distance must be a number in (0, 0.3] m'),
    ((1.0, 0.0, 0.0), np.nan, 'push distance must be a number in (0, 0.3] m'),
    ((1.0, 0.0, 0.0), 0.31, 'push distance must be a number in (0, 0.3] m'),
    ((1.0, 0.0, 0.0), -0.05, 'push distance must be a number in (0, 0.3] m'),
])
def test_invalid_push_requests_are_refused_before_anything_moves(arm_cell, direction,
                                                                 distance, message):
    joints = arm_cell.arm.joints().copy()
    with pytest.raises(ValueError) as error:
        arm_cell.push(wall_push_pose(arm_cell, 0.63), direction, distance, check_only=True)
    assert message in str(error.value)
    np.testing.assert_allclose(arm_cell.arm.joints(), joints)


def test_a_huge_push_direction_is_scaled_not_lost(arm_cell):
    """(1e200, 1e200, 0) overflowed the norm to inf and became the zero vector."""
    unit = arm_cell.grasping._validate_push_direction((1e200, 1e200, 1e199))
    np.testing.assert_allclose(unit, [np.sqrt(0.5), np.sqrt(0.5), 0.0], atol=1e-12)
    unit = arm_cell.grasping._validate_push_direction((-3e-310, 0.0, 0.0))  # subnormal
    np.testing.assert_allclose(unit, [-1.0, 0.0, 0.0])


def test_the_in_process_push_check_refuses_an_invalid_push_without_raising(arm_cell):
    """SimPipeline.push_reachable (the loop's motion check of a push) answers an invalid
    push as not reachable with the cell's reason, as execute_push does."""
    from bin_picking.executive.recovery import PushCandidate
    from bin_picking.sim_pipeline import SimPipeline
    pipeline = SimPipeline(arm_cell, settings(), planners={})
    push = PushCandidate(pose=wall_push_pose(arm_cell, 0.63), direction=np.zeros(3),
                         distance=0.05, opening=0.0, descent=0.07,
                         cluster_centroid=np.zeros(3), cluster_points=1, wall='wall_x_pos',
                         wall_gap=0.0, tilt=0.0, kind='from_wall')
    feasible, message = pipeline.push_reachable(push)
    assert not feasible and 'invalid push request: push direction is the zero vector' in message
    assert pipeline.execute_push(push).outcome == 'invalid_request'


def test_the_floating_hand_refuses_a_push():
    from bin_picking.robot_driver.sim_cell import load_cell_settings, SimCell
    with SimCell(load_cell_settings(floating_hand=True)) as cell:
        cell.reset(3, 1, 'cube')
        with pytest.raises(ValueError, match='push mode needs the arm'):
            cell.push(np.eye(4), (1.0, 0.0, 0.0), 0.05)


def test_a_push_stopped_by_a_wall_rises_from_where_it_stopped():
    """The basket is bumped 4 cm towards the arm after the reset: the driver's basket model
    (where the push is planned) no longer matches, so the planned push runs into the real
    far wall and stops on contact. The hand must then rise from where it stopped: the
    planned rise starts at the planned end of the push, 4 cm inside the wall, and driving
    the servos to it pushed the fingers on through the wall (2.4 cm further and 1 cm
    lower)."""
    from bin_picking.robot_driver.sim_cell import load_cell_settings, SimCell
    with SimCell(load_cell_settings()) as cell:
        cell.reset(3, 1, 'cube')
        for body in list(cell.objects):
            cell.remove_object(body)        # only the wall stops the push
        pb, client = cell.pb, cell.client
        position, orientation = pb.getBasePositionAndOrientation(cell.basket_id,
                                                                 physicsClientId=client)
        pb.resetBasePositionAndOrientation(cell.basket_id, [position[0] - 0.04, position[1],
                                                            position[2]], orientation,
                                           physicsClientId=client)
        pose = wall_push_pose(cell, 0.63)
        result = cell.push(pose, (1.0, 0.0, 0.0), 0.08)
        planner = cell.motion.planner
        record = result.executed
        tcp = np.array([planner.tcp_pose(q)[:3, 3] for q in record.positions])
        times = np.array(record.times)
        end_of_push = [end for name, _, end in record.segments if name == 'push'][0]
        parked = np.allclose(cell.arm.joints(), 0.0, atol=0.05)
    assert result.outcome == 'collision_on_approach', result.message
    assert 'stopped at' in result.message and 'basket' in result.message
    stopped = tcp[times <= end_of_push][-1]
    assert stopped[0] < pose[0, 3] + 0.08 - 0.02       # really stopped early
    after = tcp[times > end_of_push]
    low = after[after[:, 2] < stopped[2] + 0.05]         # until the hand is out of the basket
    assert len(low) > 3
    assert float(low[:, 0].max()) < stopped[0] + 0.003, (stopped, low[:, 0].max())
    assert float(low[:, 2].min()) > stopped[2] - 0.003, (stopped, low[:, 2].min())
    assert result.motion_times['retreat'] > 0 and parked


# --- session 5: pushes for objects flush against a wall, in a corner, tall ones -------------
def feasible_pushes(points: np.ndarray, s=None):
    """(candidate, verdict) of every designed push that the real collision checks accept."""
    s = s or settings()
    feasibility = feasibility_from_settings(s, HAND, reachable=None)
    stages = recovery_stages(s, HAND, feasibility, execute=lambda push: None)
    perception = Perception(object_points=points, basket=BASKET, support_height=FLOOR)
    checked = [(c, stages.check(c, perception)) for c in stages.design(perception, [])]
    return [(c, v) for c, v in checked if v.feasible], checked


def test_a_box_flush_against_a_wall_is_pushed_along_it_at_its_inner_edge():
    """household-train basket scenes (seeds 400-403, objects removed centre-first): 48 of
    74 clusters had no feasible push, most of them 3-7 mm from a wall (palm or finger in
    the wall). A push along the wall at the box's edge away from the wall fits (the box
    turns about its wall contact); it fails without recovery_wall_pushes (test above)."""
    box = box_cloud((WALL_X - 0.025 - 0.002, 0.03), 0.025, 0.05, seed=4)   # 2 mm gap
    feasible, checked = feasible_pushes(box)
    assert feasible, [v.reason for _, v in checked][:5]
    kinds = {c.kind for c, _ in feasible}
    assert kinds == {'along_wall'}, kinds
    first = feasible[0][0]
    # along the wall (world +-y), the first towards the wall's middle (the box sits at +y)
    np.testing.assert_allclose(first.direction, [0.0, -1.0, 0.0], atol=1e-9)
    # the hand starts beside the box (past its -y... +y side), its contact in the inner
    # 2 cm of the box (x from the box's inner face 5.2 cm from the wall to 1 cm past it)
    inner_face = WALL_X - 0.002 - 0.05
    assert first.pose[1, 3] > 0.03 + 0.025
    assert inner_face - 0.001 <= first.pose[0, 3] <= inner_face + 0.02
    assert first.details['edge'] != 0.0


def test_a_cylinder_in_a_corner_gets_a_diagonal_push_out_of_it():
    """A box 3.5 cm from two walls (within CORNER_GAP) gets a push diagonally out of the
    corner (in the PG70's case its palm, 5 x 9 cm, seldom fits there at low heights: 9 of
    1800 checked pushes in household-train scenes)."""
    from bin_picking.executive.recovery import push_candidates
    corner_y = -0.15
    box = box_cloud((WALL_X - 0.02 - 0.035, corner_y + 0.02 + 0.035), 0.02, 0.05, seed=5)
    candidates = push_candidates(box, BASKET, FLOOR, HAND, push_settings_from(settings()))
    diagonal = [c for c in candidates if c.kind == 'from_corner']
    assert diagonal
    np.testing.assert_allclose(diagonal[0].direction, [-np.sqrt(0.5), np.sqrt(0.5), 0.0],
                               atol=1e-9)
    off = push_candidates(box, BASKET, FLOOR, HAND,
                          push_settings_from(settings(recovery_wall_pushes=False)))
    assert not [c for c in off if c.kind in ('from_corner', 'along_wall')]


def test_a_tall_object_near_a_wall_is_pushed_with_the_palm_over_the_wall():
    """A 9 cm tall box 3 cm from the wall: the fingers fit behind it but the palm (5 cm
    along the push, 6 cm above the fingertips) meets the 10 cm wall at every low height and
    the tilted ones meet the box; with the palm over the wall top the push fits."""
    box = box_cloud((WALL_X - 0.02 - 0.03, 0.0), 0.02, 0.09, seed=6)
    only_low = settings(recovery_wall_pushes=False, recovery_high_pushes=False)
    feasible, checked = feasible_pushes(box, only_low)
    assert checked and not feasible, [v.reason for _, v in checked]
    feasible, _ = feasible_pushes(box, settings(recovery_wall_pushes=False))
    assert feasible
    high = feasible[0][0]
    assert high.kind in ('from_wall', 'to_centre')
    tips = high.pose[:3, 3] + high.pose[:3, 2] * HAND.pad_length / 2.0
    # palm face (finger_length above the tips) over the wall top (floor + 10 cm)
    assert tips[2] + HAND.finger_length * np.cos(high.tilt) > FLOOR + 0.10
    assert tips[2] <= FLOOR + 0.09 - 0.01 + 1e-6       # still meets the box


def test_a_targeted_push_pushes_only_the_object_at_the_target():
    from bin_picking.executive.recovery import push_candidates
    near_wall = box_cloud((WALL_X - 0.02 - 0.03, 0.0), 0.02, 0.05, seed=1)
    middle = box_cloud((0.45, 0.05), 0.025, 0.07, seed=2)
    points = np.vstack([near_wall, middle])
    targeted = push_candidates(points, BASKET, FLOOR, HAND, push_settings_from(settings()),
                               target=np.array([0.45, 0.05, FLOOR + 0.05]))
    assert targeted
    assert all(np.linalg.norm(c.cluster_centroid[:2] - [0.45, 0.05]) < 0.01 for c in targeted)
    assert not push_candidates(points, BASKET, FLOOR, HAND, push_settings_from(settings()),
                               target=np.array([0.6, -0.1, FLOOR]))


def test_a_plate_lying_flat_is_not_pushed():
    """household-train basket, seed 300 (all three planners): every run that ended with
    objects left ended on plates lying flat (86-115 mm wide, no grasp for the 68 mm stroke,
    docs/objects.md); the new pushes slid one along the wall three times (8-12 mm each),
    three attempts for nothing. A flat cluster wider than the stroke in every direction is
    not pushed; a flat one that fits the stroke across, and a tall wide one, are."""
    from bin_picking.executive.recovery import push_candidates
    rng = np.random.default_rng(7)
    radius, angle = np.sqrt(rng.uniform(0, 0.05 ** 2, 3000)), rng.uniform(0, 2 * np.pi, 3000)
    plate = np.column_stack([0.5 + radius * np.cos(angle), 0.15 - 0.05 - 0.003
                             + radius * np.sin(angle), np.full(3000, FLOOR + 0.012)])
    design = push_settings_from(settings())
    assert not push_candidates(plate, BASKET, FLOOR, HAND, design)
    assert push_candidates(plate, BASKET, FLOOR, HAND,
                           push_settings_from(settings(recovery_flat_height=0.0)))
    narrow = plate[np.abs(plate[:, 0] - 0.5) < 0.025]          # 5 cm across one way
    assert push_candidates(narrow, BASKET, FLOOR, HAND, design)
    tall = box_cloud((0.5, 0.0), 0.05, 0.04, seed=8)             # 10 cm wide, 4 cm tall
    assert push_candidates(tall, BASKET, FLOOR, HAND, design)
