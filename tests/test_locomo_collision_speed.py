"""LoCoMo's fast collision check (collision.py) against straightforward references.

The fast path reorders the per-pose tests, decides box pairs in bulk and answers sphere
tests one pose at a time without BLAS; these tests pin that it refuses and accepts exactly
what a plain per-pose check with the reference primitives of ``geometry.py`` does, on
seeded synthetic poses and scenes (the speed itself: ``bin-picking bench speed``, not here).
"""
from __future__ import annotations

from typing import List

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from bin_picking.basket_model import BasketModel
from bin_picking.hand_geometry import OrientedBox
from bin_picking.locomo_grasping import synthetic
from bin_picking.locomo_grasping.collision import boxes_hit_obstacles, SphereGrid, SphereSet
from bin_picking.locomo_grasping.geometry import (boxes_overlap, DistanceGrid,
                                                  inscribed_spheres, sphere_cover)
from bin_picking.locomo_grasping.pairing import Hypotheses
from bin_picking.locomo_grasping.planner import LocomoPlanner
from bin_picking.locomo_grasping.settings import load_locomo_settings
from bin_picking.transforms import make_transform


def _rotations(count: int, seed: int) -> np.ndarray:
    """Random rotations, a quarter of them exactly axis-aligned (degenerate cross axes) and a
    quarter straight down with a random yaw (as top grasps in a level basket)."""
    rng = np.random.default_rng(seed)
    rotations = Rotation.random(count, random_state=seed).as_matrix()
    quarter = count // 4
    rotations[:quarter] = np.eye(3)
    yaw = Rotation.from_euler('z', rng.uniform(0.0, np.pi, (quarter, 1))).as_matrix()
    rotations[quarter:2 * quarter] = yaw @ np.diag([1.0, -1.0, -1.0])
    return rotations


def _reference_hits(centres: np.ndarray, rotations: np.ndarray, halves: np.ndarray,
                    obstacles: List[OrientedBox]) -> np.ndarray:
    hit = np.zeros(rotations.shape[0], dtype=bool)
    for centre, half in zip(centres, halves):
        for obstacle in obstacles:
            hit |= boxes_overlap(centre, rotations, half, obstacle)
    return hit


def test_boxes_hit_obstacles_agrees_with_the_separating_axis_reference():
    rng = np.random.default_rng(11)
    count = 4000
    rotations = _rotations(count, 12)
    halves = np.array([[0.025, 0.045, 0.065], [0.01, 0.005, 0.065]])
    centres = rng.uniform(-0.25, 0.25, (2, count, 3))
    tilted = tuple(map(tuple, Rotation.from_euler('xz', [0.2, 0.4]).as_matrix()))
    obstacles = [OrientedBox('wall', (0.1, 0.0, 0.0), (0.005, 0.2, 0.1)),
                 OrientedBox('tilted', (0.0, 0.1, -0.05), (0.2, 0.005, 0.1), tilted),
                 OrientedBox('floor', (0.0, 0.0, -0.2), (0.3, 0.3, 0.005))]
    # touching and nearly touching pairs: axis-aligned boxes face to face with the wall
    touching = np.arange(0, 200)
    centres[0, touching] = [0.1 - 0.005 - 0.025, 0.0, 0.0]
    centres[0, touching, 0] += rng.choice([-1e-12, 0.0, 1e-12, 1e-7], touching.size)
    fast = boxes_hit_obstacles(centres, rotations, halves, obstacles)
    reference = _reference_hits(centres, rotations, halves, obstacles)
    assert 0.2 < reference.mean() < 0.8      # both answers occur often
    np.testing.assert_array_equal(fast, reference)


def test_boxes_hit_obstacles_without_poses_or_obstacles():
    box = OrientedBox('wall', (0.0, 0.0, 0.0), (0.1, 0.1, 0.1))
    assert boxes_hit_obstacles(np.zeros((1, 0, 3)), np.zeros((0, 3, 3)),
                               np.ones((1, 3)), [box]).shape == (0,)
    assert not boxes_hit_obstacles(np.zeros((1, 2, 3)), np.stack([np.eye(3)] * 2),
                                   np.ones((1, 3)), []).any()


