"""PointCloud2 / Pose / Transform / Grasp conversions (message types only, no ROS graph)."""
import array

from geometry_msgs.msg import Pose, Quaternion, Transform
import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2, PointField

from bin_picking import ros_conversions as rc
from bin_picking.grasp import GraspCandidate, grasp_pose
from bin_picking.transforms import make_transform, rotation_about_axis


def _xyz(count: int = 50, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (count, 3)).astype(np.float32)


def test_xyz_round_trip_is_exact():
    xyz = _xyz()
    cloud = rc.xyz_to_cloud(xyz, rc.make_header('world'))
    assert cloud.header.frame_id == 'world'
    assert (cloud.height, cloud.width, cloud.point_step, cloud.row_step) == (1, 50, 12, 600)
    assert cloud.is_dense
    np.testing.assert_array_equal(rc.cloud_to_xyz(cloud), xyz)


def test_read_points_is_a_zero_copy_view():
    cloud = rc.xyz_to_cloud(_xyz(), rc.make_header('world'))
    points = rc.read_points(cloud)
    assert not points.flags.owndata
    assert np.shares_memory(points, np.frombuffer(cloud.data, dtype=np.uint8))


def test_data_is_assigned_as_one_byte_array():
    cloud = rc.xyz_to_cloud(_xyz(1000), rc.make_header('world'))
    assert isinstance(cloud.data, array.array) and cloud.data.typecode == 'B'
    assert len(cloud.data) == 12000


def test_extra_fields_rgb_intensity_normals():
    xyz = _xyz(20)
    rgb = np.random.default_rng(1).integers(0, 256, (20, 3)).astype(np.uint8)
    intensity = np.linspace(0, 1, 20, dtype=np.float32)
    normals = np.tile(np.array([0, 0, 1], np.float32), (20, 1))
    cloud = rc.xyz_to_cloud(xyz, rc.make_header('cam'), {
        'rgb': rc.pack_rgb(rgb), 'intensity': intensity,
        'normal_x': normals[:, 0], 'normal_y': normals[:, 1], 'normal_z': normals[:, 2]})
    assert [f.name for f in cloud.fields] == ['x', 'y', 'z', 'rgb', 'intensity', 'normal_x',
                                              'normal_y', 'normal_z']
    points = rc.read_points(cloud, ['intensity', 'rgb', 'normal_z'])
    np.testing.assert_array_equal(points['intensity'], intensity)
    np.testing.assert_array_equal(rc.unpack_rgb(points['rgb']), rgb)
    np.testing.assert_array_equal(points['normal_z'], 1.0)


def test_organized_cloud_keeps_shape_and_skips_nans_on_request():
    xyz = _xyz(12).reshape(3, 4, 3)
    xyz[1, 2] = np.nan
    cloud = rc.xyz_to_cloud(xyz, rc.make_header('cam'))
    assert (cloud.height, cloud.width) == (3, 4)
    assert not cloud.is_dense
    organized = rc.read_points(cloud, reshape_organized=True)
    assert organized.shape == (3, 4)
    assert rc.read_points(cloud, skip_nans=True).shape == (11,)
    assert rc.cloud_to_xyz(cloud).shape == (11, 3)
    assert rc.cloud_to_xyz(cloud, skip_nans=False).shape == (12, 3)


def _handmade_cloud(point_step=16, row_padding=0, big_endian=False, width=4, height=2,
                    xyz_type=PointField.FLOAT32):
    """A cloud laid out by hand: x y z float32 at offsets 0/4/8, padding after them."""
    order = '>' if big_endian else '<'
    rng = np.random.default_rng(3)
    values = rng.uniform(-2, 2, (height, width, 3)).astype(np.float32)
    row_step = width * point_step + row_padding
    buffer = bytearray(row_step * height)
    for r in range(height):
        for c in range(width):
            start = r * row_step + c * point_step
            buffer[start:start + 12] = values[r, c].astype(order + 'f4').tobytes()
    fields = [PointField(name=n, offset=4 * i, datatype=xyz_type, count=1)
              for i, n in enumerate('xyz')]
    cloud = PointCloud2(height=height, width=width, fields=fields, is_bigendian=big_endian,
                        point_step=point_step, row_step=row_step, is_dense=True)
    cloud.data = array.array('B', bytes(buffer))
    return cloud, values.reshape(-1, 3)


def test_point_padding_is_respected():
    cloud, values = _handmade_cloud(point_step=32)
    np.testing.assert_array_equal(rc.cloud_to_xyz(cloud), values)


def test_row_padding_is_dropped():
    cloud, values = _handmade_cloud(point_step=16, row_padding=8)
    np.testing.assert_array_equal(rc.cloud_to_xyz(cloud), values)


def test_big_endian_data_is_swapped_to_native():
    cloud, values = _handmade_cloud(big_endian=True)
    xyz = rc.cloud_to_xyz(cloud)
    assert xyz.dtype == np.float32 and xyz.dtype.byteorder in ('=', '<')
    np.testing.assert_array_equal(xyz, values)


