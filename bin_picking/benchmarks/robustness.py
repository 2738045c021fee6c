"""``bin-picking bench robustness``: the hostile-input corpus against the real node processes.

Every case of issue 12 (and the malformed PointCloud2 layouts that
:mod:`bin_picking.ros_conversions` refuses) is one :class:`HostileCase`: a request (or an
EmptyBasket goal) for one node, the time within which the node must answer, and what the
answer must say. A case passes when

1. the reply comes within the case's bound (s, wall time, the wait for the service included);
2. it is ``success=false`` (a goal: rejected) with a message in which every one of the case's
   patterns is found (case-insensitive regular expressions naming what is wrong with the
   input, not just any text) and none of :data:`FORBIDDEN` (an exception's repr, "internal
   error", a traceback, rclpy's logger-severity error); cases whose input may legitimately
   be served (a big cloud against a time budget, 16 clients at once, a crowded pile) accept
   a success too, under their own check;
3. the same node serves a good request afterwards (:func:`follow_up`), and the driver's
   scene is unchanged by a refused reset where the case says so.

The same cases run in the test suite (tests/test_hostile_inputs.py: the cheap ones, each node
started once) and here with the long ones (3 million points against a 3 s budget, 16
concurrent clients); ``--json FILE`` lists every case with its reply time, success flag,
message and verdict. Frames: clouds are in ``world`` (z up, m) unless the case is about the
frame.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

WORLD = 'world'
PLANNERS = ('haf', 'locomo')
TARGETS = ('haf', 'locomo', 'detector', 'driver', 'executive')
SERVICES = {
    'haf': ('/haf_grasp_planner/plan_grasps', 'PlanGrasps'),
    'locomo': ('/locomo_grasp_planner/plan_grasps', 'PlanGrasps'),
    'detector': ('/basket_detector/detect_basket', 'DetectBasket'),
    'driver': ('/robot_driver/reset_scene', 'ResetScene'),
}
NODE_OF_TARGET = {'haf': 'haf_grasp_planner', 'locomo': 'locomo_grasp_planner',
                  'detector': 'basket_detector', 'driver': 'robot_driver',
                  'executive': 'executive'}
# text that never explains a refused input to a person
FORBIDDEN = (r'internal error', r'Traceback', r'\b\w+Error\(', r'Logger severity',
             r'\bIndexError\b', r'\bOverflowError\b', r'\bMemoryError\b')
# what a message about a degenerate cloud must talk about (any one of the words)
IDENTICAL = (r'identical|same point|distinct|no extent|zero extent|degenerate|single point|'
             r'spread|all (the )?points|too few')
TOO_SMALL = r'small|tiny|extent|scale|micro|µm|units|spread|too few|size'
TOO_LARGE = r'large|extent|range|bound|outside|units|huge|far|limit|size|spans|millimet'
BYTE_ORDER = r'big.?endian|byte order|endian|' + TOO_LARGE
GOOD_FOLLOW_UP_BOUND = 60.0   # s, the good request after a case (a loaded 2-core machine)


# ---------------------------------------------------------------------------------------------
# clouds (world frame, m)
# ---------------------------------------------------------------------------------------------
def box_on_floor(size=(0.04, 0.10, 0.06), floor_half: float = 0.2, spacing: float = 0.004,
                 seed: int = 0) -> np.ndarray:
    """(N, 3) float32 points of a box (full ``size`` m, centred at the origin) standing on a
    floor at z = 0, as a camera above sees it: top, four sides and the floor, 1 mm noise."""
    rng = np.random.default_rng(seed)
    sx, sy, sz = size

    def grid(a: float, b: float) -> Tuple[np.ndarray, np.ndarray]:
        u, v = np.meshgrid(np.arange(-a / 2, a / 2 + 1e-9, spacing),
                           np.arange(-b / 2, b / 2 + 1e-9, spacing), indexing='ij')
        return u.ravel(), v.ravel()
    u, v = grid(sx, sy)
    parts = [np.column_stack([u, v, np.full(u.size, sz)])]
    for axis, length, other in ((0, sx, sy), (1, sy, sx)):
        w, h = grid(other, sz)
        for sign in (-1.0, 1.0):
            side = np.zeros((w.size, 3))
            side[:, axis] = sign * length / 2
            side[:, 1 - axis] = w
            side[:, 2] = h + sz / 2
            parts.append(side)
    fu, fv = grid(2 * floor_half, 2 * floor_half)
    floor = np.column_stack([fu, fv, np.zeros(fu.size)])
    outside = (np.abs(floor[:, 0]) > sx / 2 + 0.002) | (np.abs(floor[:, 1]) > sy / 2 + 0.002)
    parts.append(floor[outside])
    points = np.concatenate(parts)
    points += rng.normal(0.0, 0.001, points.shape)
    return points.astype(np.float32)


def flat_plane(count: int = 20000, half: float = 0.2, seed: int = 1) -> np.ndarray:
    """(count, 3) points of a flat plane at z = 0 (nothing to grasp)."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-half, half, (count, 2)),
                            np.zeros(count)]).astype(np.float32)


