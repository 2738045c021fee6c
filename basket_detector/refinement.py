"""Stage 5 of the basket detector: the model's signed distance and its robust refinement.

The basket model is the union of a floor box and four wall boxes (basket frame: origin at
the centre of the inner floor, x along the long side, z up; metres). :func:`box_union_sdf`
is the signed distance of points to it (with its gradient); :func:`refine` is the robust
(Cauchy) Gauss-Newton over the pose and, for unknown dimensions, the inner length, width,
wall height and wall thickness.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np

from bin_picking.basket_detector.geometry import to_frame
from bin_picking.basket_detector.settings import BasketDetectorSettings
from bin_picking.transforms import rotation_about_axis


def _basket_boxes(length: float, width: float, height: float, thickness: float,
                  floor: float) -> tuple:
    """(centre, half extents) of the floor, the +x wall and the +y wall (basket frame, m);
    the -x and -y walls are their mirror images."""
    half_l, half_w = length / 2.0, width / 2.0
    wall_centre_z = (height - floor) / 2.0
    wall_half_z = (height + floor) / 2.0
    return (
        ((0.0, 0.0, -floor / 2.0), (half_l + thickness, half_w + thickness, floor / 2.0)),
        ((half_l + thickness / 2.0, 0.0, wall_centre_z),
         (thickness / 2.0, half_w + thickness, wall_half_z)),
        ((0.0, half_w + thickness / 2.0, wall_centre_z),
         (half_l, thickness / 2.0, wall_half_z)),
    )


def box_union_sdf(local: np.ndarray, length: float, width: float, height: float,
                  thickness: float, floor: float, gradient: bool = False):
    """Signed distance (m) of basket-frame points to the union of the floor and wall boxes;
    with ``gradient`` also its (N, 3) gradient with respect to the points."""
    # the basket is symmetric: fold x and y onto the positive side (walls x_pos and y_pos)
    x, y, z = np.abs(local[:, 0]), np.abs(local[:, 1]), local[:, 2]
    best = None
    best_q = None
    for (cx, cy, cz), (hx, hy, hz) in _basket_boxes(length, width, height, thickness, floor):
        qx = np.abs(x - cx) - hx
        qy = np.abs(y - cy) - hy
        qz = np.abs(z - cz) - hz
        outside = np.sqrt(np.maximum(qx, 0.0) ** 2 + np.maximum(qy, 0.0) ** 2
                          + np.maximum(qz, 0.0) ** 2)
        distance = outside + np.minimum(np.maximum(np.maximum(qx, qy), qz), 0.0)
        if best is None:
            best = distance
            if gradient:
                best_q = [qx, qy, qz, x - cx, y - cy, z - cz]
            continue
        closer = distance < best
        best = np.where(closer, distance, best)
        if gradient:
            best_q = [np.where(closer, new, old) for new, old in
                      zip((qx, qy, qz, x - cx, y - cy, z - cz), best_q)]
    if not gradient:
        return best
    q = np.column_stack(best_q[:3])
    offset_sign = np.sign(np.column_stack(best_q[3:]))
    positive = np.maximum(q, 0.0)
    length_out = np.linalg.norm(positive, axis=1)
    outside = length_out > 1e-12
    grad = np.zeros_like(q)
    grad[outside] = positive[outside] / length_out[outside, None]
    inside = ~outside
    grad[inside, np.argmax(q[inside], axis=1)] = 1.0
    grad *= offset_sign
    grad[:, 0] *= np.where(local[:, 0] < 0, -1.0, 1.0)  # unfold
    grad[:, 1] *= np.where(local[:, 1] < 0, -1.0, 1.0)
    return best, grad


def refine(points_local: np.ndarray, dims: np.ndarray, half_outer: np.ndarray,
           sides_seen: np.ndarray, settings: BasketDetectorSettings, fit_dims: bool,
           iterations: int = 12) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robust Gauss-Newton (iteratively reweighted, Cauchy weights) of the pose and, with
    ``fit_dims``, the inner length, width, wall height and wall thickness.

    Residuals: the signed distance of every point (floor frame, m) to the floor and wall
    boxes, and for every side seen the gap between the model's outer face and the measured
    outer rim edge (``half_outer``; these fix the wall thickness, which the inner faces alone
    cannot). ``dims`` = (L, W, H, t). Pose derivatives are analytic (SDF gradient), the
    dimension derivatives forward differences. Returns (rotation 3x3, translation (3,), dims
    (4,)) of the model in the frame of ``points_local``.
    """
    floor = settings.floor_thickness
    scale = settings.fit_scale
    edge_weight = 0.05 * points_local.shape[0]
    size = 10 if fit_dims else 6
    signs = np.array([1.0, -1.0, 1.0, -1.0])
    seen = np.flatnonzero(sides_seen)
    rotation, translation = np.eye(3), np.zeros(3)
    dims = np.asarray(dims, dtype=float).copy()
    step = 1e-4

    def edge_residuals(translation: np.ndarray, current: np.ndarray) -> np.ndarray:
        length, width, _, thickness = current
        outer = np.array([length, length, width, width]) / 2.0 + thickness
        shift = np.array([translation[0], translation[0], translation[1], translation[1]])
        return (outer + signs * shift - np.repeat(half_outer, 2))[seen]

    for _ in range(iterations):
        local = to_frame(points_local, translation, rotation)
        on_points, grad = box_union_sdf(local, *dims, floor, gradient=True)
        on_edges = edge_residuals(translation, dims)
        jacobian = np.zeros((on_points.size + on_edges.size, size))
        count = on_points.size
        # local' = R(w)^T (local - dt): d/d(dt) = -grad, d/dw = grad x local
        jacobian[:count, 0:3] = -grad
        jacobian[:count, 3:6] = np.cross(grad, local)
        # edges: the translation moves in the model frame, dt maps through the rotation
        for column in range(3):
            jacobian[count:, column] = (edge_residuals(translation + step * rotation[:, column],
                                                       dims) - on_edges) / step
        if fit_dims:
            for index in range(4):
                shifted = dims.copy()
                shifted[index] += step
                jacobian[:count, 6 + index] = (box_union_sdf(local, *shifted, floor)
                                               - on_points) / step
                jacobian[count:, 6 + index] = (edge_residuals(translation, shifted)
                                               - on_edges) / step
        weights = np.concatenate([1.0 / (1.0 + (on_points / scale) ** 2),
                                  edge_weight / (1.0 + (on_edges / 0.005) ** 2)])
        current = np.concatenate([on_points, on_edges])
        weighted = jacobian * weights[:, None]
        normal = jacobian.T @ weighted
        normal += 1e-3 * np.diag(np.diag(normal)) + 1e-9 * np.eye(size)
        delta = -np.linalg.solve(normal, weighted.T @ current)
        angle = float(np.linalg.norm(delta[3:6]))
        turn = rotation_about_axis(delta[3:6], angle) if angle > 1e-12 else np.eye(3)
        translation = translation + rotation @ delta[:3]
        rotation = rotation @ turn
        if fit_dims:
            dims = dims + delta[6:10]
        if np.abs(delta).max() < 5e-5:  # m and rad
            break
    return rotation, translation, dims
