"""Recovery pushes (issue 14 item 4): designed from the cloud, checked, run by the loop.

- the push design on a seeded synthetic cloud: the cluster nearest a wall is pushed away
  from it, the hand starts behind it on the wall side with the fingertips above the floor;
- the real collision checks (python-fcl, the executive's CollisionScene): no push behind an
  object flush against the wall, a push that fits when there is a gap;
- the loop with fake stages in a toy world: a push when nothing is graspable, recorded as
  an attempt (outcome ``pushed``) with a feedback event, then the grasp; a bounded number
  of pushes and the stop reason ``recoveries_exhausted``; ``max_recoveries: 0`` stops with
  ``no_grasps`` as before.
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
    tilted = [c for c in candidates if c.tilt > 0 and c.wall == 'wall_x_pos']
    assert tilted and all(c.pose[0, 2] > 0 for c in tilted)    # approach leans to the wall
    # a push already done from the same place in the same direction is not proposed again
    again = push_candidates(np.vstack([middle, near_wall]), BASKET, FLOOR, HAND,
                            push_settings_from(settings()),
                            done=[(c.pose[:3, 3], c.direction) for c in candidates])
    assert not again


def test_the_collision_check_refuses_a_push_with_no_room_behind_the_object():
    s = settings()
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
    world = WallWorld(gap=0.045, graspable_gap=1.0)    # never graspable
    result, feedback, records = run_world(world, tmp_path, settings(max_recoveries=2))
    assert result.stop_reason == 'recoveries_exhausted', result.message
    assert 'recovery pushes' in result.message
    attempts = [r for r in records if r['type'] == 'attempt']
    assert [a['kind'] for a in attempts] == ['push', 'push']
    assert result.summary.grasp_attempts == 2
    # pushes that moved nothing are not repeated identically
    world = WallWorld(gap=0.045, graspable_gap=1.0)
    result, _, records = run_world(world, tmp_path / 'stuck', settings(max_recoveries=3),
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
