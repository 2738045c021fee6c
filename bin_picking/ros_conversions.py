"""Conversions between ROS messages and numpy: PointCloud2, Pose, Transform, Grasp, Basket.

The one place where message layouts meet arrays. Modelled on the semantics of ROS 2's
``sensor_msgs_py.point_cloud2`` (not available as a wheel), plus checks that say what is
wrong with a malformed cloud. Reads are zero-copy views (``np.frombuffer``) wherever the
layout allows; messages are built from one contiguous array in one assignment.

Big-endian clouds are read correctly (numpy swaps the bytes while copying to native order);
that copy is the only case where a read is not zero-copy.

Imports message types, never rclpy: usable and testable without a running ROS graph.
"""
from __future__ import annotations

import array
import copy
from typing import Dict, Iterable, Mapping, Optional, Sequence, Tuple

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, Transform, Vector3
import numpy as np
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from bin_picking.grasp import GraspCandidate
from bin_picking.transforms import make_transform, matrix_to_quaternion, normalise_quaternion
from bin_picking.transforms import quaternion_to_matrix

# PointField datatype -> numpy scalar type (native byte order added later)
FIELD_TYPES: Dict[int, np.dtype] = {
    PointField.INT8: np.dtype(np.int8), PointField.UINT8: np.dtype(np.uint8),
    PointField.INT16: np.dtype(np.int16), PointField.UINT16: np.dtype(np.uint16),
    PointField.INT32: np.dtype(np.int32), PointField.UINT32: np.dtype(np.uint32),
    PointField.FLOAT32: np.dtype(np.float32), PointField.FLOAT64: np.dtype(np.float64),
}
NUMPY_TO_FIELD = {dtype: code for code, dtype in FIELD_TYPES.items()}
XYZ = ('x', 'y', 'z')


# ---------------------------------------------------------------------------------------------
# PointCloud2 -> numpy
# ---------------------------------------------------------------------------------------------
def cloud_dtype(cloud: PointCloud2, field_names: Optional[Sequence[str]] = None) -> np.dtype:
    """Structured numpy dtype of one point of ``cloud`` (offsets and padding kept).

    ``field_names`` selects a subset (in that order); the item size stays ``point_step`` so the
    dtype can view the raw buffer. Raises ValueError for unknown datatypes, missing fields,
    fields that overlap the end of a point and duplicate names.
    """
    by_name = {}
    for point_field in cloud.fields:
        if point_field.name in by_name:
            raise ValueError(f'PointCloud2 has the field {point_field.name!r} twice')
        by_name[point_field.name] = point_field
    names = list(field_names) if field_names is not None else [f.name for f in cloud.fields]
    missing = [name for name in names if name not in by_name]
    if missing:
        raise ValueError(f'PointCloud2 has no field(s) {missing}; it has '
                         f'{[f.name for f in cloud.fields]}')
    byte_order = '>' if cloud.is_bigendian else '<'
    formats, offsets = [], []
    for name in names:
        point_field = by_name[name]
        if point_field.datatype not in FIELD_TYPES:
            raise ValueError(f'PointCloud2 field {name!r} has unknown datatype '
                             f'{point_field.datatype}')
        scalar = FIELD_TYPES[point_field.datatype].newbyteorder(byte_order)
        count = max(1, point_field.count)
        fmt = scalar if count == 1 else np.dtype((scalar, (count,)))
        if point_field.offset + fmt.itemsize > cloud.point_step:
            raise ValueError(f'PointCloud2 field {name!r} (offset {point_field.offset}, '
                             f'{fmt.itemsize} bytes) runs past point_step {cloud.point_step}')
        formats.append(fmt)
        offsets.append(point_field.offset)
    return np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                     'itemsize': cloud.point_step})


