"""LoCoMo speed-ups of session 7 that must not change a single bit: the sphere sets whose
groups hold fewer than 8 spheres looked up sphere by sphere, the sphere tests' block size
(collision.py), the thin-wall pairs' smaller neighbour ball (pairing.py), the finger
poses' sums with np.take gathers and the uniform pad's early filter (contact.py), the
free-space rays along -n only where the ray along +n is blocked and the pair sums' np.take
columns (features.py), each against the code it replaced (the grouped test, 256-pose
blocks, the former ball, session 6's functions verbatim) on seeded data (exact equality,
not a tolerance)."""
from __future__ import annotations

from typing import Optional, Tuple

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from bin_picking.hand_geometry import hand_profile
from bin_picking.locomo_grasping import collision, synthetic
from bin_picking.locomo_grasping.collision import SphereGrid, SphereSet
from bin_picking.locomo_grasping.contact import (finger_model, finger_pose_probabilities,
                                                 locomo_probability, patch_probability)
from bin_picking.locomo_grasping.features import (_pair_sums, dilated_occupancy,
                                                  neighbour_pairs, orient_by_free_space,
                                                  tangent_bases)
from bin_picking.locomo_grasping.geometry import inscribed_spheres, sphere_cover
from bin_picking.locomo_grasping.planner import LocomoPlanner
from bin_picking.locomo_grasping.settings import load_locomo_settings


@pytest.fixture(scope='module')
def cloud() -> np.ndarray:
    return synthetic.table_scene(noise=0.0005, seed=3)['points']


def _planner_sets(voxel: float):
    """The sphere sets of the planner's collision stage (palm and finger, PG70)."""
    hand = hand_profile('pg70')
    boxes = [(np.array(b.centre), np.array(b.half_extents)) for b in hand.collision_boxes(0.0)]
    finger_half = boxes[1][1] + np.array([0.0, 0.0, 0.035])
    palm_half = boxes[0][1] + np.array([0.0, 0.0, 0.035])
    palm_centre = boxes[0][0] - np.array([0.0, 0.0, 0.035])
    cover, cover_radius = sphere_cover((0.0, 0.0, 0.0), finger_half, voxel * 1.5)
    inner, inner_radius = inscribed_spheres((0.0, 0.0, 0.0), finger_half)
    probe = inner[np.linspace(0, len(inner) - 1, 6).astype(int)]
    palm_inner, palm_inner_radius = inscribed_spheres(palm_centre, palm_half)
    palm, palm_radius = sphere_cover(palm_centre, palm_half, 0.016)
    return [(probe, inner_radius), (inner, inner_radius), (cover, cover_radius),
            (palm_inner, palm_inner_radius), (palm, palm_radius)]


def test_small_group_sets_are_looked_up_sphere_by_sphere_with_the_same_answers(
        cloud, monkeypatch):
    rng = np.random.default_rng(31)
    voxel = 0.004
    lower, upper = cloud.min(axis=0) - 0.1, cloud.max(axis=0) + 0.1
    grid = SphereGrid(cloud, voxel, lower, upper)
    count = 2500
    rotations = Rotation.random(count, random_state=32).as_matrix().astype(np.float32)
    origins = cloud[rng.integers(0, len(cloud), count)] + rng.normal(0, 0.04, (count, 3))
    origins[:20] = upper + 0.1
    cells = grid.to_cells(origins)
    each_flags = []
    for centres, radius in _planner_sets(voxel):
        spheres = SphereSet(centres, radius, voxel)
        each_flags.append(spheres.each)
        answer = grid.clear(rotations, cells, spheres)
        assert 0.05 < answer.mean() < 0.95
        # the grouped test (the former path for every set of 4 groups or more), in the
        # former 256-pose blocks, and sphere by sphere: the same answer for every pose
        spheres.each = False
        grouped = grid.clear(rotations, cells, spheres)
        each = grid.clear_each(rotations, cells, spheres.centres, radius)
        with monkeypatch.context() as patch:
            patch.setattr(collision, 'SPHERE_BLOCK', 256)
            patch.setattr(collision, 'SPHERE_BLOCK_VALUES', 1)
            assert collision._block(len(centres)) == 256
            former = grid.clear(rotations, cells, spheres)
            former_each = grid.clear_each(rotations, cells, spheres.centres, radius)
        for other in (grouped, each, former, former_each):
            np.testing.assert_array_equal(other, answer)
    # probe, inner and palm inner (groups of 2-4) sphere by sphere; the covers grouped
    assert each_flags == [True, True, False, True, False]


