"""The simulated cell without ROS: scene building, cameras, determinism, bad requests."""
from __future__ import annotations

import numpy as np
import pytest

from bin_picking.basket_model import BasketModel
from bin_picking.transforms import make_transform, rot_z
from bin_picking.robot_driver import camera as cameras
from bin_picking.robot_driver.sim_cell import SimCell, basket_of, load_cell_settings


@pytest.fixture(scope='module')
def floating_cell():
    """A floating-hand cell (no arm) shared by the tests of this module."""
    with SimCell(load_cell_settings(floating_hand=True)) as cell:
        yield cell


@pytest.fixture(scope='module')
def quiet_cell():
    """A floating-hand cell with the camera noise model switched off."""
    with SimCell(load_cell_settings(floating_hand=True, camera_noise=False)) as cell:
        yield cell


def box_top_points(capture, body: int) -> np.ndarray:
    points = capture.points[capture.point_body_ids == body]
    top = points[:, 2] > np.median(points[:, 2]) - 0.003
    return points[top]


@pytest.mark.parametrize('yaw', [0.0, 0.5])
def test_box_top_height_and_extent_in_world_frame(quiet_cell, yaw):
    quiet_cell.reset(seed=0, object_count=1, object_set='cube', table_top=True)
    size = np.array([0.12, 0.08, 0.07])
    centre = np.array([0.55, 0.05, size[2] / 2.0])
    body = quiet_cell.add_box('known_box', size, centre, yaw=yaw)
    capture = quiet_cell.capture()
    top = box_top_points(capture, body)
    assert len(top) > 500
    assert abs(np.median(top[:, 2]) - size[2]) < 0.002
    assert np.mean(np.abs(top[:, 2] - size[2]) < 0.001) > 0.95
    local = (top[:, :2] - centre[:2]) @ rot_z(yaw)[:2, :2]
    extent = local.max(axis=0) - local.min(axis=0)
    np.testing.assert_allclose(extent, size[:2], atol=0.003)
    np.testing.assert_allclose((local.max(axis=0) + local.min(axis=0)) / 2, 0.0, atol=0.002)


def test_box_top_height_with_kinect_noise(floating_cell):
    floating_cell.reset(seed=0, object_count=1, object_set='cube', table_top=True)
    size = np.array([0.10, 0.10, 0.06])
    centre = np.array([0.62, -0.05, size[2] / 2.0])
    body = floating_cell.add_box('known_box', size, centre)
    capture = floating_cell.capture()
    top = box_top_points(capture, body)
    assert abs(np.median(top[:, 2]) - size[2]) < 0.002
    # the noise is real: spread of a few mm, and holes in the depth image
    assert 0.0005 < np.std(top[:, 2]) < 0.005
    assert np.isnan(capture.depth_image).mean() > 0.004
    assert np.all(np.isfinite(capture.points))
    assert capture.points.dtype == np.float32 and capture.point_body_ids.dtype == np.int32


def test_camera_intrinsics_and_pose_follow_the_kinect_profile(floating_cell):
    floating_cell.reset(seed=1, object_count=2)
    capture = floating_cell.capture()
    assert (capture.width, capture.height) == (640, 480)
    assert capture.depth_image.shape == (480, 640)
    fov_h = 2 * np.degrees(np.arctan(320 / capture.intrinsics[0, 0]))
    fov_v = 2 * np.degrees(np.arctan(240 / capture.intrinsics[1, 1]))
    assert 54 < fov_h < 60 and abs(fov_v - 43) < 0.5
    pose = capture.camera_pose
    np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(pose[:3, 2], [0, 0, -1], atol=1e-9)   # optical z looks down
    # the depth image agrees with the cloud: back-projecting it gives the same points
    points, _ = cameras.depth_to_points(capture.depth_image, capture.intrinsics, pose)
    np.testing.assert_allclose(points, capture.points, atol=1e-5)


def test_same_seed_same_pile_and_cloud_different_seed_different_pile(floating_cell):
    names_a = floating_cell.reset(seed=11)
    poses_a = [o.pose for o in floating_cell.scene_state().objects]
    cloud_a = floating_cell.capture().points
    names_b = floating_cell.reset(seed=11)
    poses_b = [o.pose for o in floating_cell.scene_state().objects]
    cloud_b = floating_cell.capture().points
    assert names_a == names_b and len(names_a) == 7
    np.testing.assert_array_equal(np.array(poses_a), np.array(poses_b))
    np.testing.assert_array_equal(cloud_a, cloud_b)
    names_c = floating_cell.reset(seed=12)
    poses_c = [o.pose for o in floating_cell.scene_state().objects]
    assert names_c != names_a or not np.allclose(np.array(poses_a), np.array(poses_c))


