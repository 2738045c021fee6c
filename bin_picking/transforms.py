"""Rigid transforms in numpy: rotations, quaternions (x, y, z, w) and 4x4 homogeneous matrices.

Pure numpy, no ROS. A transform ``a_T_b`` maps coordinates in frame b to frame a, in metres.
"""
from __future__ import annotations

import numpy as np

QUATERNION_NORM_TOLERANCE = 1e-3


def normalise_quaternion(quaternion_xyzw, tolerance: float = QUATERNION_NORM_TOLERANCE
                         ) -> np.ndarray:
    """Return the unit quaternion (x, y, z, w); raise ValueError if it is far from unit length.

    A quaternion whose norm differs from 1 by more than ``tolerance`` is refused (it is more
    likely a bug than rounding), as are NaN and zero quaternions.
    """
    q = np.asarray(quaternion_xyzw, dtype=float).reshape(4)
    if not np.all(np.isfinite(q)):
        raise ValueError(f'quaternion has non-finite components: {q.tolist()}')
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > tolerance:
        raise ValueError(f'quaternion is not unit length (norm {norm:.6f}, tolerance '
                         f'{tolerance}): {q.tolist()}')
    return q / norm


def quaternion_to_matrix(quaternion_xyzw) -> np.ndarray:
    """3x3 rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = np.asarray(quaternion_xyzw, dtype=float)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quaternion(rotation) -> np.ndarray:
    """Unit quaternion (x, y, z, w) with w >= 0 of a 3x3 rotation matrix (Shepperd's method)."""
    m = np.asarray(rotation, dtype=float)[:3, :3]
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def rotation_about_axis(axis, angle: float) -> np.ndarray:
    """3x3 rotation by ``angle`` (rad) about a (not necessarily unit) ``axis`` (Rodrigues)."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def rot_x(angle: float) -> np.ndarray:
    """3x3 rotation about x by ``angle`` rad."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    """3x3 rotation about y by ``angle`` rad."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(angle: float) -> np.ndarray:
    """3x3 rotation about z by ``angle`` rad."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def make_transform(rotation=None, translation=None) -> np.ndarray:
    """4x4 homogeneous transform from a 3x3 rotation and a translation (m)."""
    transform = np.eye(4)
    if rotation is not None:
        transform[:3, :3] = rotation
    if translation is not None:
        transform[:3, 3] = np.asarray(translation, dtype=float).reshape(3)
    return transform


def invert_transform(transform) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (rotation transposed, translation mapped back)."""
    transform = np.asarray(transform, dtype=float)
    inverse = np.eye(4)
    inverse[:3, :3] = transform[:3, :3].T
    inverse[:3, 3] = -transform[:3, :3].T @ transform[:3, 3]
    return inverse


def transform_points(transform, points) -> np.ndarray:
    """Apply a 4x4 transform to an (N, 3) array of points (m); returns float64 (N, 3)."""
    transform = np.asarray(transform, dtype=float)
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    return points @ transform[:3, :3].T + transform[:3, 3]


def frame_from_axes(approach, closing) -> np.ndarray:
    """3x3 rotation whose z column is ``approach`` and y column is ``closing``.

    ``closing`` is made orthogonal to ``approach`` (Gram-Schmidt); x = y cross z. Raises
    ValueError when the two are (nearly) parallel or zero.
    """
    z = np.asarray(approach, dtype=float).reshape(3)
    norm = np.linalg.norm(z)
    if not np.isfinite(norm) or norm < 1e-9:
        raise ValueError('approach vector is zero or not finite')
    z = z / norm
    y = np.asarray(closing, dtype=float).reshape(3)
    y = y - z * float(y @ z)
    norm = np.linalg.norm(y)
    if not np.isfinite(norm) or norm < 1e-6:
        raise ValueError('closing direction is parallel to the approach vector')
    y = y / norm
    x = np.cross(y, z)
    return np.column_stack([x, y, z])


def is_rigid_transform(transform, tolerance: float = 1e-6) -> bool:
    """True when ``transform`` is a finite 4x4 matrix with an orthonormal, proper rotation."""
    transform = np.asarray(transform, dtype=float)
    if transform.shape != (4, 4) or not np.all(np.isfinite(transform)):
        return False
    rotation = transform[:3, :3]
    return (np.allclose(rotation @ rotation.T, np.eye(3), atol=tolerance)
            and abs(np.linalg.det(rotation) - 1.0) < tolerance
            and np.allclose(transform[3], [0, 0, 0, 1], atol=tolerance))
