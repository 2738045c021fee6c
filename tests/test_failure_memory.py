"""The executive's failure memory: exact repeats blocked, and the retry order around the
failures of the last attempts (other object, then other roll / planner, then near-identical)."""
from __future__ import annotations

import numpy as np
import pytest

from bin_picking.executive.failure_memory import FailureMemory
from bin_picking.grasp import grasp_pose


def pose(x: float, y: float = 0.0, roll: float = 0.0, tilt: float = 0.0) -> np.ndarray:
    approach = np.array([np.sin(tilt), 0.0, -np.cos(tilt)])
    closing = np.array([np.cos(roll), np.sin(roll), 0.0])
    closing -= approach * (closing @ approach)
    return grasp_pose((x, y, 0.05), approach, closing)


def memory(**kwargs) -> FailureMemory:
    values = dict(radius=0.015, angle=0.35, max_failures=1, near_radius=0.04,
                  retry_angle=0.5, recent_attempts=3)
    values.update(kwargs)
    return FailureMemory(**values)


def test_tiers_other_object_then_other_roll_or_planner_then_near_identical():
    failures = memory()
    failures.remember(pose(0.50), 'slipped', attempt=4, planner='haf')
    candidates = np.stack([
        pose(0.52, roll=0.1),           # 2 cm away, same roll: near-identical retry
        pose(0.51, roll=np.pi / 2),     # same object, another roll
        pose(0.60),                     # another object (10 cm away)
        pose(0.52, tilt=0.7),           # same object, tilted approach
        pose(0.52, roll=0.1),           # near-identical pose, but from the other planner
    ])
    planners = ['haf', 'haf', 'haf', 'haf', 'locomo']
    tiers = failures.retry_tiers(candidates, planners, attempt=5)
    assert tiers.tolist() == [2, 1, 0, 1, 1]
    assert failures.retry_order(candidates, planners, attempt=5).tolist() == [2, 1, 3, 4, 0]
    # the exact-repeat block is unchanged: none of these is within 1.5 cm and 20 degrees
    assert failures.blocked(candidates).tolist() == [False] * 5
    assert failures.blocked(np.stack([pose(0.505, roll=0.05)])).tolist() == [True]


def test_only_recent_failures_order_and_zero_turns_it_off():
    failures = memory(recent_attempts=3)
    failures.remember(pose(0.50), 'slipped', attempt=1, planner='haf')
    candidates = np.stack([pose(0.52), pose(0.70)])
    assert failures.retry_tiers(candidates, ['haf', 'haf'], attempt=4).tolist() == [2, 0]
    assert failures.retry_tiers(candidates, ['haf', 'haf'], attempt=5).tolist() == [0, 0]
    off = memory(recent_attempts=0)
    off.remember(pose(0.50), 'slipped', attempt=1, planner='haf')
    assert off.retry_tiers(candidates, ['haf', 'haf'], attempt=2).tolist() == [0, 0]
    assert off.retry_order(candidates, ['haf', 'haf'], attempt=2).tolist() == [0, 1]


def test_order_is_stable_within_a_tier_and_empty_inputs_work():
    failures = memory()
    assert failures.retry_order(np.zeros((0, 4, 4)), [], attempt=1).tolist() == []
    candidates = np.stack([pose(0.6 + 0.05 * k) for k in range(5)])
    assert failures.retry_order(candidates, ['haf'] * 5, attempt=1).tolist() == [0, 1, 2, 3, 4]


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match='near_radius'):
        memory(near_radius=-0.1)
    with pytest.raises(ValueError, match='recent_attempts'):
        memory(recent_attempts=-1)


def test_only_failures_after_a_given_attempt_block_when_asked():
    failures = memory()
    failures.remember(pose(0.50), 'slipped', attempt=2, planner='haf')
    failures.remember(pose(0.60), 'slipped', attempt=5, planner='haf')
    candidates = np.stack([pose(0.50), pose(0.60), pose(0.70)])
    assert failures.blocked(candidates).tolist() == [True, True, False]
    # a removal at attempt 3: the failure of attempt 2 no longer blocks, that of 5 does
    assert failures.blocked(candidates, after_attempt=3).tolist() == [False, True, False]
    np.testing.assert_allclose(failures.recent_positions(6), [[0.60, 0.0, 0.05]])
    assert memory(recent_attempts=0).recent_positions(6).shape == (0, 3)