def test_block_sizes_stay_within_bounds():
    assert collision._block(6) == collision.SPHERE_BLOCK
    assert collision._block(75) == 873
    assert collision._block(10 ** 6) == 256
    assert collision._block(0) == collision.SPHERE_BLOCK


def _former_wall_ball(planner: LocomoPlanner, step: float, gap: float) -> float:
    return float(np.hypot(planner.settings.max_wall_thickness + step + gap, step))


def _session6_wall_pairs(self, features, candidates: np.ndarray,
                         observed: Optional[np.ndarray] = None,
                         support_height: Optional[float] = None
                         ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Session 6's ``ContactPairing._wall_pairs`` (the lists of query_ball_point,
    the former ball), verbatim."""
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
    reach = s.max_wall_thickness + step + gap
    tree = cKDTree(points)
    centres = points[candidates]
    inward = -features.normals[candidates]
    lists = tree.query_ball_point(centres, np.hypot(reach, step))
    counts = np.fromiter((len(x) for x in lists), dtype=np.intp, count=len(lists))
    if counts.sum() == 0:
        return empty
    owner = np.repeat(np.arange(candidates.size), counts)
    neighbour = np.concatenate([np.asarray(x, dtype=np.intp) for x in lists])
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


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_wall_pairs_with_the_smaller_ball_are_the_former_ones(seed, monkeypatch):
    planner = LocomoPlanner(load_locomo_settings(), hand_profile('pg70'))
    s = planner.settings
    step, gap = 1.5 * s.voxel_size, s.finger_clearance + planner.hand.finger_thickness
    assert planner._wall_ball(step, gap) < 0.9 * _former_wall_ball(planner, step, gap)
    rng = np.random.default_rng(seed)
    # thin walls (a box's sides 3-14 mm thick: some pairs, some too thick), a cylinder
    # and a box beside them closer than the finger's room, on a table
    parts = [synthetic.plane(0.3, 0.3, 0.004)]
    for k, thick in enumerate(rng.uniform(0.003, 0.014, 4)):
        centre = (-0.1 + 0.065 * k, rng.uniform(-0.05, 0.05), 0.03)
        parts.append(synthetic.box((thick, 0.05, 0.06), 0.003, centre=centre))
        parts.append(synthetic.box((0.02, 0.02, 0.04), 0.003,
                                   centre=(centre[0] + thick / 2 + rng.uniform(0.012, 0.03),
                                           centre[1] + 0.03, 0.02)))
    parts.append(synthetic.cylinder(0.02, 0.06, 0.003, centre=(0.1, 0.1, 0.03)))
    cloud = np.vstack(parts) + rng.normal(0, 0.0005, (sum(len(p) for p in parts), 3))
    from bin_picking.locomo_grasping.features import compute_features, voxel_downsample
    voxels, counts = voxel_downsample(cloud, s.voxel_size)
    features = compute_features(voxels, counts, s.rho, s.normal_radius,
                                np.array([0.0, 0.0, 1.0]), s.min_neighbours,
                                s.free_space_reach, s.voxel_size)
    candidates = np.flatnonzero(features.valid)
    new = planner._wall_pairs(features, candidates, cloud, 0.0)
    old = _session6_wall_pairs(planner, features, candidates, cloud, 0.0)
    assert old[0].size > 5
    for a, b in zip(new, old):
        np.testing.assert_array_equal(a, b)
    # the former ball with the pair arrays: the same too
    with monkeypatch.context() as patch:
        patch.setattr(LocomoPlanner, '_wall_ball',
                      lambda self, step, gap: _former_wall_ball(self, step, gap))
        wide = planner._wall_pairs(features, candidates, cloud, 0.0)
    for a, b in zip(wide, old):
        np.testing.assert_array_equal(a, b)


def _session6_finger_pose_probabilities(points, shift_normal, shift_tangential,
                                        contact_points, contact_normals, tangent_first,
                                        tangent_second, angles, finger, sigma_normal,
                                        sigma_tangential, max_distance, expected_points,
                                        tree=None, depth_offsets=(0.0,)) -> np.ndarray:
    """Session 6's finger_pose_probabilities (contact.py before the np.take gathers
    and the uniform pad's early filter), verbatim."""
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
    offset = points[point_index] - contact_points[contact_index]
    height = np.einsum('ij,ij->i', offset, contact_normals[contact_index])
    # near the pad plane at all (cheap pre-filter before the pose loop)
    near = np.abs(height) <= max_distance + max(finger.pad_radius, 0.0)
    contact_index, point_index, offset = contact_index[near], point_index[near], offset[near]
    height = height[near]
    u1 = np.einsum('ij,ij->i', offset, tangent_first[contact_index])
    u2 = np.einsum('ij,ij->i', offset, tangent_second[contact_index])
    object_normal = shift_normal[point_index]
    object_tangential = shift_tangential[point_index]
    pad_y = -height   # pad +y points into the object, i.e. along -normal
    # features that vary by less than 0.1 mm over the pad are uniform (sigmas are mm)
    uniform = finger.pad_radius <= 0 and np.ptp(finger.shift_normal) < 1e-4 \
        and np.ptp(finger.shift_tangential) < 1e-4
    if uniform:
        pad_normal = float(finger.shift_normal.mean())
        pad_tangential = float(finger.shift_tangential.mean())
        weight = locomo_probability(object_normal + pad_normal,
                                    object_tangential - pad_tangential,
                                    sigma_normal, sigma_tangential)
        weight = np.where(np.abs(pad_y) <= max_distance, weight, 0.0)
        keep = weight > 0
        contact_index, weight, u1, u2 = contact_index[keep], weight[keep], u1[keep], u2[keep]
    for k, angle in enumerate(angles):
        cos_a, sin_a = np.cos(angle), np.sin(angle)
        across = -u1 * sin_a + u2 * cos_a        # pad x (width)
        inside_width = np.abs(across) <= finger.width / 2
        if uniform:
            # the points within the pad's width, in their order (the same sums as masking
            # all points per depth: the same terms added in the same order)
            within = np.flatnonzero(inside_width)
            along_within = u1[within] * cos_a + u2[within] * sin_a
            contact_within, weight_within = contact_index[within], weight[within]
            for d, depth in enumerate(depth_offsets):
                inside = np.abs(along_within + depth) <= finger.length / 2
                sums[:, k, d] = np.bincount(contact_within[inside],
                                            weights=weight_within[inside],
                                            minlength=n_contacts)
            continue
        along_centre = u1 * cos_a + u2 * sin_a   # pad z (approach) of a centred pad
        for d, depth in enumerate(depth_offsets):
            along = along_centre + depth
            probability = patch_probability(
                finger, np.column_stack([across, pad_y, along]), object_normal,
                object_tangential, sigma_normal, sigma_tangential, max_distance)
            sums[:, k, d] = np.bincount(contact_index, weights=probability,
                                        minlength=n_contacts)
    return np.clip(sums / np.maximum(expected_points, 1.0)[:, None, None], 0.0, 1.0)


