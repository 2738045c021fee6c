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
from scipy.spatial import cKDTree

from bin_picking.basket_model import BasketModel
from bin_picking.grasp import GraspCandidate
from bin_picking.hand_geometry import OrientedBox

from .geometry import boxes_overlap, DistanceGrid, inscribed_spheres, sphere_cover
from .geometry import spheres_clear

from .pairing import Hypotheses

PLANNER_NAME = 'locomo'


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
                        stats: Dict[str, int], support_height: Optional[float] = None
                        ) -> np.ndarray:
        """Indices (into ``hyp``) of collision-free hypotheses, best first.

        The open fingers and the palm (each extended back to the pre-grasp pose when
        ``check_approach_sweep``) are covered by spheres; a hypothesis is free when every
        sphere centre is farther than its radius from the observed points (a distance
        transform of the cloud's voxel grid), no hand box overlaps a basket box and, with
        ``support_height`` (z, m), every hand box stays ``support_clearance`` above that
        plane (exact: the boxes' lowest corners; the table is usually not in the cloud).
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
        grid = DistanceGrid(nearby, voxel, lower, upper)
        boxes = self._hand_boxes(0.0, sweep)
        palm_centres, palm_radius = sphere_cover(boxes[0][0], boxes[0][1],
                                                 s.palm_sample_spacing)
        # finger spheres relative to the finger box centre; the centre moves with the opening
        finger_half = boxes[1][1]
        finger_centres, finger_radius = sphere_cover((0.0, 0.0, 0.0), finger_half,
                                                     s.collision_voxel * 1.5)
        finger_z = boxes[1][0][2]
        # inscribed spheres: a point in one is certainly a collision (cheap early rejection)
        palm_inner, palm_inner_radius = inscribed_spheres(boxes[0][0], boxes[0][1])
        finger_inner, finger_inner_radius = inscribed_spheres((0.0, 0.0, 0.0), finger_half)
        finger_probe = finger_inner[np.linspace(0, len(finger_inner) - 1, 6).astype(int)]
        opening = np.minimum(hyp.width + 2 * s.finger_clearance, stroke)
        basket_boxes = basket.boxes() if basket is not None else []
        free: List[np.ndarray] = []
        found = checked = 0
        chunk = 1024

        def check(ids: np.ndarray) -> np.ndarray:
            rot, centre = hyp.rotation[ids], hyp.centre[ids]
            offset_y = opening[ids] / 2 + hand.finger_thickness / 2
            ok = np.ones(ids.size, dtype=bool)
            finger_origins = []
            for sign in (-1.0, 1.0):
                local = np.column_stack([np.zeros(ids.size), sign * offset_y,
                                         np.full(ids.size, finger_z)])
                finger_origins.append(centre + np.einsum('hij,hj->hi', rot, local))
            if support_height is not None:
                # lowest corner of a box: centre z minus sum_k |R[2, k]| * half_k
                floor = support_height + s.support_clearance
                finger_drop = np.abs(rot[:, 2, :]) @ finger_half
                palm_centre = centre + rot @ boxes[0][0]
                palm_drop = np.abs(rot[:, 2, :]) @ boxes[0][1]
                ok &= (finger_origins[0][:, 2] - finger_drop >= floor) \
                    & (finger_origins[1][:, 2] - finger_drop >= floor) \
                    & (palm_centre[:, 2] - palm_drop >= floor)
            tests = [(finger_origins[0], finger_probe, finger_inner_radius),
                     (finger_origins[1], finger_probe, finger_inner_radius),
                     (finger_origins[0], finger_inner, finger_inner_radius),
                     (finger_origins[1], finger_inner, finger_inner_radius),
                     (centre, palm_inner, palm_inner_radius),
                     (finger_origins[0], finger_centres, finger_radius),
                     (finger_origins[1], finger_centres, finger_radius),
                     (centre, palm_centres, palm_radius)]
            for origin, sphere_centres, radius in tests:
                alive = np.flatnonzero(ok)
                if alive.size == 0:
                    break
                ok[alive] = spheres_clear(grid, rot[alive], origin[alive], sphere_centres,
                                          radius)
            alive = np.flatnonzero(ok)
            if alive.size and basket_boxes:
                ok[alive] = ~self._hits_basket(rot[alive], centre[alive], opening[ids][alive],
                                               sweep, basket_boxes)
            return ids[ok]

        # chunks in waves of ``threads`` (numpy releases the GIL in the gathers and
        # products); results are taken in rank order, so the outcome does not depend on it
        starts = list(range(0, hyp.score.size, chunk))
        workers = max(1, s.threads)
        pool = ThreadPoolExecutor(workers) if workers > 1 else None
        try:
            for wave in range(0, len(starts), workers):
                if time.perf_counter() - started > budget and found > 0:
                    stats['budget_exhausted'] = 1
                    break
                batch = [np.arange(start, min(start + chunk, hyp.score.size))
                         for start in starts[wave:wave + workers]]
                results = list(pool.map(check, batch)) if pool else [check(batch[0])]
                for ids, good in zip(batch, results):
                    checked += ids.size
                    free.append(good)
                    found += good.size
                    if found >= s.num_hypotheses:
                        break
                if found >= s.num_hypotheses:
                    break
        finally:
            if pool is not None:
                pool.shutdown()
        stats['collision_checked'] = int(checked)
        stats['collision_free'] = int(found)
        return np.concatenate(free) if free else np.zeros(0, dtype=np.intp)

    def _hits_basket(self, rot: np.ndarray, centre: np.ndarray, opening: np.ndarray,
                     sweep: float, basket_boxes: List[OrientedBox]) -> np.ndarray:
        """Whether palm or fingers (swept) overlap any basket box, per pose."""
        hit = np.zeros(rot.shape[0], dtype=bool)
        boxes = self._hand_boxes(0.0, sweep)
        for index, (c_local, h_local) in enumerate(boxes):
            local = np.tile(c_local, (rot.shape[0], 1))
            if index > 0:   # fingers: -y then +y, moved out by half the opening
                sign = -1.0 if index == 1 else 1.0
                local[:, 1] = sign * (opening / 2 + self.hand.finger_thickness / 2)
            world = centre + np.einsum('hij,hj->hi', rot, local)
            for obstacle in basket_boxes:
                hit |= boxes_overlap(world, rot, h_local, obstacle)
        return hit

    # ------------------------------------------------------------------------------------
    def _refine(self, hyp: Hypotheses, free: np.ndarray, features, raw: np.ndarray,
                stroke: float, approach: np.ndarray, max_grasps: int,
                basket: Optional[BasketModel] = None) -> List[GraspCandidate]:
        """Exact finger positions and checks on the raw points for the returned grasps
        (and, for a grasp opened wider than the collision check did, the basket's boxes)."""
        s = self.settings
        hand = self.hand
        tree = cKDTree(raw)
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
            nearby = raw[tree.query_ball_point(centre, reach)]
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
            if widened and basket is not None and self._hits_basket(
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

    def _balance(self, tree: cKDTree, raw: np.ndarray, centre: np.ndarray,
                 rotation: np.ndarray, width: float) -> Tuple[float, float]:
        """(factor, imbalance) of a grasp at ``centre`` / ``rotation`` (cloud frame, m) whose
        fingers close on ``width`` m: the imbalance is |mean x| (m, along the pads' width)
        of the points in the closing slab (|y| within the width plus finger_clearance, z
        between the palm face and the fingertips) up to 4 x ``balance_scale`` from the TCP
        that form one run along x through the TCP (gaps of at most two voxels), a proxy
        for the lever arm of the object's weight about the pads; factor =
        exp(-0.5 (imbalance / balance_scale)^2), 1 when ``balance_scale`` is 0."""
        scale = self.settings.balance_scale
        if scale <= 0:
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
