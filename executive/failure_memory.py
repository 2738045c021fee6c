"""Memory of the grasps that failed in this run, so the same failing grasp is not retried.

The HAF paper's milk package failed seven times in a row at the same spot. Two grasps are
"the same" when their TCPs are within ``radius`` m and both their approach directions and
their closing axes (up to sign: the jaws are symmetric) are within ``angle`` rad. A grasp
that has failed ``max_failures`` times is blocked for the rest of the run. World frame, m.

A blocked pose is only the exact repeat: in the issue-14 runs one object failed 16 of 17
HAF attempts with grasps a few centimetres or degrees apart. So the memory also orders the
next hypotheses (``retry_order``) around the failures of the last ``recent_attempts``
attempts: first grasps of *other objects* (TCP farther than ``near_radius`` from every
recent failure), then grasps of the object that just failed that differ from its failure
(closing axis or approach more than ``retry_angle`` apart: another roll or tilt, or
another planner; with ``other_planner_first`` the other planner's grasps on it before
other rolls of the planner that failed), and only then its near-identical retries (same
planner, same roll and approach within ``retry_angle``). The order is stable within each
tier, so the planners' ranking decides among equals; nothing is blocked by it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Sequence

import numpy as np


@dataclass
class FailedGrasp:
    """One failed execution: its pose (4x4 world_T_grasp), outcome, attempt number and the
    planner that proposed it."""

    pose: np.ndarray
    outcome: str
    attempt: int
    planner: str = ''


@dataclass
class FailureMemory:
    """Failed grasps of a run; answers which new hypotheses repeat them."""

    radius: float
    angle: float
    max_failures: int = 1
    near_radius: float = 0.04       # m: a grasp this close to a recent failure is on its object
    retry_angle: float = 0.5        # rad: closer axes (same planner) = a near-identical retry
    recent_attempts: int = 3        # failures of the last N attempts order the next (0: off)
    other_planner_first: bool = False   # near a failure: the other planner's grasps first
    failures: List[FailedGrasp] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.radius < 0 or self.angle < 0 or self.max_failures < 1:
            raise ValueError(f'failure memory needs radius >= 0, angle >= 0 and '
                             f'max_failures >= 1, got {self.radius}, {self.angle}, '
                             f'{self.max_failures}')
        if self.near_radius < 0 or self.retry_angle < 0 or self.recent_attempts < 0:
            raise ValueError(f'failure memory needs near_radius >= 0, retry_angle >= 0 and '
                             f'recent_attempts >= 0, got {self.near_radius}, '
                             f'{self.retry_angle}, {self.recent_attempts}')

    def remember(self, pose: np.ndarray, outcome: str, attempt: int,
                 planner: str = '') -> None:
        """Record that the grasp at ``pose`` (4x4, world) of ``planner`` failed with
        ``outcome`` at attempt number ``attempt``."""
        self.failures.append(FailedGrasp(np.array(pose, dtype=float), outcome, attempt,
                                         planner))

    def retry_tiers(self, poses: np.ndarray, planners: Sequence[str],
                    attempt: int) -> np.ndarray:
        """(K,) tier of each of the (K, 4, 4) ``poses`` (hypotheses of ``planners``) before
        attempt number ``attempt``: 0 = not near a recent failure (another object),
        1 = near one but another roll, approach or planner, 2 = a near-identical retry."""
        poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
        tiers = np.zeros(poses.shape[0], dtype=int)
        recent = [f for f in self.failures
                  if self.recent_attempts and attempt - f.attempt <= self.recent_attempts]
        if not recent or not len(poses):
            return tiers
        failed = np.stack([f.pose for f in recent])                     # (F, 4, 4)
        near = np.linalg.norm(poses[:, None, :3, 3] - failed[None, :, :3, 3],
                              axis=2) <= self.near_radius               # (K, F)
        cos_limit = np.cos(self.retry_angle)
        same_approach = np.einsum('ki,fi->kf', poses[:, :3, 2], failed[:, :3, 2]) >= cos_limit
        same_roll = np.abs(np.einsum('ki,fi->kf', poses[:, :3, 1],
                                     failed[:, :3, 1])) >= cos_limit
        failed_planners = np.array([f.planner for f in recent], dtype=object)
        same_planner = (np.asarray(list(planners), dtype=object)[:, None]
                        == failed_planners[None, :])
        identical = near & same_approach & same_roll & same_planner
        tiers[near.any(axis=1)] = 1
        if self.other_planner_first:
            tiers[(near & same_planner).any(axis=1)] = 2
            tiers[identical.any(axis=1)] = 3
        else:
            tiers[identical.any(axis=1)] = 2
        return tiers

    def recent_positions(self, attempt: int) -> np.ndarray:
        """(F, 3) world TCP positions (m) of the failures of the last ``recent_attempts``
        attempts before attempt number ``attempt`` (empty when off)."""
        recent = [f.pose[:3, 3] for f in self.failures
                  if self.recent_attempts and attempt - f.attempt <= self.recent_attempts]
        return np.asarray(recent, dtype=float).reshape(-1, 3)

    def retry_order(self, poses: np.ndarray, planners: Sequence[str],
                    attempt: int) -> np.ndarray:
        """Indices of the hypotheses in the order to try them (see ``retry_tiers``; stable:
        the given ranking within a tier)."""
        return np.argsort(self.retry_tiers(poses, planners, attempt), kind='stable')

    def similar_failures(self, poses: np.ndarray, after_attempt: int = 0) -> np.ndarray:
        """(K,) number of remembered failures that each of the (K, 4, 4) ``poses`` repeats;
        only the failures of attempts after number ``after_attempt`` count (0: all)."""
        poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
        counted = [f for f in self.failures if f.attempt > after_attempt]
        if not counted:
            return np.zeros(poses.shape[0], dtype=int)
        failed = np.stack([f.pose for f in counted])                  # (F, 4, 4)
        distance = np.linalg.norm(poses[:, None, :3, 3] - failed[None, :, :3, 3], axis=2)
        cos_limit = np.cos(self.angle)
        approach_cos = np.einsum('ki,fi->kf', poses[:, :3, 2], failed[:, :3, 2])
        closing_cos = np.abs(np.einsum('ki,fi->kf', poses[:, :3, 1], failed[:, :3, 1]))
        same = (distance <= self.radius) & (approach_cos >= cos_limit) \
            & (closing_cos >= cos_limit)
        return same.sum(axis=1)

    def blocked(self, poses: np.ndarray, after_attempt: int = 0) -> np.ndarray:
        """(K,) True for the poses that have already failed ``max_failures`` times (in the
        attempts after number ``after_attempt``; 0: in the whole run)."""
        return self.similar_failures(poses, after_attempt) >= self.max_failures

    def __len__(self) -> int:
        return len(self.failures)