def big_pile(count: int, seed: int = 3) -> np.ndarray:
    """(count, 3) points: the box scene repeated with small offsets, ``count`` points (a
    dense cloud a real sensor stitched from many views could give)."""
    base = box_on_floor(spacing=0.002)
    rng = np.random.default_rng(seed)
    reps = int(math.ceil(count / len(base)))
    points = np.concatenate([base + rng.normal(0, 0.0005, base.shape) for _ in range(reps)])
    return points[:count].astype(np.float32)


def detector_scene() -> np.ndarray:
    """A synthetic Kinect-like scene of a basket with objects (world frame)."""
    from bin_picking.basket_detector import synthetic
    return synthetic.random_scene(21, width=320, height=240).points.astype(np.float32)


# ---------------------------------------------------------------------------------------------
# messages
# ---------------------------------------------------------------------------------------------
def cloud_msg(points: np.ndarray, frame: str = WORLD):
    """sensor_msgs/PointCloud2 of (N, 3) points in ``frame``."""
    from bin_picking.ros_conversions import make_header, xyz_to_cloud
    return xyz_to_cloud(np.asarray(points, dtype=np.float32), make_header(frame))


def basket_msg(frame: str = WORLD, wall_height: float = 0.12, inner: float = 0.4):
    """A Basket around the box scene (inner floor centre at the origin)."""
    from bin_picking.ros_conversions import make_header
    from bin_picking_interfaces.msg import Basket
    basket = Basket(header=make_header(frame), inner_length=inner, inner_width=inner,
                    wall_height=wall_height, wall_thickness=0.01)
    basket.pose.orientation.w = 1.0
    return basket


def plan_request(points: Optional[np.ndarray] = None, frame: str = WORLD, **fields):
    """PlanGrasps request on the box scene (or ``points``): a 0.3 m square region round the
    origin, 20 deg tilt, 5 grasps; ``fields`` override request fields."""
    from bin_picking_interfaces.srv import PlanGrasps
    request = PlanGrasps.Request()
    request.cloud = cloud_msg(box_on_floor() if points is None else points, frame)
    request.search_region_pose.orientation.w = 1.0
    request.search_region_size.x = request.search_region_size.y = 0.3
    request.search_region_size.z = 0.3
    request.max_tilt = math.radians(20.0)
    request.max_grasps = 5
    for name, value in fields.items():
        setattr(request, name, value)
    return request


def detect_request(points: Optional[np.ndarray] = None, frame: str = WORLD):
    """DetectBasket request on the synthetic basket scene (or ``points``)."""
    from bin_picking_interfaces.srv import DetectBasket
    return DetectBasket.Request(cloud=cloud_msg(detector_scene() if points is None else points,
                                                frame))


def with_cloud(request, cloud):
    """``request`` with its cloud replaced by ``cloud`` (a malformed layout)."""
    request.cloud = cloud
    return request


def malformed_clouds() -> Dict[str, Tuple[Callable[[], object], Tuple[str, ...]]]:
    """name -> (builder of a malformed PointCloud2, patterns its refusal must contain): the
    layouts :func:`bin_picking.ros_conversions.validate_cloud`, ``cloud_dtype`` and
    ``cloud_to_xyz`` refuse."""
    from sensor_msgs.msg import PointField

    def base():
        return cloud_msg(box_on_floor()[:100])

    def short_data():
        cloud = base()
        cloud.data = bytes(cloud.data)[:-1]
        return cloud

    def zero_point_step():
        cloud = base()
        cloud.point_step = 0
        return cloud

    def small_row_step():
        cloud = base()
        cloud.row_step = cloud.point_step * cloud.width - 1
        return cloud

    def field_past_point_step():
        cloud = base()
        cloud.fields[2].offset = cloud.point_step - 2
        return cloud

    def duplicate_field():
        cloud = base()
        cloud.fields = [cloud.fields[0], cloud.fields[0], cloud.fields[1], cloud.fields[2]]
        return cloud

    def missing_z():
        cloud = base()
        cloud.fields = cloud.fields[:2]
        return cloud

    def integer_x():
        cloud = base()
        cloud.fields[0].datatype = PointField.INT32
        return cloud

    def unknown_datatype():
        cloud = base()
        cloud.fields[1].datatype = 99
        return cloud

    def data_without_points():
        cloud = base()
        cloud.width = 0
        return cloud

    return {
        'short_data': (short_data, (r'data has \d+ bytes', r'row_step x\s+height')),
        'zero_point_step': (zero_point_step, (r'point_step is 0',)),
        'small_row_step': (small_row_step, (r'row_step \d+ is smaller',)),
        'field_past_point_step': (field_past_point_step, (r"field 'z'", r'point_step')),
        'duplicate_field': (duplicate_field, (r"'x' twice",)),
        'missing_z': (missing_z, (r'no z field',)),
        'integer_x': (integer_x, (r"\['x'\]", r'FLOAT32')),
        'unknown_datatype': (unknown_datatype, (r"'y'", r'FLOAT32|datatype')),
        'data_without_points': (data_without_points, (r'data bytes but width',)),
    }