@pytest.fixture(scope='module')
def cloud() -> np.ndarray:
    scene = synthetic.table_scene(noise=0.0005, seed=3)
    return scene['points']


def test_sphere_grid_stores_the_distance_grids_nearest_centroids(cloud):
    lower, upper = cloud.min(axis=0) - 0.03, cloud.max(axis=0) + 0.03
    for voxel in (0.004, 0.006):
        grid = DistanceGrid(cloud, voxel, lower, upper)
        spheres = SphereGrid(cloud, voxel, lower, upper)
        expected = ((grid.nearest.astype(np.float64) - lower) / voxel).astype(np.float32)
        np.testing.assert_array_equal(spheres.nearest_centroids(), expected)
    # no point inside the grid: every sphere is clear (DistanceGrid: centroids at 1e6 m)
    empty = SphereGrid(cloud + 10.0, 0.004, lower, upper)
    rotations = np.stack([np.eye(3, dtype=np.float32)] * 3)
    origins = empty.to_cells(cloud[:3])
    cover, radius = sphere_cover((0.0, 0.0, 0.0), (0.02, 0.02, 0.05), 0.006)
    assert empty.clear(rotations, origins, SphereSet(cover, radius, 0.004)).all()


def test_sphere_grid_floor_keeps_every_answer_above_it(cloud):
    # the layers below the floor are left out of the feature transform: above the floor
    # every cube keeps the nearest centroid of the whole grid (ties broken alike)
    voxel = 0.004
    lower, upper = cloud.min(axis=0) - 0.05, cloud.max(axis=0) + 0.05
    whole = SphereGrid(cloud, voxel, lower, upper)
    for floor in (cloud[:, 2].min() + 0.001, cloud[:, 2].min() + 0.02, lower[2] - 0.01):
        cut = SphereGrid(cloud, voxel, lower, upper, floor=floor)
        layer = max(0, int(np.floor((floor - lower[2]) / voxel)))
        above = np.zeros(tuple(whole.dims), dtype=bool)
        above[:, :, layer:] = True
        np.testing.assert_array_equal(cut.nearest_centroids()[above.ravel()],
                                      whole.nearest_centroids()[above.ravel()])


def test_sphere_grid_nearest_cube_is_the_nearest_occupied_cube(cloud):
    # the group test relies on the feature transform being exact (ties aside)
    voxel = 0.004
    lower, upper = cloud.min(axis=0) - 0.03, cloud.max(axis=0) + 0.03
    spheres = SphereGrid(cloud, voxel, lower, upper)
    occupied = np.unique(np.floor((cloud - lower) / voxel).astype(int), axis=0)
    rng = np.random.default_rng(2)
    cells = np.column_stack([rng.integers(0, d, 3000) for d in spheres.dims])
    flat = cells @ spheres.strides
    nearest = spheres.nearest_centroids()[flat]
    found = np.floor(nearest).astype(int)      # the cube of the stored centroid
    brute = cKDTree(occupied).query(cells)[0]
    np.testing.assert_allclose(np.linalg.norm(found - cells, axis=1), brute, atol=1e-9)


def _reference_clear(grid: DistanceGrid, rotations: np.ndarray, origins: np.ndarray,
                     centres: np.ndarray, radius: float) -> np.ndarray:
    """Pose by pose, sphere by sphere, in float64 through DistanceGrid.query."""
    clear = np.ones(rotations.shape[0], dtype=bool)
    for pose, (rotation, origin) in enumerate(zip(rotations, origins)):
        for centre in centres:
            if grid.query((rotation @ centre + origin)[None])[0] ** 2 <= radius ** 2:
                clear[pose] = False
                break
    return clear


