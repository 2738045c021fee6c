"""The HAF centre-of-mass rule in clutter (issue 14): touching objects whose tops meet with
no height jump (a lying cone against a mug, two lying cylinders side by side) were one
object of the top-view segmentation, so the estimated centre of mass lay between them and a
grasp on the far end of one of them looked centred. Creases (narrow valleys of the top view)
separate them. Seeded synthetic clouds, no ROS."""
from __future__ import annotations

import numpy as np
import pytest

from bin_picking.haf_grasping.planner import HafPlanner
from bin_picking.haf_grasping.segments import crease_cells, segment_objects
from bin_picking.haf_grasping.settings import load_haf_settings
from bin_picking.haf_grasping.svm import HafModel, default_model_path
from bin_picking.planning import PlanRequest

UP = np.array([0.0, 0.0, 1.0])
CREASE = dict(crease_depth=0.004, crease_span=3)
ON = dict(segment_crease_depth=0.004)


def lying_cylinder(y_centre: float, radius: float, x0: float, x1: float,
                   spacing: float = 0.002) -> np.ndarray:
    """Upper half of a cylinder lying on z = 0 with its axis along x at y = ``y_centre``
    (m), from x0 to x1, as a camera above sees it."""
    u, a = np.meshgrid(np.arange(x0, x1 + 1e-9, spacing),
                       np.linspace(0.0, np.pi, int(np.pi * radius / spacing) + 1),
                       indexing='ij')
    return np.column_stack([u.ravel(), y_centre + radius * np.cos(a.ravel()),
                            radius + radius * np.sin(a.ravel())])


def two_touching_cylinders(seed: int = 0) -> np.ndarray:
    """A 20 mm radius cylinder 120 mm long at y = -20 mm touching a 20 mm radius one 60 mm
    long at y = +20 mm; 0.5 mm noise."""
    rng = np.random.default_rng(seed)
    points = np.concatenate([lying_cylinder(-0.02, 0.02, -0.06, 0.06),
                             lying_cylinder(0.02, 0.02, 0.0, 0.06)])
    return points + rng.normal(scale=0.0005, size=points.shape)


def test_touching_lying_cylinders_are_one_object_without_creases_and_two_with():
    points = two_touching_cylinders()
    merged = segment_objects(points, np.zeros(3), UP, 0.004, 0.003, 0.012)
    split = segment_objects(points, np.zeros(3), UP, 0.004, 0.003, 0.012, **CREASE)
    long_top = np.array([[-0.04, -0.02, 0.04]])
    short_top = np.array([[0.03, 0.02, 0.04]])
    # the old segmentation: one object, its centre between the two
    assert merged.object_at(long_top) == merged.object_at(short_top)
    long_index, short_index = split.object_at(long_top), split.object_at(short_top)
    assert long_index != short_index and min(long_index, short_index) >= 0
    np.testing.assert_allclose(split.centres[long_index], [0.0, -0.02], atol=0.004)
    np.testing.assert_allclose(split.centres[short_index], [0.03, 0.02], atol=0.004)


def test_creases_keep_single_convex_and_flat_floored_objects_whole():
    """One lying cylinder and a bowl (an 80 mm flat floor 10 mm up, its wall rising to a
    50 mm rim at 60 mm radius) are one object each with creases on (no narrow valley inside
    them)."""
    rng = np.random.default_rng(3)
    u, v = np.meshgrid(np.arange(-0.06, 0.06 + 1e-9, 0.002),
                       np.arange(-0.06, 0.06 + 1e-9, 0.002), indexing='ij')
    r = np.hypot(u, v)
    keep = r <= 0.06
    bowl = np.column_stack([u[keep], v[keep], 0.01 + 2.0 * np.clip(r[keep] - 0.04, 0.0, 0.02)])
    for points in (lying_cylinder(0.0, 0.02, -0.06, 0.06), bowl):
        points = points + rng.normal(scale=0.0005, size=points.shape)
        segments = segment_objects(points, np.zeros(3), UP, 0.004, 0.003, 0.012, **CREASE)
        big = segments.cells >= 10
        assert int(big.sum()) == 1, segments.cells


def test_crease_cells_are_off_when_the_depth_or_span_is_zero():
    heights = np.array([[0.04, 0.02, 0.04]] * 3)
    assert crease_cells(heights, 0.004, 1)[:, 1].all()
    assert not crease_cells(heights, 0.0, 1).any()
    assert not crease_cells(heights, 0.004, 0).any()
    # a step is no crease
    assert not crease_cells(np.array([[0.04, 0.02, 0.02]] * 3), 0.004, 1).any()


@pytest.fixture(scope='module')
def model() -> HafModel:
    return HafModel.load(default_model_path())


def test_the_planner_measures_the_centre_offset_on_the_grasped_cylinder_only(model):
    """With crease splitting, every grasp on the short cylinder (TCP at x > 5 mm, y > 8 mm)
    is scored with that cylinder's own centre (30, 20) mm: the estimated offset is the
    distance of that point from the closing line (without it, the merged centre of both)."""
    settings = load_haf_settings(hand_profile='pg70', time_budget=600.0, **ON)
    planner = HafPlanner(settings, model=model)
    result = planner.plan(PlanRequest(points=two_touching_cylinders(), support_height=0.0,
                                      opening=planner.hand.max_opening))
    checked = 0
    for grasp in result.grasps:
        tcp = grasp.pose[:3, 3]
        if tcp[1] < 0.008 or tcp[0] < 0.005:
            continue
        closing = grasp.pose[:2, 1] / np.linalg.norm(grasp.pose[:2, 1])
        offset = np.array([0.03, 0.02]) - tcp[:2]
        expected = abs(offset[0] * closing[1] - offset[1] * closing[0])
        assert grasp.details['com_offset_across'] == pytest.approx(expected, abs=0.005)
        checked += 1
    assert checked, [g.pose[:3, 3] for g in result.grasps]


def test_creases_wider_than_the_grid_do_not_break_the_segmentation():
    """A pen one or two cells wide gives a grid narrower than a crease span of up to 10
    cells (the setting's range): the shifted views beyond the grid are empty, not wrapped
    round (spans 4-6 raised a broadcast ValueError before)."""
    rng = np.random.default_rng(3)
    pen = np.column_stack([rng.uniform(-0.06, 0.06, 400), rng.uniform(-0.003, 0.003, 400),
                           rng.uniform(0.008, 0.010, 400)])
    for span in (3, 4, 6, 10):
        segments = segment_objects(pen, np.zeros(3), UP, 0.004, 0.003, 0.012,
                                   crease_depth=0.004, crease_span=span)
        assert segments.object_at(np.array([[0.0, 0.0, 0.01]])) >= 0
