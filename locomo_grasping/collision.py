"""LoCoMo stages 5 and 6: the open fingers and palm, swept back to the pre-grasp, against
an occupancy grid of the observed points and the basket's boxes, then the exact check of
the returned grasps on the raw points and non-maximum suppression. A mixin of
:class:`bin_picking.locomo_grasping.planner.LocomoPlanner`. Cloud frame, m; no ROS.
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from typing import Dict, List, Optional, Tuple

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from bin_picking.basket_model import BasketModel
from bin_picking.grasp import GraspCandidate
from bin_picking.hand_geometry import OrientedBox

from .geometry import boxes_overlap, DistanceGrid, inscribed_spheres, sphere_cover

from .pairing import Hypotheses

PLANNER_NAME = 'locomo'

SAT_MARGIN = 1e-9          # m: a separation this clear decides a box pair without the reference
AXIS_NORM_UNUSABLE = 1e-10  # |cross axis| below: degenerate (the reference skips below 1e-9)
AXIS_NORM_USABLE = 1e-6     # |cross axis| above: normalised without loss (between: reference)
SPHERE_BLOCK = 1024         # hypotheses per block of the sphere tests at most
SPHERE_BLOCK_VALUES = 65536  # (spheres or groups) x hypotheses per block (cache-sized arrays)
MAX_BATCH_CHUNKS = 8         # chunks of 1024 hypotheses checked in one call at most
GROUP_MARGIN = 1e-3         # cube units: float32 rounding of the centres and distances


def _block(rows: int) -> int:
    """Hypotheses per block of a sphere test over ``rows`` spheres or groups: about
    ``SPHERE_BLOCK_VALUES`` values per array, 256 to ``SPHERE_BLOCK`` hypotheses (every
    pose is answered on its own: the block size changes the work, never an answer)."""
    return int(min(SPHERE_BLOCK, max(256, SPHERE_BLOCK_VALUES // max(int(rows), 1))))


class SphereSet:
    """The spheres of one test: grasp-frame centres (S, 3) in cube units (float32, m / voxel),
    one radius (m), and groups of up to 8 neighbouring spheres (2 x 2 x 2 of the cover's
    lattice) with each group's centre and the largest distance of a member from it (cube
    units): a group far enough from every observed centroid is clear without its members
    being looked up (:meth:`SphereGrid.clear`).

    ``each``: look every sphere up instead (:meth:`SphereGrid.clear_each`, the same
    answers), the default for sets whose groups hold fewer than 8 spheres: the group test
    costs about one sphere's look-up and opens too many such groups to pay (measured on
    saved household-train requests: 15-75 spheres in groups of 2-4, 30-60 % cheaper each)."""

    def __init__(self, centres: np.ndarray, radius: float, voxel: float):
        centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
        self.radius = float(radius)
        self.centres = (centres / voxel).astype(np.float32)
        block = np.zeros((centres.shape[0], 3), dtype=np.int64)
        for axis in range(3):
            block[:, axis] = np.unique(centres[:, axis], return_inverse=True)[1].ravel() // 2
        _, group = np.unique(block, axis=0, return_inverse=True)
        group = group.ravel()
        size = int(np.bincount(group).max())
        order = np.argsort(group, kind='stable')
        starts = np.searchsorted(group[order], np.arange(group.max() + 1))
        ends = np.r_[starts[1:], order.size]
        members = np.empty((starts.size, size), dtype=np.int64)
        for index, (first, last) in enumerate(zip(starts, ends)):
            ids = order[first:last]
            members[index] = np.r_[ids, np.full(size - ids.size, ids[0])]
        self.members = members                                       # (G, m), padded
        # the members' centres by coordinate, (G, m) each: one row gather per open group
        self.member_centres = [np.ascontiguousarray(self.centres[members, axis])
                               for axis in range(3)]
        local = centres / voxel
        self.group_centres = local[members].mean(axis=1).astype(np.float32)
        self.group_radius = np.linalg.norm(local[members] - self.group_centres[:, None, :],
                                           axis=2).max(axis=1)
        self.each = bool(size < 8 or members.shape[0] < 4)


class SphereGrid:
    """Sphere-versus-cloud tests on a voxel grid: :class:`geometry.DistanceGrid`'s answers,
    built and queried with less work, every pose answered on its own.

    The grid (cubes of ``voxel_size`` m from ``lower`` to ``upper``, cloud frame) stores for
    every cube the occupied cube nearest to it (``scipy.ndimage``'s feature transform, as
    ``DistanceGrid``) as an index into the centroids of the occupied cubes only, in cube
    units (m / voxel, from the same float32 centroids as ``DistanceGrid.nearest``).

    A sphere (grasp-frame centre c, radius r) of a pose (rotation R, origin t) is clear when
    its centre in cube coordinates u = c0 R[:, 0] + c1 R[:, 1] + c2 R[:, 2] + t (float32,
    summed in this order without BLAS, so that a pose's answer never depends on the other
    poses of the batch), looked up in the cube floor(u) clipped to the grid (outside
    queries use the border cubes, as ``DistanceGrid``), is farther than r from that cube's
    nearest centroid. The same decisions as ``DistanceGrid.squared_distance`` up to the
    float32 rounding of the sphere centres.
    """

    def __init__(self, points: np.ndarray, voxel_size: float, lower: np.ndarray,
                 upper: np.ndarray, floor: Optional[float] = None,
                 far_cubes: Optional[int] = None):
        """``floor`` (z, m): no query lies below it (the support plane's test comes first),
        so the feature transform may skip the layers of cubes below it that hold no point
        (the layers above keep their answers: the skipped layers are empty).

        ``far_cubes`` (cube units): the feature transform covers only the occupied cubes'
        box plus ``far_cubes`` cubes on each side (the same nearest cube inside it as over
        the whole grid: every occupied cube is inside; tested); a cube outside is answered
        with a centroid far away. The queries' answers stay the same when ``far_cubes`` >
        s + r + 1 for every sphere set queried (r its radius, s its groups' radius, cube
        units): a sphere centre in such a cube is at least ``far_cubes`` from every
        centroid, and so is every member of a group whose centre is in one, less s."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if voxel_size <= 0:
            raise ValueError('sphere grid voxel size must be positive')
        lower = np.asarray(lower, dtype=np.float64)
        upper = np.maximum(np.asarray(upper, dtype=np.float64), lower)
        dims = np.floor((upper - lower) / voxel_size).astype(int) + 1
        cells = int(np.prod(dims))
        if cells > DistanceGrid.MAX_CELLS:
            raise ValueError(f'the planning volume {np.round(upper - lower, 2).tolist()} m '
                             f'would need {cells} cubes of {voxel_size * 1000:.1f} mm; '
                             'use a search region')
        self.voxel = float(voxel_size)
        self.origin = lower
        self.dims = dims
        self.strides = np.array([dims[1] * dims[2], dims[2], 1], dtype=np.int64)
        self.high = (dims - 1).astype(np.float32)
        index = np.floor((points - lower) / voxel_size).astype(np.int64)
        inside = np.all((index >= 0) & (index < dims), axis=1)
        if not inside.any():
            # no observed point: every cube's "nearest centroid" far away (DistanceGrid: 1e6)
            far = (np.float32(1e6) - lower) / voxel_size
            self.centroids = far.astype(np.float32)[None, :]
            self.cubes = np.full((1, 3), np.float32(1e9))
            self.nearest = np.zeros(cells, dtype=np.int32)
            self._by_axis()
            return
        flat = index[inside] @ self.strides
        occupied_cells, member = np.unique(flat, return_inverse=True)
        count = np.bincount(member).astype(np.float64)
        centroid = np.column_stack([np.bincount(member, weights=points[inside, axis])
                                    for axis in range(3)]) / count[:, None]
        # DistanceGrid's float32 centroids, then in cube units
        self.centroids = ((centroid.astype(np.float32).astype(np.float64) - lower)
                          / voxel_size).astype(np.float32)
        # the occupied cubes' indices (exact in float32), for the groups' distance bounds
        self.cubes = np.column_stack(np.unravel_index(occupied_cells, tuple(dims))
                                     ).astype(np.float32)
        empty = np.ones(cells, dtype=bool)
        empty[occupied_cells] = False
        empty = empty.reshape(tuple(dims))
        skip = 0       # empty layers of cubes below the floor, one kept below it as margin
        if floor is not None:
            below = int(np.floor((floor - lower[2]) / voxel_size)) - 1
            skip = max(0, min(below, int(index[inside, 2].min())))
        start = np.array([0, 0, skip])
        stop = dims.copy()
        if far_cubes is not None:
            start = np.maximum(start, index[inside].min(axis=0) - int(far_cubes))
            stop = np.minimum(stop, index[inside].max(axis=0) + 1 + int(far_cubes))
        box = tuple(slice(int(a), int(b)) for a, b in zip(start, stop))
        feature = ndimage.distance_transform_edt(
            empty[box], return_distances=False, return_indices=True)
        # int32 (feature's own type; every flat index is below MAX_CELLS < 2**31)
        nearest_cell = (feature[0] + np.int32(start[0])) * np.int32(self.strides[0])
        nearest_cell += (feature[1] + np.int32(start[1])) * np.int32(self.strides[1])
        nearest_cell += feature[2]
        nearest_cell += np.int32(start[2])
        rank = np.zeros(cells, dtype=np.int32)
        rank[occupied_cells] = np.arange(occupied_cells.size, dtype=np.int32)
        if far_cubes is not None:
            # the far centroid (as DistanceGrid's empty grid) for the cubes outside the box
            far = (np.float32(1e6) - lower) / voxel_size
            self.centroids = np.vstack([self.centroids, far.astype(np.float32)[None, :]])
            self.cubes = np.vstack([self.cubes, np.full((1, 3), np.float32(1e9))])
            nearest = np.full(tuple(dims), occupied_cells.size, dtype=np.int32)
        else:
            nearest = np.empty(tuple(dims), dtype=np.int32)
        nearest[box] = rank[nearest_cell]
        # never queried; the lowest kept layer's answers, so that every index is valid
        nearest[:, :, :skip] = nearest[:, :, skip:skip + 1]
        self.nearest = nearest.ravel()
        self._by_axis()

    def _by_axis(self) -> None:
        """The look-ups' copies: the centroids' and occupied cubes' coordinates one array
        per axis (contiguous gathers) and the strides as int32 (every flat cube index is
        below ``DistanceGrid.MAX_CELLS`` < 2**31; int32 casts and sums are cheaper)."""
        self.centroid_axes = [np.ascontiguousarray(self.centroids[:, axis]) for axis in range(3)]
        self.cube_axes = [np.ascontiguousarray(self.cubes[:, axis]) for axis in range(3)]
        self.strides32 = [np.int32(stride) for stride in self.strides]

    def to_cells(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) cloud-frame points (m) as float32 cube coordinates."""
        return ((np.asarray(points, dtype=np.float64) - self.origin) / self.voxel
                ).astype(np.float32)

    def nearest_centroids(self) -> np.ndarray:
        """(cells, 3) float32: every cube's nearest centroid, cube units (for checks)."""
        return self.centroids[self.nearest]

    def clear(self, rotations: np.ndarray, origins: np.ndarray, spheres: SphereSet
              ) -> np.ndarray:
        """Per pose (H), whether every sphere of ``spheres`` is clear: ``rotations``
        (H, 3, 3) float32, ``origins`` (H, 3) float32 cube coordinates (:meth:`to_cells`).

        The same answers as looking every sphere up (:meth:`clear_each`) with fewer look-ups:
        a group of spheres (centre g, members within s of it) is clear when the cube of g
        (centre k) is e from the centre of its nearest occupied cube (the feature
        transform's, exact) and e - sqrt(3) / 2 - |g - k| - s > r (cube units, plus a
        rounding margin): every centroid lies in an occupied cube, within sqrt(3) / 2 of
        that cube's centre, so at least e - sqrt(3) / 2 from k; every member centre is then
        farther than r from every centroid, the one its own cube stores included. The
        members of the other groups are looked up one by one. A set with ``each`` (or
        fewer than 4 groups) has every sphere looked up (:meth:`clear_each`)."""
        count = rotations.shape[0]
        clear = np.ones(count, dtype=bool)
        if spheres.each or spheres.members.shape[0] < 4:
            return self.clear_each(rotations, origins, spheres.centres, spheres.radius)
        limit = np.float32((spheres.radius / self.voxel) ** 2)
        slack = np.sqrt(0.75) + spheres.group_radius[:, None] + spheres.radius / self.voxel \
            + GROUP_MARGIN                                              # (G, 1) cube units
        block = _block(spheres.members.shape[0])
        for start in range(0, count, block):
            rot = rotations[start:start + block]
            origin = origins[start:start + block]
            coords, flat, clipped = self._look_up(rot, origin, spheres.group_centres,
                                                  clipped=True)
            occupied = np.take(self.nearest, flat)
            to_occupied = np.zeros(flat.shape, dtype=np.float32)
            to_cube = np.zeros(flat.shape, dtype=np.float32)
            for axis in range(3):
                # the cube of the clipped centre (the one ``flat`` holds), float32
                cube = np.floor(clipped[axis])
                gap = np.take(self.cube_axes[axis], occupied)
                gap -= cube
                to_occupied += gap * gap
                gap = coords[axis] - cube - np.float32(0.5)
                to_cube += gap * gap
            open_groups = np.sqrt(to_occupied) - np.sqrt(to_cube) <= slack     # (G, n)
            group_index, pose = np.nonzero(open_groups)
            if group_index.size == 0:
                continue
            member = [np.take(centres, group_index, axis=0)
                      for centres in spheres.member_centres]                  # (P, m)
            turn = np.take(rot, pose, axis=0)                                 # (P, 3, 3)
            shift = np.take(origin, pose, axis=0)
            flat = np.zeros(member[0].shape, dtype=np.int32)
            coords = []
            for axis in range(3):
                u = member[0] * turn[:, axis, 0, None]
                u += member[1] * turn[:, axis, 1, None]
                u += member[2] * turn[:, axis, 2, None]
                u += shift[:, axis, None]
                coords.append(u)
                cell = np.maximum(u, np.float32(0.0))
                np.minimum(cell, self.high[axis], out=cell)
                cell = cell.astype(np.int32)
                cell *= self.strides32[axis]
                flat += cell
            squared = self._squared_to_nearest(coords, flat)
            blocked = pose[np.any(squared <= limit, axis=1)]
            clear[start + blocked] = False
        return clear

    def _squared_to_nearest(self, coords: List[np.ndarray], flat: np.ndarray) -> np.ndarray:
        """Squared distance (cube units^2, float32, the shape of ``flat``) from each looked-up
        sphere centre (``coords``: 3 arrays of cube coordinates) to the centroid nearest its
        cube (``flat``: flat cube indices)."""
        nearest = np.take(self.nearest, flat)
        squared = np.zeros(flat.shape, dtype=np.float32)
        for axis in range(3):
            # np.take: cheaper than fancy indexing, the same values
            gap = np.take(self.centroid_axes[axis], nearest)
            gap -= coords[axis]
            gap *= gap
            squared += gap
        return squared

    def _look_up(self, rot: np.ndarray, origin: np.ndarray, centres: np.ndarray,
                 clipped: bool = False) -> Tuple:
        """Cube coordinates (3 x (S, n)) and flat cube indices (S, n, int32) of ``centres``
        (S, 3, cube units) for ``n`` poses (rotations (n, 3, 3), origins (n, 3), float32);
        with ``clipped`` also the coordinates clipped to the grid (3 x (S, n))."""
        flat = np.zeros((centres.shape[0], rot.shape[0]), dtype=np.int32)
        coords = []
        cells = []
        cx, cy, cz = (centres[:, axis, None] for axis in range(3))
        for axis in range(3):
            u = cx * rot[None, :, axis, 0]
            u += cy * rot[None, :, axis, 1]
            u += cz * rot[None, :, axis, 2]
            u += origin[None, :, axis]
            coords.append(u)
            cell = np.maximum(u, np.float32(0.0))
            np.minimum(cell, self.high[axis], out=cell)
            cells.append(cell)
            index = cell.astype(np.int32)
            index *= self.strides32[axis]
            flat += index
        return (coords, flat, cells) if clipped else (coords, flat)

    def clear_each(self, rotations: np.ndarray, origins: np.ndarray, centres: np.ndarray,
                   radius: float) -> np.ndarray:
        """Per pose (H), whether every sphere is clear, each sphere looked up: ``centres``
        (S, 3) float32 grasp-frame sphere centres in cube units (m / voxel), ``radius`` m;
        ``rotations`` and ``origins`` as :meth:`clear`."""
        limit = np.float32((radius / self.voxel) ** 2)
        count = rotations.shape[0]
        clear = np.ones(count, dtype=bool)
        block = _block(centres.shape[0])
        for start in range(0, count, block):
            rot = rotations[start:start + block]
            coords, flat = self._look_up(rot, origins[start:start + block], centres)
            squared = self._squared_to_nearest(coords, flat)
            clear[start:start + rot.shape[0]] = squared.min(axis=0) > limit
        return clear


def boxes_hit_obstacles(centres: np.ndarray, rotations: np.ndarray, half_extents: np.ndarray,
                        obstacles: List[OrientedBox]) -> np.ndarray:
    """Whether any of K boxes of each of H poses overlaps any of ``obstacles``: box k of
    pose h has centre ``centres[k, h]`` (K, H, 3), axes the columns of ``rotations[h]``
    (H, 3, 3) and half extents ``half_extents[k]`` (K, 3); m, cloud frame. (H,) bool.

    The same answer as :func:`geometry.boxes_overlap` (the separating-axis test on the 15
    axes, degenerate cross axes skipped) for every box and obstacle, computed in the
    obstacles' frames on all pairs at once: the obstacle's three faces first (they
    separate most pairs), the other twelve axes only for the pairs left. A pair whose
    answer is not clear by ``SAT_MARGIN`` (touching boxes, near-parallel edges) is decided
    by :func:`geometry.boxes_overlap` itself.
    """
    centres = np.asarray(centres, dtype=np.float64)
    halves = np.asarray(half_extents, dtype=np.float64)
    count = rotations.shape[0]
    if count == 0 or not obstacles:
        return np.zeros(count, dtype=bool)
    frames = np.array([obstacle.rotation for obstacle in obstacles], dtype=np.float64)
    half_a = np.array([obstacle.half_extents for obstacle in obstacles], dtype=np.float64)
    middle = np.array([obstacle.centre for obstacle in obstacles], dtype=np.float64)
    # the obstacles' distinct orientations (a basket's boxes share one)
    unique_frames, frame_of = np.unique(frames.reshape(len(obstacles), 9), axis=0,
                                        return_inverse=True)
    frame_of = frame_of.ravel()
    unique_frames = unique_frames.reshape(-1, 3, 3)
    # C = frame^T R (F, H, 3, 3): the boxes' axes in each obstacle's frame; gaps likewise
    turn_by_frame = np.matmul(np.transpose(unique_frames, (0, 2, 1))[:, None], rotations[None])
    size_by_frame = np.abs(turn_by_frame)
    # the boxes' half sizes along the obstacle's axes (F, K, H, 3)
    extent_by_frame = np.transpose(size_by_frame @ halves.T, (0, 3, 1, 2))
    gap = np.matmul(centres[None] - middle[:, None, None, :], frames[:, None])  # (O, K, H, 3)
    face_a = np.abs(gap) - half_a[:, None, None, :] - extent_by_frame[frame_of]
    open_pairs = np.nonzero(~np.any(face_a > SAT_MARGIN, axis=3))
    hit = np.zeros(count, dtype=bool)
    if open_pairs[0].size == 0:
        return hit
    o_index, k_index, h_index = open_pairs
    c = turn_by_frame[frame_of[o_index], h_index]                # (M, 3, 3)
    a = np.abs(c)
    t = gap[o_index, k_index, h_index]                           # (M, 3)
    ha, hb = half_a[o_index], halves[k_index]
    face_b = np.abs(np.einsum('mi,mij->mj', t, c)) - (np.einsum('mi,mij->mj', ha, a) + hb)
    # cross axes e_i x b_j (i rows, j columns): projection and radii (Gottschalk's table)
    n1, n2 = [1, 2, 0], [2, 0, 1]
    norm = np.hypot(c[:, n1, :], c[:, n2, :])
    projection = np.abs(t[:, n2, None] * c[:, n1, :] - t[:, n1, None] * c[:, n2, :])
    reach = ha[:, n1, None] * a[:, n2, :] + ha[:, n2, None] * a[:, n1, :] \
        + hb[:, None, n1] * a[:, :, n2] + hb[:, None, n2] * a[:, :, n1]
    good = norm > AXIS_NORM_USABLE
    cross = np.divide(projection - reach, norm, out=np.zeros_like(norm), where=good)
    cross, good = cross.reshape(-1, 9), good.reshape(-1, 9)
    rest_a = face_a[o_index, k_index, h_index]
    separated = np.any(face_b > SAT_MARGIN, axis=1) | np.any(good & (cross > SAT_MARGIN), axis=1)
    overlapping = np.all(rest_a < -SAT_MARGIN, axis=1) & np.all(face_b < -SAT_MARGIN, axis=1) \
        & np.all(~good | (cross < -SAT_MARGIN), axis=1)
    ambiguous = np.any((norm.reshape(-1, 9) >= AXIS_NORM_UNUSABLE) & ~good, axis=1)
    overlap = overlapping & ~ambiguous & ~separated
    undecided = np.flatnonzero(~separated & ~overlap)
    for pair in undecided:
        o, k, h = o_index[pair], k_index[pair], h_index[pair]
        overlap[pair] = boxes_overlap(centres[k, h][None], rotations[h][None], halves[k],
                                      obstacles[o])[0]
    hit[h_index[overlap]] = True
    return hit


class HandCollision:
    """Collision checks and refinement of ranked hypotheses (see the module docstring)."""

    def _hand_boxes(self, opening: float, sweep: float) -> List[Tuple[np.ndarray, np.ndarray]]:
        """(centre, half extents) of palm and both open fingers, extended back by ``sweep``."""
        boxes = []
        for box in self.hand.collision_boxes(opening):
            centre = np.array(box.centre, dtype=np.float64)
            half = np.array(box.half_extents, dtype=np.float64)
            centre[2] -= sweep / 2
            half[2] += sweep / 2
            boxes.append((centre, half))
        return boxes

    def _collision_free(self, hyp: Hypotheses, cloud: np.ndarray, stroke: float,
                        basket: Optional[BasketModel], started: float, budget: float,
                        stats: Dict[str, int], support_height: Optional[float] = None,
                        finger_margin: Optional[float] = None,
                        shared: Optional[Dict] = None,
                        fingers_only: bool = False) -> np.ndarray:
        """Indices (into ``hyp``) of collision-free hypotheses, best first.

        The open fingers and the palm (each extended back to the pre-grasp pose when
        ``check_approach_sweep``) are covered by spheres, the fingers' grown by
        ``finger_margin`` m across (along the grasp frame's x, and y on the outer faces;
        on the pad faces too with ``finger_margin_pad_side`` where the pads then keep
        ``min_finger_clearance``); a hypothesis is free when
        every sphere centre is farther than its radius from the observed points (a
        distance transform of the cloud's voxel grid), no (exact) hand box overlaps a
        basket box and, with
        ``support_height`` (z, m), every hand box stays ``support_clearance`` above that
        plane (exact: the boxes' lowest corners; the table is usually not in the cloud).
        ``finger_margin`` (m): instead of the setting's. ``shared``: a dict that keeps the
        cloud's sphere grid for a later call of the same plan on a subset of ``hyp`` (the
        grid is built for the hypotheses of the first call, with room for the grown
        fingers' spheres: the same answers). ``fingers_only``: only the fingers' sphere
        tests (for hypotheses that passed the palm's, the support's and the basket's).
        """
        s = self.settings
        hand = self.hand
        sweep = s.pre_grasp_distance if s.check_approach_sweep else 0.0
        reach = float(np.linalg.norm([hand.palm_width, hand.palm_depth,
                                      hand.finger_length + hand.palm_height + sweep]))
        margin = 0.05    # beyond the largest sphere radius: farther points never matter
        lower = np.maximum(hyp.centre.min(axis=0) - reach, cloud.min(axis=0) - margin)
        upper = np.minimum(hyp.centre.max(axis=0) + reach, cloud.max(axis=0) + margin)
        nearby = cloud[np.all((cloud >= lower - margin) & (cloud <= upper + margin), axis=1)]
        voxel = s.collision_voxel
        while np.prod(np.floor((upper - lower) / voxel) + 1) > DistanceGrid.MAX_CELLS:
            voxel *= 1.5          # a huge planning volume: coarser but still bounded
        stats['collision_voxel_mm'] = int(round(voxel * 1000))
        lowest = None if support_height is None else support_height + s.support_clearance
        boxes = self._hand_boxes(0.0, sweep)
        palm_centres, palm_radius = sphere_cover(boxes[0][0], boxes[0][1],
                                                 s.palm_sample_spacing)
        # finger spheres relative to the finger box centre; the centre moves with the opening
        finger_half = boxes[1][1]
        # against the cloud the fingers are grown by ``finger_margin`` across (x, y of the
        # grasp frame), not along the approach (the fingertips' depth is the support's and
        # the finger poses'): on every side ('sym'), or on the outer faces and the sides
        # only ('out': y grown by half the margin, the centres moved out by the other half)
        # for the hypotheses whose pads would then keep less than min_finger_clearance
        # (opened to the stroke) or without ``finger_margin_pad_side``; support plane and
        # basket boxes: the exact boxes
        grow = s.finger_margin if finger_margin is None else float(finger_margin)
        pad_side = s.finger_margin_pad_side
        outward = grow / 2
        finger_sets = {}
        for variant, grow_y in (('sym', grow), ('out', grow / 2)):
            grown_half = finger_half + np.array([grow, grow_y, 0.0])
            centres, radius = sphere_cover((0.0, 0.0, 0.0), grown_half,
                                           s.collision_voxel * 1.5)
            inner_centres, inner_radius = inscribed_spheres((0.0, 0.0, 0.0), grown_half)
            finger_sets[variant] = (centres, radius, inner_centres, inner_radius)
        finger_z = boxes[1][0][2]
        # inscribed spheres: a point in one is certainly a collision (cheap early rejection)
        palm_inner, palm_inner_radius = inscribed_spheres(boxes[0][0], boxes[0][1])

        # (which origin: 0 / 1 the fingers, 3 / 4 the fingers moved out by ``outward``, 2
        # the palm; the spheres; which hypotheses: None all, 'sym' / 'out'), kept for the
        # next plan
        key = (voxel, sweep, s.collision_voxel, s.palm_sample_spacing, grow)
        # the cache is replaced in one assignment, never emptied in place: two plans at once
        # (a multi-threaded executor) each see a complete entry
        cache = self.__dict__.get('_sphere_tests', {})
        sphere_tests = cache.get(key)
        if sphere_tests is None:
            finger_tests = {}
            for variant, (centres, radius, inner_centres, inner_radius) in finger_sets.items():
                probe_centres = inner_centres[np.linspace(0, len(inner_centres) - 1,
                                                          6).astype(int)]
                finger_tests[variant] = (SphereSet(probe_centres, inner_radius, voxel),
                                         SphereSet(inner_centres, inner_radius, voxel),
                                         SphereSet(centres, radius, voxel))
            # cheapest per refusal first (measured on saved household-train requests)
            sphere_tests = [(2, SphereSet(palm_inner, palm_inner_radius, voxel), None)]
            for stage in range(3):      # probe, inscribed, cover
                for variant, first in (('sym', 0), ('out', 3)):
                    sphere_set = finger_tests[variant][stage]
                    sphere_tests += [(first, sphere_set, variant),
                                     (first + 1, sphere_set, variant)]
            sphere_tests.append((2, SphereSet(palm_centres, palm_radius, voxel), None))
            # (two keys: with the margin and, for the calls that fall back, without)
            kept = {k: v for k, v in cache.items() if k[:4] == key[:4]}
            kept[key] = sphere_tests
            self.__dict__['_sphere_tests'] = dict(list(kept.items())[-2:])
        # the feature transform's box: beyond every set's group radius plus sphere radius
        # plus one cube (SphereGrid), two cubes more as margin
        far_cubes = int(np.ceil(max(float(np.max(sphere_set.group_radius))
                                    + sphere_set.radius / voxel
                                    for _, sphere_set, _ in sphere_tests))) + 3
        # a grid kept from an earlier call of the plan serves when its feature transform's
        # box has the room this call's sets need, more than s + r + 1 cubes (SphereGrid:
        # the same answers); the grown fingers' sets need less than a cube more than the
        # exact ones, within the margin above
        if shared is not None and 'grid' in shared and shared['grid'].voxel == voxel \
                and shared['far_cubes'] >= far_cubes - 1:
            spheres = shared['grid']
        else:
            spheres = SphereGrid(nearby, voxel, lower, upper, floor=lowest,
                                 far_cubes=far_cubes)
            if shared is not None:
                shared.update(grid=spheres, far_cubes=far_cubes)
        opening = np.minimum(hyp.width + 2 * s.finger_clearance, stroke)
        # the hypotheses checked with the outer-only margin (none without a margin)
        outer_only = np.zeros(hyp.width.size, dtype=bool)
        if grow > 0:
            outer_only |= (not pad_side) | ((opening - hyp.width) / 2
                                            < s.min_finger_clearance + grow - 1e-9)
        basket_boxes = basket.boxes() if basket is not None else []
        free: List[np.ndarray] = []
        found = checked = 0
        chunk = 1024

        def check(ids: np.ndarray) -> np.ndarray:
            # every test is a per-pose predicate and a pose is free when all hold, so the
            # order only decides the work: the cheap exact ones (support plane, basket
            # boxes) first, then the spheres, small and certain collisions first
            rot, centre = np.take(hyp.rotation, ids, axis=0), np.take(hyp.centre, ids, axis=0)
            offset_y = opening[ids] / 2 + hand.finger_thickness / 2
            ok = np.ones(ids.size, dtype=bool)
            finger_origins = []
            for sign in (-1.0, 1.0):
                local = np.column_stack([np.zeros(ids.size), sign * offset_y,
                                         np.full(ids.size, finger_z)])
                finger_origins.append(centre + np.einsum('hij,hj->hi', rot, local))
            if support_height is not None and not fingers_only:
                # lowest corner of a box: centre z minus sum_k |R[2, k]| * half_k
                floor = support_height + s.support_clearance
                finger_drop = np.abs(rot[:, 2, :]) @ finger_half
                palm_centre = centre + rot @ boxes[0][0]
                palm_drop = np.abs(rot[:, 2, :]) @ boxes[0][1]
                ok &= (finger_origins[0][:, 2] - finger_drop >= floor) \
                    & (finger_origins[1][:, 2] - finger_drop >= floor) \
                    & (palm_centre[:, 2] - palm_drop >= floor)
            alive = np.flatnonzero(ok)
            if alive.size and basket_boxes and not fingers_only:
                ok[alive] = ~self._hits_basket(rot[alive], centre[alive], opening[ids][alive],
                                               sweep, basket_boxes)
            rot32 = rot.astype(np.float32)
            origins = [spheres.to_cells(finger_origins[0]), spheres.to_cells(finger_origins[1]),
                       spheres.to_cells(centre)]
            out = outer_only[ids]
            if out.any():
                # the outer-only boxes' centres, half the margin further out than the fingers'
                origins += [spheres.to_cells(origin + sign * outward * rot[:, :, 1])
                            for sign, origin in zip((-1.0, 1.0), finger_origins)]
            for which, sphere_set, variant in sphere_tests:
                if not ok.any():
                    break
                if variant is None:
                    if fingers_only:
                        continue
                    alive = np.flatnonzero(ok)
                else:
                    alive = np.flatnonzero(ok & (out if variant == 'out' else ~out))
                    if alive.size == 0:
                        continue
                ok[alive] = spheres.clear(np.take(rot32, alive, axis=0),
                                          np.take(origins[which], alive, axis=0), sphere_set)
            return ids[ok]

        # Best first in chunks of ``chunk`` ranks, stopping after the chunk that completes
        # ``num_hypotheses`` (so the result never depends on how the work is batched). The
        # chunks are checked in batches sized by the free rate seen so far (one call per
        # batch: fewer numpy calls when most hypotheses collide), each batch split between
        # ``threads`` (numpy releases the GIL in the gathers and products).
        total = hyp.score.size
        workers = max(1, s.threads)
        pool = ThreadPoolExecutor(workers) if workers > 1 else None
        position = 0
        try:
            while position < total and found < s.num_hypotheses:
                if time.perf_counter() - started > budget and found > 0:
                    stats['budget_exhausted'] = 1
                    break
                chunks = 1      # then as many as the free rate so far says are needed
                if checked:
                    rate = max(found / checked, 1.0 / chunk)
                    chunks = int(np.ceil((s.num_hypotheses - found) / (rate * chunk)))
                    chunks = min(max(chunks, 1), MAX_BATCH_CHUNKS)
                end = min(total, position + chunks * chunk)
                parts = np.array_split(np.arange(position, end), workers)
                results = list(pool.map(check, parts)) if pool else [check(parts[0])]
                good = np.concatenate(results)
                bounds = np.searchsorted(good, np.arange(position, end + chunk, chunk))
                for first, last, start in zip(bounds[:-1], bounds[1:],
                                              range(position, end, chunk)):
                    checked += min(chunk, end - start)
                    free.append(good[first:last])
                    found += last - first
                    if found >= s.num_hypotheses:
                        break
                position = end
        finally:
            if pool is not None:
                pool.shutdown()
        stats['collision_checked'] = int(checked)
        stats['collision_free'] = int(found)
        return np.concatenate(free) if free else np.zeros(0, dtype=np.intp)

    def _hits_basket(self, rot: np.ndarray, centre: np.ndarray, opening: np.ndarray,
                     sweep: float, basket_boxes: List[OrientedBox]) -> np.ndarray:
        """Whether palm or fingers (swept) overlap any basket box, per pose (the palm first:
        the largest box hits most often; the fingers only for the poses it leaves)."""
        boxes = self._hand_boxes(0.0, sweep)
        palm_centre = centre + rot @ boxes[0][0]
        hit = boxes_hit_obstacles(palm_centre[None], rot, boxes[0][1][None], basket_boxes)
        alive = np.flatnonzero(~hit)
        if alive.size == 0:
            return hit
        centres, halves = [], []
        for sign, (c_local, h_local) in zip((-1.0, 1.0), boxes[1:]):
            # fingers: -y then +y, moved out by half the opening
            local = np.tile(c_local, (alive.size, 1))
            local[:, 1] = sign * (opening[alive] / 2 + self.hand.finger_thickness / 2)
            centres.append(centre[alive] + np.einsum('hij,hj->hi', rot[alive], local))
            halves.append(h_local)
        hit[alive] = boxes_hit_obstacles(np.stack(centres), rot[alive], np.stack(halves),
                                         basket_boxes)
        return hit

    # ------------------------------------------------------------------------------------
    def _refine(self, hyp: Hypotheses, free: np.ndarray, features, raw: np.ndarray,
                stroke: float, approach: np.ndarray, max_grasps: int,
                basket: Optional[BasketModel] = None) -> List[GraspCandidate]:
        """Exact finger positions and checks on the raw points for the returned grasps
        (and, for a grasp opened wider or re-centred from what the collision check
        cleared, the basket's boxes again)."""
        s = self.settings
        hand = self.hand
        # the k-d tree only for the balance factor; the fingers' neighbourhood is one mask
        # (every point a finger box or the closing column can hold is well inside ``reach``,
        # so the points near its border never matter)
        tree = cKDTree(raw) if s.balance_scale > 0 else None
        reach = float(np.linalg.norm([hand.finger_width / 2, stroke / 2
                                      + hand.finger_thickness, hand.finger_length]))
        grasps: List[GraspCandidate] = []
        kept_centres: List[np.ndarray] = []
        kept_approaches: List[np.ndarray] = []
        cos_similar = np.cos(np.radians(20.0))
        for h in free:
            if len(grasps) >= max_grasps:
                break
            rotation, centre = hyp.rotation[h], hyp.centre[h]
            if s.nms_distance > 0 and kept_centres:
                # non-maximum suppression before the (costlier) exact check
                close = np.linalg.norm(np.asarray(kept_centres) - centre, axis=1) \
                    < s.nms_distance
                similar = np.asarray(kept_approaches) @ rotation[:, 2] > cos_similar
                if np.any(close & similar):
                    continue
            offset = raw - centre
            nearby = raw[np.einsum('ij,ij->i', offset, offset) <= reach * reach]
            local = (nearby - centre) @ rotation
            opening = min(hyp.width[h] + 2 * s.finger_clearance, stroke)
            column = (np.abs(local[:, 0]) <= hand.finger_width / 2) \
                & (local[:, 2] >= hand.palm_face_z) & (local[:, 2] <= hand.fingertip_z) \
                & (np.abs(local[:, 1]) < opening / 2)
            if not column.any():
                continue
            low, high = local[column, 1].min(), local[column, 1].max()
            if low >= 0 or high <= 0:
                continue        # nothing on one side of the centre: no squeeze
            width = high - low
            opening = width + 2 * s.finger_clearance
            widened = False
            if opening > stroke + 1e-9 and width + 2 * s.min_finger_clearance <= stroke:
                # the raw points are a little wider than the contacts: open fully, the
                # fingers still at least min_finger_clearance from the object (checked
                # exactly below, the basket too)
                opening, widened = stroke, True
            smallest = s.min_wall_width if hyp.first[h] == hyp.second[h] else s.min_grasp_width
            if opening > stroke + 1e-9 or width < smallest:
                continue
            shift = 0.5 * (low + high)
            centre = centre + shift * rotation[:, 1]
            local[:, 1] -= shift
            # a hand opened wider or moved along the closing axis is not the one the
            # collision stage cleared of the basket: check it again (a finger moved
            # towards a wall by the re-centring overlapped it by millimetres)
            moved = widened or abs(shift) > 1e-9 \
                or opening > min(hyp.width[h] + 2 * s.finger_clearance, stroke) + 1e-9
            if moved and basket is not None and self._hits_basket(
                    rotation[None], centre[None], np.array([opening]),
                    s.pre_grasp_distance if s.check_approach_sweep else 0.0,
                    basket.boxes())[0]:
                continue
            fingers = hand.finger_boxes(opening)
            if any(box.contains(local).any() for box in fingers):
                continue
            balance, imbalance = self._balance(tree, raw, centre, rotation, width)
            pose = np.eye(4)
            pose[:3, :3] = rotation
            pose[:3, 3] = centre
            kept_centres.append(hyp.centre[h])
            kept_approaches.append(rotation[:, 2])
            finger_points = np.stack([centre - width / 2 * rotation[:, 1],
                                      centre + width / 2 * rotation[:, 1]])
            first, second = hyp.first[h], hyp.second[h]
            roll = float(np.arctan2(rotation[1, 1], rotation[0, 1]))
            grasps.append(GraspCandidate(
                pose=pose, opening_width=float(opening), score=float(hyp.score[h] * balance),
                planner=PLANNER_NAME, finger_points=finger_points, roll=roll,
                tilt=float(np.arccos(np.clip(rotation[:, 2] @ approach, -1, 1))),
                finger_contact_probability=(float(hyp.probability[h, 0]),
                                            float(hyp.probability[h, 1])),
                pre_grasp_distance=s.pre_grasp_distance,
                details={'ranking': float(hyp.ranking[h]),
                         'C': (float(hyp.probability[h, 0]), float(hyp.probability[h, 1])),
                         'contact_width': float(width),
                         'imbalance': float(imbalance),
                         'contacts': [features.points[first].tolist(),
                                      features.points[second].tolist()],
                         'contact_normals': [features.normals[first].tolist(),
                                             features.normals[second].tolist()]}))
        # the balance factor can reorder the grasps (stable: equal scores keep their rank)
        grasps.sort(key=lambda grasp: -grasp.score)
        return grasps

    def _balance(self, tree: Optional[cKDTree], raw: np.ndarray, centre: np.ndarray,
                 rotation: np.ndarray, width: float) -> Tuple[float, float]:
        """(factor, imbalance) of a grasp at ``centre`` / ``rotation`` (cloud frame, m) whose
        fingers close on ``width`` m: the imbalance is |mean x| (m, along the pads' width)
        of the points in the closing slab (|y| within the width plus finger_clearance, z
        between the palm face and the fingertips) up to 4 x ``balance_scale`` from the TCP
        that form one run along x through the TCP (gaps of at most two voxels), a proxy
        for the lever arm of the object's weight about the pads; factor =
        exp(-0.5 (imbalance / balance_scale)^2), 1 when ``balance_scale`` is 0."""
        scale = self.settings.balance_scale
        if scale <= 0 or tree is None:
            return 1.0, 0.0
        hand = self.hand
        near = raw[tree.query_ball_point(centre, 4.0 * scale)]
        local = (near - centre) @ rotation
        slab = (np.abs(local[:, 1]) <= width / 2 + self.settings.finger_clearance) \
            & (local[:, 2] >= hand.palm_face_z) & (local[:, 2] <= hand.fingertip_z)
        if not slab.any():
            return 1.0, 0.0
        # only the object in the jaw: the run of slab points along x through the TCP whose
        # gaps are at most two voxels (a neighbour further along the line is not held)
        along = np.sort(local[slab, 0])
        gap = 2.0 * self.settings.voxel_size
        breaks = np.flatnonzero(np.diff(along) > gap)
        starts = np.r_[0, breaks + 1]
        ends = np.r_[breaks, along.size - 1]
        inside = np.flatnonzero((along[starts] <= gap) & (along[ends] >= -gap))
        if inside.size == 0:
            return 1.0, 0.0
        held = along[starts[inside[0]]:ends[inside[-1]] + 1]
        imbalance = float(abs(held.mean()))
        return float(np.exp(-0.5 * (imbalance / scale) ** 2)), imbalance
