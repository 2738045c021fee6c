"""LoCoMo stages 3 and 4: contact points, the parallel-jaw kinematic pairing of contacts
(a k-d tree over contact position and normal, never all N^2 pairs), finger matching with
the LoCoMo probability C_i and the eq. 6 ranking. A mixin of
:class:`bin_picking.locomo_grasping.planner.LocomoPlanner` (uses its ``settings``,
``hand``, ``finger``, ``angles`` and ``depth_offsets``). Cloud frame, m, rad; no ROS.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import numpy as np
from scipy.spatial import cKDTree

from bin_picking.hand_geometry import OrientedBox

from .contact import expected_points_on_pad, finger_pose_probabilities
from .contact import locomo_probability
from .features import tangent_bases

WALL_BALL_MARGIN = 1e-3   # m: beyond what a wall pair can use (float rounding of distances)


def _row_keys(rows: np.ndarray) -> np.ndarray:
    """One int64 per row of a 2-D integer array, equal exactly when the rows are equal
    (mixed radix over each column's range; falls back to row ranks when that overflows)."""
    rows = np.asarray(rows, dtype=np.int64)
    if rows.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    low = rows.min(axis=0)
    span = rows.max(axis=0) - low + 1
    if float(np.prod(span.astype(np.float64))) >= 2.0 ** 62:
        return np.unique(rows, axis=0, return_inverse=True)[1].ravel().astype(np.int64)
    strides = np.cumprod(np.r_[1, span[:0:-1]])[::-1]
    return (rows - low) @ strides


@dataclass
class Hypotheses:
    """Ranked grasp hypotheses (all arrays of length H)."""

    first: np.ndarray        # contact index of the -y finger
    second: np.ndarray       # contact index of the +y finger
    centre: np.ndarray       # (H, 3) TCP
    rotation: np.ndarray     # (H, 3, 3) columns x, y (closing), z (approach)
    width: np.ndarray        # contact width, m
    probability: np.ndarray  # (H, 2) C_i of both fingers
    ranking: np.ndarray      # R of eq. 6 with k = 1
    score: np.ndarray        # R * k
    tilt: np.ndarray


class ContactPairing:
    """Contacts, pairing, finger matching and ranking (see the module docstring)."""

    def _contacts(self, features, approach: np.ndarray, max_tilt: float,
                  region: Optional[OrientedBox], support_height: Optional[float] = None
                  ) -> np.ndarray:
        """Indices of the points finger poses are sampled around (valid, usable, spaced).

        One per ``contact_spacing`` cube (and one more for hidden-wall points when the
        features know them); when that gives fewer than ``min_contacts`` (a
        small object), the spacing shrinks as sqrt(count / min_contacts), down to the
        voxel size (every usable point), so small objects still get opposing contacts.

        With ``support_height`` (z of the table or floor, m) and the support obstacle on,
        contacts so low that even the deepest finger pose (the contact the largest depth
        offset towards the fingertip) would put the fingertip into the support are left
        out: on low objects they would otherwise take the cube's contact slot."""
        s = self.settings
        usable = features.valid.copy()
        if region is not None:
            usable &= region.contains(features.points)
        if support_height is not None and s.support_obstacle:
            usable &= features.points[:, 2] >= support_height + self._lowest_contact_height()
        if max_tilt + s.friction_angle < np.pi / 2:
            # the closing axis is perpendicular to the approach and the normal within the
            # friction cone of it: normals too close to the approach can never pair
            limit = np.sin(max_tilt + s.friction_angle)
            usable &= np.abs(features.normals @ approach) <= limit + 1e-9
        candidates = np.flatnonzero(usable)
        spacing = s.contact_spacing
        while True:
            if candidates.size == 0 or spacing <= s.voxel_size:
                return candidates
            keys = np.floor((features.points[candidates]
                             - features.points[candidates].min(axis=0))
                            / spacing).astype(np.int64)
            if features.vertical is not None:
                # hidden-wall voxels (level normals) get their own contact per cube: low on
                # thin objects they are the only side contacts, next to top points
                keys = np.column_stack([keys, features.vertical[candidates]])
            _, first = np.unique(_row_keys(keys), return_index=True)
            if first.size >= s.min_contacts:
                return candidates[np.sort(first)]
            # a small object: too few contacts to find opposing pairs at this spacing;
            # the count on a surface grows as 1 / spacing^2 (every usable point at the
            # voxel size)
            spacing = max(s.voxel_size, spacing * np.sqrt(first.size / s.min_contacts))

    def _deepest_offset(self) -> float:
        """Largest contact offset from the pad centre towards the fingertip (m): the
        deepest of ``depth_offsets``, or with ``fit_depth_to_support`` the pad half length
        less ``min_pad_engagement`` when that is deeper."""
        s = self.settings
        deepest = float(np.max(self.depth_offsets))
        if s.fit_depth_to_support:
            deepest = max(deepest, self.hand.pad_length / 2 - s.min_pad_engagement)
        return deepest

    def _lowest_contact_height(self) -> float:
        """Height above the support (m) below which no finger pose can hold a contact with
        a straight-down approach without its fingertip going lower than allowed."""
        s = self.settings
        tip = s.support_clearance
        if s.fit_depth_to_support:
            tip = max(tip, s.fitted_fingertip_height)
        return self.hand.pad_length / 2 - self._deepest_offset() + tip

    def _fit_depths(self, midpoint: np.ndarray, closing: np.ndarray, approach: np.ndarray,
                    depth: np.ndarray, width: np.ndarray, stroke: float,
                    support_height: float) -> np.ndarray:
        """Contact offsets (m, from the pad centre towards the fingertip) per hypothesis so
        that fingers and palm stay ``fitted_fingertip_height`` above the support (z, m).

        The hand of hypothesis h has its TCP at ``midpoint - depth * approach``, closing
        axis ``closing`` (+y) and approach ``approach`` (+z), open to ``width`` plus the
        clearance. Where its lowest box corner (fingers and palm, as the collision check
        computes it, swept to the pre-grasp) is lower than the target, the hand is moved
        back along the approach until it is not, as long as the contact then stays at
        least ``min_pad_engagement`` from the fingertip and the approach points down (its
        z below -0.2); otherwise the depth is left as it was (the collision check rejects
        the hypothesis). All vectors in the cloud frame, z up."""
        s = self.settings
        hand = self.hand
        sweep = s.pre_grasp_distance if s.check_approach_sweep else 0.0
        boxes = self._hand_boxes(0.0, sweep)
        x_axis = np.cross(closing, approach)
        # z row of the rotation (x, y, z axes' z components), per hypothesis
        row = np.column_stack([x_axis[:, 2], closing[:, 2], approach[:, 2]])
        opening = np.minimum(width + 2 * s.finger_clearance, stroke)
        centre_z = midpoint[:, 2] - depth * approach[:, 2]
        palm_centre, palm_half = boxes[0]
        lowest = centre_z + row @ palm_centre - np.abs(row) @ palm_half
        finger_centre_z, finger_half = boxes[1][0][2], boxes[1][1]
        finger_drop = np.abs(row) @ finger_half
        offset_y = opening / 2 + hand.finger_thickness / 2
        for sign in (-1.0, 1.0):
            finger_z = centre_z + row[:, 1] * sign * offset_y + row[:, 2] * finger_centre_z
            lowest = np.minimum(lowest, finger_z - finger_drop)
        target = support_height + max(s.support_clearance, s.fitted_fingertip_height)
        need = target - lowest
        down = -approach[:, 2]
        lift = np.where((need > 0) & (down > 0.2), need / np.maximum(down, 0.2), 0.0)
        fitted = depth + lift
        ok = fitted <= hand.pad_length / 2 - s.min_pad_engagement + 1e-9
        return np.where(ok, fitted, depth)

    def _finger_probabilities(self, features, contact_index: np.ndarray) -> np.ndarray:
        """C_i of every finger pose: (contacts, angles, depth offsets)."""
        s = self.settings
        n_contacts = contact_index.size
        result = np.zeros((n_contacts, self.angles.size, self.depth_offsets.size))
        if n_contacts == 0:
            return result
        normals = features.normals[contact_index]
        first, second = tangent_bases(normals)
        expected = np.full(n_contacts, expected_points_on_pad(
            self.finger, features.neighbours, features.shift, features.valid, s.rho))
        return finger_pose_probabilities(
            features.points, features.shift_normal, features.shift_tangential,
            features.points[contact_index], normals, first, second, self.angles,
            self.finger, s.sigma_normal, s.sigma_tangential, s.finger_distance, expected,
            depth_offsets=self.depth_offsets)

    def _point_probability(self, features) -> np.ndarray:
        """Eq. 3 between each point and the pad's centre (Fig. 1 of the paper), 0 if invalid."""
        s = self.settings
        centre_normal, centre_tangential = self.finger.features_at(np.zeros(1), np.zeros(1))
        probability = locomo_probability(features.shift_normal + centre_normal[0],
                                         features.shift_tangential - centre_tangential[0],
                                         s.sigma_normal, s.sigma_tangential)
        return np.where(features.valid, probability, 0.0)

    def _candidate_pairs(self, features, contact_index: np.ndarray, approach: np.ndarray,
                         max_tilt: float, stroke: float, stats: Dict[str, int],
                         observed: Optional[np.ndarray] = None,
                         support_height: Optional[float] = None
                         ) -> Optional[Tuple[np.ndarray, ...]]:
        """Contact pairs the parallel jaw allows: (i, j, width, closing direction i -> j,
        centre between the contacts); with ``wall_pairing`` also thin-wall pairs (i == j,
        :meth:`_wall_pairs`).

        Opposing contacts have n_i close to -n_j. Searching (p, lam * n) against
        (p, -lam * n) in one 6-D k-d tree with radius sqrt(2) * max width and
        lam = max width / (2 sin(friction angle)) returns every pair closer than the width
        whose normals oppose within twice the friction angle (|n_i + n_j| <= 2 sin(phi)),
        and few others; the exact cone test follows, vectorised.
        """
        s = self.settings
        if contact_index.size < 2:
            return None
        # wider pairs than the full clearance allows: the opening is clipped to the stroke
        max_width = stroke - 2 * s.pairing_clearance
        if max_width <= s.min_grasp_width:
            return None
        points = features.points[contact_index]
        normals = features.normals[contact_index]
        scale = max_width / (2 * max(np.sin(s.friction_angle), 1e-3))
        out = cKDTree(np.hstack([points, scale * normals]))
        back = cKDTree(np.hstack([points, -scale * normals]))
        found = out.sparse_distance_matrix(back, np.sqrt(2) * max_width, output_type='ndarray')
        i = found['i'].astype(np.intp)
        j = found['j'].astype(np.intp)
        upper = i < j
        i, j = i[upper], j[upper]
        stats['pairs_searched'] = int(i.size)
        gap = points[j] - points[i]
        width = np.linalg.norm(gap, axis=1)
        direction = gap / np.maximum(width, 1e-12)[:, None]
        cos_cone = np.cos(s.friction_angle)
        # n_i points away from j, n_j away from i (both outwards, within the cone)
        ok = (width >= max(s.min_grasp_width, 1e-6)) & (width <= max_width) \
            & (-np.einsum('ij,ij->i', normals[i], direction) >= cos_cone) \
            & (np.einsum('ij,ij->i', normals[j], direction) >= cos_cone)
        if s.contact_offset > 0:
            # flat pads touch a smooth convex surface where its normal is parallel to the
            # closing axis, not on the line joining two sampled points: with the axis the
            # bisector of the opposing normals, a pair holds when both normals lie in its
            # cone and the contacts are at most contact_offset apart across it (on a sphere
            # or a cylinder's section that offset is zero for any two points of opposing
            # normals, while the line joining sparse contacts rarely meets both cones)
            bisector = normals[j] - normals[i]
            bisector /= np.maximum(np.linalg.norm(bisector, axis=1), 1e-12)[:, None]
            along = np.einsum('ij,ij->i', gap, bisector)
            across = np.linalg.norm(gap - along[:, None] * bisector, axis=1)
            # only for contacts the joining-line test left without any partner (a box's
            # faces keep the grasps they had; a sphere's sparse contacts get paired)
            paired = np.zeros(points.shape[0], dtype=bool)
            paired[i[ok]] = True
            paired[j[ok]] = True
            by_normals = ~paired[i] & ~paired[j] & (along >= max(s.min_grasp_width, 1e-6)) \
                & (along <= max_width) & (across <= s.contact_offset) \
                & (-np.einsum('ij,ij->i', normals[i], bisector) >= cos_cone) \
                & (np.einsum('ij,ij->i', normals[j], bisector) >= cos_cone)
            direction[by_normals] = bisector[by_normals]
            width[by_normals] = along[by_normals]
            ok |= by_normals
            stats['pairs_by_normals'] = int(by_normals.sum())
        # the closing axis must allow an approach within max_tilt of the requested one
        lateral = np.sqrt(np.clip(1 - (direction @ approach) ** 2, 0, 1))
        ok &= lateral >= np.cos(max_tilt) - 1e-9
        first, second = contact_index[i[ok]], contact_index[j[ok]]
        width, direction = width[ok], direction[ok]
        middle = 0.5 * (features.points[first] + features.points[second])
        if s.wall_pairing:
            # contacts still without a partner may lie on a thin wall (a rim): the finger
            # on the far face is paired with them (the same contact index twice)
            alone = np.ones(points.shape[0], dtype=bool)
            alone[i[ok]] = False
            alone[j[ok]] = False
            wall, wall_width, wall_direction, wall_middle = self._wall_pairs(
                features, contact_index[alone], observed, support_height)
            wall_lateral = np.sqrt(np.clip(1 - (wall_direction @ approach) ** 2, 0, 1))
            keep = wall_lateral >= np.cos(max_tilt) - 1e-9
            stats['wall_pairs'] = int(keep.sum())
            first = np.concatenate([first, wall[keep]])
            second = np.concatenate([second, wall[keep]])
            width = np.concatenate([width, wall_width[keep]])
            direction = np.vstack([direction, wall_direction[keep]])
            middle = np.vstack([middle, wall_middle[keep]])
        stats['feasible_pairs'] = int(first.size)
        if first.size == 0:
            return None
        return first, second, width, direction, middle

    def _wall_pairs(self, features, candidates: np.ndarray,
                    observed: Optional[np.ndarray] = None,
                    support_height: Optional[float] = None
                    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Thin-wall pairs of the contacts ``candidates`` (indices into the features).

        Along the contact's inward normal u = -n (a line with a radius of 1.5 voxels), the
        down-sampled points (observed and hidden walls) are material; the wall is the run of
        points from the contact on whose steps are at most 1.5 voxels, its thickness t the
        last one's distance along u. A wall pair needs t <= ``max_wall_thickness`` and no
        point farther along the line before t + finger_clearance + finger thickness (room
        for the finger on the far side, e.g. inside a bowl), a closing axis at most
        ``max_wall_incline`` from the horizontal, and where the far finger goes (a vertical
        column of the finger's thickness, beyond the wall by the clearance) points of
        ``observed`` (the camera's, (M, 3), z up; default: the features' points), all lower
        than the contact by 1.5 voxels: the camera saw free space there (a box's side is no
        wall: its top is as high); a column without points is at ``support_height`` (z, m;
        the table is often cut from the cloud, as for the hidden walls), or not free when
        that is not given. Returns (contact index,
        width = max(t, ``min_wall_width``), closing direction u (m, unit, from this finger
        to the far one), centre between the faces (m)), one row per wall pair; the collision
        check then decides whether the hand fits."""
        s = self.settings
        empty = (np.zeros(0, dtype=np.intp), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
        if candidates.size == 0 or s.max_wall_thickness <= 0:
            return empty
        points = features.points
        # only closing axes within max_wall_incline of the horizontal (checked first: the
        # neighbour search below is the cost)
        inward = -features.normals[candidates]
        level = np.linalg.norm(inward[:, :2], axis=1)
        candidates = candidates[(level >= np.cos(s.max_wall_incline) - 1e-9) & (level > 1e-6)]
        if candidates.size == 0:
            return empty
        step = 1.5 * s.voxel_size
        gap = s.finger_clearance + self.hand.finger_thickness
        tree = cKDTree(points)
        centres = points[candidates]
        inward = -features.normals[candidates]
        # every (contact, point) pair within the ball as arrays (no per-contact lists); their
        # order does not matter: each contact's line is sorted below and only the values
        # along it are used (ties in ``along`` are the same value whichever point it is)
        near = cKDTree(centres).sparse_distance_matrix(tree, self._wall_ball(step, gap),
                                                       output_type='ndarray')
        if near.size == 0:
            return empty
        owner = near['i'].astype(np.intp)
        neighbour = near['j'].astype(np.intp)
        rel = points[neighbour] - centres[owner]
        along = np.einsum('ij,ij->i', rel, inward[owner])
        across = np.linalg.norm(rel - along[:, None] * inward[owner], axis=1)
        line = (across <= step) & (along >= -step)
        owner, along = owner[line], along[line]
        order = np.lexsort((along, owner))
        owner, along = owner[order], along[order]
        # per owner, sorted along u: the wall ends at the first step wider than ``step``
        # at or beyond the contact (along >= 0)
        last = np.r_[owner[1:] != owner[:-1], True]
        following = np.r_[along[1:], np.inf]
        following[last] = np.inf
        breaks = (following - along > step) & (along >= -1e-9)
        # the first break of each owner (every owner has one: its last point breaks)
        index = np.flatnonzero(breaks)
        first_break = index[np.r_[True, owner[index[1:]] != owner[index[:-1]]]]
        who = owner[first_break]
        thickness = np.maximum(along[first_break], 0.0)
        free = following[first_break] - thickness > gap
        horizontal = inward[who].copy()
        horizontal[:, 2] = 0.0
        level = np.linalg.norm(horizontal, axis=1)
        ok = free & (thickness <= s.max_wall_thickness)
        who, thickness = who[ok], thickness[ok]
        horizontal = horizontal[ok] / level[ok, None]
        # the far finger's column: observed, and lower than the contact
        seen = points if observed is None else np.asarray(observed, dtype=np.float64)
        half = 0.5 * self.hand.finger_thickness
        probe = centres[who, :2] + (thickness + s.finger_clearance + half)[:, None] \
            * horizontal[:, :2]
        columns = cKDTree(seen[:, :2]).query_ball_point(probe, half)
        heights = seen[:, 2]
        limit = centres[who, 2] - step
        unseen = np.inf if support_height is None else float(support_height)
        lower = np.fromiter((heights[c].max() <= z if len(c) else unseen <= z
                             for c, z in zip(columns, limit)), dtype=bool, count=who.size)
        who, thickness = who[lower], thickness[lower]
        direction = inward[who]
        middle = centres[who] + 0.5 * thickness[:, None] * direction
        return (candidates[who], np.maximum(thickness, s.min_wall_width), direction, middle)

    def _wall_ball(self, step: float, gap: float) -> float:
        """Radius (m) of :meth:`_wall_pairs`' neighbour search around a contact (line
        radius ``step``, room ``gap`` for the far finger, m): hypot(A, step) with
        A = max_wall_thickness + max(step, gap) + ``WALL_BALL_MARGIN``.

        Every point that can change a wall pair is inside it: a point on the line (across
        <= step) beyond A along it is not. A kept pair's thickness t is at most
        max_wall_thickness; the run up to t (steps of at most ``step``) and the point after
        the break, when within t + gap, lie within A, and a following point beyond A only
        makes ``free`` true, as it is with t + gap < A. A run reaching past
        max_wall_thickness has a point within max_wall_thickness + step < A, so its first
        break stays beyond max_wall_thickness (no pair either way). The points dropped are
        a suffix of each contact's sorted line, and only the values along it are used: the
        same pairs, widths, directions and centres as the former
        hypot(max_wall_thickness + step + gap, step) ball, about 0.65 of its volume with the
        PG70's 18 mm gap."""
        s = self.settings
        return float(np.hypot(s.max_wall_thickness + max(step, gap) + WALL_BALL_MARGIN, step))

    def _tilted_pairs(self, features, pairs, approach: np.ndarray, max_tilt: float,
                      tilts, include_untilted: bool = False
                      ) -> Optional[Tuple[np.ndarray, ...]]:
        """The pairs of :meth:`_candidate_pairs` with their closing axes turned in the
        vertical plane: each axis d is rotated by +-t (rad, each t of ``tilts``, and 0 too
        with ``include_untilted``) about the horizontal axis perpendicular to it, so one
        finger is higher than the other and the approaches sampled about the new axis lean
        the palm to one side (away from a basket wall on one of the two signs).

        Flat pads still hold where both contact normals lie in the friction cone of the new
        axis (for a thin-wall pair its one normal, and the axis within
        ``max_wall_incline`` of the horizontal), so only those rotations are kept; axes
        within 12 deg of vertical are not turned. The TCP stays between the contacts; the
        width is the contacts' distance along the new axis (a wall's thickness divided by
        cos t), re-measured on the raw points by the exact check. Returns the same tuple
        (first, second, width, direction, middle) or None when no rotation is kept.
        Cloud frame, z up, m."""
        s = self.settings
        first, second, width, direction, middle = pairs
        angles = sorted({float(sign * t) for t in tilts if t > 0 for sign in (-1.0, 1.0)}
                        | ({0.0} if include_untilted else set()))
        if not angles or first.size == 0:
            return None
        axis = np.cross(direction, np.array([0.0, 0.0, 1.0]))
        axis_norm = np.linalg.norm(axis, axis=1)
        turnable = axis_norm > np.sin(np.radians(12.0))
        axis = axis / np.maximum(axis_norm, 1e-12)[:, None]
        normal_first = features.normals[first]
        normal_second = features.normals[second]
        gap = features.points[second] - features.points[first]
        wall = first == second
        cos_cone = np.cos(s.friction_angle)
        min_width = np.where(wall, s.min_wall_width, max(s.min_grasp_width, 1e-6))
        parts = []
        for angle in angles:
            turned = direction * np.cos(angle) + np.cross(axis, direction) * np.sin(angle)
            ok = turnable | (angle == 0.0)
            ok &= -np.einsum('ij,ij->i', normal_first, turned) >= cos_cone
            ok &= wall | (np.einsum('ij,ij->i', normal_second, turned) >= cos_cone)
            ok &= ~wall | (np.abs(turned[:, 2]) <= np.sin(s.max_wall_incline) + 1e-9)
            lateral = np.sqrt(np.clip(1 - (turned @ approach) ** 2, 0, 1))
            ok &= lateral >= np.cos(max_tilt) - 1e-9
            along = np.where(wall, width / max(np.cos(angle), 1e-6),
                             np.einsum('ij,ij->i', gap, turned))
            ok &= along >= min_width
            keep = np.flatnonzero(ok)
            if angle != 0.0 and keep.size:
                # a turned pad meets the object where its section along the new axis is
                # widest (a box's edges, not the sampled contacts): the width is the
                # extent along it of the points within a pad half length of the line
                along[keep] = np.maximum(along[keep], self._extent_along(
                    features.points, middle[keep], turned[keep], self.hand.pad_length / 2))
            parts.append((first[keep], second[keep], along[keep], turned[keep],
                          middle[keep]))
        merged = tuple(np.concatenate([part[k] for part in parts]) for k in range(5))
        if merged[0].size == 0:
            return None
        return merged

    @staticmethod
    def _extent_along(points: np.ndarray, middle: np.ndarray, direction: np.ndarray,
                      radius: float) -> np.ndarray:
        """Per line (through ``middle`` (L, 3) along the unit ``direction`` (L, 3)), the
        extent (m) along it of the ``points`` (N, 3) within ``radius`` m of the line and
        within half the longest reach of it (the object held, not its neighbours beyond
        the stroke), 0 for a line without points. m, any frame."""
        if middle.shape[0] == 0:
            return np.zeros(0)
        tree = cKDTree(points)
        lists = tree.query_ball_point(middle, 0.05)
        counts = np.fromiter((len(x) for x in lists), dtype=np.intp, count=len(lists))
        extent = np.zeros(middle.shape[0])
        if counts.sum() == 0:
            return extent
        owner = np.repeat(np.arange(middle.shape[0]), counts)
        index = np.concatenate([np.asarray(x, dtype=np.intp) for x in lists])
        rel = points[index] - middle[owner]
        along = np.einsum('ij,ij->i', rel, direction[owner])
        across = np.linalg.norm(rel - along[:, None] * direction[owner], axis=1)
        near = across <= radius
        owner, along = owner[near], along[near]
        if owner.size == 0:
            return extent
        high = np.full(middle.shape[0], -np.inf)
        low = np.full(middle.shape[0], np.inf)
        np.maximum.at(high, owner, along)
        np.minimum.at(low, owner, along)
        seen = np.isfinite(high)
        extent[seen] = high[seen] - low[seen]
        return extent

    def _rank(self, features, pairs, approach: np.ndarray, max_tilt: float,
              stats: Dict[str, int], support_height: Optional[float] = None,
              stroke: Optional[float] = None, fit_depths: Optional[bool] = None,
              axis_cell: float = 0.2) -> Optional[Hypotheses]:
        """Finger matching on the paired contacts, approach sampling and eq. 6, best first.

        With ``support_height`` (z, m) and ``fit_depth_to_support`` (or ``fit_depths``
        when given), each hypothesis' depth is fitted so the fingertips stay above the
        support (:meth:`_fit_depths`); its C_i are those of the nearest sampled depth
        offset. Hypotheses in one bin of :meth:`_distinct` (``axis_cell``: its cell of the
        approach and closing axes' components) are one."""
        s = self.settings
        fit = s.fit_depth_to_support if fit_depths is None else bool(fit_depths)
        first_point, second_point, width, direction, middle = pairs
        used, inverse = np.unique(np.concatenate([first_point, second_point]),
                                  return_inverse=True)
        stats['matched_contacts'] = int(used.size)
        probability = self._finger_probabilities(features, used)
        i = inverse[:first_point.size]
        j = inverse[first_point.size:]
        best = probability.max(axis=(1, 2))
        usable = (best[i] >= s.min_finger_probability) & (best[j] >= s.min_finger_probability)
        if not usable.any():
            return None
        i, j, width, direction = i[usable], j[usable], width[usable], direction[usable]
        middle = middle[usable]
        normals = features.normals[used]
        lateral = np.sqrt(np.clip(1 - (direction @ approach) ** 2, 0, 1))
        # approach directions about the closing axis: theta = 0 is the closest to ``approach``
        along = approach[None, :] - (direction @ approach)[:, None] * direction
        along_norm = np.linalg.norm(along, axis=1)
        fallback = np.cross(direction, np.where(np.abs(direction[:, :1]) < 0.9,
                                                [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]))
        e1 = np.where(along_norm[:, None] > 1e-6, along / np.maximum(along_norm, 1e-12)[:, None],
                      fallback / np.linalg.norm(fallback, axis=1, keepdims=True))
        e2 = np.cross(direction, e1)
        steps = max(1, int(round(2 * np.pi / s.approach_step)))
        thetas = (np.arange(steps) - steps // 2) * (2 * np.pi / steps)
        cos_tilt = np.cos(thetas)[None, :] * lateral[:, None]            # (P, M)
        allowed = cos_tilt >= np.cos(max_tilt) - 1e-9
        pair_id, theta_id = np.nonzero(allowed)
        if pair_id.size == 0:
            return None
        theta = thetas[theta_id]
        approach_h = np.cos(theta)[:, None] * e1[pair_id] + np.sin(theta)[:, None] * e2[pair_id]
        tilt = np.arccos(np.clip(cos_tilt[pair_id, theta_id], -1.0, 1.0))
        # finger-pose lookups: the approach's angle in each contact's tangent basis
        first_i, second_i = tangent_bases(normals[i[pair_id]])
        first_j, second_j = tangent_bases(normals[j[pair_id]])
        k_i = self._angle_index(approach_h, first_i, second_i)
        k_j = self._angle_index(approach_h, first_j, second_j)
        n_depth = self.depth_offsets.size
        pair_rep = np.repeat(pair_id, n_depth)
        depth_id = np.tile(np.arange(n_depth), pair_id.size)
        depth = self.depth_offsets[depth_id]
        midpoint = middle[pair_rep]
        if support_height is not None and s.support_obstacle and fit:
            fitted = self._fit_depths(midpoint, direction[pair_rep],
                                      np.repeat(approach_h, n_depth, axis=0), depth,
                                      width[pair_rep], stroke if stroke is not None
                                      else self.hand.max_opening, float(support_height))
            stats['depths_fitted'] = int(np.count_nonzero(fitted != depth))
            depth = fitted
            # C_i of the nearest sampled offset
            depth_id = np.abs(depth[:, None] - self.depth_offsets[None, :]).argmin(axis=1)
        c_i = probability[i[pair_rep], np.repeat(k_i, n_depth), depth_id]
        c_j = probability[j[pair_rep], np.repeat(k_j, n_depth), depth_id]
        w_i, w_j = s.finger_weights
        ranking = np.power(c_i, w_i) * np.power(c_j, w_j)
        tilt_rep = np.repeat(tilt, n_depth)
        # k of eq. 6: a preference for the requested approach and for antipodal contacts
        antipodal = -np.einsum('ij,ij->i', normals[i], direction) \
            * np.einsum('ij,ij->i', normals[j], direction)
        # a wall pair (one contact, both faces): the far face's normal is taken as -n
        antipodal = np.where(i == j, 1.0, antipodal)
        score = ranking * np.power(np.cos(tilt_rep), s.tilt_exponent) \
            * np.power(np.clip(antipodal[pair_rep], 0.0, 1.0), s.antipodal_exponent)
        # keep only what the collision stage can use: the best few times num_hypotheses
        limit = min(score.size, max(50 * s.num_hypotheses, 20000))
        order = np.argpartition(-score, limit - 1)[:limit] if limit < score.size \
            else np.arange(score.size)
        order = order[np.argsort(-score[order], kind='stable')]
        order = order[score[order] > 0]
        stats['hypotheses'] = int(score.size)
        if order.size == 0:
            return None
        pair_rep, depth, midpoint = pair_rep[order], depth[order], midpoint[order]
        hyp = np.repeat(np.arange(pair_id.size), n_depth)[order]
        z_axis = approach_h[hyp]
        y_axis = direction[pair_rep]
        x_axis = np.cross(y_axis, z_axis)
        rotation = np.stack([x_axis, y_axis, z_axis], axis=2)
        centre = midpoint - depth[:, None] * z_axis
        # distinct hypotheses only: the best of each (TCP cube, approach, closing) bin
        distinct = self._distinct(centre, z_axis, y_axis, axis_cell)
        stats['distinct_hypotheses'] = int(distinct.size)
        keep = order[distinct]
        return Hypotheses(first=used[i[pair_rep[distinct]]],
                          second=used[j[pair_rep[distinct]]], centre=centre[distinct],
                          rotation=rotation[distinct], width=width[pair_rep[distinct]],
                          probability=np.column_stack([c_i[keep], c_j[keep]]),
                          ranking=ranking[keep], score=score[keep], tilt=tilt_rep[keep])

    def _distinct(self, centre: np.ndarray, approach: np.ndarray, closing: np.ndarray,
                  axis_cell: float = 0.2) -> np.ndarray:
        """Indices (ascending) of the first hypothesis of each bin: TCP in cubes of
        ``hypothesis_bin`` m, approach and closing axis in cells of ``axis_cell`` per
        component."""
        size = self.settings.hypothesis_bin
        if size <= 0 or centre.shape[0] == 0:
            return np.arange(centre.shape[0])
        keys = np.hstack([np.floor(centre / size), np.floor(approach / axis_cell),
                          np.floor(closing / axis_cell)]).astype(np.int64)
        _, first = np.unique(_row_keys(keys), return_index=True)
        return np.sort(first)

    def _angle_index(self, approach: np.ndarray, first: np.ndarray, second: np.ndarray
                     ) -> np.ndarray:
        angle = np.arctan2(np.einsum('ij,ij->i', approach, second),
                           np.einsum('ij,ij->i', approach, first)) % self.angle_span
        step = self.angle_span / self.angles.size
        return np.rint(angle / step).astype(np.intp) % self.angles.size

    # ------------------------------------------------------------------------------------
