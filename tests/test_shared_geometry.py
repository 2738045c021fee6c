"""transforms, hand geometry, basket model and settings: the shared pure modules."""
from dataclasses import dataclass
from typing import Tuple

import numpy as np
import pytest

from bin_picking.basket_model import BasketModel
from bin_picking.grasp import finger_points_of, grasp_pose, tilt_of
from bin_picking.hand_geometry import HAND_PROFILES, hand_profile
from bin_picking.settings import (SettingsError, read_parameters_file, setting,
                                  settings_from_mapping)
from bin_picking.transforms import (frame_from_axes, invert_transform, is_rigid_transform,
                                    make_transform, matrix_to_quaternion, quaternion_to_matrix,
                                    rot_z, rotation_about_axis, transform_points)


def test_quaternion_matrix_round_trip_over_random_rotations():
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        rotation = quaternion_to_matrix(q)
        assert is_rigid_transform(make_transform(rotation))
        np.testing.assert_allclose(quaternion_to_matrix(matrix_to_quaternion(rotation)),
                                   rotation, atol=1e-12)


def test_invert_and_transform_points():
    transform = make_transform(rotation_about_axis([0, 1, 1], 1.1), [1, 2, 3])
    points = np.random.default_rng(1).normal(size=(10, 3))
    back = transform_points(invert_transform(transform), transform_points(transform, points))
    np.testing.assert_allclose(back, points, atol=1e-12)


def test_frame_from_axes_is_right_handed_and_refuses_parallel_axes():
    rotation = frame_from_axes([0, 0, -1], [0.2, 1, 0.3])
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(rotation[:, 2], [0, 0, -1])
    assert rotation[:, 1] @ rotation[:, 2] == pytest.approx(0.0)
    with pytest.raises(ValueError, match='parallel'):
        frame_from_axes([0, 0, 1], [0, 0, 2])


def test_grasp_pose_tilt_and_finger_points():
    pose = grasp_pose([0.5, 0, 0.1], [0, 0, -1], [0, 1, 0])
    assert tilt_of(pose[:3, 2]) == pytest.approx(0.0)
    np.testing.assert_allclose(finger_points_of(pose, 0.04), [[0.5, -0.02, 0.1],
                                                              [0.5, 0.02, 0.1]])
    tilted = grasp_pose([0, 0, 0], [np.sin(0.3), 0, -np.cos(0.3)], [0, 1, 0])
    assert tilt_of(tilted[:3, 2]) == pytest.approx(0.3)


@pytest.mark.parametrize('name', sorted(HAND_PROFILES))
def test_hand_boxes_leave_the_opening_free(name):
    hand = hand_profile(name)
    opening = hand.max_opening * 0.8
    neg, pos = hand.finger_boxes(opening)
    # inner faces exactly `opening` apart, symmetric about the TCP
    assert pos.centre[1] - pos.half_extents[1] - (neg.centre[1] + neg.half_extents[1]) \
        == pytest.approx(opening)
    # fingertips at +pad_length/2, palm face behind the TCP
    assert neg.centre[2] + neg.half_extents[2] == pytest.approx(hand.pad_length / 2)
    palm = hand.palm_box()
    assert palm.centre[2] + palm.half_extents[2] == pytest.approx(hand.palm_face_z)
    tcp_region = np.array([[0, 0, 0], [0, opening / 2 - 1e-4, 0]])
    for box in hand.collision_boxes(opening):
        assert not box.contains(tcp_region).any()


def test_hand_pads_and_validation():
    flat = hand_profile('pg70').pad_points(0.005)
    assert np.all(flat[:, 1] == 0)
    rounded = hand_profile('sensorhand').pad_points(0.005)
    assert rounded[:, 1].max() > -1e-3 and rounded[:, 1].min() < -0.005
    hand = hand_profile('pg70')
    with pytest.raises(ValueError, match='exceeds the pg70 stroke'):
        hand.validate_opening(0.08)
    with pytest.raises(ValueError, match='unknown hand profile'):
        hand_profile('robotiq')
    with pytest.raises(ValueError, match='must be positive'):
        hand_profile('pg70', finger_length=-1.0)
    assert hand_profile('pg70', max_opening=0.05).max_opening == 0.05


