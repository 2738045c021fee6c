"""Grasp hypotheses as plain Python objects (no ROS): what every planner returns.

The grasp frame convention is the package's (see ``bin_picking``): +z approach, +y closing,
origin at the TCP. Poses are 4x4 ``world_T_grasp`` matrices in the cloud's frame, metres.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Tuple

import numpy as np

from bin_picking.transforms import frame_from_axes, make_transform

DEFAULT_PRE_GRASP_DISTANCE = 0.07  # m, as in the HAF paper


class PlanningError(ValueError):
    """Input a planner cannot work with (empty cloud, no points in region, ...).

    The message is meant for a person: it says what was wrong with the input.
    """


@dataclass
class GraspCandidate:
    """One ranked parallel-jaw grasp in the cloud frame.

    pose: 4x4 frame -> grasp TCP (m). opening_width: pad distance before closing (m).
    finger_points: (2, 3) pad centres at contact (m), the -y finger first.
    roll: rad, about the approach; tilt: rad, angle of the approach from straight down.
    """

    pose: np.ndarray
    opening_width: float
    score: float
    planner: str
    finger_points: np.ndarray
    roll: float = 0.0
    tilt: float = 0.0
    finger_contact_probability: Tuple[float, ...] = ()
    pre_grasp_distance: float = DEFAULT_PRE_GRASP_DISTANCE
    details: dict = field(default_factory=dict)

    @property
    def position(self) -> np.ndarray:
        """TCP position (3,), m."""
        return self.pose[:3, 3]

    @property
    def approach(self) -> np.ndarray:
        """Unit approach vector (3,): +z of the grasp frame."""
        return self.pose[:3, 2]

    @property
    def closing_axis(self) -> np.ndarray:
        """Unit closing direction (3,): +y of the grasp frame."""
        return self.pose[:3, 1]

    def pre_grasp_pose(self, distance: Optional[float] = None) -> np.ndarray:
        """4x4 pose ``distance`` m back along the approach (default ``pre_grasp_distance``)."""
        distance = self.pre_grasp_distance if distance is None else distance
        pre = self.pose.copy()
        pre[:3, 3] = self.position - distance * self.approach
        return pre

    def to_dict(self) -> dict:
        """JSON-ready description (lists, floats)."""
        return {
            'planner': self.planner, 'score': float(self.score),
            'position': self.position.tolist(), 'approach': self.approach.tolist(),
            'closing_axis': self.closing_axis.tolist(), 'pose': self.pose.tolist(),
            'roll': float(self.roll), 'tilt': float(self.tilt),
            'opening_width': float(self.opening_width),
            'finger_points': np.asarray(self.finger_points).tolist(),
            'finger_contact_probability': [float(c) for c in self.finger_contact_probability],
        }


def grasp_pose(centre, approach, closing) -> np.ndarray:
    """4x4 grasp pose with TCP at ``centre`` (m), +z along ``approach``, +y along ``closing``."""
    return make_transform(frame_from_axes(approach, closing), centre)


def finger_points_of(pose: np.ndarray, width: float) -> np.ndarray:
    """The two pad centres (2, 3) of a grasp ``pose`` closed to ``width`` m (-y finger first)."""
    half = width / 2.0
    return np.stack([pose[:3, 3] - half * pose[:3, 1], pose[:3, 3] + half * pose[:3, 1]])


def tilt_of(approach) -> float:
    """Angle (rad) between an approach vector and straight down (0, 0, -1)."""
    approach = np.asarray(approach, dtype=float)
    return float(np.arccos(np.clip(-approach[2] / np.linalg.norm(approach), -1.0, 1.0)))
