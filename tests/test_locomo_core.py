"""LoCoMo core (no ROS): zero-moment shift, contact probability, pairing, ranking, checks."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from bin_picking.basket_model import BasketModel
from bin_picking.grasp import PlanningError
from bin_picking.hand_geometry import hand_profile, OrientedBox
from bin_picking.locomo_grasping import synthetic
from bin_picking.locomo_grasping.completion import hidden_walls
from bin_picking.locomo_grasping.contact import (expected_points_on_pad, finger_model,
                                                 finger_pose_probabilities,
                                                 locomo_probability)
from bin_picking.locomo_grasping.features import (compute_features, level_normals,
                                                  tangent_bases,
                                                  voxel_downsample, zero_moment_shift)
from bin_picking.locomo_grasping.geometry import boxes_overlap, DistanceGrid, sphere_cover
from bin_picking.locomo_grasping.planner import LocomoPlanner
from bin_picking.locomo_grasping.settings import load_locomo_settings
from bin_picking.planning import PlanRequest, search_region
from bin_picking.transforms import make_transform, rot_x, rot_z

RHO = 0.012


def fibonacci_sphere(radius: float, count: int) -> np.ndarray:
    """Near-uniform points on a sphere (deterministic)."""
    k = np.arange(count) + 0.5
    polar = np.arccos(1 - 2 * k / count)
    azimuth = np.pi * (1 + 5 ** 0.5) * k
    return radius * np.column_stack([np.sin(polar) * np.cos(azimuth),
                                     np.sin(polar) * np.sin(azimuth), np.cos(polar)])


@pytest.fixture(scope='module')
def planner() -> LocomoPlanner:
    return LocomoPlanner(load_locomo_settings())


@pytest.fixture(scope='module')
def table_scene():
    return synthetic.table_scene(noise=0.0005, seed=3)


@pytest.fixture(scope='module')
def table_plan(planner, table_scene):
    return planner.plan(PlanRequest(table_scene['points']))


# --- features ----------------------------------------------------------------------------
def test_zero_moment_shift_of_a_plane_is_zero_along_the_normal():
    points = synthetic.with_noise(synthetic.plane(0.2, 0.2, 0.002), 0.0, 0)
    features = compute_features(points, None, RHO, RHO, np.array([0.0, 0.0, 1.0]))
    interior = np.all(np.abs(points[:, :2]) < 0.1 - RHO, axis=1)
    assert features.valid[interior].all()
    np.testing.assert_allclose(features.normals[interior],
                               np.tile([0.0, 0.0, 1.0], (int(interior.sum()), 1)), atol=1e-9)
    assert np.abs(features.shift_normal[interior]).max() < 1e-12
    assert features.shift_tangential[interior].max() < 1e-9
    # at the border the shift turns inwards (tangential), still nothing along the normal
    border = np.abs(points[:, 0]) > 0.1 - 0.001
    assert features.shift_tangential[border].min() > 0.3 * RHO
    assert np.abs(features.shift_normal[border]).max() < 1e-12


@pytest.mark.parametrize('radius', [0.03, 0.06])
def test_zero_moment_shift_of_a_sphere_points_to_its_centre(radius):
    points = fibonacci_sphere(radius, int(6e6 * radius ** 2))    # about 2 mm apart
    outward = points / radius
    shift, along, tangential, count = zero_moment_shift(points, outward, RHO)
    expected = RHO ** 2 / (4 * radius)          # half the height of the spherical cap
    assert count.min() > 100
    np.testing.assert_allclose(-along, expected, rtol=0.05)
    assert np.median(tangential) < 0.2 * expected
    cosine = np.einsum('ij,ij->i', shift, -outward) / np.linalg.norm(shift, axis=1)
    assert np.percentile(cosine, 5) > 0.9


def test_normals_face_the_viewpoint_and_flip_outwards_on_closed_surfaces():
    points = synthetic.box((0.04, 0.04, 0.04), 0.002, centre=(0.3, 0.0, 0.02))
    above = np.array([0.0, 0.0, 1.0])              # to the -x side of the box, high up
    plain = compute_features(points, None, RHO, RHO, above)
    fixed = compute_features(points, None, RHO, RHO, above, free_space_reach=0.07,
                             voxel_size=0.002)
    far_face = (points[:, 0] > 0.3 + 0.02 - 1e-6) & (np.abs(points[:, 2] - 0.02) < 0.01) \
        & (np.abs(points[:, 1]) < 0.01)
    assert far_face.sum() > 10
    # facing the viewpoint makes the far face's normals point into the box ...
    assert np.all(plain.normals[far_face, 0] < -0.9)
    # ... and the free-space test turns them outwards
    assert np.mean(fixed.normals[far_face, 0] > 0.9) > 0.95


def test_voxel_downsample_keeps_the_centroids_and_counts():
    rng = np.random.default_rng(4)
    points = rng.uniform(0, 0.1, size=(5000, 3))
    centroids, counts = voxel_downsample(points, 0.02)
    assert counts.sum() == 5000 and len(centroids) == 125
    np.testing.assert_allclose((centroids * counts[:, None]).sum(axis=0), points.sum(axis=0))
    again, _ = voxel_downsample(points[rng.permutation(5000)], 0.02)
    np.testing.assert_allclose(again, centroids)


# --- contact probability -----------------------------------------------------------------
def test_locomo_probability_is_one_at_zero_error_and_gaussian_beyond():
    assert locomo_probability(0.0, 0.0, 0.001, 0.002) == 1.0
    assert locomo_probability(0.001, 0.0, 0.001, 0.002) == pytest.approx(math.exp(-0.5))
    assert locomo_probability(0.0, 0.004, 0.001, 0.002) == pytest.approx(math.exp(-2.0))
    with pytest.raises(ValueError):
        locomo_probability(0.0, 0.0, 0.0, 0.001)


def _pad_on_surface(points: np.ndarray, contact: np.ndarray, normal: np.ndarray,
                    finger) -> float:
    """C_i of a pad centred on ``contact`` (approach along the first tangent)."""
    features = compute_features(points, None, RHO, RHO, contact + 0.5 * normal)
    index = int(np.argmin(np.linalg.norm(points - contact, axis=1)))
    normals = features.normals[index:index + 1]
    first, second = tangent_bases(normals)
    expected = expected_points_on_pad(finger, features.neighbours, features.shift,
                                      features.valid, RHO)
    value = finger_pose_probabilities(
        points, features.shift_normal, features.shift_tangential, points[index:index + 1],
        normals, first, second, np.array([0.0]), finger, 0.0015, 0.003, 0.004,
        np.array([expected]))
    return float(value[0, 0, 0])


def test_contact_probability_is_one_for_identical_patches_and_falls_with_curvature():
    hand = hand_profile('pg70')
    finger = finger_model(hand, RHO)
    # the flat pad's own features: no shift (its surface shape, not its outline)
    assert np.abs(finger.shift_normal).max() < 1e-12
    assert finger.shift_tangential.max() < 1e-4
    # a rounded pad (sensorhand) is convex: its shift points behind its face
    rounded = finger_model(hand_profile('sensorhand'), RHO)
    middle = rounded.shift_normal.shape[0] // 2
    assert rounded.shift_normal[middle, :].max() < -0.0005
    # a flat patch as large as the pad: C = 1 (identical surfaces)
    flat = synthetic.plane(0.1, 0.1, 0.0017)     # not commensurate with the pad
    assert _pad_on_surface(flat, np.zeros(3), np.array([0, 0, 1.0]), finger) \
        == pytest.approx(1.0, abs=0.05)
    # cylinders of decreasing radius, pad along the axis: C falls with the mismatch
    values = []
    for radius in (0.1, 0.05, 0.02, 0.01):
        cylinder = synthetic.cylinder(radius, 0.06, 0.0017, cap=False, lying=True)
        top = np.array([0.0, 0.0, radius])
        values.append(_pad_on_surface(cylinder, top, np.array([0, 0, 1.0]), finger))
    assert values[0] > 0.9
    assert all(a > b for a, b in zip(values, values[1:])), values
    assert values[-1] < 0.5


# --- geometry helpers --------------------------------------------------------------------
def test_distance_grid_is_close_to_the_exact_nearest_distance():
    rng = np.random.default_rng(5)
    points = rng.uniform(0, 0.2, size=(3000, 3))
    grid = DistanceGrid(points, 0.004, np.zeros(3), np.full(3, 0.2))
    queries = rng.uniform(0, 0.2, size=(5000, 3)).astype(np.float32)
    exact, _ = cKDTree(points).query(queries)
    error = grid.query(queries) - exact
    assert np.abs(error).max() < 0.004 * math.sqrt(3)            # within a cube diagonal
    assert np.percentile(np.abs(error), 90) < 0.002


def test_sphere_cover_covers_the_box():
    centres, radius = sphere_cover((0.01, 0.0, -0.02), (0.01, 0.005, 0.065), 0.006)
    rng = np.random.default_rng(6)
    inside = rng.uniform(-1, 1, size=(20000, 3)) * [0.01, 0.005, 0.065] + [0.01, 0.0, -0.02]
    nearest, _ = cKDTree(centres).query(inside)
    assert nearest.max() <= radius + 1e-12


def test_boxes_overlap_agrees_with_sampling():
    rng = np.random.default_rng(7)
    obstacle = OrientedBox('wall', (0.0, 0.0, 0.0), (0.1, 0.01, 0.05),
                           tuple(map(tuple, rot_z(0.3))))
    half = np.array([0.02, 0.03, 0.04])
    centres = rng.uniform(-0.15, 0.15, size=(300, 3))
    rotations = np.stack([rot_z(a) @ rot_x(b) for a, b in rng.uniform(0, 3, size=(300, 2))])
    result = boxes_overlap(centres, rotations, half, obstacle)
    samples = rng.uniform(-1, 1, size=(4000, 3)) * half
    for k in range(300):
        world = centres[k] + samples @ rotations[k].T
        if obstacle.contains(world).any():
            assert result[k]                      # sampled overlap => SAT overlap
    assert 20 < result.sum() < 280


def test_hidden_walls_fill_the_unseen_side_of_a_box_seen_from_above():
    spacing = 0.003
    table = synthetic.plane(0.3, 0.3, spacing)
    top = synthetic.plane(0.04, 0.04, spacing, z=0.05)
    footprint = np.all(np.abs(table[:, :2]) <= 0.02 + spacing, axis=1)
    walls = hidden_walls(np.vstack([table[~footprint], top]), 0.004)
    assert len(walls) > 100
    assert walls[:, 2].min() >= -1e-9 and walls[:, 2].max() <= 0.05 + 1e-9
    # the walls stand on the box's outline (within a cell)
    outline = np.abs(np.abs(walls[:, :2]).max(axis=1) - 0.02)
    assert np.percentile(outline, 95) < 0.0045
    # a box whose sides were seen gets (almost) no extra wall
    seen = synthetic.box((0.04, 0.04, 0.05), spacing, centre=(0, 0, 0.025))
    assert len(hidden_walls(np.vstack([table[~footprint], seen]), 0.004)) < 0.2 * len(walls)


# --- planning ----------------------------------------------------------------------------
def _object_of(grasp, scene) -> str:
    centre = grasp.position
    if np.linalg.norm(centre[:2] - scene['box_centre'][:2]) < 0.035:
        return 'box'
    if np.linalg.norm(centre[:2] - scene['cylinder_centre'][:2]) < 0.03:
        return 'cylinder'
    return 'none'


def test_box_and_cylinder_get_grasps_across_them_with_fingers_on_opposite_faces(
        table_plan, table_scene):
    grasps = table_plan.grasps
    assert len(grasps) >= 5
    objects = [_object_of(g, table_scene) for g in grasps[:5]]
    assert 'none' not in objects and {'box', 'cylinder'} <= set(objects)
    scores = [g.score for g in grasps]
    assert scores == sorted(scores, reverse=True)
    yaw = table_scene['box_yaw']
    box_axes = rot_z(yaw)[:, :2].T                       # the box's x and y axes (world)
    for grasp in grasps[:5]:
        normals = np.asarray(grasp.details['contact_normals'])
        closing = grasp.closing_axis
        assert normals[0] @ normals[1] < -math.cos(2 * 0.35)          # opposite faces
        assert normals[0] @ closing < -0.9 and normals[1] @ closing > 0.9
        assert tuple(grasp.finger_contact_probability) == tuple(grasp.details['C'])
        assert grasp.score <= grasp.details['ranking'] * math.cos(grasp.tilt) + 1e-9
        contacts = np.asarray(grasp.details['contacts'])
        assert contacts[:, 2].min() > 0.005                   # never on the table
        if _object_of(grasp, table_scene) == 'box':
            across = np.abs(box_axes @ closing).max()
            assert across > 0.95                               # along one box axis
            size = table_scene['box_size'][int(np.argmax(np.abs(box_axes @ closing)))]
            assert grasp.details['contact_width'] == pytest.approx(size, abs=0.008)
        else:
            centre = table_scene['cylinder_centre']
            # the closing line passes through the cylinder's axis, the width is its diameter
            offset = (grasp.position - centre)[:2]
            lateral = offset - (offset @ closing[:2]) * closing[:2]
            assert np.linalg.norm(lateral) < 0.006
            assert grasp.details['contact_width'] == pytest.approx(0.05, abs=0.008)
        assert grasp.opening_width <= hand_profile('pg70').max_opening + 1e-9
        assert grasp.pre_grasp_pose()[2, 3] > grasp.position[2]        # from above


def test_flat_support_surface_is_not_graspable(planner):
    plane = synthetic.with_noise(synthetic.plane(0.3, 0.3, 0.003), 0.0005, 1)
    result = planner.plan(PlanRequest(plane))
    assert result.grasps == [] and 'one plane' in result.message


def test_table_points_get_high_probability_but_no_grasp(table_plan, table_scene):
    # the flat pad matches the flat table (eq. 3 high) - it is the pairing that rules it out
    points = table_plan.extras['points']
    table_like = points[:, 2] < 0.002
    assert np.median(table_plan.extras['point_probability'][table_like]) > 0.5
    for grasp in table_plan.grasps:
        assert np.asarray(grasp.details['contacts'])[:, 2].min() > 0.005


def test_requests_are_respected(planner, table_scene):
    points = table_scene['points']
    region = OrientedBox('region', tuple(table_scene['cylinder_centre']), (0.05, 0.05, 0.1))
    result = planner.plan(PlanRequest(points, region=region, max_grasps=3,
                                      max_tilt=math.radians(10)))
    assert 0 < len(result.grasps) <= 3
    for grasp in result.grasps:
        assert _object_of(grasp, table_scene) == 'cylinder'
        assert grasp.tilt <= math.radians(10) + 1e-6
        assert region.contains(np.asarray(grasp.details['contacts'])).all()
    # a narrower hand opening rules out the 5 cm box side and the cylinder
    narrow = planner.plan(PlanRequest(points, opening=0.045, region=region))
    assert narrow.grasps == [] and narrow.message


def test_plan_is_deterministic(planner, table_scene, table_plan):
    again = planner.plan(PlanRequest(table_scene['points']))
    assert len(again.grasps) == len(table_plan.grasps)
    for a, b in zip(again.grasps, table_plan.grasps):
        np.testing.assert_allclose(a.pose, b.pose)
        assert a.score == b.score


def test_basket_walls_are_kept_clear(planner):
    # a box against the inside of a basket wall: no grasp may put a finger into the wall
    basket = BasketModel(pose=make_transform(translation=(0.0, 0.0, 0.0)), inner_length=0.3,
                         inner_width=0.2, wall_height=0.08, wall_thickness=0.01)
    spacing = 0.003
    box = synthetic.box((0.04, 0.04, 0.05), spacing, centre=(0.13 - 0.005, 0.0, 0.025))
    floor = synthetic.plane(0.3, 0.2, spacing)
    floor = floor[~np.all(np.abs(floor[:, :2] - [0.125, 0.0]) <= 0.02 + spacing, axis=1)]
    result = planner.plan(PlanRequest(np.vstack([floor, box]), basket=basket))
    hand = planner.hand
    assert result.grasps
    for grasp in result.grasps:
        for part in hand.collision_boxes(grasp.opening_width):
            world = part.transformed(grasp.pose)
            for obstacle in basket.boxes():
                assert not boxes_overlap(np.asarray(world.centre)[None],
                                         np.asarray(world.rotation)[None],
                                         world.half_extents, obstacle)[0]
    # the grasps close along y (parallel to the wall), never across it
    assert all(abs(g.closing_axis[0]) < 0.5 for g in result.grasps)


# --- bad input and no grasp --------------------------------------------------------------
@pytest.mark.parametrize('points, message', [
    (np.zeros((10, 2)), 'shape'),
    (np.full((10, 3), 1e6) * np.arange(10)[:, None], 'millimetres'),
])
def test_bad_clouds_raise_planning_errors(planner, points, message):
    with pytest.raises(PlanningError, match=message):
        planner.plan(PlanRequest(points))


@pytest.mark.parametrize('points, message', [
    (np.zeros((0, 3)), 'no finite points'),
    (np.full((10, 3), np.nan), 'no finite points'),
    (synthetic.plane(0.02, 0.02, 0.004), 'too few points'),
])
def test_clouds_without_a_grasp_give_an_empty_result_with_the_reason(planner, points,
                                                                     message):
    result = planner.plan(PlanRequest(points))
    assert result.grasps == [] and message in result.message


def test_no_normals_computable(planner):
    rng = np.random.default_rng(8)
    sparse = rng.uniform(0, 1.0, size=(400, 3))          # no point has neighbours
    assert 'no normals computable' in planner.plan(PlanRequest(sparse)).message
    line = np.column_stack([np.linspace(0, 0.6, 400), np.zeros(400), np.zeros(400)])
    assert 'no normals computable' in planner.plan(PlanRequest(line)).message


def test_region_without_points(planner, table_scene):
    region = OrientedBox('far', (5.0, 5.0, 5.0), (0.1, 0.1, 0.1))
    result = planner.plan(PlanRequest(table_scene['points'], region=region))
    assert result.grasps == [] and 'search region' in result.message


# --- the real Kinect scene of haf_grasping -----------------------------------------------
def test_real_cluttered_table_best_grasp_on_an_object_fingers_free(planner, haf_pcd_dir):
    import open3d as o3d
    cloud = o3d.io.read_point_cloud(str(haf_pcd_dir / 'table1_mult_obj.pcd'))
    points = np.asarray(cloud.points)
    assert len(points) > 100000
    result = planner.plan(PlanRequest(points, time_budget=30.0))
    best = result.grasps[0]
    # the table is at z = 0: the best grasp's contacts are on an object, well above it
    contacts = np.asarray(best.details['contacts'])
    assert contacts[:, 2].min() > 0.02
    assert best.position[2] > 0.02
    # closed on the contact width, the fingers' boxes hold no observed point (1 mm slack:
    # a cloud of more than 80k points is planned on the centroids of 2 mm cubes)
    local = (points - best.position) @ best.pose[:3, :3]
    for box in planner.hand.finger_boxes(best.details['contact_width']):
        assert not box.contains(local, margin=-0.001).any()
    for box in planner.hand.finger_boxes(best.opening_width):
        assert not box.contains(local).any()
    assert best.finger_contact_probability[0] > 0.3 and best.finger_contact_probability[1] > 0.3


# --- household shapes seen once from above, table removed (issue 14) ----------------------
def _closes_across(grasp, scene, support: float = 0.0) -> None:
    """The grasp closes across the object (contacts on both sides of it, the closing axis
    roughly horizontal), the fingertips and the palm stay above the support plane."""
    hand = hand_profile('pg70')
    rotation, centre = grasp.pose[:3, :3], grasp.position
    closing = rotation[:, 1]
    assert abs(closing[2]) < 0.5
    objects = scene['object']
    local = (objects - centre) @ rotation
    between = (np.abs(local[:, 0]) <= hand.finger_width / 2) \
        & (np.abs(local[:, 1]) < grasp.opening_width / 2)
    assert between.sum() >= 5                                     # the object is in the jaw
    assert grasp.details['contact_width'] <= grasp.opening_width
    width = scene['width']
    if scene.get('taper'):
        # a cone is narrower higher up: across it at the contacts' height
        height = float(np.mean(np.asarray(grasp.details['contacts'])[:, 2]))
        width *= max(0.0, 1.0 - height / scene['height'])
    assert grasp.details['contact_width'] >= 0.6 * width
    for corner_z in (hand.fingertip_z, hand.palm_face_z - hand.palm_height):
        for x in (-hand.finger_width / 2, hand.finger_width / 2):
            for y in (-grasp.opening_width / 2 - hand.finger_thickness,
                      grasp.opening_width / 2 + hand.finger_thickness):
                point = centre + rotation @ np.array([x, y, corner_z])
                assert point[2] >= support + 0.0019, 'hand below the table'


@pytest.mark.parametrize('shape,size,seed', [
    ('sphere', 0.02, 0), ('sphere', 0.02, 1), ('lying_cylinder', 0.012, 0),
    ('lying_cylinder', 0.012, 1), ('lying_cylinder', 0.02, 0), ('cone', 0.022, 0),
    ('cone', 0.022, 1)])
def test_small_round_shapes_on_a_removed_table_get_a_grasp_across_them(
        planner, shape, size, seed):
    scene = dict(synthetic.single_view_on_table(shape, size, seed=seed),
                 taper=shape == 'cone')
    assert scene['points'][:, 2].min() > 0.008                     # the table is gone
    result = planner.plan(PlanRequest(scene['points'], max_tilt=math.radians(30),
                                      support_height=0.0))
    assert result.grasps, result.message
    for grasp in result.grasps[:3]:
        _closes_across(grasp, scene)


def test_without_the_support_height_low_objects_get_grasps_into_the_table(planner):
    # what the planner did before it read the request's support height: the walls end at
    # the lowest observed point and the fingers are planned through the (removed) table
    scene = synthetic.single_view_on_table('lying_cylinder', 0.012, seed=0)
    result = planner.plan(PlanRequest(scene['points'], max_tilt=math.radians(30)))
    tips = [(g.position + hand_profile('pg70').fingertip_z * g.pose[:3, 2])[2]
            for g in result.grasps]
    assert not tips or min(tips) < 0.0
    with_support = planner.plan(PlanRequest(scene['points'], max_tilt=math.radians(30),
                                            support_height=0.0))
    assert with_support.grasps
    assert min((g.position + hand_profile('pg70').fingertip_z * g.pose[:3, 2])[2]
               for g in with_support.grasps) >= 0.0019


def test_hidden_walls_reach_down_to_a_removed_table():
    scene = synthetic.single_view_on_table('lying_cylinder', 0.015, seed=0)
    points = scene['points']
    walls = hidden_walls(points, 0.006, 0.01, floor_height=0.0)
    assert walls.shape[0] > 0
    assert walls[:, 2].min() < 0.003                 # down to the table, not to the cut
    assert walls[:, 2].max() <= points[:, 2].max()


def test_opposing_normals_pair_on_a_sphere_even_off_the_joining_line():
    # two contacts on a sphere with exactly opposite normals lie on a diameter, but two
    # sampled 8 mm apart rarely do: the bisector pairing finds the grasps the pads make
    # (the wall pairing, which pairs contacts left alone too, is off in both, and pairs are
    # as wide as when this rule was added)
    settings = load_locomo_settings(wall_pairing=False, pairing_clearance=0.008)
    strict = LocomoPlanner(load_locomo_settings(contact_offset=0.0, wall_pairing=False,
                                                pairing_clearance=0.008))
    relaxed = LocomoPlanner(settings)
    counts = []
    for candidate in (strict, relaxed):
        feasible = 0
        for size, seed in [(size, seed) for size in (0.014, 0.027) for seed in range(4)]:
            scene = synthetic.single_view_on_table('sphere', size, seed=seed)
            result = candidate.plan(PlanRequest(scene['points'], max_tilt=math.radians(30),
                                                support_height=0.0))
            feasible += result.extras['stats'].get('feasible_pairs', 0)
        counts.append(feasible)
    assert counts[1] > counts[0]


# --- household shapes, second round (issue 14): depth per hypothesis, small objects, walls
def _lowest_hand_corner(grasp, hand) -> float:
    """z (m) of the lowest corner of palm and open fingers of ``grasp``."""
    lowest = np.inf
    for part in hand.collision_boxes(grasp.opening_width):
        world = part.transformed(grasp.pose)
        rotation = np.asarray(world.rotation)
        lowest = min(lowest, float(np.asarray(world.centre)[2]
                                   - np.abs(rotation[2]) @ np.asarray(world.half_extents)))
    return lowest


def test_finger_depth_is_fitted_per_hypothesis_above_the_support(planner):
    # straight down onto contacts 8 mm and 4 mm above the support, at the sampled depths
    # (contact at the pad centre, 10 and 17 mm towards the 20 mm-away tip)
    s = planner.settings
    hand = planner.hand
    assert (s.fitted_fingertip_height, s.min_pad_engagement) == (0.003, 0.003)
    support = 0.01
    height = np.repeat([0.008, 0.004], 3)
    midpoint = np.column_stack([np.zeros(6), np.zeros(6), support + height])
    closing = np.tile([0.0, 1.0, 0.0], (6, 1))
    approach = np.tile([0.0, 0.0, -1.0], (6, 1))
    depth = np.tile([0.0, 0.01, 0.017], 2)
    fitted = planner._fit_depths(midpoint, closing, approach, depth, np.full(6, 0.02),
                                 hand.max_opening, support)
    # 8 mm: tips at -12 and -2 mm are lifted to 3 mm (depth 15 mm), the 17 mm depth's tip
    # at 5 mm stays; 4 mm: 3 mm would need the contact 1 mm from the tip (below the 3 mm
    # engagement), so nothing moves and the collision check rejects those
    np.testing.assert_allclose(fitted, [0.015, 0.015, 0.017, 0.0, 0.01, 0.017], atol=1e-9)
    tips = midpoint[:, 2] - (hand.fingertip_z - fitted)
    assert tips[:3].min() >= support + s.fitted_fingertip_height - 1e-9


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_lying_rod_gets_grasps_with_the_hand_above_the_support(seed):
    # a 16 mm lying rod, the support cut away up to 5 mm (the basket detector's cut): with
    # the fitted depths, denser contacts and the lower C_i threshold it gets more grasps
    # than with the settings before (fixed depths, 8 mm contacts, C_i >= 0.1); no hand
    # corner of any grasp is below the support plus the clearance
    scene = synthetic.single_view_on_table('lying_cylinder', 0.008, seed=seed,
                                           table_cut=0.005)
    request = PlanRequest(scene['points'], max_tilt=math.radians(90), support_height=0.0)
    # (the third round's rules as before it, in both: this test is about the depth fit)
    before = dict(pairing_clearance=0.008, wall_pairing=False, level_wall_normals=False,
                  balance_scale=0.0)
    fitted = LocomoPlanner(load_locomo_settings(fit_depth_to_support=True, **before))
    fixed = LocomoPlanner(load_locomo_settings(fit_depth_to_support=False, min_contacts=0,
                                               min_finger_probability=0.1, **before))
    result = fitted.plan(request)
    assert result.grasps, result.message
    assert result.extras['stats']['depths_fitted'] > 0
    for grasp in result.grasps:
        assert _lowest_hand_corner(grasp, fitted.hand) >= \
            fitted.settings.support_clearance - 1e-6
        _closes_across(grasp, scene)
    assert len(result.grasps) > len(fixed.plan(request).grasps)


def test_small_objects_get_denser_contacts_and_a_grasp():
    # a 28 mm ball seen from above gives about 90 points: one contact per 8 mm cube left
    # 28 contacts and, with C_i >= 0.1 (a 20 x 40 mm pad on a 28 mm ball reaches about
    # 0.1), no grasp; the spacing shrinks until min_contacts (or every usable point) are
    # sampled, and C_i >= 0.04 lets the small object's pads pair
    scene = synthetic.single_view_on_table('sphere', 0.014, seed=1, table_cut=0.005)
    request = PlanRequest(scene['points'], max_tilt=math.radians(90), support_height=0.0)
    sparse = LocomoPlanner(load_locomo_settings(min_contacts=0, min_finger_probability=0.1)
                           ).plan(request)
    dense = LocomoPlanner(load_locomo_settings()).plan(request)
    assert dense.extras['stats']['contacts'] > 2 * sparse.extras['stats']['contacts']
    assert not sparse.grasps
    assert dense.grasps, dense.message
    for grasp in dense.grasps[:3]:
        _closes_across(grasp, scene)


# --- household shapes, third round (issue 14): wide pairs, thin walls ----------------------
def test_objects_a_little_narrower_than_the_stroke_get_grasps_across_them():
    # a 57 mm box seen from above: its hidden walls measure it wider than the stroke less
    # 2 x finger_clearance (52 mm), narrower than the stroke less 2 x min_finger_clearance
    # (58 mm); the opening is clipped to the stroke
    previous = LocomoPlanner(load_locomo_settings(pairing_clearance=0.008, wall_pairing=False))
    planner = LocomoPlanner(load_locomo_settings(wall_pairing=False))
    hand = hand_profile('pg70')
    yaw = 1.0
    body = synthetic.box((0.057, 0.09, 0.04), 0.001, centre=(0.0, 0.0, 0.02), yaw=yaw)
    seen = synthetic.top_view(np.concatenate([synthetic.plane(0.3, 0.3, 0.001), body]), 0.003)
    seen = synthetic.with_noise(seen[seen[:, 2] > 0.008], 0.0005, seed=1)
    request = PlanRequest(seen, max_tilt=math.radians(30), support_height=0.0)
    assert not previous.plan(request).grasps
    result = planner.plan(request)
    assert result.grasps, result.message
    for grasp in result.grasps[:3]:
        assert grasp.details['contact_width'] == pytest.approx(0.057, abs=0.002)
        assert abs(grasp.pose[:3, 1] @ [np.cos(yaw), np.sin(yaw), 0.0]) > 0.95
        assert grasp.opening_width <= hand.max_opening + 1e-9
        assert grasp.opening_width - grasp.details['contact_width'] >= 2 * 0.005 - 1e-6


@pytest.mark.parametrize('wall,seed', [(0.003, 0), (0.003, 1), (0.005, 0)])
def test_a_tub_too_wide_for_the_stroke_is_grasped_at_a_wall_with_one_finger_inside(wall,
                                                                                   seed):
    scene = synthetic.single_view_on_table('tub', wall, seed=seed)
    request = PlanRequest(scene['points'], max_tilt=math.radians(30), support_height=0.0)
    assert not LocomoPlanner(load_locomo_settings(wall_pairing=False)).plan(request).grasps
    result = LocomoPlanner(load_locomo_settings()).plan(request)
    assert result.grasps, result.message
    hand = hand_profile('pg70')
    half = np.array([0.04, 0.05])
    for grasp in result.grasps[:3]:
        closing = grasp.pose[:3, 1]
        assert abs(closing[2]) < 0.3                                  # across a wall
        # the TCP in a wall (voxel centroids: a few mm), not inside or outside the tub
        centre = np.abs(grasp.position[:2])
        assert np.all(centre <= half + 0.003)
        assert np.any(centre >= half - wall - 0.004)
        assert grasp.details['contact_width'] <= 0.015          # wall and noise
        # one finger inside the tub, one outside, both above the floor and the table
        offsets = [grasp.position + sign * grasp.opening_width / 2 * closing
                   for sign in (-1, 1)]
        inside = [np.all(np.abs(p[:2]) < half - wall) for p in offsets]
        assert sorted(inside) == [False, True]
        assert _lowest_hand_corner(grasp, hand) >= 0.0019


def test_wall_pairing_leaves_a_solid_box_side_alone():
    # a box's side has the box top as high beyond it: not a wall (the camera saw no free
    # space there), so no grasp pinches one side of a box too wide for the stroke
    points = synthetic.box((0.09, 0.10, 0.05), 0.001, centre=(0.0, 0.0, 0.025))
    seen = synthetic.top_view(np.concatenate([synthetic.plane(0.3, 0.3, 0.001), points]),
                              0.003)
    seen = seen[seen[:, 2] > 0.008]
    request = PlanRequest(seen, max_tilt=math.radians(30), support_height=0.0)
    result = LocomoPlanner(load_locomo_settings()).plan(request)
    assert result.extras['stats'].get('wall_pairs', 0) == 0
    assert not result.grasps


def test_level_normals_makes_wall_normals_horizontal_and_keeps_vertical_ones():
    normals = np.array([[0.6, 0.0, 0.8], [0.0, -0.8, 0.6], [0.1, 0.0, 0.995], [0.0, 0.0, 1.0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    which = np.array([True, True, True, False])
    level = level_normals(normals, which)
    np.testing.assert_allclose(level[0], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(level[1], [0.0, -1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(level[2:], normals[2:])          # too close to vertical; not a wall


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_a_15_mm_rod_on_a_removed_table_is_grasped_across_low_on_its_sides(seed):
    # the table is cut at 8 mm, the rod's widest part is at 7.5 mm: only the hidden walls
    # below the cut hold side contacts; their PCA ball also holds the rod's top, so without
    # level wall normals no side contact pairs
    previous = LocomoPlanner(load_locomo_settings(level_wall_normals=False, wall_pairing=False,
                                                  depth_offsets=(0.0, 0.01, 0.017)))
    planner = LocomoPlanner(load_locomo_settings(wall_pairing=False))
    hand = hand_profile('pg70')
    scene = synthetic.single_view_on_table('lying_cylinder', 0.0075, seed=seed)
    request = PlanRequest(scene['points'], support_height=0.0)
    assert not previous.plan(request).grasps
    result = planner.plan(request)
    assert result.grasps, result.message
    for grasp in result.grasps:
        assert grasp.details['contact_width'] == pytest.approx(0.015, abs=0.004)
        assert abs(grasp.pose[:3, 1][2]) < 0.3                    # closing across, level
        assert _lowest_hand_corner(grasp, hand) >= 0.0019


def test_balance_prefers_grasps_between_the_ends_of_a_rod():
    planner = LocomoPlanner(load_locomo_settings(balance_scale=0.02))
    off = LocomoPlanner(load_locomo_settings(balance_scale=0.0))
    rod = synthetic.cylinder(0.006, 0.16, 0.002, centre=(0.0, 0.0, 0.006), lying=True)
    tree = cKDTree(rod)
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ rot_x(np.pi)
    factors = []
    for x in (0.0, 0.03, 0.06):          # TCP along the rod's axis (x), closing across it
        centre = np.array([x, 0.0, 0.006])
        factor, imbalance = planner._balance(tree, rod, centre, rotation, 0.012)
        assert off._balance(tree, rod, centre, rotation, 0.012) == (1.0, 0.0)
        factors.append(factor)
        if x == 0.0:
            assert imbalance < 0.002
    assert factors[0] > 0.95 > factors[1] > factors[2]


# --- near basket walls (issue 14, fourth round): turned closing axes ------------------------
def _hand_clear_of_basket(grasp, basket, hand, pre_grasp: float) -> bool:
    """Palm and open fingers of ``grasp``, at the grasp and at the pre-grasp pose
    (``pre_grasp`` m back along the approach), overlap no basket box."""
    for back in (0.0, pre_grasp):
        pose = grasp.pose.copy()
        pose[:3, 3] -= back * pose[:3, 2]
        for part in hand.collision_boxes(grasp.opening_width):
            world = part.transformed(pose)
            for obstacle in basket.boxes():
                if boxes_overlap(np.asarray(world.centre)[None],
                                 np.asarray(world.rotation)[None],
                                 world.half_extents, obstacle)[0]:
                    return False
    return True


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_a_box_along_a_basket_wall_is_grasped_with_the_palm_leaning_away(seed):
    # a 25 mm wide box lying along a basket wall, 24 mm from it (its centre 37 mm away):
    # closing across it, the palm (90 mm along the closing axis) reaches 45 mm from the
    # TCP and hits the wall, and the approaches sampled about a level closing axis only
    # lean it along the box; turning the closing axis in the vertical plane (the
    # wall-side finger higher) leans the palm away from the wall
    hand = hand_profile('pg70')
    before = LocomoPlanner(load_locomo_settings(fallback_closing_tilts=(0.0,),
                                                fallback_fit_depth=False))
    planner = LocomoPlanner(load_locomo_settings(fallback_closing_tilts=(0.15, 0.3),
                                                 fallback_fit_depth=True))
    scene = synthetic.basket_wall_scene('box', 0.025, 0.024, seed=seed)
    basket = scene['basket']
    request = PlanRequest(scene['points'], basket=basket, region=search_region(basket),
                          support_height=0.0, viewpoint=np.array([0.0, 0.0, 1.0]))
    previous = before.plan(request)
    assert not previous.grasps, previous.message
    result = planner.plan(request)
    assert result.grasps, result.message
    assert result.extras['stats']['fallback_grasps'] == len(result.grasps)
    for grasp in result.grasps:
        assert _hand_clear_of_basket(grasp, basket, hand, grasp.pre_grasp_distance)
        assert _lowest_hand_corner(grasp, hand) >= planner.settings.support_clearance - 1e-6
    best = result.grasps[0]
    closing, approach = best.pose[:3, 1], best.pose[:3, 2]
    assert abs(closing[1]) > 0.9 and abs(closing[2]) > 0.1          # across it, turned
    assert approach[1] > 0.1                                        # the palm leans away
    # the pads close on the box's two long sides (turned: a little wider than across it)
    sides = sorted(best.finger_points[:, 1] - scene['centre'][1])
    assert -scene['width'] / 2 - 0.012 < sides[0] < -scene['width'] / 2 + 0.004
    assert scene['width'] / 2 - 0.004 < sides[1] < scene['width'] / 2 + 0.012


def test_turned_closing_axes_stay_in_the_friction_cone():
    # one pair with level, opposing normals along y: turning its axis by 0.15 and 0.3 rad
    # keeps both normals in the 0.35 rad cone, 0.4 rad does not
    planner = LocomoPlanner(load_locomo_settings())
    assert planner.settings.friction_angle == pytest.approx(0.35)

    class Features:
        points = np.array([[0.0, -0.01, 0.02], [0.0, 0.01, 0.02]])
        normals = np.array([[0.0, -1.0, 0.0], [0.0, 1.0, 0.0]])

    pairs = (np.array([0]), np.array([1]), np.array([0.02]), np.array([[0.0, 1.0, 0.0]]),
             np.array([[0.0, 0.0, 0.02]]))
    down = np.array([0.0, 0.0, -1.0])
    turned = planner._tilted_pairs(Features, pairs, down, np.pi / 2, (0.15, 0.3, 0.4))
    first, second, width, direction, middle = turned
    assert first.size == 4                              # +-0.15, +-0.3; not +-0.4
    np.testing.assert_allclose(np.sort(np.abs(np.arcsin(direction[:, 2]))), [0.15, 0.15,
                                                                             0.3, 0.3])
    np.testing.assert_allclose(width, 0.02 * np.cos(np.arcsin(direction[:, 2])))
    np.testing.assert_allclose(middle, np.tile([0.0, 0.0, 0.02], (4, 1)))
    with_level = planner._tilted_pairs(Features, pairs, down, np.pi / 2, (0.15,),
                                       include_untilted=True)
    assert with_level[0].size == 3
    assert planner._tilted_pairs(Features, pairs, down, np.pi / 2, (0.4,)) is None
