"""Parallel-jaw hand geometry: the one source of truth for the driver, planners and checks.

Everything is expressed in the grasp frame (see ``bin_picking``): origin at the tool centre
point (TCP) midway between the two finger pads, +z the approach direction, +y the closing
direction, +x = y cross z. Lengths in metres, forces in newtons.

Side view along x (the fingers close along y)::

        +--------------------+   palm: z in [palm_face_z - palm_height, palm_face_z]
        |        palm        |
        +--------------------+   palm_face_z = pad_length / 2 - finger_length
          |  |          |  |
          |  |          |  |     fingers: z in [palm_face_z, +pad_length / 2]
          |##|    TCP   |##|     pads (##): the inner faces, z in [-pad_length/2, +pad_length/2]
          +--+          +--+     fingertips at z = +pad_length / 2
        -y  <-- opening -->  +y

The simulated hand in ``robot_driver`` is built from exactly these boxes, and the executive's
collision checks and the LoCoMo finger model read them from here.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Dict, List, Tuple

import numpy as np


@dataclass(frozen=True)
class OrientedBox:
    """A box: centre (m) and rotation (3x3) in some frame, half extents (m) along its axes."""

    name: str
    centre: Tuple[float, float, float]
    half_extents: Tuple[float, float, float]
    rotation: Tuple[Tuple[float, ...], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

    def transformed(self, transform: np.ndarray) -> 'OrientedBox':
        """The same box expressed in another frame: ``transform`` maps this frame to it."""
        transform = np.asarray(transform, dtype=float)
        centre = transform[:3, :3] @ np.asarray(self.centre) + transform[:3, 3]
        rotation = transform[:3, :3] @ np.asarray(self.rotation)
        return OrientedBox(self.name, tuple(centre), self.half_extents,
                           tuple(map(tuple, rotation)))

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask of the (N, 3) ``points`` (same frame as the box) inside it + margin."""
        local = (np.asarray(points, dtype=float).reshape(-1, 3) - np.asarray(self.centre)) \
            @ np.asarray(self.rotation)
        return np.all(np.abs(local) <= np.asarray(self.half_extents) + margin, axis=1)

    def corners(self) -> np.ndarray:
        """The 8 corners (8, 3) in the box's frame."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        return np.asarray(self.centre) + (signs * np.asarray(self.half_extents)) \
            @ np.asarray(self.rotation).T


@dataclass(frozen=True)
class HandGeometry:
    """Geometry and force limits of a two-finger parallel-jaw hand (grasp frame, metres)."""

    name: str
    max_opening: float        # m, largest distance between the pads (the stroke)
    min_opening: float        # m, distance between the pads when fully closed
    finger_length: float      # m, from the palm face to the fingertip, along z
    finger_width: float       # m, extent of a finger along x
    finger_thickness: float   # m, extent of a finger along y
    pad_length: float         # m, the contact part of the inner face, centred on the TCP
    pad_radius: float         # m, 0 for flat pads; > 0 rounds the pad face (sensorhand)
    palm_width: float         # m, along x
    palm_depth: float         # m, along y
    palm_height: float        # m, along z
    grip_force: float         # N per finger
    finger_friction: float    # Coulomb friction coefficient of the pads
    closing_speed: float      # m/s per finger
    description: str = field(default='', compare=False)

    @property
    def palm_face_z(self) -> float:
        """z of the palm's face (where the fingers start) in the grasp frame, m (negative)."""
        return self.pad_length / 2.0 - self.finger_length

    @property
    def fingertip_z(self) -> float:
        """z of the fingertips in the grasp frame, m."""
        return self.pad_length / 2.0

    def validate_opening(self, opening: float) -> float:
        """Return ``opening`` (m) if the hand can open that far, else raise ValueError."""
        if not np.isfinite(opening):
            raise ValueError(f'opening width is not finite: {opening}')
        if opening > self.max_opening + 1e-9:
            raise ValueError(f'opening width {opening * 1000:.1f} mm exceeds the {self.name} '
                             f'stroke of {self.max_opening * 1000:.1f} mm')
        if opening < self.min_opening - 1e-9:
            raise ValueError(f'opening width {opening * 1000:.1f} mm is below the {self.name} '
                             f'minimum of {self.min_opening * 1000:.1f} mm')
        return float(opening)

    def finger_boxes(self, opening: float) -> List[OrientedBox]:
        """The two finger boxes with the pads ``opening`` m apart (grasp frame).

        ``finger_neg`` is the finger on the -y side (its pad faces +y), ``finger_pos`` on +y.
        """
        half_z = self.finger_length / 2.0
        centre_z = self.fingertip_z - half_z
        half = (self.finger_width / 2.0, self.finger_thickness / 2.0, half_z)
        offset_y = opening / 2.0 + self.finger_thickness / 2.0
        return [OrientedBox('finger_neg', (0.0, -offset_y, centre_z), half),
                OrientedBox('finger_pos', (0.0, offset_y, centre_z), half)]

    def palm_box(self) -> OrientedBox:
        """The palm (hand body) box in the grasp frame."""
        return OrientedBox('palm', (0.0, 0.0, self.palm_face_z - self.palm_height / 2.0),
                           (self.palm_width / 2.0, self.palm_depth / 2.0, self.palm_height / 2.0))

    def collision_boxes(self, opening: float) -> List[OrientedBox]:
        """Palm and both fingers at ``opening`` m: what must not touch anything but the object."""
        return [self.palm_box()] + self.finger_boxes(opening)

    def closing_volume(self, opening: float) -> OrientedBox:
        """The box swept between the pads when closing from ``opening`` (grasp frame)."""
        return OrientedBox('closing_volume', (0.0, 0.0, 0.0),
                           (self.finger_width / 2.0, opening / 2.0, self.pad_length / 2.0))

    def pad_points(self, spacing: float) -> np.ndarray:
        """Sample points (M, 3) on one pad face, in the pad frame: origin at the pad centre,
        x along the finger width, z along the approach, the face at y = 0 and the outward
        normal +y (towards the object). Rounded pads (``pad_radius`` > 0) bulge along +y."""
        nx = max(2, int(round(self.finger_width / spacing)) + 1)
        nz = max(2, int(round(self.pad_length / spacing)) + 1)
        x = np.linspace(-self.finger_width / 2, self.finger_width / 2, nx)
        z = np.linspace(-self.pad_length / 2, self.pad_length / 2, nz)
        grid_x, grid_z = np.meshgrid(x, z, indexing='ij')
        y = np.zeros_like(grid_x)
        if self.pad_radius > 0:
            # a cylinder of radius pad_radius about z: the centre line touches first
            r = self.pad_radius
            y = np.sqrt(np.clip(r * r - grid_x ** 2, 0, None)) - r
        return np.column_stack([grid_x.ravel(), y.ravel(), grid_z.ravel()])


