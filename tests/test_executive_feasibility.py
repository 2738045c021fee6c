"""Feasibility checks (python-fcl), perturbations, failure memory, records and scene counts."""
from __future__ import annotations

import json

import numpy as np
import pytest

from bin_picking.basket_model import BasketModel
from bin_picking.executive.failure_memory import FailureMemory
from bin_picking.executive.feasibility import CollisionScene, FeasibilityChecker
from bin_picking.executive.feasibility import octree_from_points
from bin_picking.executive.perturbation import angles_between, perturbation_offsets
from bin_picking.executive.perturbation import perturbed_poses
from bin_picking.executive.records import AttemptLog, format_table_ii, format_table_iii
from bin_picking.executive.records import read_log, summarise_attempts, write_summary
from bin_picking.executive.scene_analysis import basket_is_empty, count_objects
from bin_picking.grasp import finger_points_of, grasp_pose, GraspCandidate
from bin_picking.hand_geometry import hand_profile
from bin_picking.transforms import make_transform, rot_z

HAND = hand_profile('pg70')
BASKET = BasketModel(pose=make_transform(rot_z(0.3), (0.5, 0.1, 0.0)), inner_length=0.36,
                     inner_width=0.26, wall_height=0.10, wall_thickness=0.01)


def basket_point(x: float, y: float, z: float) -> np.ndarray:
    return BASKET.pose[:3, :3] @ np.array([x, y, z]) + BASKET.pose[:3, 3]


def top_down(centre, closing_local=(0.0, 1.0, 0.0)) -> np.ndarray:
    closing = BASKET.pose[:3, :3] @ np.asarray(closing_local)
    return grasp_pose(centre, (0, 0, -1), closing)


def candidate(pose, width=0.05) -> GraspCandidate:
    return GraspCandidate(pose=pose, opening_width=width, score=1.0, planner='test',
                          finger_points=finger_points_of(pose, width))


def test_octree_collisions_follow_the_points():
    rng = np.random.default_rng(0)
    block = rng.uniform([-0.02, -0.02, 0.0], [0.02, 0.02, 0.04], (3000, 3))
    scene = CollisionScene(HAND, None, block, octree_resolution=0.004)
    assert octree_from_points(np.zeros((0, 3)), 0.004) is None
    # hand far above: free; fingers straddling the block: free; a finger on top: collision
    above = grasp_pose((0.0, 0.0, 0.3), (0, 0, -1), (0, 1, 0))
    straddle = grasp_pose((0.0, 0.0, 0.02), (0, 0, -1), (0, 1, 0))
    on_top = grasp_pose((0.0, 0.035, 0.02), (0, 0, -1), (0, 1, 0))
    assert not scene.sweep(above, 0.06, 0.07).collides
    assert not scene.sweep(straddle, 0.06, 0.0).collides
    report = scene.sweep(on_top, 0.06, 0.07)
    assert report.collides and report.obstacle == 'cloud' and report.hand_box == 'finger_neg'
    # the opening matters: closed too far, the fingers enter the block
    assert scene.sweep(straddle, 0.02, 0.0).collides


def test_contact_tolerance_ignores_a_few_noisy_cells():
    stray = np.array([[0.0, 0.035, 0.0]])          # one outlier where a finger goes
    pose = grasp_pose((0.0, 0.0, 0.0), (0, 0, -1), (0, 1, 0))
    assert CollisionScene(HAND, None, stray, 0.004).sweep(pose, 0.06, 0.0).collides
    tolerant = CollisionScene(HAND, None, stray, 0.004, cloud_contact_tolerance=2)
    assert not tolerant.sweep(pose, 0.06, 0.0).collides


def test_basket_walls_block_the_approach_path_not_only_the_grasp():
    scene = CollisionScene(HAND, BASKET, None)
    centre = basket_point(0.0, 0.0, 0.03)
    assert not scene.sweep(top_down(centre), 0.06, 0.07).collides
    # a finger inside the wall at the grasp
    near_wall = basket_point(0.0, BASKET.inner_width / 2 - 0.03, 0.03)
    report = scene.sweep(top_down(near_wall), 0.06, 0.0)
    assert report.collides and report.obstacle == 'basket:wall_y_pos'
    # free at the grasp, but the tilted approach crosses the rim before it gets there
    inside = basket_point(0.0, 0.0, 0.03)
    approach = BASKET.pose[:3, :3] @ np.array([0.0, -np.sin(1.0), -np.cos(1.0)])
    tilted = grasp_pose(inside, approach, BASKET.pose[:3, :3] @ np.array([1.0, 0.0, 0.0]))
    assert not scene.sweep(tilted, 0.04, 0.0).collides
    report = scene.sweep(tilted, 0.04, 0.10)
    assert report.collides and report.path_distance < 0
    assert 'on the approach' in report.describe()
    # the discretised check finds the same collision and where it is
    stepped = scene.sweep(tilted, 0.04, 0.10, 0.01)
    assert stepped.collides and 0 < stepped.path_distance <= 0.10
    assert 'cm before the grasp' in stepped.describe()
    # the floor
    low = basket_point(0.0, 0.0, 0.005)
    assert scene.sweep(top_down(low), 0.06, 0.0).obstacle == 'basket:floor'


