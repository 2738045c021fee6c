"""LoCoMo speed-ups of session 7 that must not change a single bit: the sphere sets whose
groups hold fewer than 8 spheres looked up sphere by sphere, the sphere tests' block size
(collision.py), and the thin-wall pairs' smaller neighbour ball (pairing.py), each against
the code it replaced (the grouped test, 256-pose blocks, the former ball) on seeded
data (exact equality, not a tolerance)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bin_picking.hand_geometry import hand_profile
from bin_picking.locomo_grasping import collision, synthetic
from bin_picking.locomo_grasping.collision import SphereGrid, SphereSet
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
    with monkeypatch.context() as patch:
        patch.setattr(LocomoPlanner, '_wall_ball',
                      lambda self, step, gap: _former_wall_ball(self, step, gap))
        old = planner._wall_pairs(features, candidates, cloud, 0.0)
    assert old[0].size > 5
    for a, b in zip(new, old):
        np.testing.assert_array_equal(a, b)