HAND_PROFILES: Dict[str, HandGeometry] = {
    # Schunk PG70 with flat fingers (LoCoMo paper): 68 mm stroke.
    'pg70': HandGeometry(
        name='pg70', max_opening=0.068, min_opening=0.0, finger_length=0.06,
        finger_width=0.02, finger_thickness=0.01, pad_length=0.04, pad_radius=0.0,
        palm_width=0.05, palm_depth=0.09, palm_height=0.06, grip_force=20.0,
        finger_friction=1.0, closing_speed=0.05,
        description='Schunk PG70 parallel gripper, flat fingers, 68 mm stroke'),
    # Otto Bock SensorHand Speed (HAF paper), approximated as a wider parallel hand with
    # rounded pads; the HAF window (14 cm) is scaled to this opening.
    'sensorhand': HandGeometry(
        name='sensorhand', max_opening=0.10, min_opening=0.0, finger_length=0.08,
        finger_width=0.025, finger_thickness=0.015, pad_length=0.04, pad_radius=0.0125,
        palm_width=0.07, palm_depth=0.13, palm_height=0.08, grip_force=25.0,
        finger_friction=1.0, closing_speed=0.08,
        description='Otto Bock SensorHand Speed, approximated: 100 mm opening, rounded pads'),
}


def hand_profile(name: str, **overrides: float) -> HandGeometry:
    """The named hand profile (``pg70`` or ``sensorhand``) with fields replaced by overrides.

    Overrides use the field names of HandGeometry (metres, newtons). Unknown names raise
    ValueError, as do non-positive lengths and a min opening above the max.
    """
    if name not in HAND_PROFILES:
        raise ValueError(f'unknown hand profile {name!r}; known: {sorted(HAND_PROFILES)}')
    base = HAND_PROFILES[name]
    unknown = set(overrides) - set(HandGeometry.__dataclass_fields__)
    if unknown:
        raise ValueError(f'unknown hand geometry fields: {sorted(unknown)}')
    hand = replace(base, **overrides)
    for field_name in ('max_opening', 'finger_length', 'finger_width', 'finger_thickness',
                       'pad_length', 'palm_width', 'palm_depth', 'palm_height', 'grip_force'):
        value = getattr(hand, field_name)
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f'hand {field_name} must be positive, got {value}')
    if hand.min_opening < 0 or hand.min_opening >= hand.max_opening:
        raise ValueError('hand min_opening must be >= 0 and below max_opening')
    if hand.pad_length > hand.finger_length:
        raise ValueError('hand pad_length cannot exceed finger_length')
    return hand
