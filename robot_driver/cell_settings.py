"""Settings of the simulated cell (node ``robot_driver``) and what is derived from them.

:class:`CellSettings` holds every tunable (defaults in ``config/robot_driver.yaml``);
:func:`hand_of` and :func:`basket_of` turn them into the hand geometry and the basket model
the cell builds. Fixed dimensions of the world (table, floor, park position) are constants
here. Pure module (numpy, no pybullet, no rclpy). World frame: z up, metres, radians.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Tuple

import numpy as np

from bin_picking.basket_model import BasketModel
from bin_picking.hand_geometry import HandGeometry, hand_profile
from bin_picking.settings import load_settings, setting, SettingsError
from bin_picking.transforms import make_transform, rot_x, rot_y, rot_z

NODE_NAME = 'robot_driver'
TABLE_SIZE = (1.6, 1.6, 0.05)          # m, the table box (its top at table_height)
TABLE_CENTRE_XY = (0.5, 0.0)
FLOOR_BELOW_TABLE = 0.75               # m
PARK_POSITION = (0.0, -1.2, 1.5)       # m, floating hand out of every camera's view


@dataclass(frozen=True)
class CellSettings:
    """Every tunable of the simulated cell (node ``robot_driver``); defaults in
    ``config/robot_driver.yaml``. SI units: m, rad, s, N, kg."""

    frame_id: str = setting('frame of published clouds and poses (the world frame)')
    gui: bool = setting('open the pybullet GUI (needs a display)')
    renderer: str = setting('depth renderer', choices=('auto', 'egl', 'tiny'))
    time_step: float = setting('physics time step, s', 1e-4, 0.02)
    solver_iterations: int = setting('constraint solver iterations per step', 1, 500)
    floating_hand: bool = setting('true: the hand alone, no arm (fast data generation)')
    hand_profile: str = setting('hand profile', choices=('pg70', 'sensorhand'))
    hand_max_opening: float = setting('stroke override, m (0 = profile)', 0.0, 0.3)
    hand_finger_length: float = setting('finger length override, m (0 = profile)', 0.0, 0.3)
    hand_finger_width: float = setting('finger width override, m (0 = profile)', 0.0, 0.1)
    hand_finger_thickness: float = setting('finger thickness override, m (0 = profile)',
                                           0.0, 0.1)
    hand_pad_length: float = setting('pad length override, m (0 = profile)', 0.0, 0.2)
    hand_grip_force: float = setting('grip force per finger override, N (0 = profile)',
                                     0.0, 500.0)
    hand_friction: float = setting('pad friction coefficient override (0 = profile)', 0.0, 5.0)
    table_height: float = setting('z of the table top in the world frame, m', -1.0, 1.0)
    table_top: bool = setting('true: no basket, the objects lie on the table')
    basket_position: Tuple[float, ...] = setting('x, y of the basket inner floor centre, m',
                                                 -2.0, 2.0, size=2)
    basket_yaw: float = setting('basket rotation about world z, rad', -np.pi, np.pi)
    basket_tilt: Tuple[float, ...] = setting('basket roll and pitch, rad', -0.2, 0.2, size=2)
    basket_inner_length: float = setting('basket inner length (x), m', 0.05, 1.5)
    basket_inner_width: float = setting('basket inner width (y), m', 0.05, 1.5)
    basket_wall_height: float = setting('basket wall height above the inner floor, m',
                                        0.005, 0.6)
    basket_wall_thickness: float = setting('basket wall thickness, m', 0.001, 0.1)
    basket_floor_thickness: float = setting('basket floor thickness, m', 0.001, 0.1)
    removed_objects_position: Tuple[float, ...] = setting(
        'x, y on the table where taken objects are put down, m', -3.0, 3.0, size=2)
    object_set: str = setting('object set: default, random_urdfs, primitives, cube, '
                              'household-train, household-eval (docs/objects.md) or a folder')
    object_count: int = setting('objects dropped into the basket', 1, 60)
    object_mass: float = setting('mass of objects loaded from OBJ files, kg', 0.001, 10.0)
    object_mesh_scale: float = setting('scale of objects loaded from OBJ files', 0.01, 100.0)
    drop_height: float = setting('height above the rim of the first dropped object, m',
                                 0.0, 1.0)
    drop_spacing: float = setting('extra drop height per further object, m', 0.0, 0.5)
    settle_max_steps: int = setting('most physics steps to let the pile settle', 0, 100000)
    settle_linear_speed: float = setting('pile settled below this speed, m/s', 0.0, 1.0)
    settle_angular_speed: float = setting('pile settled below this rate, rad/s', 0.0, 10.0)
    camera_profile: str = setting('primary camera profile', choices=('kinect', 'ensenso'))
    camera_width: int = setting('image width, px (0 = profile)', 0, 4096)
    camera_height: int = setting('image height, px (0 = profile)', 0, 4096)
    camera_position: Tuple[float, ...] = setting('primary camera position (world), m',
                                                 -5.0, 5.0, size=3)
    camera_target: Tuple[float, ...] = setting('point the primary camera looks at, m',
                                               -5.0, 5.0, size=3)
    camera_noise: bool = setting('apply the camera noise model')
    ensenso_views: int = setting('stitched views of the ensenso profile', 1, 12)
    ensenso_view_tilt: float = setting('tilt of the extra ensenso views from vertical, rad',
                                       0.0, 1.4)
    ensenso_view_distance: float = setting('distance of the extra ensenso views, m', 0.2, 3.0)
    second_camera: bool = setting('add a second kinect-like camera (stitched into clouds)')
    second_camera_position: Tuple[float, ...] = setting('second camera position, m',
                                                        -5.0, 5.0, size=3)
    second_camera_target: Tuple[float, ...] = setting('second camera target, m', -5.0, 5.0,
                                                      size=3)
    pre_grasp_distance: float = setting('default pre-grasp back-off along the approach, m',
                                        0.0, 0.5)
    approach_speed: float = setting('straight approach speed, m/s', 0.005, 2.0)
    lift_height: float = setting('lift after closing, m', 0.0, 0.6)
    lift_speed: float = setting('lift speed, m/s', 0.005, 2.0)
    hold_time: float = setting('hold after the lift before judging, s', 0.0, 30.0)
    held_lift_fraction: float = setting('lifted = rose by this fraction of lift_height',
                                        0.05, 1.0)
    collision_force: float = setting('contact force that stops an approach, N', 0.01, 1000.0)
    max_push_distance: float = setting('longest straight push of a recovery push request '
                                       '(ExecuteGrasp mode push), m', 0.01, 0.5)
    hand_drive_force: float = setting('floating-hand constraint force limit, N', 1.0, 10000.0)
    reach_position_tolerance: float = setting('reached-pose position tolerance, m',
                                              1e-5, 0.1)
    reach_orientation_tolerance: float = setting('reached-pose orientation tolerance, rad',
                                                 1e-4, 1.0)
    motion_velocity_scale: float = setting('fraction of the iiwa rated joint speeds used by '
                                           'planned motion', 0.05, 1.0)
    motion_acceleration_limit: float = setting('joint acceleration limit of planned motion, '
                                               'rad/s^2', 0.1, 20.0)
    motion_planning_time: float = setting('RRT-Connect time limit per joint-space segment, s',
                                          0.01, 30.0)
    motion_obstacle_margin: float = setting('clearance of the arm links from boxes in joint '
                                            'space, m', 0.0, 0.1)
    motion_cloud_resolution: float = setting('octree cell of the objects as obstacles, m',
                                             0.002, 0.05)
    motion_drop_off_position: Tuple[float, ...] = setting(
        'TCP position where carried objects are released (outside the basket), m', -2.0, 2.0,
        size=3)
    motion_seed: int = setting('random seed of the motion planner (IK starts, RRT)', 0, 2 ** 31)

    def check(self) -> None:
        """Rules across fields: each camera looks at a point other than its position, and
        the hand overrides make a valid hand (pads no longer than the fingers, ...)."""
        cameras = [('camera', self.camera_position, self.camera_target)]
        if self.second_camera:
            cameras.append(('second_camera', self.second_camera_position,
                            self.second_camera_target))
        for name, position, target in cameras:
            if float(np.linalg.norm(np.subtract(position, target))) < 1e-6:
                raise SettingsError(f'{name}_position and {name}_target coincide '
                                    f'({list(position)}): the camera has no direction')
        try:
            hand_of(self)
        except ValueError as error:
            raise SettingsError(f'the hand_* overrides do not make a valid '
                                f'{self.hand_profile} hand: {error}') from error


def load_cell_settings(**overrides) -> CellSettings:
    """CellSettings with the defaults of ``config/robot_driver.yaml`` and ``overrides``."""
    return load_settings(CellSettings, NODE_NAME, overrides)


def hand_of(settings: CellSettings) -> HandGeometry:
    """The HandGeometry of the settings' profile with its non-zero overrides applied."""
    overrides = {name: value for name, value in (
        ('max_opening', settings.hand_max_opening), ('finger_length', settings.hand_finger_length),
        ('finger_width', settings.hand_finger_width),
        ('finger_thickness', settings.hand_finger_thickness),
        ('pad_length', settings.hand_pad_length), ('grip_force', settings.hand_grip_force),
        ('finger_friction', settings.hand_friction)) if value > 0}
    return hand_profile(settings.hand_profile, **overrides)


def basket_of(settings: CellSettings) -> BasketModel:
    """The BasketModel the settings describe, its floor's lowest corner on the table."""
    rotation = rot_z(settings.basket_yaw) @ rot_y(settings.basket_tilt[1]) \
        @ rot_x(settings.basket_tilt[0])
    model = BasketModel(pose=make_transform(rotation, [0, 0, 0]),
                        inner_length=settings.basket_inner_length,
                        inner_width=settings.basket_inner_width,
                        wall_height=settings.basket_wall_height,
                        wall_thickness=settings.basket_wall_thickness,
                        floor_thickness=settings.basket_floor_thickness)
    lowest = min(float(np.min(box.corners()[:, 2])) for box in model.boxes())
    x, y = settings.basket_position[:2]
    pose = make_transform(rotation, [x, y, settings.table_height - lowest])
    return replace(model, pose=pose)