def test_variation_clears_a_wall_collision_within_the_paper_limits():
    scene = CollisionScene(HAND, BASKET, None)
    checker = FeasibilityChecker(HAND, 0.07, 0.0, np.radians(10), np.radians(7.5), 2, 125, 6)
    # closing axis along the basket's x: the palm's 9 cm depth runs along the wall
    closing = (1.0, 0.0, 0.0)
    found = None
    for gap in np.arange(0.01, 0.05, 0.001):   # distance of the TCP from the inner wall
        pose = top_down(basket_point(0.0, BASKET.inner_width / 2 - gap, 0.03), closing)
        original = scene.sweep(pose, 0.06, 0.07)
        result = checker.check(candidate(pose, 0.06), scene)
        if original.collides and result.feasible:
            found = (pose, result)
            break
    assert found is not None, 'no wall distance where only a variation is feasible'
    pose, result = found
    approach_change, roll_change = angles_between(pose, result.grasp.pose)
    assert 0 < approach_change <= np.radians(10) * np.sqrt(2) + 1e-9
    assert roll_change <= np.radians(7.5) + 1e-6
    assert np.allclose(result.grasp.position, pose[:3, 3])
    assert not scene.sweep(result.grasp.pose, 0.06, 0.07).collides
    assert result.variations_checked >= 2 and result.reason.startswith('feasible after')
    # deep inside the wall nothing helps
    stuck = top_down(basket_point(0.0, BASKET.inner_width / 2 + 0.003, 0.03), closing)
    result = checker.check(candidate(stuck, 0.06), scene)
    assert not result.feasible and 'collision' in result.reason
    assert result.variations_checked == 125
    with pytest.raises(ValueError, match='stroke'):
        checker.check(candidate(pose, 0.5), scene)


def test_perturbation_offsets_are_ordered_and_bounded():
    offsets = perturbation_offsets(np.radians(10), np.radians(7.5), 2, 1000)
    assert offsets.shape == (125, 3)
    assert np.all(offsets[0] == 0)
    assert np.abs(offsets[:, :2]).max() == pytest.approx(np.radians(10))
    assert np.abs(offsets[:, 2]).max() == pytest.approx(np.radians(7.5))
    size = np.linalg.norm(offsets / [np.radians(10), np.radians(10), np.radians(7.5)], axis=1)
    assert np.all(np.diff(size) >= -1e-9)
    assert perturbation_offsets(0.1, 0.1, 2, 7).shape == (7, 3)
    assert perturbation_offsets(0.1, 0.1, 0, 7).shape == (1, 3)
    with pytest.raises(ValueError):
        perturbation_offsets(-0.1, 0.1, 2, 5)
    pose = grasp_pose((0.1, 0.2, 0.3), (0.2, 0.0, -1.0), (0.0, 1.0, 0.0))
    varied = perturbed_poses(pose, offsets)
    assert np.allclose(varied[:, :3, 3], pose[:3, 3])
    for rotation in varied[:, :3, :3]:
        assert np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9)
    approach, roll = angles_between(pose, varied[offsets[:, 2].argmax()])
    assert roll == pytest.approx(np.radians(7.5), abs=1e-6)


def test_failure_memory_matches_the_same_grasp_only():
    memory = FailureMemory(radius=0.015, angle=np.radians(20), max_failures=2)
    pose = grasp_pose((0.5, 0.0, 0.05), (0, 0, -1), (1, 0, 0))
    flipped = grasp_pose((0.505, 0.0, 0.05), (0, 0, -1), (-1, 0, 0))   # jaws swapped
    rolled = grasp_pose((0.5, 0.0, 0.05), (0, 0, -1), (0, 1, 0))
    moved = grasp_pose((0.53, 0.0, 0.05), (0, 0, -1), (1, 0, 0))
    tilted = grasp_pose((0.5, 0.0, 0.05), (0.6, 0, -0.8), (0, 1, 0))
    poses = np.stack([pose, flipped, rolled, moved, tilted])
    assert memory.similar_failures(poses).tolist() == [0, 0, 0, 0, 0]
    memory.remember(pose, 'slipped', 1)
    assert memory.similar_failures(poses).tolist() == [1, 1, 0, 0, 0]
    assert not memory.blocked(poses).any()
    memory.remember(flipped, 'empty_grasp', 2)
    assert memory.blocked(poses).tolist() == [True, True, False, False, False]
    with pytest.raises(ValueError):
        FailureMemory(radius=-1.0, angle=0.1)