def test_sphere_grid_clear_agrees_with_a_pose_by_pose_reference(cloud):
    rng = np.random.default_rng(5)
    voxel = 0.004
    lower, upper = cloud.min(axis=0) - 0.05, cloud.max(axis=0) + 0.05
    grid = DistanceGrid(cloud, voxel, lower, upper)
    spheres = SphereGrid(cloud, voxel, lower, upper)
    count = 600
    rotations = _rotations(count, 6)
    # origins on and around the cloud (and a few outside the grid: border cubes)
    origins = cloud[rng.integers(0, len(cloud), count)] + rng.normal(0, 0.02, (count, 3))
    origins[:20] = upper + 0.1
    cover, radius = sphere_cover((0.0, 0.0, -0.03), (0.01, 0.005, 0.03), 0.006)
    inner, inner_radius = inscribed_spheres((0.0, 0.0, -0.03), (0.01, 0.005, 0.03))
    for centres, r in ((cover, radius), (inner, inner_radius)):
        sphere_set = SphereSet(centres, r, voxel)
        fast = spheres.clear(rotations.astype(np.float32), spheres.to_cells(origins),
                             sphere_set)
        each = spheres.clear_each(rotations.astype(np.float32), spheres.to_cells(origins),
                                  sphere_set.centres, r)
        reference = _reference_clear(grid, rotations, origins, centres, r)
        assert 0.1 < reference.mean() < 0.9
        np.testing.assert_array_equal(each, reference)
        np.testing.assert_array_equal(fast, reference)
        # a pose's answer does not depend on the other poses of the batch
        subset = rng.permutation(count)[:77]
        again = spheres.clear(rotations[subset].astype(np.float32),
                              spheres.to_cells(origins[subset]), sphere_set)
        np.testing.assert_array_equal(again, fast[subset])


def test_sphere_groups_cover_every_sphere_and_bound_their_members():
    centres, radius = sphere_cover((0.0, 0.0, -0.1), (0.025, 0.045, 0.065), 0.016)
    spheres = SphereSet(centres, radius, 0.004)
    assert set(spheres.members.ravel()) == set(range(len(centres)))
    assert spheres.members.shape[1] <= 8
    local = centres / 0.004
    spread = np.linalg.norm(local[spheres.members] - spheres.group_centres[:, None], axis=2)
    assert np.all(spread <= spheres.group_radius[:, None] + 1e-6)


def _basket_scene():
    basket = BasketModel(pose=make_transform(translation=(0.0, 0.0, 0.0)), inner_length=0.3,
                         inner_width=0.2, wall_height=0.08, wall_thickness=0.01)
    spacing = 0.003
    box = synthetic.box((0.04, 0.04, 0.05), spacing, centre=(0.1, 0.0, 0.025))
    can = synthetic.cylinder(0.03, 0.07, spacing, centre=(-0.06, 0.03, 0.035))
    floor = synthetic.plane(0.3, 0.2, spacing)
    return basket, np.vstack([floor, box, can])


def _random_hypotheses(count: int, cloud: np.ndarray, seed: int) -> Hypotheses:
    rng = np.random.default_rng(seed)
    centre = cloud[rng.integers(0, len(cloud), count)] + rng.normal(0.0, 0.02, (count, 3))
    centre[:, 2] = np.abs(centre[:, 2]) + 0.01
    approach = Rotation.from_euler('xy', rng.normal(0.0, 0.5, (count, 2)))
    yaw = Rotation.from_euler('z', rng.uniform(0.0, np.pi, (count, 1)))
    down = Rotation.from_matrix(np.diag([1.0, -1.0, -1.0]))
    rotation = (approach * yaw * down).as_matrix()
    # a tenth exactly straight down and aligned with the basket's walls
    rotation[::10] = np.diag([1.0, -1.0, -1.0])
    zeros = np.zeros(count)
    return Hypotheses(first=zeros.astype(int), second=zeros.astype(int) + 1, centre=centre,
                      rotation=rotation, width=rng.uniform(0.005, 0.07, count),
                      probability=np.zeros((count, 2)), ranking=zeros,
                      score=np.sort(rng.uniform(0, 1, count))[::-1], tilt=zeros)