def test_pile_settles_inside_the_basket_and_is_seen(floating_cell):
    names = floating_cell.reset(seed=3, object_count=7)
    state = floating_cell.scene_state()
    assert len(names) == 7 and state.objects_in_basket == 7 and state.objects_removed == 0
    capture = floating_cell.capture()
    seen = {capture.body_names[b] for b in np.unique(capture.point_body_ids) if b >= 0}
    assert {'basket', 'table'} <= seen
    assert sum(name in seen for name in names) >= 6      # one may hide under another
    basket = state.basket
    # every object point lies inside the basket's inner volume (a little margin for noise)
    object_mask = np.isin(capture.point_body_ids, [o.body_id for o in state.objects])
    inside = basket.inside_mask(capture.points[object_mask], margin=-0.01)
    assert inside.mean() > 0.99


def test_basket_override_with_yaw_and_tilt_and_table_top(floating_cell):
    pose = make_transform(rot_z(0.6), [0.58, 0.05, 0.01])
    basket = BasketModel(pose=pose, inner_length=0.35, inner_width=0.25, wall_height=0.08,
                         wall_thickness=0.012)
    floating_cell.reset(seed=4, object_count=3, basket=basket)
    state = floating_cell.scene_state()
    assert state.basket is basket and state.objects_in_basket == 3
    floating_cell.reset(seed=4, object_count=3, table_top=True)
    state = floating_cell.scene_state()
    assert state.basket is None and state.table_top
    capture = floating_cell.capture()
    assert 'basket' not in capture.body_names.values()
    tilted = basket_of(load_cell_settings(basket_tilt=[0.05, -0.03], basket_yaw=0.3))
    lowest = min(box.corners()[:, 2].min() for box in tilted.boxes())
    assert abs(lowest) < 1e-9          # rests on the table top (z = 0)


def test_ensenso_views_and_second_camera_are_stitched():
    settings = load_cell_settings(floating_hand=True, camera_profile='ensenso',
                                  ensenso_views=3, second_camera=True)
    with SimCell(settings) as cell:
        names = cell.reset(seed=2, object_count=4)
        capture = cell.capture()
        assert capture.camera_names == ['primary', 'ensenso_1', 'ensenso_2', 'second']
        assert (capture.width, capture.height) == (640, 512)
        assert set(np.unique(capture.point_view_index)) == {0, 1, 2, 3}
        state = cell.scene_state()
        object_ids = [o.body_id for o in state.objects]
        object_points = capture.points[np.isin(capture.point_body_ids, object_ids)]
        assert len(object_points) > 1000 and len(names) == 4
        single = cell.capture('primary')
        assert single.camera_names == ['primary'] and len(single.points) < len(capture.points)
        with pytest.raises(ValueError, match='unknown camera'):
            cell.capture('left')


@pytest.mark.parametrize('kwargs, message', [
    (dict(object_count=0), 'at least 1'),
    (dict(object_count=-3), 'at least 1'),
    (dict(object_set='no_such_set'), 'unknown object set'),
    (dict(camera_profile='realsense'), 'unknown camera profile'),
    (dict(camera_pose=np.full((4, 4), np.nan)), 'rigid'),
])
def test_bad_reset_requests_leave_the_scene_unchanged(floating_cell, kwargs, message):
    names = floating_cell.reset(seed=5, object_count=3)
    before = [o.pose for o in floating_cell.scene_state().objects]
    with pytest.raises(ValueError, match=message):
        floating_cell.reset(seed=6, **kwargs)
    after = floating_cell.scene_state()
    assert [o.name for o in after.objects] == names
    np.testing.assert_array_equal(np.array(before), np.array([o.pose for o in after.objects]))


def test_object_set_from_a_folder_of_obj_and_urdf_files(tmp_path, floating_cell):
    mesh = tmp_path / 'wedge.obj'
    vertices = [(0, 0, 0), (0.06, 0, 0), (0, 0.05, 0), (0.06, 0.05, 0), (0, 0, 0.04),
                (0, 0.05, 0.04)]
    faces = [(1, 3, 2), (2, 3, 4), (1, 2, 5), (2, 6, 5), (1, 5, 3), (3, 5, 6), (3, 6, 4),
             (2, 4, 6)]
    mesh.write_text(''.join(f'v {x} {y} {z}\n' for x, y, z in vertices)
                    + ''.join(f'f {a} {b} {c}\n' for a, b, c in faces))
    names = floating_cell.reset(seed=0, object_count=2, object_set=str(tmp_path))
    assert names == ['wedge', 'wedge']
    assert floating_cell.scene_state().objects_in_basket == 2
    empty = tmp_path / 'empty'
    empty.mkdir()
    with pytest.raises(ValueError, match='no .urdf or .obj'):
        floating_cell.reset(seed=0, object_set=str(empty))