def test_float64_xyz_is_read():
    cloud = PointCloud2(height=1, width=2, is_bigendian=False, point_step=24, row_step=48,
                        fields=[PointField(name=n, offset=8 * i, datatype=PointField.FLOAT64,
                                           count=1) for i, n in enumerate('xyz')])
    cloud.data = array.array('B', np.array([[1, 2, 3], [4, 5, 6]], '<f8').tobytes())
    np.testing.assert_array_equal(rc.cloud_to_xyz(cloud), [[1, 2, 3], [4, 5, 6]])


def test_wrong_data_length_is_refused():
    cloud, _ = _handmade_cloud()
    cloud.data = array.array('B', bytes(len(cloud.data) - 4))
    with pytest.raises(ValueError, match='expected row_step x height'):
        rc.cloud_to_xyz(cloud)


def test_missing_xyz_field_is_refused():
    cloud, _ = _handmade_cloud()
    cloud.fields = cloud.fields[:2]
    with pytest.raises(ValueError, match='no z field'):
        rc.cloud_to_xyz(cloud)


def test_integer_xyz_is_refused():
    cloud, _ = _handmade_cloud(xyz_type=PointField.INT32)
    with pytest.raises(ValueError, match='not FLOAT32/FLOAT64'):
        rc.cloud_to_xyz(cloud)


def test_field_past_point_step_is_refused():
    cloud, _ = _handmade_cloud(point_step=8)
    cloud.row_step = 8 * cloud.width
    cloud.data = array.array('B', bytes(cloud.row_step * cloud.height))
    with pytest.raises(ValueError, match='runs past point_step'):
        rc.cloud_to_xyz(cloud)


def test_row_step_smaller_than_width_is_refused():
    cloud, _ = _handmade_cloud()
    cloud.row_step = 8
    with pytest.raises(ValueError, match='row_step'):
        rc.cloud_to_xyz(cloud)


def test_empty_cloud_reads_as_no_points():
    cloud = rc.xyz_to_cloud(np.zeros((0, 3), np.float32), rc.make_header('world'))
    assert rc.cloud_to_xyz(cloud).shape == (0, 3)
    assert rc.read_points(cloud).shape == (0,)


def test_cloud_without_fields_says_so():
    with pytest.raises(ValueError, match='no x/y/z field'):
        rc.cloud_to_xyz(PointCloud2())


def test_pose_matrix_round_trip():
    rotation = rotation_about_axis([1, 2, 3], 0.7)
    transform = make_transform(rotation, [0.1, -0.2, 0.3])
    np.testing.assert_allclose(rc.pose_to_matrix(rc.matrix_to_pose(transform)), transform,
                               atol=1e-12)
    np.testing.assert_allclose(rc.transform_to_matrix(rc.matrix_to_transform(transform)),
                               transform, atol=1e-12)
    stamped = rc.matrix_to_pose_stamped(transform, rc.make_header('world'))
    assert stamped.header.frame_id == 'world'


def test_quaternion_is_normalised_within_tolerance_and_refused_beyond():
    pose = Pose()
    pose.orientation = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0005)
    np.testing.assert_allclose(rc.pose_to_matrix(pose), np.eye(4), atol=1e-12)
    pose.orientation = Quaternion(x=0.0, y=0.0, z=0.0, w=2.0)
    with pytest.raises(ValueError, match='not unit length'):
        rc.pose_to_matrix(pose)
    pose.orientation = Quaternion(x=float('nan'), y=0.0, z=0.0, w=1.0)
    with pytest.raises(ValueError, match='non-finite'):
        rc.pose_to_matrix(pose)
    transform = Transform()
    transform.rotation = Quaternion(x=0.0, y=0.0, z=0.0, w=0.0)
    with pytest.raises(ValueError, match='not unit length'):
        rc.transform_to_matrix(transform)


def test_nan_position_is_refused():
    pose = Pose()
    pose.position.x = float('nan')
    with pytest.raises(ValueError, match='position is not finite'):
        rc.pose_to_matrix(pose)


def test_grasp_message_round_trip():
    pose = grasp_pose([0.5, 0.1, 0.2], [0, 0, -1], [0, 1, 0])
    candidate = GraspCandidate(pose=pose, opening_width=0.06, score=3.5, planner='locomo',
                               finger_points=np.array([[0.5, 0.07, 0.2], [0.5, 0.13, 0.2]]),
                               roll=0.25, tilt=0.0, finger_contact_probability=(0.8, 0.9))
    msg = rc.grasp_to_msg(candidate, rc.make_header('world'))
    assert msg.header.frame_id == 'world' and msg.planner == 'locomo'
    assert msg.approach.z == pytest.approx(-1.0)
    assert msg.pre_grasp_pose.position.z == pytest.approx(0.27)
    back = rc.msg_to_grasp(msg)
    np.testing.assert_allclose(back.pose, pose, atol=1e-12)
    np.testing.assert_allclose(back.finger_points, candidate.finger_points)
    assert back.pre_grasp_distance == pytest.approx(0.07)
    assert back.finger_contact_probability == pytest.approx((0.8, 0.9))
