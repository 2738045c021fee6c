"""The simulated bin-picking cell: arm, hand, depth cameras, basket and a pile of objects.

Pure module (pybullet + numpy, no rclpy), used by the ``robot_driver`` node, tests,
benchmarks and training-data generation. World frame: z up, origin at the arm base, metres.

Honest physics: a grasp succeeds only when the object is still held by the fingers'
friction after the lift and the hold; nothing is welded or teleported into the hand. The
robot itself (hand, arm) is placed kinematically at the pre-grasp pose after a collision
check there (standing in for a collision-free path planner); from there on it moves only by
motors and constraints: straight approach, force-limited closing, lift, hold.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace
from typing import Dict, List, Optional, Tuple

import numpy as np

from bin_picking.basket_model import BasketModel
from bin_picking.hand_geometry import HandGeometry, hand_profile
from bin_picking.settings import load_settings, setting
from bin_picking.transforms import is_rigid_transform, make_transform, matrix_to_quaternion
from bin_picking.transforms import quaternion_to_matrix, rot_x, rot_y, rot_z
from bin_picking.robot_driver import camera as cameras
from bin_picking.robot_driver.hand_body import HandBody
from bin_picking.robot_driver.object_sets import ObjectSource, resolve_object_set

NODE_NAME = 'robot_driver'
OUTCOMES = ('success', 'unreachable', 'collision_on_approach', 'empty_grasp', 'slipped',
            'multiple_objects')
TABLE_SIZE = (1.6, 1.6, 0.05)          # m, the table box (its top at table_height)
TABLE_CENTRE_XY = (0.5, 0.0)
FLOOR_BELOW_TABLE = 0.75               # m
PARK_POSITION = (0.0, -1.2, 1.5)       # m, floating hand out of every camera's view
_EGL_OWNER: Optional[int] = None       # id() of the cell rendering through the EGL plugin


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
                                                 -2.0, 2.0)
    basket_yaw: float = setting('basket rotation about world z, rad', -np.pi, np.pi)
    basket_tilt: Tuple[float, ...] = setting('basket roll and pitch, rad', -0.2, 0.2)
    basket_inner_length: float = setting('basket inner length (x), m', 0.05, 1.5)
    basket_inner_width: float = setting('basket inner width (y), m', 0.05, 1.5)
    basket_wall_height: float = setting('basket wall height above the inner floor, m',
                                        0.005, 0.6)
    basket_wall_thickness: float = setting('basket wall thickness, m', 0.001, 0.1)
    basket_floor_thickness: float = setting('basket floor thickness, m', 0.001, 0.1)
    removed_objects_position: Tuple[float, ...] = setting(
        'x, y on the table where taken objects are put down, m', -3.0, 3.0)
    object_set: str = setting('object set: default, random_urdfs, primitives, cube or a folder')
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
                                                 -5.0, 5.0)
    camera_target: Tuple[float, ...] = setting('point the primary camera looks at, m',
                                               -5.0, 5.0)
    camera_noise: bool = setting('apply the camera noise model')
    ensenso_views: int = setting('stitched views of the ensenso profile', 1, 12)
    ensenso_view_tilt: float = setting('tilt of the extra ensenso views from vertical, rad',
                                       0.0, 1.4)
    ensenso_view_distance: float = setting('distance of the extra ensenso views, m', 0.2, 3.0)
    second_camera: bool = setting('add a second kinect-like camera (stitched into clouds)')
    second_camera_position: Tuple[float, ...] = setting('second camera position, m', -5.0, 5.0)
    second_camera_target: Tuple[float, ...] = setting('second camera target, m', -5.0, 5.0)
    pre_grasp_distance: float = setting('default pre-grasp back-off along the approach, m',
                                        0.0, 0.5)
    approach_speed: float = setting('straight approach speed, m/s', 0.005, 2.0)
    lift_height: float = setting('lift after closing, m', 0.0, 0.6)
    lift_speed: float = setting('lift speed, m/s', 0.005, 2.0)
    hold_time: float = setting('hold after the lift before judging, s', 0.0, 30.0)
    held_lift_fraction: float = setting('lifted = rose by this fraction of lift_height',
                                        0.05, 1.0)
    collision_force: float = setting('contact force that stops an approach, N', 0.01, 1000.0)
    hand_drive_force: float = setting('floating-hand constraint force limit, N', 1.0, 10000.0)
    reach_position_tolerance: float = setting('reached-pose position tolerance, m',
                                              1e-5, 0.1)
    reach_orientation_tolerance: float = setting('reached-pose orientation tolerance, rad',
                                                 1e-4, 1.0)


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


@dataclass
class CaptureResult:
    """One capture: the cloud in the world frame plus ground truth for evaluation."""

    points: np.ndarray          # (N, 3) float32, world frame, NaN-free (noise applied)
    point_body_ids: np.ndarray  # (N,) int32 pybullet body id of each point's surface (-1 none)
    body_names: dict            # body id -> 'basket' | 'table' | 'floor' | 'hand' | 'arm' | name
    camera_pose: np.ndarray     # 4x4 world_T_optical of the primary camera
    intrinsics: np.ndarray      # 3x3 K of the primary camera, px
    width: int
    height: int
    depth_image: np.ndarray     # (H, W) float32 m, NaN for holes (primary camera)
    camera_names: List[str] = field(default_factory=list)   # the views stitched
    point_view_index: Optional[np.ndarray] = None            # (N,) int view of each point


@dataclass
class GraspOutcome:
    """The result of one grasp execution (or reachability check)."""

    outcome: str                # one of OUTCOMES
    reachable: bool
    held_objects: List[str]
    message: str
    duration: float             # s wall
    simulated_time: float = 0.0     # s of simulated time
    lifted_height: float = 0.0      # m, rise of the held object(s)
    final_opening: float = 0.0      # m, pad distance after closing
    removed_objects: List[str] = field(default_factory=list)
    touched_objects: List[str] = field(default_factory=list)  # what the fingers closed on,
    #                               or what the hand/arm hit during the approach


@dataclass
class ObjectTruth:
    """Ground truth of one object: name, pybullet body id, 4x4 world pose, in the basket."""

    name: str
    body_id: int
    pose: np.ndarray
    in_basket: bool
    removed: bool = False


@dataclass
class SceneState:
    """Ground truth of the scene (evaluation only)."""

    objects: List[ObjectTruth]
    objects_in_basket: int
    objects_removed: int
    basket: Optional[BasketModel]
    table_top: bool


@dataclass
class _CameraSpec:
    name: str
    profile: cameras.CameraProfile
    pose: np.ndarray
    width: int
    height: int


class SimCell:
    """A pybullet world with table, basket (or table top), objects, hand (and arm), cameras.

    Headless (DIRECT) unless ``settings.gui``. Use as a context manager or call close().
    """

    def __init__(self, settings: Optional[CellSettings] = None):
        import pybullet
        self.pb = pybullet
        self.settings = settings or load_cell_settings()
        self.hand: HandGeometry = hand_of(self.settings)
        if self.settings.gui and not (os.environ.get('DISPLAY')
                                      or os.environ.get('WAYLAND_DISPLAY')):
            raise ValueError('gui is true but there is no display (DISPLAY is not set); '
                             'run headless with gui false')
        self.client = pybullet.connect(pybullet.GUI if self.settings.gui else pybullet.DIRECT)
        if self.client < 0:
            raise RuntimeError('pybullet could not connect (the GUI needs a display)')
        self.renderer = self._load_renderer()
        self.object_sources_cache: Dict[str, List[ObjectSource]] = {}
        self.basket: Optional[BasketModel] = None
        self.table_top = self.settings.table_top
        self.camera_profile_name = self.settings.camera_profile
        self.camera_pose_override: Optional[np.ndarray] = None
        self.seed = 0
        self.capture_count = 0
        self.objects: Dict[int, str] = {}
        self.removed: Dict[int, bool] = {}
        self.arm = None
        self._ik_twin: Optional[Tuple[int, int]] = None
        self._build_world(self.settings.table_top, basket_of(self.settings))

    # --- context manager ----------------------------------------------------------------
    def __enter__(self) -> 'SimCell':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect from pybullet (idempotent); releases the EGL plugin if it owns it."""
        global _EGL_OWNER
        if self.client is not None and self.client >= 0:
            if _EGL_OWNER == id(self):
                _EGL_OWNER = None
            if self._ik_twin is not None:
                try:
                    self.pb.disconnect(physicsClientId=self._ik_twin[0])
                except Exception:  # already disconnected
                    pass
                self._ik_twin = None
            try:
                self.pb.disconnect(physicsClientId=self.client)
            except Exception:  # already disconnected
                pass
            self.client = None

    # --- world building -----------------------------------------------------------------
    def _load_renderer(self) -> int:
        """EGL (about 3x faster) for the first cell of a process, else the tiny renderer.

        pybullet's EGL plugin keeps one scene per process: two cells rendering through it
        see each other's objects, so only one live cell may own it (measured here).
        """
        global _EGL_OWNER
        pb = self.pb
        if self.settings.gui or self.settings.renderer == 'tiny':
            return pb.ER_BULLET_HARDWARE_OPENGL if self.settings.gui else pb.ER_TINY_RENDERER
        if _EGL_OWNER is not None:
            if self.settings.renderer == 'egl':
                raise RuntimeError('renderer egl requested but another SimCell of this '
                                   'process owns the EGL plugin (one per process)')
            return pb.ER_TINY_RENDERER
        try:
            import pkgutil
            egl = pkgutil.get_loader('eglRenderer')
            if egl is not None and pb.loadPlugin(egl.get_filename(), '_eglRendererPlugin',
                                                 physicsClientId=self.client) >= 0:
                _EGL_OWNER = id(self)
                return pb.ER_BULLET_HARDWARE_OPENGL
        except Exception:  # no EGL here: fall back to the software renderer
            pass
        if self.settings.renderer == 'egl':
            raise RuntimeError('renderer egl requested but the EGL plugin did not load')
        return pb.ER_TINY_RENDERER

    @property
    def renderer_name(self) -> str:
        """'egl', 'tiny' or 'gui': what renders this cell's depth images."""
        if self.settings.gui:
            return 'gui'
        return 'egl' if self.renderer == self.pb.ER_BULLET_HARDWARE_OPENGL else 'tiny'

    def _configure_physics(self) -> None:
        pb, c = self.pb, self.client
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setTimeStep(self.settings.time_step, physicsClientId=c)
        pb.setPhysicsEngineParameter(numSolverIterations=self.settings.solver_iterations,
                                     deterministicOverlappingPairs=1, physicsClientId=c)

    def _box_body(self, boxes, colour, mass: float = 0.0) -> int:
        pb, c = self.pb, self.client
        kwargs = dict(shapeTypes=[pb.GEOM_BOX] * len(boxes),
                      halfExtents=[list(b.half_extents) for b in boxes],
                      physicsClientId=c)
        positions = [list(b.centre) for b in boxes]
        orientations = [matrix_to_quaternion(np.asarray(b.rotation)).tolist() for b in boxes]
        collision = pb.createCollisionShapeArray(collisionFramePositions=positions,
                                                 collisionFrameOrientations=orientations,
                                                 **kwargs)
        visual = pb.createVisualShapeArray(visualFramePositions=positions,
                                           visualFrameOrientations=orientations,
                                           rgbaColors=[colour] * len(boxes), **kwargs)
        return pb.createMultiBody(baseMass=mass, baseCollisionShapeIndex=collision,
                                  baseVisualShapeIndex=visual, basePosition=[0, 0, 0],
                                  physicsClientId=c)

    def _build_world(self, table_top: bool, basket: Optional[BasketModel]) -> None:
        """Empty world: floor, table, basket (unless table top), hand, arm."""
        from bin_picking.hand_geometry import OrientedBox
        pb, c, s = self.pb, self.client, self.settings
        pb.resetSimulation(physicsClientId=c)
        self._configure_physics()
        if self.settings.gui:
            pb.configureDebugVisualizer(pb.COV_ENABLE_RENDERING, 0, physicsClientId=c)
        self.body_names: Dict[int, str] = {}
        half = np.array(TABLE_SIZE) / 2.0
        floor = OrientedBox('floor', (0.5, 0.0, s.table_height - FLOOR_BELOW_TABLE - 0.05),
                            (3.0, 3.0, 0.05))
        self.floor_id = self._box_body([floor], (0.55, 0.55, 0.5, 1.0))
        table = OrientedBox('table', (TABLE_CENTRE_XY[0], TABLE_CENTRE_XY[1],
                                      s.table_height - half[2]), tuple(half))
        self.table_id = self._box_body([table], (0.6, 0.45, 0.3, 1.0))
        self.body_names[self.floor_id] = 'floor'
        self.body_names[self.table_id] = 'table'
        self.table_top = table_top
        self.basket = None if table_top else basket
        self.basket_id = None
        if self.basket is not None:
            self.basket_id = self._box_body(self.basket.boxes(), (0.2, 0.45, 0.7, 1.0))
            self.body_names[self.basket_id] = 'basket'
        for body in (self.floor_id, self.table_id, self.basket_id):
            if body is not None:
                pb.changeDynamics(body, -1, lateralFriction=0.6, physicsClientId=c)
        park = make_transform(rot_x(np.pi), PARK_POSITION)
        self.hand_body = HandBody(pb, c, self.hand, park, self.hand.max_opening)
        self.body_names[self.hand_body.body] = 'hand'
        if s.floating_hand:
            self.hand_body.make_floating(s.hand_drive_force)
            if self.arm is not None:
                self.arm.close()
            self.arm = None
        else:
            from bin_picking.robot_driver.arm import IiwaArm, make_twin
            if self._ik_twin is None:      # kept across resets: IK never touches the scene
                self._ik_twin = make_twin(pb)
            self.arm = IiwaArm(pb, c, self.hand_body, s, twin=self._ik_twin)
            self.arm.shared_twin = True
            self.body_names[self.arm.body] = 'arm'
        self.robot_bodies = {self.hand_body.body} | ({self.arm.body} if self.arm else set())
        self.objects = {}
        self.removed = {}
        self.removed_count = 0
        if self.settings.gui:
            pb.configureDebugVisualizer(pb.COV_ENABLE_RENDERING, 1, physicsClientId=c)

    def _sources(self, object_set: str) -> List[ObjectSource]:
        if object_set not in self.object_sources_cache:
            self.object_sources_cache[object_set] = resolve_object_set(object_set)
        return self.object_sources_cache[object_set]

    def _load_object(self, source: ObjectSource, position, orientation) -> int:
        pb, c = self.pb, self.client
        if source.kind == 'urdf':
            flags = pb.URDF_USE_INERTIA_FROM_FILE if source.inertia_from_file else 0
            return pb.loadURDF(source.path, position, orientation, flags=flags,
                               physicsClientId=c)
        scale = [self.settings.object_mesh_scale] * 3
        collision = pb.createCollisionShape(pb.GEOM_MESH, fileName=source.path, meshScale=scale,
                                            physicsClientId=c)
        visual = pb.createVisualShape(pb.GEOM_MESH, fileName=source.path, meshScale=scale,
                                      physicsClientId=c)
        if collision < 0:
            raise ValueError(f'cannot load mesh {source.path}')
        body = pb.createMultiBody(baseMass=self.settings.object_mass,
                                  baseCollisionShapeIndex=collision,
                                  baseVisualShapeIndex=visual, basePosition=position,
                                  baseOrientation=orientation, physicsClientId=c)
        pb.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=c)
        return body

    # --- reset ----------------------------------------------------------------------------
    def reset(self, seed: int, object_count: Optional[int] = None,
              object_set: Optional[str] = None, basket: Optional[BasketModel] = None,
              table_top: Optional[bool] = None, camera_profile: Optional[str] = None,
              camera_pose: Optional[np.ndarray] = None) -> List[str]:
        """Build a new scene from ``seed``: drop ``object_count`` objects of ``object_set``
        into the basket (world frame) or onto the table and let them settle.

        None means the settings' value. ``camera_pose`` (4x4 world_T_optical) overrides the
        primary camera's pose until the next reset. Returns the object names. Invalid
        arguments raise ValueError before anything changes.
        """
        s = self.settings
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f'seed must be a non-negative integer, got {seed!r}')
        count = s.object_count if object_count is None else object_count
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)):
            raise ValueError(f'object count must be an integer, got {count!r}')
        if count <= 0:
            raise ValueError(f'object count must be at least 1, got {count}')
        if count > 60:
            raise ValueError(f'object count {count} is above the limit of 60')
        sources = self._sources(object_set or s.object_set)
        table_top = s.table_top if table_top is None else bool(table_top)
        if basket is not None:
            _validate_basket(basket)
        profile = camera_profile or s.camera_profile
        cameras.camera_profile(profile)
        if camera_pose is not None:
            camera_pose = np.asarray(camera_pose, dtype=float)
            if not is_rigid_transform(camera_pose, 1e-4):
                raise ValueError('camera pose must be a finite rigid 4x4 transform')
        basket_model = basket if basket is not None else basket_of(s)
        # everything valid: build the scene
        self.seed = int(seed)
        self.capture_count = 0
        self.camera_profile_name = profile
        self.camera_pose_override = camera_pose
        self._build_world(table_top, basket_model)
        rng = np.random.default_rng(self.seed)
        picks = rng.choice(len(sources), size=count, replace=len(sources) < count)
        for index, pick in enumerate(picks):
            position, orientation = self._drop_pose(rng, index)
            body = self._load_object(sources[int(pick)], position, orientation)
            self.objects[body] = sources[int(pick)].name
            self.removed[body] = False
            self.body_names[body] = sources[int(pick)].name
        self.last_settle_steps = self._settle(s.settle_max_steps)
        # an object that bounced out (or lies on the rim) is dropped again, up to 3 times
        for _ in range(3):
            strays = [b for b in sorted(self.objects) if not self.object_in_basket(b)]
            if not strays:
                break
            for index, body in enumerate(strays):
                position, orientation = self._drop_pose(rng, index)
                self.pb.resetBasePositionAndOrientation(body, position, orientation,
                                                        physicsClientId=self.client)
                self.pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0],
                                          physicsClientId=self.client)
            self.last_settle_steps += self._settle(s.settle_max_steps)
        self._warm_up_renderer()
        return [self.objects[b] for b in sorted(self.objects)]

    def _drop_pose(self, rng: np.random.Generator, index: int) -> Tuple[list, list]:
        s = self.settings
        quaternion = rng.normal(size=4)
        quaternion /= np.linalg.norm(quaternion)
        if self.basket is not None:
            margin = 0.05
            half_l = max(self.basket.inner_length / 2.0 - margin, 0.0)
            half_w = max(self.basket.inner_width / 2.0 - margin, 0.0)
            local = np.array([rng.uniform(-half_l, half_l), rng.uniform(-half_w, half_w),
                              self.basket.wall_height + s.drop_height + index * s.drop_spacing])
            position = self.basket.pose[:3, :3] @ local + self.basket.pose[:3, 3]
        else:
            x, y = s.basket_position[:2]
            position = np.array([x + rng.uniform(-0.12, 0.12), y + rng.uniform(-0.12, 0.12),
                                 s.table_height + s.drop_height + index * s.drop_spacing])
        return position.tolist(), quaternion.tolist()

    def _moving_objects(self) -> bool:
        s = self.settings
        for body, removed in self.removed.items():
            if removed:
                continue
            linear, angular = self.pb.getBaseVelocity(body, physicsClientId=self.client)
            if (np.linalg.norm(linear) > s.settle_linear_speed
                    or np.linalg.norm(angular) > s.settle_angular_speed):
                return True
        return False

    def settle(self, max_steps: Optional[int] = None) -> int:
        """Step the physics until no object moves (at most ``max_steps``, default the
        settings' settle_max_steps); returns the steps taken."""
        return self._settle(self.settings.settle_max_steps if max_steps is None else max_steps)

    def _settle(self, max_steps: int, chunk: int = 24) -> int:
        """Step until no object moves (checked every ``chunk`` steps); return the steps."""
        steps = 0
        while steps < max_steps:
            for _ in range(min(chunk, max_steps - steps)):
                self.pb.stepSimulation(physicsClientId=self.client)
            steps += min(chunk, max_steps - steps)
            if steps >= 2 * chunk and not self._moving_objects():
                break
        return steps

    def add_box(self, name: str, size, position, yaw: float = 0.0, mass: float = 0.0,
                colour=(0.8, 0.3, 0.2, 1.0)) -> int:
        """Add a box object (full ``size`` (3,) m, centre ``position`` world m, ``yaw`` rad;
        ``mass`` 0 = static) to the scene as an object; returns its body id."""
        from bin_picking.hand_geometry import OrientedBox
        size = np.asarray(size, dtype=float).reshape(3)
        position = np.asarray(position, dtype=float).reshape(3)
        if not (np.all(np.isfinite(size)) and np.all(size > 0) and np.all(np.isfinite(position))
                and np.isfinite(yaw) and np.isfinite(mass) and mass >= 0):
            raise ValueError('box size must be positive, position, yaw and mass finite')
        box = OrientedBox(name, (0.0, 0.0, 0.0), tuple(size / 2.0))
        body = self._box_body([box], colour, mass)
        self.pb.resetBasePositionAndOrientation(
            body, position.tolist(), matrix_to_quaternion(rot_z(yaw)).tolist(),
            physicsClientId=self.client)
        self.pb.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=self.client)
        self.objects[body] = name
        self.removed[body] = False
        self.body_names[body] = name
        return body

    def body_of(self, name_or_id) -> int:
        """Body id of an object given by id or name (the first of that name)."""
        if isinstance(name_or_id, (int, np.integer)) and int(name_or_id) in self.objects:
            return int(name_or_id)
        for body, name in sorted(self.objects.items()):
            if name == name_or_id:
                return body
        raise ValueError(f'no object {name_or_id!r} in the scene')

    def set_object_pose(self, name_or_id, pose: np.ndarray, settle: bool = True) -> None:
        """Place an object (base frame at the 4x4 world ``pose``), at rest; then let the
        scene settle unless ``settle`` is False. For test and benchmark set-ups."""
        body = self.body_of(name_or_id)
        pose = np.asarray(pose, dtype=float)
        if not is_rigid_transform(pose, 1e-4):
            raise ValueError('object pose must be a finite rigid 4x4 transform')
        self.pb.resetBasePositionAndOrientation(
            body, pose[:3, 3].tolist(), matrix_to_quaternion(pose[:3, :3]).tolist(),
            physicsClientId=self.client)
        self.pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        self.removed[body] = False
        if settle:
            self._settle(self.settings.settle_max_steps)

    # --- cameras --------------------------------------------------------------------------
    def camera_specs(self, camera: str = '') -> List[_CameraSpec]:
        """The camera views a capture renders (``camera`` = '' for all, or one name:
        'primary', 'second', or 'ensenso_<i>'). ValueError for unknown names."""
        s = self.settings
        profile = cameras.camera_profile(self.camera_profile_name)
        width = s.camera_width or profile.width
        height = s.camera_height or profile.height
        primary_pose = (self.camera_pose_override if self.camera_pose_override is not None
                        else cameras.look_at(s.camera_position, s.camera_target))
        specs = [_CameraSpec('primary', profile, primary_pose, width, height)]
        if profile.name == 'ensenso' and s.ensenso_views > 1:
            poses = cameras.view_poses_around(s.camera_target, s.ensenso_view_distance,
                                              s.ensenso_view_tilt, s.ensenso_views, primary_pose)
            specs += [_CameraSpec(f'ensenso_{i}', profile, pose, width, height)
                      for i, pose in enumerate(poses[1:], start=1)]
        if s.second_camera:
            kinect = cameras.camera_profile('kinect')
            specs.append(_CameraSpec('second', kinect, cameras.look_at(
                s.second_camera_position, s.second_camera_target), kinect.width, kinect.height))
        if camera:
            chosen = [spec for spec in specs if spec.name == camera]
            if not chosen:
                raise ValueError(f'unknown camera {camera!r}; this cell has '
                                 f'{[spec.name for spec in specs]}')
            return chosen
        return specs

    def _warm_up_renderer(self) -> None:
        """One tiny render: the renderer uploads the new scene's meshes now, not in the
        first capture (about 0.2 s with EGL)."""
        spec = self.camera_specs()[0]
        cameras.render(self.client, spec.pose, 32, 24, spec.profile.fov_vertical,
                       spec.profile.near, spec.profile.far, self.renderer)

    def capture(self, camera: str = '') -> CaptureResult:
        """Render the camera(s) with noise and return the stitched world-frame cloud.

        The noise is drawn from the scene seed and the capture count, so the same seed and
        the same calls give the same cloud.
        """
        specs = self.camera_specs(camera)
        rng = np.random.default_rng([self.seed, self.capture_count, 7919])
        self.capture_count += 1
        all_points, all_ids, all_views = [], [], []
        primary = None
        for view_index, spec in enumerate(specs):
            k = cameras.intrinsics(spec.width, spec.height, spec.profile.fov_vertical)
            depth, segmentation = cameras.render(
                self.client, spec.pose, spec.width, spec.height, spec.profile.fov_vertical,
                spec.profile.near * 0.5, spec.profile.far * 1.2, self.renderer)
            if self.settings.camera_noise:
                measured = cameras.apply_noise(depth, spec.profile, k[1, 1], rng)
            else:
                measured = np.where((depth >= spec.profile.near) & (depth <= spec.profile.far),
                                    depth, np.nan).astype(np.float32)
            points, index = cameras.depth_to_points(measured, k, spec.pose)
            all_points.append(points)
            all_ids.append(segmentation.reshape(-1)[index].astype(np.int32))
            all_views.append(np.full(len(points), view_index, dtype=np.int32))
            if primary is None:
                primary = (spec, k, measured)
        spec, k, measured = primary
        return CaptureResult(
            points=np.concatenate(all_points), point_body_ids=np.concatenate(all_ids),
            body_names=dict(self.body_names), camera_pose=spec.pose.copy(), intrinsics=k,
            width=spec.width, height=spec.height, depth_image=measured,
            camera_names=[sp.name for sp in specs],
            point_view_index=np.concatenate(all_views))

    # --- grasp execution ------------------------------------------------------------------
    def execute_grasp(self, grasp_pose: np.ndarray, opening_width: float,
                      pre_grasp_distance: Optional[float] = 0.07,
                      check_only: bool = False) -> GraspOutcome:
        """Execute one grasp given as a 4x4 world_T_grasp (TCP frame, +z approach, +y
        closing; world frame, m) with the pads ``opening_width`` m apart (0 = full stroke).

        Reachability check (IK with the arm), pre-grasp ``pre_grasp_distance`` m back along
        the approach (None or 0 = the settings' value), straight approach, force-limited
        closing, lift, hold, verdict, put-down of the held object(s) outside the basket.
        ``check_only`` only checks reachability and moves nothing. Invalid input raises
        ValueError before anything moves.
        """
        started = time.perf_counter()
        pose = validate_grasp_pose(grasp_pose)
        width = self._validate_width(opening_width)
        distance = self._validate_pre_grasp_distance(pre_grasp_distance)
        s = self.settings
        pre = pose.copy()
        pre[:3, 3] = pose[:3, 3] - distance * pose[:3, 2]
        lifted = pose.copy()
        lifted[:3, 3] = pose[:3, 3] + np.array([0.0, 0.0, s.lift_height])
        motion, reason = self._plan_motion(pre, pose, lifted)
        if motion is None:
            return GraspOutcome('unreachable', False, [], reason,
                                time.perf_counter() - started)
        if check_only:
            return GraspOutcome('success', True, [], 'reachable (check only, nothing moved)',
                                time.perf_counter() - started)
        outcome = self._run_grasp(motion, width)
        outcome.duration = time.perf_counter() - started
        return outcome

    def _validate_width(self, opening_width: float) -> float:
        if isinstance(opening_width, bool) or not isinstance(opening_width,
                                                             (int, float, np.floating)):
            raise ValueError(f'opening width must be a number, got {opening_width!r}')
        if not np.isfinite(opening_width):
            raise ValueError(f'opening width is not finite: {opening_width}')
        if opening_width < 0:
            raise ValueError(f'opening width must not be negative, got {opening_width}')
        if opening_width == 0:
            return self.hand.max_opening
        return self.hand.validate_opening(float(opening_width))

    def _validate_pre_grasp_distance(self, distance: Optional[float]) -> float:
        if distance is None or distance == 0:
            return self.settings.pre_grasp_distance
        if not np.isfinite(distance) or distance < 0 or distance > 0.5:
            raise ValueError(f'pre-grasp distance must be in [0, 0.5] m, got {distance}')
        return float(distance)

    def _plan_motion(self, pre: np.ndarray, grasp: np.ndarray, lifted: np.ndarray):
        """The robot motion of a grasp: ('floating', poses) or ('arm', joint path, index of
        the grasp waypoint), or (None, reason) when unreachable."""
        if self.arm is None:
            return {'kind': 'floating', 'pre': pre, 'grasp': grasp, 'lifted': lifted}, ''
        from bin_picking.robot_driver.arm import flipped_about_approach
        reasons = []
        for candidate in (grasp, flipped_about_approach(grasp)):
            rotation = candidate[:3, :3]
            pre_c = make_transform(rotation, pre[:3, 3])
            lifted_c = make_transform(rotation, lifted[:3, 3])
            approach = _line(pre_c, candidate, 0.02)
            lift = _line(candidate, lifted_c, 0.04)
            path, reason = self.arm.plan(approach + lift[1:])
            if path is not None:
                return {'kind': 'arm', 'path': path, 'grasp_index': len(approach) - 1,
                        'pre': pre_c, 'grasp': candidate, 'lifted': lifted_c}, ''
            reasons.append(reason)
        return None, 'unreachable: ' + '; with the fingers swapped: '.join(reasons)

    def _place_robot(self, motion: dict, width: float) -> None:
        if motion['kind'] == 'floating':
            self.hand_body.set_tcp_pose(motion['pre'])
        else:
            self.arm.reset_joints(motion['path'][0])
        self.hand_body.set_opening(width)

    def _command_robot(self, motion: dict, segment: str, fraction: float) -> None:
        """Servo targets at ``fraction`` (0..1) of the 'approach' or 'lift' segment."""
        fraction = float(np.clip(fraction, 0.0, 1.0))
        if motion['kind'] == 'floating':
            start, end = (('pre', 'grasp') if segment == 'approach' else ('grasp', 'lifted'))
            target = motion[start].copy()
            target[:3, 3] = (1 - fraction) * motion[start][:3, 3] + fraction * motion[end][:3, 3]
            self.hand_body.drive_to(target)
            return
        path, grasp_index = motion['path'], motion['grasp_index']
        first, last = (0, grasp_index) if segment == 'approach' else (grasp_index, len(path) - 1)
        position = first + fraction * (last - first)
        below = int(np.floor(position))
        above = min(below + 1, last)
        weight = position - below
        self.arm.command((1 - weight) * path[below] + weight * path[above])

    def _park_robot(self) -> None:
        self.hand_body.command_opening(self.hand.max_opening, self.hand.grip_force)
        if self.arm is not None:
            self.arm.park()
        else:
            self.hand_body.set_tcp_pose(make_transform(rot_x(np.pi), PARK_POSITION))
        self.hand_body.set_opening(self.hand.max_opening)

    def _contact_force(self) -> Tuple[float, List[str]]:
        """Summed normal force (N) between the robot and everything else, and the names of
        what it touches."""
        total, touched = 0.0, set()
        for robot in self.robot_bodies:
            for point in self.pb.getContactPoints(bodyA=robot, physicsClientId=self.client):
                if point[2] in self.robot_bodies:
                    continue
                total += point[9]
                touched.add(self.body_names.get(point[2], str(point[2])))
        return total, sorted(touched)

    def _penetrations(self) -> List[str]:
        """Names of the bodies the robot penetrates now (collision detection, no step)."""
        self.pb.performCollisionDetection(physicsClientId=self.client)
        hits = set()
        for robot in self.robot_bodies:
            for point in self.pb.getContactPoints(bodyA=robot, physicsClientId=self.client):
                if point[2] not in self.robot_bodies and point[8] < -1e-4:
                    hits.add(self.body_names.get(point[2], str(point[2])))
        return sorted(hits)

    def _finger_contacts(self) -> Tuple[set, set]:
        """Object body ids touching the -y finger and the +y finger."""
        sets = []
        for link in self.hand_body.finger_links:
            points = self.pb.getContactPoints(bodyA=self.hand_body.body, linkIndexA=link,
                                              physicsClientId=self.client)
            sets.append({p[2] for p in points if p[2] in self.objects})
        return sets[0], sets[1]

    def _hand_objects(self) -> set:
        """Object body ids touching any part of the hand."""
        points = self.pb.getContactPoints(bodyA=self.hand_body.body,
                                          physicsClientId=self.client)
        return {p[2] for p in points if p[2] in self.objects}

    def _step(self, count: int = 1) -> None:
        for _ in range(count):
            self.pb.stepSimulation(physicsClientId=self.client)

    def _run_grasp(self, motion: dict, width: float) -> GraspOutcome:
        s, dt = self.settings, self.settings.time_step
        self._place_robot(motion, width)
        steps = 0
        penetrated = self._penetrations()
        if penetrated:
            self._park_robot()
            return GraspOutcome('collision_on_approach', True, [],
                                f'the hand/arm at the pre-grasp pose collides with '
                                f'{", ".join(penetrated)}', 0.0, touched_objects=penetrated)
        heights = {b: self.object_pose(b)[2, 3] for b in self.objects if not self.removed[b]}
        # straight approach
        distance = float(np.linalg.norm(motion['grasp'][:3, 3] - motion['pre'][:3, 3]))
        approach_steps = max(1, int(np.ceil(distance / s.approach_speed / dt)))
        for step in range(1, approach_steps + 1):
            self._command_robot(motion, 'approach', step / approach_steps)
            self._step()
            steps += 1
            force, touched = self._contact_force()
            if force > s.collision_force:
                return self._abort(steps, f'contact force {force:.1f} N with '
                                          f'{", ".join(touched)} during the approach, '
                                          f'{(1 - step / approach_steps) * distance * 1000:.0f}'
                                          ' mm before the grasp pose', touched)
        # settle into the grasp pose, then check the reached pose
        for _ in range(12):
            self._step()
            steps += 1
        reached = self.hand_body.tcp_pose()
        position_error = float(np.linalg.norm(reached[:3, 3] - motion['grasp'][:3, 3]))
        cos = (np.trace(reached[:3, :3].T @ motion['grasp'][:3, :3]) - 1.0) / 2.0
        angle_error = float(np.arccos(np.clip(cos, -1.0, 1.0)))
        if position_error > s.reach_position_tolerance \
                or angle_error > s.reach_orientation_tolerance:
            force, touched = self._contact_force()
            reason = (f'the hand stopped {position_error * 1000:.1f} mm / '
                      f'{np.degrees(angle_error):.1f} deg from the grasp pose')
            if force > 0.5:
                return self._abort(steps, reason + f', pressing on {", ".join(touched)}',
                                   touched)
            self._park_robot()
            return GraspOutcome('unreachable', True, [], reason, 0.0, steps * dt)
        # close with the grip force
        self.hand_body.close()
        max_close = int(np.ceil(width / 2.0 / self.hand.closing_speed / dt)) + 60
        still = 0
        for step in range(max_close):
            self._step()
            steps += 1
            if np.all(np.abs(self.hand_body.finger_velocities()) < 2e-3) and step > 8:
                still += 1
                if still >= 6:
                    break
            else:
                still = 0
        final_opening = self.hand_body.opening()
        neg, pos = self._finger_contacts()
        between = neg | pos      # both fingers press on something: an object or a chain
        if not (neg and pos):
            touching = neg | pos
            self._park_robot()
            self._settle(240)
            detail = ('nothing between the fingers' if not touching else
                      f'only one finger touches {", ".join(self.objects[b] for b in touching)}')
            return GraspOutcome('empty_grasp', True, [], f'the hand closed to '
                                f'{final_opening * 1000:.1f} mm: {detail}', 0.0,
                                steps * dt, final_opening=final_opening,
                                touched_objects=sorted(self.objects[b] for b in touching))
        # lift and hold
        lift_steps = max(1, int(np.ceil(s.lift_height / s.lift_speed / dt)))
        for step in range(1, lift_steps + 1):
            self._command_robot(motion, 'lift', step / lift_steps)
            self._step()
            steps += 1
        hold_steps = int(round(s.hold_time / dt))
        self._step(hold_steps)
        steps += hold_steps
        # verdict
        threshold = s.held_lift_fraction * s.lift_height
        rises = {b: self.object_pose(b)[2, 3] - z for b, z in heights.items()}
        lifted = sorted(b for b, rise in rises.items() if rise > threshold)
        neg, pos = self._finger_contacts()
        in_hand = self._hand_objects()
        held = [b for b in lifted if b in in_hand or b in (neg | pos)]
        names = [self.objects[b] for b in lifted]
        rise = max((rises[b] for b in lifted), default=0.0)
        if not lifted:
            grasped = ', '.join(self.objects[b] for b in between)
            result = GraspOutcome('slipped', True, [], f'{grasped} '
                                  f'was between the fingers but is not held after the lift and '
                                  f'{s.hold_time:.1f} s hold', 0.0)
        elif len(lifted) > 1:
            result = GraspOutcome('multiple_objects', True, names,
                                  f'{len(lifted)} objects were lifted: {", ".join(names)}', 0.0)
        elif lifted[0] in neg and lifted[0] in pos:
            result = GraspOutcome('success', True, names,
                                  f'{names[0]} held between the fingers at '
                                  f'{final_opening * 1000:.1f} mm after lifting '
                                  f'{rise * 100:.1f} cm and holding {s.hold_time:.1f} s', 0.0)
        else:
            how = 'touches only one finger' if held else 'rose without touching the hand'
            result = GraspOutcome('slipped', True, [], f'{names[0]} {how} after the lift: '
                                  'not held between the fingers', 0.0)
        result.simulated_time = steps * dt
        result.lifted_height = float(rise)
        result.final_opening = final_opening
        result.touched_objects = sorted(self.objects[b] for b in between)
        # put the lifted objects down outside the basket
        if result.outcome in ('success', 'multiple_objects'):
            for body in lifted:
                self._remove_object(body)
            result.removed_objects = names
        self._park_robot()
        self._settle(480)
        return result

    def _abort(self, steps: int, reason: str, touched: List[str]) -> GraspOutcome:
        """End a grasp with collision_on_approach: park the robot, let the pile settle."""
        self._park_robot()
        self._settle(240)
        return GraspOutcome('collision_on_approach', True, [], reason, 0.0,
                            steps * self.settings.time_step, touched_objects=list(touched))

    def _remove_object(self, body: int) -> None:
        """Put an object down on the table outside the basket and mark it removed."""
        s = self.settings
        k = self.removed_count
        self.removed_count += 1
        x = s.removed_objects_position[0] + 0.15 * (k % 6 - 2.5)
        y = s.removed_objects_position[1] - 0.15 * (k // 6 % 2)
        z = s.table_height + 0.12 if k < 12 else s.table_height + 0.12 + 0.15 * (k // 12)
        self.pb.resetBasePositionAndOrientation(body, [x, y, z], [0, 0, 0, 1],
                                                physicsClientId=self.client)
        self.pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        self.removed[body] = True

    # --- ground truth ---------------------------------------------------------------------
    def object_pose(self, body: int) -> np.ndarray:
        """4x4 world pose of an object body (its base frame as pybullet reports it)."""
        position, orientation = self.pb.getBasePositionAndOrientation(
            body, physicsClientId=self.client)
        return make_transform(quaternion_to_matrix(orientation), position)

    def object_in_basket(self, body: int) -> bool:
        """True when the body's centre of mass lies in the basket's inner volume (or, in
        table-top mode, on the table near the work area) and it was not removed."""
        if self.removed.get(body, True):
            return False
        centre = np.asarray(self.pb.getBasePositionAndOrientation(
            body, physicsClientId=self.client)[0])
        if self.basket is not None:
            return bool(self.basket.inside_mask(centre[None], 0.0,
                                                self.basket.wall_height + 0.5)[0])
        x, y = self.settings.basket_position[:2]
        return bool(abs(centre[0] - x) < 0.4 and abs(centre[1] - y) < 0.4
                    and centre[2] > self.settings.table_height - 0.01)

    def scene_state(self) -> SceneState:
        """Ground truth: every object's pose, whether it is still in the basket."""
        truths = [ObjectTruth(name, body, self.object_pose(body), self.object_in_basket(body),
                              self.removed[body]) for body, name in sorted(self.objects.items())]
        return SceneState(objects=truths,
                          objects_in_basket=sum(t.in_basket for t in truths),
                          objects_removed=sum(t.removed for t in truths),
                          basket=self.basket, table_top=self.table_top)


def validate_grasp_pose(grasp_pose) -> np.ndarray:
    """The grasp pose as a float 4x4 array; ValueError for NaN, wrong shape, non-rigid."""
    pose = np.asarray(grasp_pose, dtype=float)
    if pose.shape != (4, 4):
        raise ValueError(f'grasp pose must be a 4x4 matrix, got shape {pose.shape}')
    if not np.all(np.isfinite(pose)):
        raise ValueError('grasp pose contains NaN or infinite values')
    if not is_rigid_transform(pose, 1e-4):
        raise ValueError('grasp pose is not a rigid transform (its rotation is not orthonormal '
                         'with determinant +1, or its last row is not 0 0 0 1)')
    return pose


def _line(start: np.ndarray, end: np.ndarray, spacing: float) -> List[np.ndarray]:
    """Poses from ``start`` to ``end`` (same rotation) at most ``spacing`` m apart."""
    length = float(np.linalg.norm(end[:3, 3] - start[:3, 3]))
    count = max(1, int(np.ceil(length / spacing)))
    poses = []
    for i in range(count + 1):
        pose = start.copy()
        pose[:3, 3] = start[:3, 3] + (end[:3, 3] - start[:3, 3]) * (i / count)
        poses.append(pose)
    return poses


def _validate_basket(basket: BasketModel) -> None:
    sizes = (basket.inner_length, basket.inner_width, basket.wall_height, basket.wall_thickness,
             basket.floor_thickness)
    if not all(np.isfinite(v) and v > 0 for v in sizes):
        raise ValueError(f'basket sizes must be positive and finite, got {sizes}')
    if not is_rigid_transform(basket.pose, 1e-4):
        raise ValueError('basket pose must be a finite rigid 4x4 transform')