def test_two_cells_in_one_process_render_their_own_scenes():
    settings = load_cell_settings(floating_hand=True, camera_noise=False)
    with SimCell(settings) as first:
        first.reset(seed=0, object_count=2)
        before = first.capture()
        with SimCell(settings) as second:
            second.reset(seed=1, object_count=1)
            other = second.capture()
            if first.renderer_name == 'egl':
                assert second.renderer_name == 'tiny'     # one EGL scene per process
            during = first.capture()
        after = first.capture()
    np.testing.assert_array_equal(before.points, during.points)
    np.testing.assert_array_equal(before.points, after.points)
    own = {before.body_names[b] for b in np.unique(before.point_body_ids) if b >= 0}
    seen_by_second = {other.body_names[b] for b in np.unique(other.point_body_ids) if b >= 0}
    assert len(own - {'basket', 'table', 'floor'}) == 2
    assert len(seen_by_second - {'basket', 'table', 'floor'}) == 1


def test_gui_without_a_display_is_refused_with_a_clear_message(monkeypatch):
    monkeypatch.delenv('DISPLAY', raising=False)
    monkeypatch.delenv('WAYLAND_DISPLAY', raising=False)
    with pytest.raises(ValueError, match='no display'):
        SimCell(load_cell_settings(gui=True))


def test_kinect_shadow_band_lies_beside_an_occluding_edge(floating_cell):
    floating_cell.reset(seed=0, object_count=1, object_set='cube', table_top=True)
    floating_cell.set_object_pose('cube_small', make_transform(None, [0.3, 0.4, 0.0251]))
    floating_cell.add_box('tower', [0.1, 0.1, 0.2], [0.6, 0.0, 0.1])
    depth = floating_cell.capture().depth_image
    rows = slice(200, 280)
    near = np.nanmin(np.where(np.isnan(depth[rows]), 9.0, depth[rows]), axis=0) < 0.85
    left, right = np.flatnonzero(near).min(), np.flatnonzero(near).max()
    # the projector 7.5 cm to the camera's left: a band of f b (1/0.8 - 1/1.0) = 11 px
    # beyond the right edge gets no pattern; the left side stays measured
    assert np.isnan(depth[rows, right + 2:right + 10]).mean() > 0.9
    assert np.isnan(depth[rows, left - 10:left - 2]).mean() < 0.1
    assert np.isnan(depth[rows, right + 16:right + 30]).mean() < 0.1


def test_noise_model_statistics_on_a_flat_wall():
    rng = np.random.default_rng(0)
    flat = np.full((240, 320), 1.0, dtype=np.float32)
    kinect, ensenso = cameras.camera_profile('kinect'), cameras.camera_profile('ensenso')
    k = cameras.intrinsics(320, 240, kinect.fov_vertical)
    noisy = cameras.apply_noise(flat, kinect, k[1, 1], rng)
    valid = noisy[np.isfinite(noisy)]
    # axial sigma 1.2 mm + 1.9 mm (1.0 - 0.4)^2 = 1.88 mm; the 1/8 px disparity step at 1 m
    # (about 1.4 mm at f = 304 px) biases a flat wall by at most half a step
    assert 0.0016 < np.std(valid) < 0.0022
    assert abs(np.mean(valid) - 1.0) < 0.003
    assert 0.002 < np.isnan(noisy).mean() < 0.01                 # dropout only
    quiet = cameras.apply_noise(flat, ensenso, k[1, 1], rng)
    assert np.nanstd(quiet) < 0.6 * np.std(valid)
    step = flat.copy()
    step[:, 160:] = 1.2                                            # a 20 cm depth edge
    edged = cameras.apply_noise(step, kinect, k[1, 1], rng)
    # holes on both sides of the jump, then the projector's shadow on the far side:
    # f b (1/1.0 - 1/1.2) = 3.8 px at f = 304 px
    assert np.isnan(edged[:, 159:163]).mean() > 0.9
    assert np.isnan(edged[:, 100:158]).mean() < 0.02
    assert np.isnan(edged[:, 166:220]).mean() < 0.02