# ---------------------------------------------------------------------------------------------
# the cases
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class HostileCase:
    """One hostile input for one node (see the module docstring).

    ``build(context)`` returns the request (or goal); ``bound``: s within which the answer
    must come; ``words``: patterns that must all be in the message; ``expect_success``:
    False (refused), or None when serving the input is fine too (then ``check`` decides);
    ``long``: only in ``bench robustness``, not in the default tests;
    ``scene_unchanged``: a refused driver reset must leave the scene as it was;
    ``concurrent``: send that many copies at once from as many clients.
    """

    name: str
    target: str
    issue: str
    description: str
    build: Callable[['CorpusContext'], object]
    bound: float
    words: Tuple[str, ...] = ()
    expect_success: Optional[bool] = False
    long: bool = False
    scene_unchanged: bool = False
    concurrent: int = 0
    check: Optional[Callable[['CorpusContext', object], List[str]]] = None


@dataclass
class CorpusContext:
    """What the cases need: the client, a scratch folder (object sets written there) and
    the output of each node process (its log, for the executive's goal refusals)."""

    client: object                          # node_graph.GraphClient
    workspace: Path
    node_output: Callable[[str], str]       # node name -> everything it printed


def _planner_cases(planner: str) -> List[HostileCase]:
    p = planner
    nan, inf = float('nan'), float('inf')

    def req(**fields):
        return lambda context: plan_request(**fields)

    cases = [
        HostileCase(f'{p}/flat_plane', p, '12.1', '20k points of a flat plane at z = 0: no '
                    'grasp, and the next good request is still served',
                    lambda c: plan_request(flat_plane()), 20.0,
                    (r'no grasp|flat|plane|nothing',)),
        HostileCase(f'{p}/frame_camera_optical', p, '12.5', 'cloud in camera_optical',
                    lambda c: plan_request(frame='camera_optical'), 10.0, (r'camera_optical',)),
        HostileCase(f'{p}/frame_empty', p, '12.5', 'cloud with an empty frame_id',
                    lambda c: plan_request(frame=''), 10.0,
                    (r'frame', r"empty|''|\"\"|no frame|not set|missing|unset|blank")),
        HostileCase(f'{p}/frame_unknown', p, '12.5', 'cloud in an unknown frame',
                    lambda c: plan_request(frame='mars_base'), 10.0, (r'mars_base',)),
        HostileCase(f'{p}/basket_other_frame', p, '12.5', 'basket in another frame than the '
                    'cloud', lambda c: plan_request(has_basket=True,
                                                    basket=basket_msg('camera_optical')),
                    10.0, (r'camera_optical', r'world')),
        HostileCase(f'{p}/identical_points', p, '12.6', '5000 copies of one point',
                    lambda c: plan_request(np.tile(np.float32([[0.1, 0.0, 0.05]]),
                                                   (5000, 1))), 10.0, (IDENTICAL,)),
        HostileCase(f'{p}/micrometre_scale', p, '12.6', 'the box scene scaled to micrometres',
                    lambda c: plan_request(box_on_floor() * 1e-6), 10.0, (TOO_SMALL,)),
        HostileCase(f'{p}/huge_coordinates', p, '12.6', 'points at +-3e38 m',
                    lambda c: _whole_cloud(plan_request(np.random.default_rng(4).choice(
                        [-3e38, 3e38], size=(2000, 3)).astype(np.float32))), 10.0,
                    (TOO_LARGE,)),
        HostileCase(f'{p}/bigendian_flag', p, '12.6', 'is_bigendian on little-endian data',
                    lambda c: _whole_cloud(_bigendian(plan_request())), 10.0, (BYTE_ORDER,)),
        HostileCase(f'{p}/time_budget_negative', p, '12.7', 'time budget -1 s',
                    req(time_budget=-1.0), 10.0, (r'time.?budget',)),
        HostileCase(f'{p}/time_budget_nan', p, '12.7', 'time budget NaN',
                    req(time_budget=nan), 10.0, (r'time.?budget',)),
        HostileCase(f'{p}/time_budget_inf', p, '12.7', 'time budget inf',
                    req(time_budget=inf), 10.0, (r'time.?budget',)),
        HostileCase(f'{p}/opening_negative', p, '12.7', 'gripper opening -1 m',
                    req(gripper_opening=-1.0), 10.0, (r'opening',)),
        HostileCase(f'{p}/opening_nan', p, '12.7', 'gripper opening NaN',
                    req(gripper_opening=nan), 10.0, (r'opening',)),
        HostileCase(f'{p}/opening_10m', p, '12.7', 'gripper opening 10 m (wider than the hand)',
                    req(gripper_opening=10.0), 10.0, (r'opening',)),
        HostileCase(f'{p}/max_tilt_nan', p, '12.7', 'max tilt NaN',
                    req(max_tilt=nan), 10.0, (r'tilt',)),
        HostileCase(f'{p}/basket_wall_1e6', p, '12.4', 'basket wall height 1e6 m',
                    lambda c: plan_request(has_basket=True, basket=basket_msg(wall_height=1e6)),
                    10.0, (r'basket|wall', r'wall|height|size|large|limit|bound|range')),
        HostileCase(f'{p}/concurrent_16', p, '12.3', '16 clients at once, 2 s budget each: '
                    'each served or refused as busy within its budget (+3 s)',
                    lambda c: plan_request(time_budget=2.0), 5.0, (r'busy',),
                    expect_success=None, long=True, concurrent=16),
        HostileCase(f'{p}/points_3M_budget_3s', p, '12.4', '3 million points against a 3 s '
                    'time budget: answered within the budget (+2 s for the transport)',
                    lambda c: plan_request(big_pile(3_000_000), time_budget=3.0), 5.0,
                    expect_success=None, long=True),
        HostileCase(f'{p}/concurrent_16_after_3M', p, '12.3', 'the same 16 clients right '
                    'after the 3M-point request: none lost',
                    lambda c: plan_request(time_budget=2.0), 5.0, (r'busy',),
                    expect_success=None, long=True, concurrent=16),
    ]
    for name, (builder, words) in malformed_clouds().items():
        cases.append(HostileCase(f'{p}/cloud_{name}', p, 'conversions',
                                 f'malformed PointCloud2: {name}',
                                 lambda c, b=builder: with_cloud(plan_request(), b()), 10.0,
                                 words))
    return cases