def validate_cloud(cloud: PointCloud2) -> None:
    """Raise ValueError saying what is wrong when the cloud's layout is inconsistent."""
    if cloud.height == 0 or cloud.width == 0:
        if len(cloud.data) != 0:
            raise ValueError(f'PointCloud2 has {len(cloud.data)} data bytes but width x height '
                             f'= {cloud.width} x {cloud.height}')
        return
    if cloud.point_step == 0:
        raise ValueError('PointCloud2 point_step is 0')
    if cloud.row_step < cloud.width * cloud.point_step:
        raise ValueError(f'PointCloud2 row_step {cloud.row_step} is smaller than width '
                         f'{cloud.width} x point_step {cloud.point_step}')
    expected = cloud.row_step * cloud.height
    if len(cloud.data) != expected:
        raise ValueError(f'PointCloud2 data has {len(cloud.data)} bytes, expected row_step x '
                         f'height = {cloud.row_step} x {cloud.height} = {expected}')


def read_points(cloud: PointCloud2, field_names: Optional[Sequence[str]] = None,
                skip_nans: bool = False, reshape_organized: bool = False) -> np.ndarray:
    """The cloud's points as a structured numpy array (one record per point).

    Zero-copy view of ``cloud.data`` when the rows have no padding, the byte order is native
    and no NaN rows are skipped. ``skip_nans`` drops points with NaN in any of x, y, z that are
    among the selected fields (or in all selected float fields if there is no x/y/z);
    ``reshape_organized`` returns shape (height, width) (not with ``skip_nans``).
    """
    validate_cloud(cloud)
    dtype = cloud_dtype(cloud, field_names)
    if cloud.width * cloud.height == 0:
        return np.zeros(0, dtype=dtype)
    buffer = np.frombuffer(cloud.data, dtype=np.uint8)
    if cloud.row_step == cloud.width * cloud.point_step:
        points = buffer.view(dtype)
        points = points.reshape(cloud.height, cloud.width)
    else:  # padded rows: drop the padding of every row (one copy)
        rows = buffer.reshape(cloud.height, cloud.row_step)[:, :cloud.width * cloud.point_step]
        points = np.ascontiguousarray(rows).view(dtype).reshape(cloud.height, cloud.width)
    if cloud.is_bigendian:
        points = points.astype(points.dtype.newbyteorder('='))
    if skip_nans:
        names = [n for n in XYZ if n in dtype.names] or \
            [n for n in dtype.names if dtype[n].kind == 'f']
        flat = points.reshape(-1)
        keep = np.ones(flat.shape[0], dtype=bool)
        for name in names:
            values = flat[name]
            keep &= ~np.isnan(values) if values.ndim == 1 else ~np.isnan(values).any(axis=1)
        return flat if keep.all() else flat[keep]
    return points if reshape_organized else points.reshape(-1)


def cloud_to_xyz(cloud: PointCloud2, skip_nans: bool = True, dtype=np.float32) -> np.ndarray:
    """(N, 3) contiguous array of x, y, z (m, in ``cloud.header.frame_id``).

    Raises ValueError if x, y or z is missing or not a floating-point field. NaN points are
    dropped unless ``skip_nans`` is False; infinite values are always dropped with NaNs.
    """
    names = {f.name: f for f in cloud.fields}
    missing = [n for n in XYZ if n not in names]
    if missing:
        raise ValueError(f'PointCloud2 has no {"/".join(missing)} field; it has '
                         f'{sorted(names)}')
    not_float = [n for n in XYZ if names[n].datatype not in (PointField.FLOAT32,
                                                             PointField.FLOAT64)]
    if not_float:
        raise ValueError(f'PointCloud2 field(s) {not_float} are not FLOAT32/FLOAT64')
    points = read_points(cloud, XYZ)
    xyz = np.empty((points.shape[0], 3), dtype=dtype)
    for column, name in enumerate(XYZ):
        xyz[:, column] = points[name]
    if skip_nans:
        finite = np.isfinite(xyz).all(axis=1)
        if not finite.all():
            xyz = xyz[finite]
    return xyz


# ---------------------------------------------------------------------------------------------
# numpy -> PointCloud2
# ---------------------------------------------------------------------------------------------
def make_header(frame_id: str, stamp: Optional[Time] = None) -> Header:
    """A std_msgs/Header for ``frame_id`` (zero stamp unless given)."""
    return Header(frame_id=frame_id, stamp=stamp if stamp is not None else Time())


