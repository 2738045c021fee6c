"""HAF grasps with the object's centre of mass between the pads (issue 14): the top-view
segmentation of the observed objects, their estimated centres, and the planner's preference
for closing lines near the grasped object's centre. Seeded synthetic clouds, the shipped
model, the PG70 (the cell's hand). No ROS."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bin_picking.haf_grasping.geometry import HafGeometry
from bin_picking.haf_grasping.planner import HafPlanner
from bin_picking.haf_grasping.segments import segment_objects
from bin_picking.haf_grasping.settings import load_haf_settings
from bin_picking.haf_grasping.svm import HafModel, default_model_path
from bin_picking.planning import PlanRequest
from bin_picking.transforms import make_transform, rot_z

UP = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope='module')
def model() -> HafModel:
    return HafModel.load(default_model_path())


def slab(x0: float, x1: float, y0: float, y1: float, height: float,
         spacing: float = 0.002) -> np.ndarray:
    """Points (m) of the flat top at ``height`` over [x0, x1] x [y0, y1] (support z = 0)."""
    u, v = np.meshgrid(np.arange(x0, x1 + 1e-9, spacing), np.arange(y0, y1 + 1e-9, spacing),
                       indexing='ij')
    return np.column_stack([u.ravel(), v.ravel(), np.full(u.size, height)])


def l_bracket(yaw: float = 0.0, leg: float = 0.10, width: float = 0.03,
              height: float = 0.03, seed: int = 0) -> np.ndarray:
    """The top of an L bracket lying on the support z = 0, as a camera above sees it: legs
    ``leg`` long and ``width`` wide along x and y from the corner at the origin, rotated by
    ``yaw`` about z; 0.5 mm noise. Its centroid lies off the material, in the L's inner
    corner: (35.6, 35.6) mm before the rotation for the defaults."""
    rng = np.random.default_rng(seed)
    points = np.concatenate([slab(0.0, leg, 0.0, width, height),
                             slab(0.0, width, width + 0.002, leg, height)]) @ rot_z(yaw).T
    return points + rng.normal(scale=0.0005, size=points.shape)


def l_centroid(yaw: float, leg: float = 0.10, width: float = 0.03) -> np.ndarray:
    """Area centroid (x, y, m) of :func:`l_bracket`'s footprint."""
    first, second = leg * width, width * (leg - width)
    centre = (first * np.array([leg / 2, width / 2])
              + second * np.array([width / 2, (leg + width) / 2])) / (first + second)
    return (rot_z(yaw)[:2, :2] @ centre)


def test_segments_split_touching_objects_at_different_heights_and_find_their_centres():
    """A 40 mm high box beside a 15 mm high one (touching): two objects, each centre at its
    footprint's centre; a 10 mm noise blob far away is a third."""
    rng = np.random.default_rng(1)
    tall = slab(-0.05, -0.01, -0.02, 0.02, 0.04)
    low = slab(-0.008, 0.05, -0.03, 0.03, 0.015)
    blob = slab(0.15, 0.16, 0.15, 0.16, 0.01)
    points = np.concatenate([tall, low, blob])
    points += rng.normal(scale=0.0005, size=points.shape)
    segments = segment_objects(points, np.zeros(3), UP, cell=0.004, min_height=0.003,
                               max_jump=0.012)
    assert len(segments.centres) == 3
    tall_index = segments.object_at(np.array([[-0.03, 0.0, 0.04]]))
    low_index = segments.object_at(np.array([[0.02, 0.0, 0.015]]))
    assert tall_index != low_index and min(tall_index, low_index) >= 0
    np.testing.assert_allclose(segments.centres[tall_index], [-0.03, 0.0], atol=0.003)
    np.testing.assert_allclose(segments.centres[low_index], [0.021, 0.0], atol=0.003)
    np.testing.assert_allclose(segments.tops[tall_index], 0.04, atol=0.002)
    assert segments.object_at(np.array([[0.3, 0.3, 0.0]])) == -1


def test_segments_of_a_tilted_support_use_heights_along_its_normal():
    """The same slab on a support tilted 30 deg: one object, centre where it is."""
    tilt = make_transform(np.array([[1.0, 0.0, 0.0],
                                    [0.0, math.cos(0.5), -math.sin(0.5)],
                                    [0.0, math.sin(0.5), math.cos(0.5)]]), [0.1, 0.2, 0.3])
    top = slab(-0.02, 0.02, -0.03, 0.03, 0.02)
    points = top @ tilt[:3, :3].T + tilt[:3, 3]
    segments = segment_objects(points, tilt[:3, 3], tilt[:3, 2], 0.004, 0.003, 0.012)
    assert len(segments.centres) == 1
    centre_world = segments.origin + segments.world_r_s[:, :2] @ segments.centres[0]
    np.testing.assert_allclose(centre_world, tilt[:3, :3] @ [0.0, 0.0, 0.0] + tilt[:3, 3],
                               atol=0.003)