def _whole_cloud(request):
    """``request`` with a zero search region (the whole cloud: its extent decides)."""
    request.search_region_size.x = request.search_region_size.y = 0.0
    request.search_region_size.z = 0.0
    return request


def _bigendian(request):
    request.cloud.is_bigendian = True
    return request


def _detector_cases() -> List[HostileCase]:
    d = 'detector'
    cases = [
        HostileCase('detector/millimetres', d, '12.4', 'the scene cloud in millimetres',
                    lambda c: detect_request(detector_scene() * 1000.0), 10.0,
                    (r'millimet|units|metres|large|extent|size|scale|limit',)),
        HostileCase('detector/frame_camera_optical', d, '12.5', 'cloud in camera_optical',
                    lambda c: detect_request(frame='camera_optical'), 10.0,
                    (r'camera_optical',)),
        HostileCase('detector/frame_empty', d, '12.5', 'cloud with an empty frame_id',
                    lambda c: detect_request(frame=''), 10.0,
                    (r'frame', r"empty|''|\"\"|no frame|not set|missing|unset|blank")),
        HostileCase('detector/frame_unknown', d, '12.5', 'cloud in an unknown frame',
                    lambda c: detect_request(frame='mars_base'), 10.0, (r'mars_base',)),
        HostileCase('detector/identical_points', d, '12.6', '5000 copies of one point',
                    lambda c: detect_request(np.tile(np.float32([[0.5, 0.0, 0.1]]),
                                                     (5000, 1))), 10.0, (IDENTICAL,)),
        HostileCase('detector/flat_plane', d, '12.6', 'a flat plane only',
                    lambda c: detect_request(flat_plane(40000, 0.5)), 10.0,
                    (r'no basket|flat|plane|table',)),
        HostileCase('detector/micrometre_scale', d, '12.6', 'the scene in micrometres',
                    lambda c: detect_request(detector_scene() * 1e-6), 10.0, (TOO_SMALL,)),
        HostileCase('detector/huge_coordinates', d, '12.6', 'points at +-3e38 m',
                    lambda c: detect_request(np.random.default_rng(4).choice(
                        [-3e38, 3e38], size=(2000, 3)).astype(np.float32)), 10.0,
                    (TOO_LARGE,)),
        HostileCase('detector/bigendian_flag', d, '12.6', 'is_bigendian on little-endian data',
                    lambda c: _bigendian(detect_request()), 10.0, (BYTE_ORDER,)),
    ]
    for name, (builder, words) in malformed_clouds().items():
        cases.append(HostileCase(f'detector/cloud_{name}', d, 'conversions',
                                 f'malformed PointCloud2: {name}',
                                 lambda c, b=builder: with_cloud(detect_request(), b()), 10.0,
                                 words))
    return cases