def structured_to_cloud(points: np.ndarray, header: Header,
                        organized_shape: Optional[Tuple[int, int]] = None) -> PointCloud2:
    """A PointCloud2 from a structured numpy array (fields become PointFields, in order).

    Every field must be a scalar or fixed-size vector of a PointField datatype. The record
    layout (offsets, padding) is kept; data is copied once into the message.
    """
    points = np.ascontiguousarray(points)
    if points.dtype.names is None:
        raise ValueError('structured_to_cloud needs a structured array with named fields')
    fields = []
    for name in points.dtype.names:
        field_dtype, offset = points.dtype.fields[name][:2]
        base = field_dtype.base.newbyteorder('=')
        if base not in NUMPY_TO_FIELD:
            raise ValueError(f'field {name!r} has dtype {field_dtype} with no PointField type')
        count = int(np.prod(field_dtype.shape)) if field_dtype.shape else 1
        fields.append(PointField(name=name, offset=offset, datatype=NUMPY_TO_FIELD[base],
                                 count=count))
    height, width = organized_shape if organized_shape else (1, points.size)
    if height * width != points.size:
        raise ValueError(f'organized shape {organized_shape} does not hold {points.size} points')
    data = array.array('B')
    data.frombytes(memoryview(points.reshape(-1)).cast('B'))
    flat = points.reshape(-1)
    dense = True
    for name in XYZ:
        if name in points.dtype.names:
            dense = dense and bool(np.isfinite(flat[name]).all())
    cloud = PointCloud2(header=header, height=height, width=width, fields=fields,
                        is_bigendian=False, point_step=points.dtype.itemsize,
                        row_step=points.dtype.itemsize * width, is_dense=dense)
    cloud.data = data
    return cloud


def xyz_to_cloud(xyz: np.ndarray, header: Header,
                 extra_fields: Optional[Mapping[str, np.ndarray]] = None,
                 organized_shape: Optional[Tuple[int, int]] = None) -> PointCloud2:
    """A PointCloud2 with float32 x, y, z (m) and optional per-point fields.

    ``xyz``: (N, 3) or (H, W, 3). ``extra_fields``: name -> (N,) or (N, k) arrays (for
    example 'rgb' as packed float32 from :func:`pack_rgb`, 'intensity', or normals as
    'normal_x', ...). Organized input keeps its (H, W) shape.
    """
    xyz = np.asarray(xyz)
    if xyz.ndim == 3 and xyz.shape[2] == 3:
        organized_shape = organized_shape or (xyz.shape[0], xyz.shape[1])
        xyz = xyz.reshape(-1, 3)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f'xyz must have shape (N, 3) or (H, W, 3), got {xyz.shape}')
    extra_fields = dict(extra_fields or {})
    formats = [('x', np.float32), ('y', np.float32), ('z', np.float32)]
    for name, values in extra_fields.items():
        values = np.asarray(values)
        if values.shape[0] != xyz.shape[0]:
            raise ValueError(f'field {name!r} has {values.shape[0]} values for '
                             f'{xyz.shape[0]} points')
        formats.append((name, values.dtype.newbyteorder('='), values.shape[1:]))
    points = np.empty(xyz.shape[0], dtype=formats)
    points['x'], points['y'], points['z'] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    for name, values in extra_fields.items():
        points[name] = values
    return structured_to_cloud(points, header, organized_shape)


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colours -> (N,) float32 in PCL's packed 'rgb' layout (0x00RRGGBB)."""
    rgb = np.asarray(rgb, dtype=np.uint32).reshape(-1, 3)
    packed = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    return packed.astype(np.uint32).view(np.float32)


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """(N,) packed 'rgb' float32 (or uint32) -> (N, 3) uint8 colours."""
    values = np.ascontiguousarray(packed).view(np.uint32)
    return np.stack([(values >> 16) & 255, (values >> 8) & 255, values & 255],
                    axis=-1).astype(np.uint8)


