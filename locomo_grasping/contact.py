"""LoCoMo contact probability (Adjigble et al. 2018, eq. 3-5 and 7) and the finger model.

Pure numpy/scipy, no ROS.

The finger model is the pad face of ``bin_picking.hand_geometry.HandGeometry`` (the one source
of hand geometry) sampled with ``HandGeometry.pad_points``, with the same zero-moment shift
features as the object (computed on the pad's own points with the same rho). Pad frame: origin
at the pad centre, x along the finger width, z along the approach, outward pad normal +y
(towards the object); the face is y = profile(x) (0 for flat pads).

Comparing an object point with its projection on the pad (eq. 5): both shifts are expressed
in the object point's (normal, tangential) coordinates. The pad's outward normal is opposite
to the object's, so a pad shift ``(p_par, p_perp)`` in its own frame becomes ``(-p_par,
p_perp)`` there: the error is ``(o_par + p_par, o_perp - p_perp)``. A flat pad (shift 0 in
its interior) therefore matches flat object patches, and a rounded pad matches concave ones.

The Gaussian of eq. 3-4 normalised to 1 at zero error is ``exp(-0.5 e' S^-1 e)``; S is
diagonal here: (sigma_normal**2, sigma_tangential**2).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
from scipy.spatial import cKDTree

from bin_picking.hand_geometry import HandGeometry

from .features import zero_moment_shift


def locomo_probability(error_normal: np.ndarray, error_tangential: np.ndarray,
                       sigma_normal: float, sigma_tangential: float) -> np.ndarray:
    """LoCoMo probability C (eq. 3) of shift errors along the normal and tangential (m).

    1 for identical shifts, falling as a Gaussian with standard deviations ``sigma_normal``
    and ``sigma_tangential`` (m). Shapes broadcast.
    """
    if sigma_normal <= 0 or sigma_tangential <= 0:
        raise ValueError('LoCoMo sigmas must be positive')
    exponent = (np.square(error_normal) / (sigma_normal * sigma_normal)
                + np.square(error_tangential) / (sigma_tangential * sigma_tangential))
    return np.exp(-0.5 * exponent)


@dataclass(frozen=True)
class FingerModel:
    """Sampled pad face with its zero-moment shift features (pad frame, metres).

    ``shift_normal`` / ``shift_tangential``: (nx, nz) grids over x in [-width/2, width/2] and
    z in [-length/2, length/2]; ``spacing_x``, ``spacing_z`` the grid steps; ``pad_radius``
    describes the face profile (0: flat).
    """

    width: float
    length: float
    pad_radius: float
    spacing_x: float
    spacing_z: float
    shift_normal: np.ndarray
    shift_tangential: np.ndarray

    @property
    def area(self) -> float:
        """Pad area, m^2."""
        return self.width * self.length

    def profile(self, x: np.ndarray) -> np.ndarray:
        """y of the pad face (pad frame, m) at width coordinate ``x`` (m)."""
        if self.pad_radius <= 0:
            return np.zeros_like(x)
        r = self.pad_radius
        return np.sqrt(np.clip(r * r - np.square(x), 0.0, None)) - r

    def features_at(self, x: np.ndarray, z: np.ndarray):
        """Pad shift (normal, tangential) at pad coordinates x, z (m): nearest grid sample."""
        nx, nz = self.shift_normal.shape
        ix = np.clip(np.rint((x + self.width / 2) / self.spacing_x), 0, nx - 1).astype(np.intp)
        iz = np.clip(np.rint((z + self.length / 2) / self.spacing_z), 0, nz - 1).astype(np.intp)
        return self.shift_normal[ix, iz], self.shift_tangential[ix, iz]


def finger_model(hand: HandGeometry, rho: float, spacing: float = 0.001) -> FingerModel:
    """The pad of ``hand`` sampled every ``spacing`` m with its zero-moment shift (radius rho).

    The features describe the pad's surface shape, not its outline: they are computed on the
    pad's face extended by rho on every side (a flat pad has zero shift everywhere, a rounded
    one a constant shift along its normal); the pad's finite size enters C_i through the
    integration over its rectangle (eq. 7).
    """
    pad = hand.pad_points(spacing)
    nx = np.unique(pad[:, 0]).size
    nz = np.unique(pad[:, 2]).size
    extended_hand = replace(hand, finger_width=hand.finger_width + 2 * rho,
                            pad_length=hand.pad_length + 2 * rho)
    extended = extended_hand.pad_points(spacing)
    if hand.pad_radius > 0:
        extended = extended[np.abs(extended[:, 0]) <= hand.pad_radius]
    # outward normals of the face: +y for a flat pad, radial for a rounded one
    normals = np.zeros_like(extended)
    if hand.pad_radius > 0:
        radial = np.column_stack([extended[:, 0], extended[:, 1] + hand.pad_radius,
                                  np.zeros(len(extended))])
        normals = radial / np.linalg.norm(radial, axis=1, keepdims=True)
    else:
        normals[:, 1] = 1.0
    _, along, tangential, _ = zero_moment_shift(extended, normals, rho)
    _, nearest = cKDTree(extended[:, [0, 2]]).query(pad[:, [0, 2]])
    return FingerModel(width=hand.finger_width, length=hand.pad_length,
                       pad_radius=hand.pad_radius,
                       spacing_x=hand.finger_width / max(nx - 1, 1),
                       spacing_z=hand.pad_length / max(nz - 1, 1),
                       shift_normal=along[nearest].reshape(nx, nz),
                       shift_tangential=tangential[nearest].reshape(nx, nz))


def patch_probability(finger: FingerModel, offsets: np.ndarray, shift_normal: np.ndarray,
                      shift_tangential: np.ndarray, sigma_normal: float,
                      sigma_tangential: float, max_distance: float) -> np.ndarray:
    """Per-point LoCoMo probability of object points against one pad pose (eq. 3, 5).

    ``offsets`` (P, 3): object points in the pad frame (x width, y along the pad normal
    towards the object, z approach). Points farther than ``max_distance`` m from the pad face
    (or outside its rectangle) get 0. ``shift_*`` are the object points' own features (m).
    """
    x, y, z = offsets[:, 0], offsets[:, 1], offsets[:, 2]
    inside = (np.abs(x) <= finger.width / 2) & (np.abs(z) <= finger.length / 2) \
        & (np.abs(y - finger.profile(x)) <= max_distance)
    pad_normal, pad_tangential = finger.features_at(x, z)
    probability = locomo_probability(shift_normal + pad_normal,
                                     shift_tangential - pad_tangential,
                                     sigma_normal, sigma_tangential)
    return np.where(inside, probability, 0.0)


def finger_pose_probabilities(points: np.ndarray, shift_normal: np.ndarray,
                              shift_tangential: np.ndarray, contact_points: np.ndarray,
                              contact_normals: np.ndarray, tangent_first: np.ndarray,
                              tangent_second: np.ndarray, angles: np.ndarray,
                              finger: FingerModel, sigma_normal: float,
                              sigma_tangential: float, max_distance: float,
                              expected_points: np.ndarray, tree: cKDTree = None,
                              depth_offsets: Sequence[float] = (0.0,)) -> np.ndarray:
    """C_i (eq. 7) of a pad on each contact, per approach angle and depth offset: (C, K, D).

    For contact c, angle k and offset d the pad's outward normal is -normal_c, its approach
    axis ``a = cos(a_k) t1_c + sin(a_k) t2_c`` and its centre ``contact - offset_d * a`` (the
    contact lies offset_d m from the pad centre towards the fingertip). The object points
    within ``max_distance`` m of the pad face are projected onto it and their LoCoMo
    probabilities summed, then divided by ``expected_points`` (C,): how many points a plane
    filling the pad would give (Ns in eq. 7). The result is clipped to [0, 1]. All points
    and vectors in one frame (m). One neighbour search serves every pose; for a pad whose
    features are uniform (flat pads) the per-point probabilities are computed once.
    """
    tree = cKDTree(points) if tree is None else tree
    depth_offsets = np.atleast_1d(np.asarray(depth_offsets, dtype=np.float64))
    n_contacts, n_angles, n_depths = contact_points.shape[0], len(angles), depth_offsets.size
    sums = np.zeros((n_contacts, n_angles, n_depths))
    if n_contacts == 0:
        return sums
    reach = float(np.hypot(finger.width / 2, finger.length / 2
                           + np.abs(depth_offsets).max())) + 1e-6
    contact_tree = cKDTree(contact_points)
    neighbours = contact_tree.sparse_distance_matrix(tree, reach, output_type='ndarray')
    contact_index = neighbours['i'].astype(np.intp)
    point_index = neighbours['j'].astype(np.intp)
    # row gathers with np.take (cheaper than fancy indexing; the same values)
    offset = np.take(points, point_index, axis=0)
    offset -= np.take(contact_points, contact_index, axis=0)
    height = np.einsum('ij,ij->i', offset, np.take(contact_normals, contact_index, axis=0))
    # features that vary by less than 0.1 mm over the pad are uniform (sigmas are mm)
    uniform = finger.pad_radius <= 0 and np.ptp(finger.shift_normal) < 1e-4 \
        and np.ptp(finger.shift_tangential) < 1e-4
    if uniform:
        _uniform_pad_sums(sums, finger, shift_normal, shift_tangential, tangent_first,
                          tangent_second, angles, sigma_normal, sigma_tangential,
                          max_distance, depth_offsets, contact_index, point_index, offset,
                          height)
        return np.clip(sums / np.maximum(expected_points, 1.0)[:, None, None], 0.0, 1.0)
    # near the pad plane at all (cheap pre-filter before the pose loop)
    near = np.abs(height) <= max_distance + max(finger.pad_radius, 0.0)
    contact_index, point_index, offset = contact_index[near], point_index[near], offset[near]
    height = height[near]
    u1 = np.einsum('ij,ij->i', offset, tangent_first[contact_index])
    u2 = np.einsum('ij,ij->i', offset, tangent_second[contact_index])
    object_normal = shift_normal[point_index]
    object_tangential = shift_tangential[point_index]
    pad_y = -height   # pad +y points into the object, i.e. along -normal
    for k, angle in enumerate(angles):
        cos_a, sin_a = np.cos(angle), np.sin(angle)
        across = -u1 * sin_a + u2 * cos_a        # pad x (width)
        along_centre = u1 * cos_a + u2 * sin_a   # pad z (approach) of a centred pad
        for d, depth in enumerate(depth_offsets):
            along = along_centre + depth
            probability = patch_probability(
                finger, np.column_stack([across, pad_y, along]), object_normal,
                object_tangential, sigma_normal, sigma_tangential, max_distance)
            sums[:, k, d] = np.bincount(contact_index, weights=probability,
                                        minlength=n_contacts)
    return np.clip(sums / np.maximum(expected_points, 1.0)[:, None, None], 0.0, 1.0)


def _uniform_pad_sums(sums: np.ndarray, finger: FingerModel, shift_normal: np.ndarray,
                      shift_tangential: np.ndarray, tangent_first: np.ndarray,
                      tangent_second: np.ndarray, angles: np.ndarray, sigma_normal: float,
                      sigma_tangential: float, max_distance: float,
                      depth_offsets: np.ndarray, contact_index: np.ndarray,
                      point_index: np.ndarray, offset: np.ndarray, height: np.ndarray
                      ) -> None:
    """The probability sums (C, K, D, into ``sums``) of :func:`finger_pose_probabilities`
    for a pad of uniform features: the (contact, point) pairs ``contact_index`` /
    ``point_index`` with the point's ``offset`` (m, (P, 3)) from the contact and its
    ``height`` (m) along the contact's normal. Only the pairs within ``max_distance`` of
    the pad plane with a positive probability are kept, before their tangential
    coordinates are computed; per approach angle only those within the pad's width go
    through the depth offsets. The same terms summed in the same order as masking every
    pair per pose (session 6's code, tested bit for bit)."""
    pad_normal = float(finger.shift_normal.mean())
    pad_tangential = float(finger.shift_tangential.mean())
    n_contacts = sums.shape[0]
    index = np.flatnonzero(np.abs(height) <= max_distance)
    contact_index = np.take(contact_index, index)
    point_index = np.take(point_index, index)
    weight = locomo_probability(np.take(shift_normal, point_index) + pad_normal,
                                np.take(shift_tangential, point_index) - pad_tangential,
                                sigma_normal, sigma_tangential)
    keep = np.flatnonzero(weight > 0)
    index = np.take(index, keep)
    contact_index, weight = np.take(contact_index, keep), np.take(weight, keep)
    offset = np.take(offset, index, axis=0)
    u1 = np.einsum('ij,ij->i', offset, np.take(tangent_first, contact_index, axis=0))
    u2 = np.einsum('ij,ij->i', offset, np.take(tangent_second, contact_index, axis=0))
    minus_u1 = -u1
    half_width, half_length = finger.width / 2, finger.length / 2
    for k, angle in enumerate(angles):
        cos_a, sin_a = np.cos(angle), np.sin(angle)
        across = minus_u1 * sin_a              # pad x (width): -u1 sin + u2 cos
        across += u2 * cos_a
        np.abs(across, out=across)
        within = np.flatnonzero(across <= half_width)
        along = np.take(u1, within) * cos_a    # pad z (approach) of a centred pad
        along += np.take(u2, within) * sin_a
        contact_within, weight_within = np.take(contact_index, within), np.take(weight, within)
        for d, depth in enumerate(depth_offsets):
            shifted = along + depth
            np.abs(shifted, out=shifted)
            inside = np.flatnonzero(shifted <= half_length)
            sums[:, k, d] = np.bincount(np.take(contact_within, inside),
                                        weights=np.take(weight_within, inside),
                                        minlength=n_contacts)


def expected_points_on_pad(finger: FingerModel, neighbours: np.ndarray, shift: np.ndarray,
                           valid: np.ndarray, rho: float) -> float:
    """Ns of eq. 7: how many points of this cloud a flat patch under the whole pad holds.

    The cloud's areal density is measured, not assumed: the median number of points in the
    rho-balls of flat points (valid, shift below rho / 10) divided by the ball's disc area
    pi rho^2, times the pad area. Falls back to all valid points when none is flat.
    """
    flat = valid & (np.linalg.norm(shift, axis=1) < 0.1 * rho)
    if not flat.any():
        flat = valid
    if not flat.any():
        return 1.0
    density = float(np.median(neighbours[flat])) / (np.pi * rho * rho)
    return max(1.0, finger.area * density)