def test_boxes_transform_and_contain():
    hand = hand_profile('pg70')
    pose = make_transform(rot_z(0.5), [1.0, 2.0, 3.0])
    palm_world = hand.palm_box().transformed(pose)
    centre_world = transform_points(pose, [hand.palm_box().centre])
    assert palm_world.contains(centre_world).all()
    corners = palm_world.corners()
    assert palm_world.contains(corners, margin=1e-9).all()
    assert not palm_world.contains(corners * 1.01 + 0.01).all()


def test_basket_boxes_enclose_the_inner_volume():
    basket = BasketModel(pose=make_transform(rot_z(0.4), [0.6, 0.0, 0.0]), inner_length=0.4,
                         inner_width=0.3, wall_height=0.12, wall_thickness=0.01)
    boxes = basket.boxes()
    assert [b.name for b in boxes] == ['floor', 'wall_x_neg', 'wall_x_pos', 'wall_y_neg',
                                       'wall_y_pos']
    inner = transform_points(basket.pose, np.random.default_rng(2).uniform(
        [-0.199, -0.149, 0.001], [0.199, 0.149, 0.119], (500, 3)))
    assert basket.inside_mask(inner).all()
    for box in boxes:
        assert not box.contains(inner).any()
    outside_wall = transform_points(basket.pose, [[0.205, 0.0, 0.05], [0.0, -0.155, 0.05]])
    assert np.array([b.contains(outside_wall) for b in boxes]).any(axis=0).all()
    rim = basket.rim_corners()
    np.testing.assert_allclose(rim[:, 2], 0.12)


@dataclass(frozen=True)
class _ExampleSettings:
    resolution: float = setting('cell size [m]', 0.001, 0.1)
    rolls: int = setting('number of rolls', 1, 24)
    tilts: Tuple[float, ...] = setting('tilts [rad]', 0.0, 1.0)
    hand: str = setting('hand profile', choices=['pg70', 'sensorhand'])
    gui: bool = setting('open a window')


def test_settings_validate_types_ranges_and_choices():
    good = {'resolution': 0.01, 'rolls': 12, 'tilts': [0.0, 0.35], 'hand': 'pg70', 'gui': False}
    settings = settings_from_mapping(_ExampleSettings, good)
    assert settings.tilts == (0.0, 0.35) and settings.rolls == 12
    with pytest.raises(AttributeError):
        settings.rolls = 3  # frozen
    for key, value, message in [('resolution', 0.5, 'outside its range'),
                                ('rolls', 2.5, 'must be an integer'),
                                ('tilts', [0.1, 2.0], r'tilts\[1\]'),
                                ('hand', 'robotiq', 'must be one of'),
                                ('gui', 'yes', 'true or false'),
                                ('resolution', float('nan'), 'finite')]:
        with pytest.raises(SettingsError, match=message):
            settings_from_mapping(_ExampleSettings, dict(good, **{key: value}))
    with pytest.raises(SettingsError, match='missing parameters'):
        settings_from_mapping(_ExampleSettings, {k: v for k, v in good.items() if k != 'gui'})
    with pytest.raises(SettingsError, match='unknown parameters'):
        settings_from_mapping(_ExampleSettings, dict(good, extra=1))


def test_parameters_file_sections(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('/**:\n  ros__parameters:\n    a: 1\n    b: 2\n'
                    'my_node:\n  ros__parameters:\n    b: 3\n')
    assert read_parameters_file(path, 'my_node') == {'a': 1, 'b': 3}
    with pytest.raises(SettingsError, match='no "other'):
        path.write_text('my_node:\n  ros__parameters:\n    b: 3\n')
        read_parameters_file(path, 'other')