# ---------------------------------------------------------------------------------------------
# Poses and transforms
# ---------------------------------------------------------------------------------------------
def pose_to_matrix(pose: Pose) -> np.ndarray:
    """4x4 matrix of a geometry_msgs/Pose; raises ValueError for NaN or non-unit quaternions."""
    position = np.array([pose.position.x, pose.position.y, pose.position.z])
    if not np.all(np.isfinite(position)):
        raise ValueError(f'pose position is not finite: {position.tolist()}')
    q = normalise_quaternion([pose.orientation.x, pose.orientation.y, pose.orientation.z,
                              pose.orientation.w])
    return make_transform(quaternion_to_matrix(q), position)


def matrix_to_pose(transform: np.ndarray) -> Pose:
    """geometry_msgs/Pose of a 4x4 rigid transform (m)."""
    transform = np.asarray(transform, dtype=float)
    x, y, z, w = matrix_to_quaternion(transform[:3, :3])
    return Pose(position=Point(x=float(transform[0, 3]), y=float(transform[1, 3]),
                               z=float(transform[2, 3])),
                orientation=Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)))


def matrix_to_pose_stamped(transform: np.ndarray, header: Header) -> PoseStamped:
    """geometry_msgs/PoseStamped of a 4x4 transform in ``header.frame_id``."""
    return PoseStamped(header=header, pose=matrix_to_pose(transform))


def transform_to_matrix(transform: Transform) -> np.ndarray:
    """4x4 matrix of a geometry_msgs/Transform; raises ValueError like pose_to_matrix."""
    t = transform.translation
    r = transform.rotation
    translation = np.array([t.x, t.y, t.z])
    if not np.all(np.isfinite(translation)):
        raise ValueError(f'transform translation is not finite: {translation.tolist()}')
    q = normalise_quaternion([r.x, r.y, r.z, r.w])
    return make_transform(quaternion_to_matrix(q), translation)


def matrix_to_transform(matrix: np.ndarray) -> Transform:
    """geometry_msgs/Transform of a 4x4 rigid transform."""
    pose = matrix_to_pose(matrix)
    return Transform(translation=Vector3(x=pose.position.x, y=pose.position.y,
                                         z=pose.position.z),
                     rotation=pose.orientation)


def vector3_to_array(vector: Vector3) -> np.ndarray:
    """(3,) float array of a geometry_msgs/Vector3 (or Point)."""
    return np.array([vector.x, vector.y, vector.z], dtype=float)


def array_to_vector3(values: Iterable[float]) -> Vector3:
    """geometry_msgs/Vector3 of three floats."""
    x, y, z = (float(v) for v in values)
    return Vector3(x=x, y=y, z=z)


def array_to_point(values: Iterable[float]) -> Point:
    """geometry_msgs/Point of three floats."""
    x, y, z = (float(v) for v in values)
    return Point(x=x, y=y, z=z)


# ---------------------------------------------------------------------------------------------
# Grasps and baskets (bin_picking_interfaces)
# ---------------------------------------------------------------------------------------------
def grasp_to_msg(candidate: GraspCandidate, header: Header):
    """bin_picking_interfaces/Grasp of a GraspCandidate in ``header.frame_id``."""
    from bin_picking_interfaces.msg import Grasp
    msg = Grasp(header=header, pose=matrix_to_pose(candidate.pose),
                pre_grasp_pose=matrix_to_pose(candidate.pre_grasp_pose()),
                approach=array_to_vector3(candidate.approach), roll=float(candidate.roll),
                tilt=float(candidate.tilt), opening_width=float(candidate.opening_width),
                score=float(candidate.score), planner=candidate.planner)
    msg.finger_points = [array_to_point(p) for p in np.asarray(candidate.finger_points)]
    msg.finger_contact_probability = [float(c) for c in candidate.finger_contact_probability]
    return msg


def msg_to_grasp(msg) -> GraspCandidate:
    """GraspCandidate of a bin_picking_interfaces/Grasp (pose validated)."""
    pose = pose_to_matrix(msg.pose)
    pre = pose_to_matrix(msg.pre_grasp_pose)
    distance = float(np.linalg.norm(pose[:3, 3] - pre[:3, 3]))
    return GraspCandidate(
        pose=pose, opening_width=msg.opening_width, score=msg.score, planner=msg.planner,
        finger_points=np.array([[p.x, p.y, p.z] for p in msg.finger_points]),
        roll=msg.roll, tilt=msg.tilt,
        finger_contact_probability=tuple(msg.finger_contact_probability),
        pre_grasp_distance=distance)


