"""Memory of the grasps that failed in this run, so the same failing grasp is not retried.

The HAF paper's milk package failed seven times in a row at the same spot. Two grasps are
"the same" when their TCPs are within ``radius`` m and both their approach directions and
their closing axes (up to sign: the jaws are symmetric) are within ``angle`` rad. A grasp
that has failed ``max_failures`` times is blocked for the rest of the run. World frame, m.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List

import numpy as np


@dataclass
class FailedGrasp:
    """One failed execution: its pose (4x4 world_T_grasp), outcome and attempt number."""

    pose: np.ndarray
    outcome: str
    attempt: int


@dataclass
class FailureMemory:
    """Failed grasps of a run; answers which new hypotheses repeat them."""

    radius: float
    angle: float
    max_failures: int = 1
    failures: List[FailedGrasp] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.radius < 0 or self.angle < 0 or self.max_failures < 1:
            raise ValueError(f'failure memory needs radius >= 0, angle >= 0 and '
                             f'max_failures >= 1, got {self.radius}, {self.angle}, '
                             f'{self.max_failures}')

    def remember(self, pose: np.ndarray, outcome: str, attempt: int) -> None:
        """Record that the grasp at ``pose`` (4x4, world) failed with ``outcome``."""
        self.failures.append(FailedGrasp(np.array(pose, dtype=float), outcome, attempt))

    def similar_failures(self, poses: np.ndarray) -> np.ndarray:
        """(K,) number of remembered failures that each of the (K, 4, 4) ``poses`` repeats."""
        poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
        if not self.failures:
            return np.zeros(poses.shape[0], dtype=int)
        failed = np.stack([f.pose for f in self.failures])            # (F, 4, 4)
        distance = np.linalg.norm(poses[:, None, :3, 3] - failed[None, :, :3, 3], axis=2)
        cos_limit = np.cos(self.angle)
        approach_cos = np.einsum('ki,fi->kf', poses[:, :3, 2], failed[:, :3, 2])
        closing_cos = np.abs(np.einsum('ki,fi->kf', poses[:, :3, 1], failed[:, :3, 1]))
        same = (distance <= self.radius) & (approach_cos >= cos_limit) \
            & (closing_cos >= cos_limit)
        return same.sum(axis=1)

    def blocked(self, poses: np.ndarray) -> np.ndarray:
        """(K,) True for the poses that have already failed ``max_failures`` times."""
        return self.similar_failures(poses) >= self.max_failures

    def __len__(self) -> int:
        return len(self.failures)