def _reference_free(planner: LocomoPlanner, hyp: Hypotheses, cloud: np.ndarray,
                    stroke: float, basket: BasketModel, support_height: float) -> np.ndarray:
    """Every test on every hypothesis, one hypothesis at a time, with geometry.py's
    primitives: the support plane on the box corners, each hand box against each basket
    box, every sphere's distance through DistanceGrid.query (the grid as the planner's)."""
    s, hand = planner.settings, planner.hand
    sweep = s.pre_grasp_distance if s.check_approach_sweep else 0.0
    reach = float(np.linalg.norm([hand.palm_width, hand.palm_depth,
                                  hand.finger_length + hand.palm_height + sweep]))
    lower = np.maximum(hyp.centre.min(axis=0) - reach, cloud.min(axis=0) - 0.05)
    upper = np.minimum(hyp.centre.max(axis=0) + reach, cloud.max(axis=0) + 0.05)
    grid = DistanceGrid(cloud, s.collision_voxel, lower, upper)
    boxes = planner._hand_boxes(0.0, sweep)
    (palm_centre, palm_half), finger_half = boxes[0], boxes[1][1]
    # spheres: (centres, radius) in the palm's frame (the TCP) or a finger box's centre
    palm_spheres = [sphere_cover(palm_centre, palm_half, s.palm_sample_spacing),
                    inscribed_spheres(palm_centre, palm_half)]
    finger_spheres = [sphere_cover((0.0, 0.0, 0.0), finger_half, s.collision_voxel * 1.5),
                      inscribed_spheres((0.0, 0.0, 0.0), finger_half)]
    signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * 3)).reshape(3, -1).T
    free = []
    for h in range(hyp.score.size):
        rotation, tcp = hyp.rotation[h], hyp.centre[h]
        opening = min(hyp.width[h] + 2 * s.finger_clearance, stroke)
        # (box centre, half extents, origin of its spheres, spheres)
        parts = [(tcp + rotation @ palm_centre, palm_half, tcp, palm_spheres)]
        for sign in (-1.0, 1.0):
            middle = tcp + rotation @ np.array(
                [0.0, sign * (opening / 2 + hand.finger_thickness / 2), boxes[1][0][2]])
            parts.append((middle, finger_half, middle, finger_spheres))
        ok = True
        for middle, half, origin, spheres in parts:
            corners = middle + (signs * half) @ rotation.T
            ok = corners[:, 2].min() >= support_height + s.support_clearance
            ok = ok and not any(boxes_overlap(middle[None], rotation[None], half, obstacle)[0]
                                for obstacle in basket.boxes())
            for centres, radius in spheres:
                ok = ok and bool(np.all(grid.query(centres @ rotation.T + origin) ** 2
                                        > radius ** 2))
            if not ok:
                break
        if ok:
            free.append(h)
    return np.array(free, dtype=np.intp)


def test_collision_free_agrees_with_a_hypothesis_by_hypothesis_reference():
    basket, cloud = _basket_scene()
    planner = LocomoPlanner(load_locomo_settings(num_hypotheses=100000, threads=1))
    hyp = _random_hypotheses(3000, cloud, 21)
    stats = {}
    stroke = planner.hand.max_opening
    # the exact fingers (the plan's first check; the grown ones: test_locomo_finger_margin)
    fast = planner._collision_free(hyp, cloud, stroke, basket, 0.0, 1e9, stats,
                                   support_height=0.0, finger_margin=0.0)
    assert stats['collision_checked'] == 3000
    reference = _reference_free(planner, hyp, cloud, stroke, basket, 0.0)
    assert 100 < reference.size < 2900
    np.testing.assert_array_equal(fast, reference)


@pytest.fixture(scope='module')
def stopping_scene():
    """A basket scene, 5,000 seeded hypotheses and their hypothesis-by-hypothesis answers."""
    basket, cloud = _basket_scene()
    hyp = _random_hypotheses(5000, cloud, 21)
    planner = LocomoPlanner(load_locomo_settings(num_hypotheses=100000, threads=1))
    stroke = planner.hand.max_opening
    return basket, cloud, hyp, stroke, _reference_free(planner, hyp, cloud, stroke, basket, 0.0)