def basket_to_msg(basket, header: Header):
    """bin_picking_interfaces/Basket of a BasketModel in ``header.frame_id``."""
    from bin_picking_interfaces.msg import Basket
    return Basket(header=header, pose=matrix_to_pose(basket.pose),
                  inner_length=float(basket.inner_length), inner_width=float(basket.inner_width),
                  wall_height=float(basket.wall_height),
                  wall_thickness=float(basket.wall_thickness))


def msg_to_basket(msg):
    """BasketModel of a bin_picking_interfaces/Basket; ValueError for bad pose or sizes."""
    from bin_picking.basket_model import BasketModel
    sizes = (msg.inner_length, msg.inner_width, msg.wall_height, msg.wall_thickness)
    if not all(np.isfinite(v) and v > 0 for v in sizes):
        raise ValueError(f'basket sizes must be positive and finite, got {sizes}')
    return BasketModel(pose=pose_to_matrix(msg.pose), inner_length=msg.inner_length,
                       inner_width=msg.inner_width, wall_height=msg.wall_height,
                       wall_thickness=msg.wall_thickness)


# ---------------------------------------------------------------------------------------------
# PlanGrasps request -> the planner contract
# ---------------------------------------------------------------------------------------------
def plan_request_from_msg(request):
    """``bin_picking.planning.PlanRequest`` of a ``PlanGrasps`` request, for every planner.

    Field rules (the .srv's): a zero region size is the whole cloud; a zero approach vector
    is straight down; a negative ``max_tilt`` and zero ``gripper_opening``, ``max_grasps``
    or ``time_budget`` are the planner's settings; ``has_basket`` false means no basket; a
    basket whose header names no frame is in the cloud's frame. Raises PlanningError (a
    ValueError) naming the field for a malformed cloud, pose or basket; the range checks
    shared by all planners are ``bin_picking.planning.validate_request``.
    """
    from bin_picking.grasp import PlanningError
    from bin_picking.planning import cloud_extent_problem, PlanRequest
    from bin_picking.planning import region_from_pose_and_size
    try:   # non-finite points are dropped by the planners' validation, after sub-sampling
        points = cloud_to_xyz(request.cloud, skip_nans=False, dtype=np.float32)
    except ValueError as error:
        raise PlanningError(f'the cloud is malformed: {error}') from error

    def sample(xyz: np.ndarray) -> np.ndarray:
        xyz = xyz[::max(1, len(xyz) // 20000)]
        return xyz[np.isfinite(xyz).all(axis=1)].astype(np.float64)
    problem = cloud_extent_problem(sample(points))
    if problem:
        flipped = copy.copy(request.cloud)
        flipped.is_bigendian = not request.cloud.is_bigendian
        other = sample(cloud_to_xyz(flipped, skip_nans=False, dtype=np.float32))
        if len(other) and not cloud_extent_problem(other):
            raise PlanningError(
                f'{problem}; read as {"little" if request.cloud.is_bigendian else "big"}-'
                f'endian the same bytes are a plausible cloud: is_bigendian = '
                f'{request.cloud.is_bigendian} looks wrong')
    size = vector3_to_array(request.search_region_size)
    region = None
    if np.any(size != 0):
        try:
            pose = pose_to_matrix(request.search_region_pose)
        except ValueError as error:
            raise PlanningError(f'search region pose is invalid: {error}') from error
        region = region_from_pose_and_size(pose, size)
    basket, basket_frame = None, None
    if request.has_basket:
        try:
            basket = msg_to_basket(request.basket)
        except ValueError as error:
            raise PlanningError(f'the basket is invalid: {error}') from error
        basket_frame = request.basket.header.frame_id or request.cloud.header.frame_id
    return PlanRequest(
        points=points, frame_id=request.cloud.header.frame_id, region=region,
        approach=vector3_to_array(request.approach_vector), max_tilt=float(request.max_tilt),
        opening=float(request.gripper_opening), max_grasps=int(request.max_grasps),
        time_budget=float(request.time_budget), basket=basket, basket_frame_id=basket_frame)
