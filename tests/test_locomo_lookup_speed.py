"""LoCoMo speed-ups that must not change a single bit: the sphere look-ups with int32 cube
indices and per-axis coordinate arrays (collision.py) and the finger poses' sums over the
points within the pad's width only (contact.py), each against the straightforward code it
replaced, on seeded random data (exact equality, not a tolerance)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from bin_picking.hand_geometry import hand_profile
from bin_picking.locomo_grasping import synthetic
from bin_picking.locomo_grasping.collision import SphereGrid
from bin_picking.locomo_grasping.contact import (finger_model, finger_pose_probabilities,
                                                 locomo_probability)
from bin_picking.locomo_grasping.features import tangent_bases


@pytest.fixture(scope='module')
def cloud() -> np.ndarray:
    return synthetic.table_scene(noise=0.0005, seed=3)['points']


def _reference_look_up(grid: SphereGrid, rot: np.ndarray, origin: np.ndarray,
                       centres: np.ndarray):
    """The former look-up: int64 indices, the clip and floor written out."""
    flat = np.zeros((centres.shape[0], rot.shape[0]), dtype=np.int64)
    coords, cubes = [], []
    cx, cy, cz = (centres[:, axis, None] for axis in range(3))
    for axis in range(3):
        u = cx * rot[None, :, axis, 0]
        u += cy * rot[None, :, axis, 1]
        u += cz * rot[None, :, axis, 2]
        u += origin[None, :, axis]
        coords.append(u)
        cube = np.floor(np.minimum(np.maximum(u, 0), grid.high[axis]))
        cubes.append(cube)
        flat += cube.astype(np.int64) * grid.strides[axis]
    return coords, flat, cubes


def test_sphere_look_ups_match_the_int64_reference_bit_for_bit(cloud):
    rng = np.random.default_rng(21)
    voxel = 0.004
    lower, upper = cloud.min(axis=0) - 0.05, cloud.max(axis=0) + 0.05
    grid = SphereGrid(cloud, voxel, lower, upper)
    count = 300
    rotations = Rotation.random(count, random_state=22).as_matrix().astype(np.float32)
    origins = cloud[rng.integers(0, len(cloud), count)] + rng.normal(0, 0.03, (count, 3))
    origins[:15] = upper + 0.1          # outside the grid: clipped to the border cubes
    origins[15:30] = lower - 0.1
    origins = grid.to_cells(origins)
    centres = (rng.uniform(-0.04, 0.04, (40, 3)) / voxel).astype(np.float32)
    coords, flat, clipped = grid._look_up(rotations, origins, centres, clipped=True)
    ref_coords, ref_flat, ref_cubes = _reference_look_up(grid, rotations, origins, centres)
    np.testing.assert_array_equal(flat, ref_flat)
    for axis in range(3):
        np.testing.assert_array_equal(coords[axis], ref_coords[axis])
        np.testing.assert_array_equal(np.floor(clipped[axis]), ref_cubes[axis])
    # the squared distances to the stored centroids, as the (cells, 3) gather gave them
    nearest = grid.nearest_centroids()[ref_flat]
    expected = np.zeros(ref_flat.shape, dtype=np.float32)
    for axis in range(3):
        gap = nearest[..., axis] - ref_coords[axis]
        gap *= gap
        expected += gap
    np.testing.assert_array_equal(grid._squared_to_nearest(coords, flat), expected)
    assert 0 < (expected <= 4.0).mean() < 1      # some spheres near the cloud, some not
    # the occupied cubes by axis are the rows of ``cubes``
    occupied = grid.cubes[grid.nearest[ref_flat]]
    for axis in range(3):
        np.testing.assert_array_equal(grid.cube_axes[axis][grid.nearest[flat]],
                                      occupied[..., axis])


def _reference_uniform_sums(points, shift_normal, shift_tangential, contact_points,
                            normals, first, second, angles, finger, sigma_normal,
                            sigma_tangential, max_distance, expected, depth_offsets):
    """The former uniform-pad loop: every near point masked per angle and depth."""
    tree = cKDTree(points)
    n_contacts = contact_points.shape[0]
    sums = np.zeros((n_contacts, len(angles), len(depth_offsets)))
    reach = float(np.hypot(finger.width / 2, finger.length / 2
                           + np.abs(depth_offsets).max())) + 1e-6
    neighbours = cKDTree(contact_points).sparse_distance_matrix(tree, reach,
                                                                output_type='ndarray')
    contact_index = neighbours['i'].astype(np.intp)
    point_index = neighbours['j'].astype(np.intp)
    offset = points[point_index] - contact_points[contact_index]
    height = np.einsum('ij,ij->i', offset, normals[contact_index])
    near = np.abs(height) <= max_distance + max(finger.pad_radius, 0.0)
    contact_index, point_index, offset = contact_index[near], point_index[near], offset[near]
    height = height[near]
    u1 = np.einsum('ij,ij->i', offset, first[contact_index])
    u2 = np.einsum('ij,ij->i', offset, second[contact_index])
    weight = locomo_probability(shift_normal[point_index] + float(finger.shift_normal.mean()),
                                shift_tangential[point_index]
                                - float(finger.shift_tangential.mean()),
                                sigma_normal, sigma_tangential)
    weight = np.where(np.abs(-height) <= max_distance, weight, 0.0)
    keep = weight > 0
    contact_index, weight, u1, u2 = contact_index[keep], weight[keep], u1[keep], u2[keep]
    for k, angle in enumerate(angles):
        cos_a, sin_a = np.cos(angle), np.sin(angle)
        along_centre = u1 * cos_a + u2 * sin_a
        across = -u1 * sin_a + u2 * cos_a
        inside_width = np.abs(across) <= finger.width / 2
        for d, depth in enumerate(depth_offsets):
            inside = inside_width & (np.abs(along_centre + depth) <= finger.length / 2)
            sums[:, k, d] = np.bincount(contact_index[inside], weights=weight[inside],
                                        minlength=n_contacts)
    return np.clip(sums / np.maximum(expected, 1.0)[:, None, None], 0.0, 1.0)


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_uniform_pad_sums_match_the_masked_reference_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    finger = finger_model(hand_profile('pg70'), 0.012, spacing=0.001)
    assert finger.pad_radius <= 0 and np.ptp(finger.shift_normal) < 1e-4   # uniform pad
    # a wavy surface sampled every ~3 mm, with noisy features
    xy = rng.uniform(-0.05, 0.05, (1500, 2))
    points = np.column_stack([xy, 0.004 * np.sin(40 * xy[:, 0]) + rng.normal(0, 5e-4, 1500)])
    shift_normal = rng.normal(0, 0.002, 1500)
    shift_tangential = np.abs(rng.normal(0, 0.003, 1500))
    contacts = rng.choice(1500, 120, replace=False)
    normals = rng.normal([0, 0, 1], 0.2, (120, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    first, second = tangent_bases(normals)
    angles = np.arange(12) * 2 * np.pi / 12
    depths = np.array([0.0, 0.01, 0.017])
    expected = rng.uniform(5.0, 40.0, 120)
    args = (points, shift_normal, shift_tangential, points[contacts], normals, first, second,
            angles, finger, 0.0015, 0.003, 0.004, expected)
    fast = finger_pose_probabilities(*args, depth_offsets=depths)
    reference = _reference_uniform_sums(*args, depths)
    assert (reference > 0).mean() > 0.3
    np.testing.assert_array_equal(fast, reference)


def test_feature_transform_of_a_box_holding_every_occupied_cube_is_the_whole_grids():
    # SphereGrid(far_cubes=...) relies on it; small lattices give many equidistant cubes
    from scipy import ndimage
    rng = np.random.default_rng(7)
    for _ in range(150):
        dims = tuple(int(d) for d in rng.integers(10, 32, 3))
        empty = np.ones(dims, dtype=bool)
        count = int(rng.integers(1, 50))
        cells = np.column_stack([rng.integers(d // 4, 3 * d // 4, count) for d in dims])
        empty[tuple(cells.T)] = False
        whole = ndimage.distance_transform_edt(empty, return_distances=False,
                                               return_indices=True)
        start = np.maximum(cells.min(axis=0) - rng.integers(0, 3, 3), 0)
        stop = np.minimum(cells.max(axis=0) + 1 + rng.integers(0, 3, 3), dims)
        box = tuple(slice(int(a), int(b)) for a, b in zip(start, stop))
        part = ndimage.distance_transform_edt(empty[box], return_distances=False,
                                              return_indices=True)
        for axis in range(3):
            np.testing.assert_array_equal(part[axis] + start[axis], whole[axis][box])


def test_sphere_grid_with_a_feature_box_gives_the_same_answers(cloud):
    from bin_picking.locomo_grasping.collision import SphereSet
    from bin_picking.locomo_grasping.geometry import sphere_cover
    rng = np.random.default_rng(9)
    voxel = 0.004
    lower, upper = cloud.min(axis=0) - 0.05, cloud.max(axis=0) + 0.05
    count = 800
    rotations = Rotation.random(count, random_state=10).as_matrix().astype(np.float32)
    origins = cloud[rng.integers(0, len(cloud), count)] + rng.normal(0, 0.03, (count, 3))
    origins[:20] = upper + 0.1
    for half, spacing in (((0.01, 0.005, 0.03), 0.006), ((0.02, 0.04, 0.05), 0.016)):
        centres, radius = sphere_cover((0.0, 0.0, -0.03), half, spacing)
        sphere_set = SphereSet(centres, radius, voxel)
        far = int(np.ceil(sphere_set.group_radius.max() + radius / voxel)) + 2
        whole = SphereGrid(cloud, voxel, lower, upper)
        cut = SphereGrid(cloud, voxel, lower, upper, far_cubes=far)
        assert (cut.nearest == cut.centroids.shape[0] - 1).mean() > 0.1  # cubes cut off
        cells = whole.to_cells(origins)
        expected = whole.clear(rotations, cells, sphere_set)
        assert 0.1 < expected.mean() < 0.9
        np.testing.assert_array_equal(cut.clear(rotations, cells, sphere_set), expected)
        np.testing.assert_array_equal(
            cut.clear_each(rotations, cells, sphere_set.centres, radius),
            whole.clear_each(rotations, cells, sphere_set.centres, radius))
        # inside the box every cube keeps its nearest centroid
        kept = cut.nearest != cut.centroids.shape[0] - 1
        np.testing.assert_array_equal(cut.nearest_centroids()[kept],
                                      whole.nearest_centroids()[kept])