@pytest.mark.parametrize('wanted', [1, 40, 1500, 100000])
@pytest.mark.parametrize('threads', [1, 2, 3])
def test_the_search_stops_after_the_chunk_that_completes_num_hypotheses(stopping_scene,
                                                                        wanted, threads):
    """However the chunks of 1,024 ranks are batched and spread over threads, the free
    hypotheses returned are the reference's up to the end of the chunk in which the
    ``wanted``-th free one lies (all of them when fewer are free), and no later chunk is
    checked."""
    basket, cloud, hyp, stroke, reference = stopping_scene
    assert 40 < reference.size < 4900
    if wanted <= reference.size:
        end = (reference[wanted - 1] // 1024 + 1) * 1024
    else:
        end = hyp.score.size
    expected = reference[reference < end]
    planner = LocomoPlanner(load_locomo_settings(num_hypotheses=wanted, threads=threads))
    stats = {}
    free = planner._collision_free(hyp, cloud, stroke, basket, 0.0, 1e9, stats,
                                   support_height=0.0, finger_margin=0.0)
    np.testing.assert_array_equal(np.sort(free), expected)
    assert stats['collision_checked'] == min(end, hyp.score.size)


def test_bench_speed_replays_saved_requests(tmp_path):
    import pickle
    from bin_picking.locomo_grasping.speed_benchmark import replay_requests
    basket, cloud = _basket_scene()
    table = synthetic.table_scene(noise=0.0005, seed=3)['points']
    saved = [{'points': cloud, 'basket': basket, 'support': 0.0,
              'viewpoint': np.array([0.0, 0.0, 1.0])},
             {'points': table, 'basket': None, 'support': None, 'viewpoint': None}]
    path = tmp_path / 'requests.pkl'
    path.write_bytes(pickle.dumps(saved))
    result = replay_requests([str(path)], repeats=1)['requests.pkl']
    assert result['requests'] == 2 and len(result['cpu_s']) == 2
    assert all(value > 0 for value in result['cpu_s'])
    assert result['grasps'] > 0 and result['collision_checked'] >= result['collision_free'] > 0
    assert set(result['stage_cpu_s']) >= {'features', 'pairing', 'collision', 'refine'}


@pytest.mark.parametrize('seed', range(4))
def test_dilated_occupancy_is_scipy_binary_dilation(seed):
    """The free-space test's dilation on the occupied cells only gives scipy's grid."""
    from scipy import ndimage
    from bin_picking.locomo_grasping.features import dilated_occupancy
    rng = np.random.default_rng(seed)
    dims = tuple(int(d) for d in rng.integers(8, 30, size=3))
    count = int(rng.integers(1, 200))
    # cells away from the grid's border, as orient_by_free_space's margin keeps them,
    # repeated cells and neighbouring cells included
    cells = np.column_stack([rng.integers(1, d - 1, size=count) for d in dims])
    cells = np.vstack([cells, cells[:5], cells[:5] + [1, 0, 0]])
    cells = np.minimum(cells, np.array(dims) - 2)
    grid = np.zeros(dims, dtype=bool)
    grid[tuple(cells.T)] = True
    assert np.array_equal(dilated_occupancy(cells, dims), ndimage.binary_dilation(grid))
    assert not dilated_occupancy(np.zeros((0, 3), dtype=int), dims).any()


def test_free_space_orientation_flips_as_before_on_a_closed_box():
    """orient_by_free_space with the new dilation flips the normals the scipy dilation
    flipped (a complete box: the inward-facing normals of its faces)."""
    from scipy import ndimage
    from bin_picking.locomo_grasping import features as feature_module
    points = synthetic.box((0.05, 0.04, 0.03), 0.003)
    rng = np.random.default_rng(0)
    normals = rng.normal(size=points.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    valid = np.ones(len(points), dtype=bool)
    new = feature_module.orient_by_free_space(points, normals, valid, 0.004, 0.07)

    def scipy_dilation(cells, dims):
        grid = np.zeros(tuple(int(d) for d in dims), dtype=bool)
        grid[tuple(np.asarray(cells).T)] = True
        return ndimage.binary_dilation(grid)

    original = feature_module.dilated_occupancy
    feature_module.dilated_occupancy = scipy_dilation
    try:
        reference = feature_module.orient_by_free_space(points, normals, valid, 0.004, 0.07)
    finally:
        feature_module.dilated_occupancy = original
    assert np.array_equal(new, reference)
    assert (new != normals).any()