def test_scene_counts_and_emptiness():
    rng = np.random.default_rng(3)
    blob_a = rng.normal([0.45, 0.05, 0.03], 0.008, (400, 3))
    blob_b = rng.normal([0.55, 0.15, 0.03], 0.008, (400, 3))
    noise = rng.uniform([0.4, 0.0, 0.001], [0.6, 0.2, 0.004], (20, 3))
    cloud = np.concatenate([blob_a, blob_b, noise])
    assert count_objects(cloud, 0.01, 30) == 2
    assert count_objects(np.zeros((0, 3)), 0.01, 30) == 0
    assert not basket_is_empty(cloud, 0.0, 0.01, 30, BASKET)
    assert basket_is_empty(noise, 0.0, 0.01, 30, BASKET)
    outside = blob_a + [1.0, 0.0, 0.0]                     # beyond the basket: ignored
    assert basket_is_empty(outside, 0.0, 0.01, 30, BASKET)
    assert not basket_is_empty(outside, 0.0, 0.01, 30, None)


def test_log_is_durable_and_summary_has_the_paper_tables(tmp_path):
    log = AttemptLog(tmp_path / 'run.jsonl')
    outcomes = [('success', ['ball'], 'ball'), ('slipped', [], 'milk'),
                ('empty_grasp', [], 'milk'), ('success', ['milk'], 'milk'),
                ('multiple_objects', ['cube', 'duck'], 'cube')]
    records = []
    for attempt, (outcome, held, name) in enumerate(outcomes, start=1):
        record = dict(type='attempt', attempt=attempt, outcome=outcome, held_objects=held,
                      object_name=name, score=np.float32(0.5), grasp={'pose': np.eye(4)})
        log.write(record)
        records.append(record)
        # every line is on disk as soon as write returns
        assert len(read_log(log.path)) == attempt
    log.close()
    with pytest.raises(ValueError):
        log.write({'type': 'attempt'})
    with open(log.path, 'a') as stream:      # a crash mid-line
        stream.write('{"type": "attempt", "attem')
    assert len(read_log(log.path)) == 5
    summary = summarise_attempts(records, 'run1', 'locomo', objects_initial=4,
                                 basket_emptied=True, stop_reason='emptied', message='done',
                                 total_time=12.5)
    assert summary.objects_removed == 4 and summary.grasp_failures == 2
    assert summary.first_try_successes == 3         # ball, cube, duck; milk needed 3 tries
    assert summary.failures_per_object == {'ball': 0, 'milk': 2, 'cube': 0, 'duck': 0}
    assert summary.tries_per_object['milk'] == 3
    other = summarise_attempts(records[:1], 'run2', 'haf', 1, True, 'emptied', '', 3.0)
    table_ii = format_table_ii([summary, other])
    assert '4/4' in table_ii and 'Sum' in table_ii and '5/5' in table_ii
    assert '2/2' in table_ii                          # baskets emptied
    table_iii = format_table_iii([summary, other])
    milk = next(line for line in table_iii.splitlines() if line.startswith('milk'))
    assert milk.split()[1:] == ['2', '-', '2/3']
    paths = write_summary(summary, tmp_path, 'run1')
    assert json.loads(paths['json'].read_text())['grasp_failures'] == 2
    assert 'Table III' in paths['text'].read_text()


def test_first_tries_with_objects_sharing_a_name():
    records = [dict(type='attempt', outcome='success', held_objects=['cube'],
                    object_name='cube'),
               dict(type='attempt', outcome='slipped', held_objects=[], object_name='cube'),
               dict(type='attempt', outcome='success', held_objects=['cube'],
                    object_name='cube'),
               dict(type='attempt', outcome='success', held_objects=['cube'],
                    object_name='cube')]
    summary = summarise_attempts(records, 'r', 'locomo', 3, True, 'emptied', '', 1.0)
    assert summary.first_try_successes == 2 and summary.objects_removed == 3
    assert summary.tries_per_object == {'cube': 4} and summary.failures_per_object == {'cube': 1}