# --- the driver ------------------------------------------------------------------------------
def reset_request(**fields):
    """ResetScene request (seed 5, the driver's object count and set unless given)."""
    from bin_picking_interfaces.srv import ResetScene
    request = ResetScene.Request(seed=5, object_count=-1)
    for name, value in fields.items():
        setattr(request, name, value)
    return request


def broken_urdf_folder(context: CorpusContext) -> str:
    """A folder with one URDF whose mesh file does not exist (``nope.obj``)."""
    folder = context.workspace / 'missing_mesh_set'
    folder.mkdir(parents=True, exist_ok=True)
    (folder / 'broken.urdf').write_text(
        '<?xml version="1.0"?>\n<robot name="broken">\n  <link name="base">\n'
        '    <inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" '
        'iyz="0" izz="1e-4"/></inertial>\n'
        '    <visual><geometry><mesh filename="nope.obj"/></geometry></visual>\n'
        '    <collision><geometry><mesh filename="nope.obj"/></geometry></collision>\n'
        '  </link>\n</robot>\n')
    return str(folder)


def garbage_obj_folder(context: CorpusContext) -> str:
    """A folder with one ``.obj`` file that holds no mesh."""
    folder = context.workspace / 'garbage_obj_set'
    folder.mkdir(parents=True, exist_ok=True)
    (folder / 'garbage.obj').write_text('this is not a mesh\n')
    return str(folder)


def placement_reported(requested: int) -> Callable[[CorpusContext, object], List[str]]:
    """Check of a crowded reset of ``requested`` objects: it may succeed only when every
    object it names lies in the basket (ground truth) and, when that is fewer than asked
    for, the message says how many of them and that the others fell outside; a refusal
    must say where the objects went."""
    def check(context: CorpusContext, reply) -> List[str]:
        problems = _placement_problems(context, reply)
        if reply.success and len(reply.object_names) < requested and not (
                re.search(rf'\b{len(reply.object_names)} of {requested}\b', reply.message)
                and re.search(r'outside|fell', reply.message, re.I)):
            problems.append(f'{len(reply.object_names)} of {requested} objects placed, yet the '
                            f'message does not say so: {reply.message!r}')
        return problems
    return check


def _placement_problems(context: CorpusContext, reply) -> List[str]:
    from bin_picking_interfaces.srv import SceneState
    if not reply.success:
        if not re.search(r'basket', reply.message, re.I) or not re.search(
                r'outside|fell|out of|only \d+', reply.message, re.I):
            return [f'the refusal does not say where the objects went: {reply.message!r}']
        return []
    state, _ = context.client.call(SceneState, '/robot_driver/scene_state',
                                   SceneState.Request(), 30.0)
    if state is None:
        return ['scene_state did not answer after the reset']
    if state.objects_in_basket != len(reply.object_names):
        return [f'reset reported success with {len(reply.object_names)} objects, yet '
                f'{state.objects_in_basket} of {len(state.objects)} are in the basket '
                f'(message {reply.message!r})']
    return []


def _driver_cases() -> List[HostileCase]:
    from bin_picking_interfaces.msg import Basket
    r = 'driver'
    object_set_words = (r'object.?set|folder', r'urdf|obj')

    def tiny_basket(context):
        basket = Basket(inner_length=0.05, inner_width=0.05, wall_height=0.08,
                        wall_thickness=0.01)
        basket.header.frame_id = WORLD
        basket.pose.position.x, basket.pose.position.z = 0.55, 0.0
        basket.pose.orientation.w = 1.0
        return reset_request(object_count=5, object_set='primitives', override_basket=True,
                             basket=basket)

    return [
        HostileCase('driver/object_set_root', r, '12.8', 'object_set "/": one folder, '
                    'no disk scan', lambda c: reset_request(object_set='/'), 3.0,
                    object_set_words, scene_unchanged=True),
        HostileCase('driver/object_set_home', r, '12.8', 'object_set "~" (home folder)',
                    lambda c: reset_request(object_set='~'), 3.0, object_set_words,
                    scene_unchanged=True),
        HostileCase('driver/urdf_missing_mesh', r, '12.2', 'a folder whose URDF names a '
                    'missing mesh: refused naming both files, the scene unchanged',
                    lambda c: reset_request(object_set=broken_urdf_folder(c), object_count=2),
                    20.0, (r'broken\.urdf', r'nope\.obj'), scene_unchanged=True),
        HostileCase('driver/obj_not_a_mesh', r, '12.2', 'a folder whose OBJ is no mesh',
                    lambda c: reset_request(object_set=garbage_obj_folder(c), object_count=2),
                    20.0, (r'garbage\.obj',), scene_unchanged=True),
        HostileCase('driver/objects_60', r, '12.9', '60 objects of the default set: what '
                    'is reported placed is in the basket, or the reset is refused',
                    lambda c: reset_request(object_count=60, object_set='default'), 300.0,
                    expect_success=None, long=True, scene_unchanged=True,
                    check=placement_reported(60)),
        HostileCase('driver/basket_5cm_5_objects', r, '12.9', 'a 5 cm basket and 5 objects',
                    tiny_basket, 60.0, expect_success=None, scene_unchanged=True,
                    check=placement_reported(5)),
    ]