@pytest.mark.parametrize('profile, seed', [('pg70', 0), ('pg70', 1), ('sensorhand', 2)])
def test_finger_pose_probabilities_match_session_6_bit_for_bit(profile, seed):
    rng = np.random.default_rng(seed)
    finger = finger_model(hand_profile(profile), 0.012, spacing=0.001)
    count = 1500
    xy = rng.uniform(-0.05, 0.05, (count, 2))
    points = np.column_stack([xy, 0.004 * np.sin(40 * xy[:, 0]) + rng.normal(0, 5e-4, count)])
    shift_normal = rng.normal(0, 0.002, count)
    shift_tangential = np.abs(rng.normal(0, 0.003, count))
    contacts = rng.choice(count, 120, replace=False)
    normals = rng.normal([0, 0, 1], 0.2, (120, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    first, second = tangent_bases(normals)
    angles = np.arange(12) * 2 * np.pi / 12
    expected = rng.uniform(5.0, 40.0, 120)
    args = (points, shift_normal, shift_tangential, points[contacts], normals, first, second,
            angles, finger, 0.0015, 0.003, 0.004, expected)
    for depths in (np.array([0.0, 0.01, 0.017]), np.array([0.0])):
        fast = finger_pose_probabilities(*args, depth_offsets=depths)
        reference = _session6_finger_pose_probabilities(*args, depth_offsets=depths)
        assert (reference > 0).mean() > 0.2
        np.testing.assert_array_equal(fast, reference)


def _session6_orient_by_free_space(points: np.ndarray, normals: np.ndarray,
                                   valid: np.ndarray, voxel_size: float, reach: float,
                                   skip: int = 3) -> np.ndarray:
    """Session 6's ``features.orient_by_free_space`` (both rays of every point),
    verbatim."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.array(normals, dtype=np.float64, copy=True).reshape(-1, 3)
    index = np.flatnonzero(valid)
    steps = int(np.floor(reach / voxel_size))
    if index.size == 0 or steps <= skip:
        return normals
    origin = points.min(axis=0) - (steps + 2) * voxel_size
    cells = np.floor((points - origin) / voxel_size).astype(np.intp)
    dims = cells.max(axis=0) + steps + 3
    # one cube of dilation and half-cube steps: a ray cannot slip through a thin surface
    occupied = dilated_occupancy(cells, dims)
    flat_occupied = occupied.ravel()
    distances = voxel_size * np.arange(skip, steps + 0.5, 0.5)

    def blocked(direction_sign: float) -> np.ndarray:
        rays = points[index, None, :] + direction_sign * distances[None, :, None] \
            * normals[index, None, :]
        ray_cells = np.floor((rays - origin) / voxel_size).astype(np.intp)
        np.clip(ray_cells, 0, dims - 1, out=ray_cells)
        flat = np.ravel_multi_index(tuple(np.moveaxis(ray_cells, -1, 0)), occupied.shape)
        return flat_occupied[flat].any(axis=1)

    flip = blocked(1.0) & ~blocked(-1.0)
    normals[index[flip]] *= -1.0
    return normals


def _session6_pair_sums(pairs: np.ndarray, n: int, values: np.ndarray) -> np.ndarray:
    """Session 6's ``features._pair_sums`` (fancy-indexed columns), verbatim."""
    first, second = pairs[:, 0], pairs[:, 1]
    sums = values.copy()
    for column in range(values.shape[1]):
        sums[:, column] += np.bincount(first, weights=values[second, column], minlength=n)
        sums[:, column] += np.bincount(second, weights=values[first, column], minlength=n)
    return sums


@pytest.mark.parametrize('seed', [0, 1])
def test_free_space_flips_and_pair_sums_match_session_6_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    # a closed box (a stitched scan: rays cross it), an open table scene, random normals
    points = np.vstack([synthetic.box((0.05, 0.04, 0.06), 0.003, centre=(0.0, 0.0, 0.03),
                                      bottom=True),
                        synthetic.table_scene(noise=0.0005, seed=seed)['points'][::3]])
    normals = rng.normal(size=points.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    valid = rng.random(points.shape[0]) > 0.1
    for reach, skip in ((0.07, 3), (0.03, 1)):
        new = orient_by_free_space(points, normals, valid, 0.004, reach, skip)
        old = _session6_orient_by_free_space(points, normals, valid, 0.004, reach, skip)
        assert (new != normals).any()
        np.testing.assert_array_equal(new, old)
    pairs = neighbour_pairs(points, 0.012)
    values = rng.normal(size=(points.shape[0], 10)) * rng.random(10)
    np.testing.assert_array_equal(_pair_sums(pairs, points.shape[0], values),
                                  _session6_pair_sums(pairs, points.shape[0], values))