def test_table_top_scenes_keep_the_fingers_above_the_table():
    rng = np.random.default_rng(4)
    block = rng.uniform([0.48, -0.02, 0.70], [0.52, 0.02, 0.74], (2000, 3))   # on a table
    on_table = CollisionScene(HAND, None, block, 0.004, table_height=0.70)
    assert [label for label, _ in on_table.basket_objects] == ['table']
    good = grasp_pose((0.5, 0.0, 0.73), (0, 0, -1), (0, 1, 0))      # fingertips at 0.71
    deep = grasp_pose((0.5, 0.0, 0.705), (0, 0, -1), (0, 1, 0))     # fingertips at 0.685
    assert not on_table.sweep(good, 0.06, 0.07).collides
    report = on_table.sweep(deep, 0.06, 0.07)
    assert report.collides and report.obstacle == 'table'
    assert not CollisionScene(HAND, None, block, 0.004).sweep(deep, 0.06, 0.07).collides
    # the same through the settings (off by default: the benchmarks add their own slab)
    from bin_picking.executive.feasibility import feasibility_from_settings
    from bin_picking.executive.loop import Perception
    from bin_picking.executive.settings import load_executive_settings
    perception = Perception(block, None, support_height=0.70)
    low = candidate(deep, 0.06)
    for table_obstacle, feasible in ((False, True), (True, False)):
        settings = load_executive_settings(check_reachability=False, perturbation_steps=0,
                                           table_obstacle=table_obstacle)
        assert feasibility_from_settings(settings, HAND, None)(low, perception).feasible \
            == feasible


def test_dds_profile_is_valid_xml_with_the_lease(tmp_path):
    import xml.etree.ElementTree as ElementTree

    from bin_picking.executive.dds_profile import write_profile
    path = write_profile(tmp_path / 'sub' / 'profile.xml', lease=2.5)
    namespace = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    root = ElementTree.parse(path).getroot()
    lease = root.find('.//p:leaseDuration', namespace)
    announce = root.find('.//p:leaseAnnouncement', namespace)
    assert lease.find('p:sec', namespace).text == '2'
    assert lease.find('p:nanosec', namespace).text == '500000000'
    assert float(announce.find('p:sec', namespace).text) \
        + float(announce.find('p:nanosec', namespace).text) * 1e-9 == pytest.approx(2.5 / 3)
    assert root.find('p:participant', namespace).get('is_default_profile') == 'true'
    with pytest.raises(ValueError):
        write_profile(tmp_path / 'bad.xml', lease=0.1)


def test_a_grasp_straddling_the_basket_wall_is_refused():
    scene = CollisionScene(HAND, BASKET, None, hand_padding=-0.002)
    # TCP just below the rim, right above the wall, closing across it: both fingers are
    # free (one inside, one outside the basket) but the wall is between the pads
    on_rim = top_down(basket_point(0.0, BASKET.inner_width / 2 + BASKET.wall_thickness / 2,
                                   BASKET.wall_height - 0.01))
    report = scene.sweep(on_rim, 0.04, 0.07)
    assert report.collides and report.hand_box == 'closing_volume'
    assert report.obstacle == 'basket:wall_y_pos'
    assert report.describe() == 'the fingers would close on basket:wall_y_pos'
    assert scene.sweep(on_rim, 0.04, 0.07, 0.01).hand_box == 'closing_volume'
    # the same grasp in the middle of the basket is fine
    assert not scene.sweep(top_down(basket_point(0.0, 0.0, BASKET.wall_height - 0.01)),
                           0.04, 0.07).collides


def test_a_grasp_with_nothing_between_the_fingers_is_refused():
    """Household-train basket (seed 101, after the HAF low-object change): 12 HAF grasps
    closed on nothing (empty_grasp) beside a flat plate. A hypothesis with fewer than
    min_points_between_fingers observed points between its open pads is refused."""
    floor = BASKET.pose[2, 3]
    rng = np.random.default_rng(5)
    grid = np.linspace(-0.02, 0.02, 11)
    gx, gy = np.meshgrid(grid, grid)
    box_top = np.column_stack([gx.ravel() + 0.5, gy.ravel() + 0.1,
                               np.full(gx.size, floor + 0.05)])
    box_top += rng.normal(0.0, 0.0005, box_top.shape)
    scene = CollisionScene(HAND, BASKET, box_top, 0.004, -0.002, 2)
    checker = FeasibilityChecker(HAND, 0.07, 0.0, 0.0, 0.0, 0, 1, 1,
                                 min_points_between_fingers=10)
    on_box = candidate(top_down((0.5, 0.1, floor + 0.035)), width=0.06)
    beside = candidate(top_down((0.42, 0.1, floor + 0.035)), width=0.06)
    assert scene.points_between_fingers(on_box.pose, 0.06) >= 50
    assert scene.points_between_fingers(beside.pose, 0.06) == 0
    assert checker.check(on_box, scene).feasible
    refused = checker.check(beside, scene)
    assert not refused.feasible and 'between the fingers' in refused.reason
    assert refused.rejection_kinds == ['closes_on_nothing']
    off = FeasibilityChecker(HAND, 0.07, 0.0, 0.0, 0.0, 0, 1, 1)
    assert off.check(beside, scene).feasible          # the old check: collision-free