# --- the executive ---------------------------------------------------------------------------
def goal(**fields):
    """EmptyBasket goal (planner locomo, one attempt) with ``fields`` overridden."""
    from bin_picking_interfaces.action import EmptyBasket
    values = dict(planner='locomo', fallback=EmptyBasket.Goal.FALLBACK_FORBID, max_attempts=1)
    values.update(fields)
    return EmptyBasket.Goal(**values)


def _executive_cases() -> List[HostileCase]:
    e = 'executive'
    return [
        HostileCase('executive/planner_foo', e, '12.11', 'goal with planner "foo": rejected '
                    'at goal time, the log names it', lambda c: goal(planner='foo'), 10.0,
                    (r'foo',)),
        HostileCase('executive/time_limit_nan', e, '12.11', 'goal with time limit NaN',
                    lambda c: goal(time_limit=float('nan')), 10.0, (r'time.?limit',)),
        HostileCase('executive/time_limit_negative', e, '12.11', 'goal with time limit -1 s',
                    lambda c: goal(time_limit=-1.0), 10.0, (r'time.?limit',)),
        HostileCase('executive/time_limit_inf', e, '12.11', 'goal with time limit inf',
                    lambda c: goal(time_limit=float('inf')), 10.0, (r'time.?limit',)),
    ]


def all_cases() -> List[HostileCase]:
    """Every case of the corpus, cheap and long."""
    cases = _planner_cases('haf') + _planner_cases('locomo') + _detector_cases() \
        + _driver_cases() + _executive_cases()
    names = [c.name for c in cases]
    assert len(names) == len(set(names)), 'case names must be unique'
    return cases


def default_cases() -> List[HostileCase]:
    """The cheap cases (for the default test run)."""
    return [c for c in all_cases() if not c.long]


# ---------------------------------------------------------------------------------------------
# running a case
# ---------------------------------------------------------------------------------------------
@dataclass
class CaseResult:
    """The verdict on one case (JSON-ready)."""

    name: str
    target: str
    issue: str
    description: str
    bound_s: float
    reply_s: float
    answered: bool
    success: Optional[bool]
    message: str
    passed: bool
    problems: List[str] = field(default_factory=list)
    follow_up_ok: bool = False
    follow_up_s: float = 0.0
    follow_up_message: str = ''
    long: bool = False
    replies: List[Dict] = field(default_factory=list)   # concurrent cases: every reply

    def describe(self) -> str:
        """One paragraph for a failed assertion."""
        return (f'{self.name} ({self.description}; issue {self.issue}): '
                + '; '.join(self.problems)
                + f' | reply after {self.reply_s:.2f} s (bound {self.bound_s:.1f} s), '
                f'success={self.success}, message={self.message!r}')


def _service_type(kind: str):
    import bin_picking_interfaces.srv as srv
    return getattr(srv, kind)


def _message_problems(case: HostileCase, message: str) -> List[str]:
    problems = []
    for pattern in case.words:
        if not re.search(pattern, message, re.I):
            problems.append(f'the message does not match {pattern!r}')
    for pattern in FORBIDDEN:
        if re.search(pattern, message):
            problems.append(f'the message contains {pattern!r}, not a reason')
    if not message.strip():
        problems.append('the message is empty')
    return problems


def scene_snapshot(client) -> Optional[List[Tuple]]:
    """(name, in_basket, x, y, z, qx, qy, qz, qw) of every object (driver ground truth)."""
    from bin_picking_interfaces.srv import SceneState
    state, _ = client.call(SceneState, '/robot_driver/scene_state', SceneState.Request(), 30.0)
    if state is None or not state.success:
        return None
    return [(o.name, bool(o.in_basket), o.pose.position.x, o.pose.position.y,
             o.pose.position.z, o.pose.orientation.x, o.pose.orientation.y,
             o.pose.orientation.z, o.pose.orientation.w) for o in state.objects]


def same_scene(before: Sequence[Tuple], after: Sequence[Tuple], tolerance: float = 1e-6
               ) -> bool:
    """True when both snapshots name the same objects at the same poses."""
    if len(before) != len(after):
        return False
    for a, b in zip(before, after):
        if a[:2] != b[:2] or max(abs(x - y) for x, y in zip(a[2:], b[2:])) > tolerance:
            return False
    return True