def test_centre_offsets_of_a_grasp_across_one_leg_of_an_l():
    """A grasp closing along y across the x leg at x = 80 mm: the L's centre (35.6 mm,
    35.6 mm) lies 44.4 mm from the closing line and 35.6 - 15 mm along it from the TCP."""
    segments = segment_objects(l_bracket(), np.zeros(3), UP, 0.004, 0.003, 0.012)
    assert len(segments.centres) == 1
    centre = l_centroid(0.0)
    np.testing.assert_allclose(segments.centres[0], centre, atol=0.002)
    pose = make_transform(np.diag([1.0, -1.0, -1.0]), [0.08, 0.015, 0.02])  # +z down
    across, along, index = segments.centre_offsets(pose, width=0.032)
    assert index == 0
    assert across == pytest.approx(0.08 - centre[0], abs=0.002)
    assert along == pytest.approx(centre[1] - 0.015, abs=0.002)
    # a grasp over nothing has no object
    far = make_transform(np.diag([1.0, -1.0, -1.0]), [0.3, 0.3, 0.02])
    assert segments.centre_offsets(far, width=0.03) is None


def test_segment_objects_refuses_a_bad_cell():
    with pytest.raises(ValueError, match='positive'):
        segment_objects(np.zeros((3, 3)), np.zeros(3), UP, 0.0, 0.003, 0.012)


@pytest.mark.parametrize('yaw', [0.0, 0.5, 1.2])
def test_l_bracket_is_grasped_with_the_closing_line_nearer_its_centre_of_mass(model, yaw):
    """Without the centre-of-mass rule the best grasps of an L close 35-41 mm from its
    centre of mass (the far parts of the legs, where the shipped model likes a bar); with
    it (the shipped settings) the best grasp's closing line passes within 30 mm of the
    true centroid."""
    points = l_bracket(yaw)
    centre = l_centroid(yaw)

    def best_offset(**overrides) -> float:
        planner = HafPlanner(load_haf_settings(hand_profile='pg70', time_budget=600.0,
                                               **overrides), model=model)
        result = planner.plan(PlanRequest(points=points, support_height=0.0,
                                          opening=planner.hand.max_opening))
        assert result.grasps, result.message
        pose = result.grasps[0].pose
        closing = pose[:2, 1] / np.linalg.norm(pose[:2, 1])
        offset = centre - pose[:2, 3]
        return float(abs(offset[0] * closing[1] - offset[1] * closing[0]))
    assert best_offset(com_offset_penalty=0.0) > 0.033      # the rule off: the old planner
    assert best_offset() < 0.030                            # the shipped settings


def box_points(size, yaw: float, spacing: float = 0.002, seed: int = 0) -> np.ndarray:
    """Top and four sides (m) of a box of ``size`` standing on z = 0 at the origin, rotated
    by ``yaw`` about z; 0.5 mm noise."""
    rng = np.random.default_rng(seed)
    sx, sy, sz = size
    parts = [slab(-sx / 2, sx / 2, -sy / 2, sy / 2, sz, spacing)]
    heights = np.arange(0.0, sz + 1e-9, spacing)
    for length, other, axis in ((sx, sy, 0), (sy, sx, 1)):
        along, up = np.meshgrid(np.arange(-other / 2, other / 2 + 1e-9, spacing), heights,
                                indexing='ij')
        for sign in (-1.0, 1.0):
            side = np.zeros((along.size, 3))
            side[:, axis] = sign * length / 2
            side[:, 1 - axis] = along.ravel()
            side[:, 2] = up.ravel()
            parts.append(side)
    points = np.concatenate(parts) @ rot_z(yaw).T
    return points + rng.normal(scale=0.0005, size=points.shape)


def test_contact_length_is_the_finger_width_on_a_face_and_short_on_a_corner():
    """Closing along y on a 50 mm box: across its faces both pads touch over the whole
    20 mm finger width; on the corner of the same box turned 45 deg, over a few mm."""
    planner_geometry = HafGeometry(load_haf_settings(hand_profile='pg70'))
    pose = make_transform(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.03])   # TCP 30 mm up
    face = planner_geometry.contact_length(pose, box_points((0.05, 0.05, 0.05), 0.0), 0.068)
    assert face == pytest.approx(planner_geometry.hand.finger_width, abs=0.0025)
    # a corner pinch: the same kind of box, 90 mm, turned 45 deg (a corner on +x), the
    # closing line across the corner 12 mm inside its tip: each pad meets an edge
    corner_box = box_points((0.09, 0.09, 0.05), math.pi / 4)
    tip = 0.045 * math.sqrt(2.0)
    pose_corner = make_transform(np.diag([1.0, -1.0, -1.0]), [tip - 0.012, 0.0, 0.03])
    corner = planner_geometry.contact_length(pose_corner, corner_box, 0.068)
    assert corner < 0.006
    assert planner_geometry.contact_length(pose, np.zeros((0, 3)), 0.068) == 0.0