def follow_up(context: CorpusContext, target: str) -> Tuple[bool, float, str]:
    """(served, seconds, message) of a good request to ``target`` after a hostile one."""
    client = context.client
    if target in PLANNERS:
        name, kind = SERVICES[target]
        reply, seconds = client.call(_service_type(kind), name, plan_request(),
                                     GOOD_FOLLOW_UP_BOUND)
        if reply is None:
            return False, seconds, 'no reply'
        ok = bool(reply.success and len(reply.grasps) > 0)
        return ok, seconds, reply.message
    if target == 'detector':
        name, kind = SERVICES[target]
        reply, seconds = client.call(_service_type(kind), name, detect_request(),
                                     GOOD_FOLLOW_UP_BOUND)
        if reply is None:
            return False, seconds, 'no reply'
        return bool(reply.success and reply.basket_found), seconds, reply.message
    if target == 'driver':
        name, kind = SERVICES[target]
        reply, seconds = client.call(_service_type(kind), name,
                                     reset_request(seed=3, object_count=2, object_set='cube'),
                                     GOOD_FOLLOW_UP_BOUND)
        if reply is None:
            return False, seconds, 'no reply'
        ok = bool(reply.success and len(reply.object_names) == 2)
        if ok:
            snapshot = scene_snapshot(client)
            ok = snapshot is not None and sum(o[1] for o in snapshot) == 2
        return ok, seconds, reply.message
    if target == 'executive':
        accepted, status, result, seconds = client.send_goal(
            goal(planner='locomo', max_attempts=1), GOOD_FOLLOW_UP_BOUND, cancel=True,
            result_timeout=GOOD_FOLLOW_UP_BOUND)
        if not accepted:
            return False, seconds, 'a valid goal was not accepted'
        if status is None:
            return False, seconds, 'the canceled valid goal never ended'
        return True, seconds, f'valid goal accepted and canceled ({result.stop_reason})'
    raise ValueError(f'unknown target {target!r}')


def run_case(context: CorpusContext, case: HostileCase) -> CaseResult:
    """Send ``case`` to its node, judge the answer, then send a good request."""
    client = context.client
    result = CaseResult(case.name, case.target, case.issue, case.description, case.bound,
                        0.0, False, None, '', False, long=case.long)
    before = scene_snapshot(client) if case.scene_unchanged else None
    request = case.build(context)
    node = NODE_OF_TARGET[case.target]
    log_start = len(context.node_output(node))
    timeout = max(case.bound * 3.0, case.bound + 30.0)   # wait past the bound, to report
    if case.target == 'executive':
        # an accepted invalid goal is canceled at once (a failure either way)
        accepted, _, _, seconds = client.send_goal(request, timeout, cancel=True,
                                                   result_timeout=30.0)
        client.spin_for(0.3)   # the refusal's log line
        result.reply_s, result.answered = seconds, accepted is not None
        result.success = accepted
        result.message = context.node_output(node)[log_start:].strip()[-600:]
        if accepted:
            result.problems.append('the invalid goal was accepted')
    elif case.concurrent:
        name, kind = SERVICES[case.target]
        replies = client.call_many(_service_type(kind), name,
                                   [case.build(context) for _ in range(case.concurrent)],
                                   timeout)
        result.answered = all(reply is not None for reply, _ in replies)
        result.reply_s = max(seconds for _, seconds in replies)
        result.success = all(reply is not None and reply.success for reply, _ in replies)
        result.replies = [dict(seconds=round(s, 3), success=None if r is None else r.success,
                               message='' if r is None else r.message) for r, s in replies]
        served = sum(1 for r, _ in replies if r is not None and r.success)
        busy = sum(1 for r, _ in replies if r is not None and not r.success)
        result.message = f'{served} served, {busy} refused, ' \
            f'{sum(1 for r, _ in replies if r is None)} unanswered'
        for index, (reply, seconds) in enumerate(replies):
            if reply is None:
                result.problems.append(f'request {index} was not answered within '
                                       f'{timeout:.0f} s')
            elif seconds > case.bound:
                result.problems.append(f'request {index} answered after {seconds:.2f} s')
            elif not reply.success:
                result.problems += [f'request {index}: {p}'
                                    for p in _message_problems(case, reply.message)]
    else:
        name, kind = SERVICES[case.target]
        reply, seconds = client.call(_service_type(kind), name, request, timeout)
        result.reply_s, result.answered = seconds, reply is not None
        if reply is not None:
            result.success, result.message = bool(reply.success), reply.message
            if reply.success and hasattr(reply, 'grasps') and case.expect_success is False:
                result.problems.append(f'success with {len(reply.grasps)} grasps')
            elif not reply.success:
                result.problems += _message_problems(case, reply.message)
            if case.check is not None:
                result.problems += case.check(context, reply)
    if not result.answered:
        result.problems.insert(0, f'no answer within {timeout:.0f} s')
    elif result.reply_s > case.bound:
        result.problems.insert(0, f'answered after {result.reply_s:.2f} s, bound '
                                  f'{case.bound:.1f} s')
    if case.expect_success is False and result.success:
        if not any(p.startswith('success') or 'accepted' in p for p in result.problems):
            result.problems.append('success=true where a refusal was due')
    if case.scene_unchanged and result.success is False:
        after = scene_snapshot(client)
        if before is None or after is None:
            result.problems.append('scene_state did not answer around the case')
        elif not same_scene(before, after):
            result.problems.append(f'the refused reset changed the scene ({len(before)} '
                                   f'objects before, {len(after)} after)')
    result.follow_up_ok, result.follow_up_s, result.follow_up_message = follow_up(
        context, case.target)
    if not result.follow_up_ok:
        result.problems.append(f'the good request afterwards was not served: '
                               f'{result.follow_up_message!r}')
    result.passed = not result.problems
    return result


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------
def configure(parser: argparse.ArgumentParser, command_name: str) -> None:
    """Options of ``bin-picking bench robustness``."""
    parser.description = ('the hostile-input corpus of issue 12 against the five node '
                          'processes (started here), long cases included')
    parser.add_argument('--json', default='', metavar='FILE',
                        help='write every case with its reply time, success flag, message '
                             'and verdict to FILE')
    parser.add_argument('--only', default='', metavar='REGEX',
                        help='run only the cases whose name matches REGEX')
    parser.add_argument('--no-long', action='store_true',
                        help='leave out the long cases (3M points, 16 clients)')
    parser.add_argument('--run-dir', default='', help='folder for the node logs '
                        '(default: a new temporary folder)')


def _targets_needed(cases: Sequence[HostileCase]) -> List[str]:
    wanted = {NODE_OF_TARGET[c.target] for c in cases}
    if 'executive' in wanted:   # its valid goals run through the whole graph
        wanted |= {'robot_driver', 'basket_detector', 'locomo_grasp_planner'}
    if 'robot_driver' not in wanted and any(c.scene_unchanged for c in cases):
        wanted.add('robot_driver')
    from bin_picking.benchmarks.node_graph import NODE_NAMES
    return [name for name in NODE_NAMES if name in wanted]


def run(args: argparse.Namespace) -> int:
    """Start the nodes, run the cases, print a table, write the JSON; 0 when all pass."""
    from bin_picking.benchmarks.node_graph import GraphClient, NodeGraph
    from bin_picking.benchmarks.summaries import machine_description
    cases = [c for c in all_cases() if (not args.no_long or not c.long)
             and (not args.only or re.search(args.only, c.name))]
    if not cases:
        print('bench robustness: no case matches', file=sys.stderr)
        return 2
    workspace = Path(tempfile.mkdtemp(prefix='bin_picking_corpus_'))
    started = time.time()
    results: List[CaseResult] = []
    with NodeGraph(args.run_dir) as graph:
        nodes = _targets_needed(cases)
        for name in nodes:
            parameters = [f'log_directory:={graph.run_dir / "runs"}'] \
                if name == 'executive' else []
            graph.start(name, parameters)
        print(f'bench robustness: ROS_DOMAIN_ID {graph.domain_id}, logs in {graph.run_dir}',
              file=sys.stderr)
        with GraphClient('bin_picking_corpus_client') as client:
            missing = client.wait_for_nodes(graph, nodes, 180.0)
            if missing:
                print(f'bench robustness: nodes not up: {missing}', file=sys.stderr)
                return 3
            client.wait_for_services([(name, _service_type(kind)) for target, (name, kind)
                                      in SERVICES.items() if NODE_OF_TARGET[target] in nodes],
                                     60.0)
            context = CorpusContext(client, workspace, graph.output)
            # the cheap cases first; each long one from a client of its own (a 36 MB request
            # that times out must not hold up the requests of the cases after it)
            for case in sorted(cases, key=lambda c: c.long):
                if case.long:
                    with GraphClient('bin_picking_corpus_long_client') as own:
                        result = run_case(CorpusContext(own, workspace, graph.output), case)
                else:
                    result = run_case(context, case)
                results.append(result)
                verdict = 'pass' if result.passed else 'FAIL'
                print(f'{verdict} {result.reply_s:7.2f} s  {case.name}: '
                      f'{result.message[:110]!r}'
                      + ('' if result.passed else f'  <- {"; ".join(result.problems)[:300]}'),
                      flush=True)
        dead = graph.dead_nodes()
    passed = sum(r.passed for r in results)
    print(f'bench robustness: {passed}/{len(results)} cases passed, '
          f'{sum(r.answered for r in results)}/{len(results)} answered, '
          f'{time.time() - started:.0f} s' + (f'; nodes that died: {dead}' if dead else ''))
    if args.json:
        report = dict(command='bin-picking ' + ' '.join(sys.argv[1:]),
                      started_utc=time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime(started)),
                      machine=machine_description(), cases_passed=passed,
                      cases_answered=sum(r.answered for r in results), cases=len(results),
                      nodes_died=dead, results=[asdict(r) for r in results])
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=1))
        print(f'wrote {args.json}')
    return 0 if passed == len(results) and not dead else 1
