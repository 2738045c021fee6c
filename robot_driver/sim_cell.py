"""The simulated bin-picking cell: arm, hand, depth cameras, basket and a pile of objects.

Pure module (pybullet + numpy, no rclpy), used by the ``robot_driver`` node, tests,
benchmarks and training-data generation. World frame: z up, origin at the arm base, metres.

:class:`SimCell` owns the pybullet world and its bookkeeping; its documented stages live in
their own modules:

- settings and what derives from them (hand, basket): :mod:`.cell_settings`;
- scene build and reset (table, basket, robot, seeded pile, settling) and ground truth:
  here;
- capture (camera views, rendering, noise, stitched cloud): :mod:`.cell_capture`;
- grasp execution (reachability, motion, approach, close, lift, hold, verdict):
  :mod:`.grasp_execution`.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple, Union

import numpy as np

from bin_picking.basket_model import BasketModel
from bin_picking.hand_geometry import HandGeometry
from bin_picking.robot_driver import camera as cameras
from bin_picking.robot_driver.cell_capture import CameraSpec, CaptureResult, camera_specs
from bin_picking.robot_driver.cell_capture import render_capture, warm_up_renderer
from bin_picking.robot_driver.cell_settings import basket_of, CellSettings, FLOOR_BELOW_TABLE
from bin_picking.robot_driver.cell_settings import hand_of, load_cell_settings, NODE_NAME
from bin_picking.robot_driver.cell_settings import PARK_POSITION, TABLE_CENTRE_XY, TABLE_SIZE
from bin_picking.robot_driver.grasp_execution import GraspExecutionResult, GraspExecutor
from bin_picking.robot_driver.grasp_execution import validate_grasp_pose
from bin_picking.robot_driver.hand_body import HandBody
from bin_picking.robot_driver.object_sets import check_source, ObjectSource, resolve_object_set
from bin_picking.transforms import is_rigid_transform, make_transform, matrix_to_quaternion
from bin_picking.transforms import quaternion_to_matrix, rot_x, rot_z

# what the rest of the package imports from here
__all__ = ['basket_of', 'CaptureResult', 'CellSettings', 'GraspExecutionResult', 'hand_of',
           'load_cell_settings', 'NODE_NAME', 'ObjectTruth', 'ResetReport', 'SceneState',
           'SimCell', 'validate_grasp_pose']

_EGL_OWNER: Optional[int] = None       # id() of the cell rendering through the EGL plugin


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
class ResetReport:
    """What the last successful reset placed where (world frame).

    ``requested``: objects asked for; ``placed``: names of the objects that came to rest in
    the basket (or on the table's work area in table-top mode), the scene's objects;
    ``fell_outside``: names of those that ended elsewhere after the re-drops and were taken
    out of the scene; ``settle_steps``: physics steps spent settling.
    """

    requested: int
    placed: List[str] = field(default_factory=list)
    fell_outside: List[str] = field(default_factory=list)
    settle_steps: int = 0

    def describe(self, where: str = 'in the basket') -> str:
        """One sentence for a person: how many of the requested objects are where."""
        text = f'{len(self.placed)} of {self.requested} objects came to rest {where}'
        if self.fell_outside:
            text += (f'; {len(self.fell_outside)} fell outside it and were taken out of the '
                     f'scene: {", ".join(self.fell_outside)}')
        return text


@dataclass
class _BoxRecipe:
    """How an object added by :meth:`SimCell.add_box` is built again."""

    boxes: list
    colour: tuple
    mass: float


@dataclass
class _SceneSnapshot:
    """Everything that makes a scene, to rebuild it exactly when a reset is refused."""

    table_top: bool
    basket: Optional[BasketModel]
    seed: int
    capture_count: int
    camera_profile_name: str
    camera_pose_override: Optional[np.ndarray]
    removed_count: int
    last_settle_steps: int
    last_reset: Optional[ResetReport]
    # (body id, name, recipe, position, orientation, linear, angular velocity, removed)
    objects: List[tuple]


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
        self.object_recipes: Dict[int, Union[ObjectSource, _BoxRecipe]] = {}
        self.last_settle_steps = 0
        self.last_reset: Optional[ResetReport] = None
        self.arm = None
        self._ik_twin: Optional[Tuple[int, int]] = None
        self.grasping = GraspExecutor(self)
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
        self.object_recipes = {}
        self.removed_count = 0
        if self.settings.gui:
            pb.configureDebugVisualizer(pb.COV_ENABLE_RENDERING, 1, physicsClientId=c)

    def _sources(self, object_set: str) -> List[ObjectSource]:
        if object_set not in self.object_sources_cache:
            self.object_sources_cache[object_set] = resolve_object_set(object_set)
        return self.object_sources_cache[object_set]

    def _load_object(self, source: ObjectSource, position, orientation) -> int:
        """Load one object; ValueError naming the file when pybullet cannot load it."""
        try:
            return self._load_object_file(source, position, orientation)
        except self.pb.error as error:
            raise ValueError(f'{source.kind.upper()} {source.path} (object {source.name!r}) '
                             f'could not be loaded by pybullet: {error}') from error

    def _load_object_file(self, source: ObjectSource, position, orientation) -> int:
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
            raise ValueError(f'OBJ {source.path}: pybullet made no collision shape of it')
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
        primary camera's pose until the next reset. Returns the names of the objects in the
        scene: those that came to rest in the basket (on the table's work area in table-top
        mode). Objects still outside it after three re-drops are taken out of the scene and
        named in :attr:`last_reset` (a :class:`ResetReport`).

        Refused with ValueError, the previous scene left exactly as it was: invalid
        arguments, an object file that cannot be loaded (the message names it; checked
        before anything changes), and a pile of which no object stays in the basket (the
        new scene is built completely, and the old one rebuilt when the build fails).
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
        rng = np.random.default_rng(int(seed))
        picks = [int(p) for p in rng.choice(len(sources), size=count,
                                            replace=len(sources) < count)]
        for pick in sorted(set(picks)):     # files that cannot load: refused, nothing built
            check_source(sources[pick])
        # everything valid: build the new scene; on any failure the old one is rebuilt
        snapshot = self._snapshot()
        try:
            report = self._build_scene(int(seed), table_top, basket_model, profile, camera_pose,
                                       [sources[p] for p in picks], rng)
        except BaseException as error:
            self._restore(snapshot)
            if isinstance(error, ValueError):
                raise ValueError(f'{error} (the previous scene is kept)') from error
            raise
        self._warm_up_renderer()
        self.last_reset = report
        return [self.objects[b] for b in sorted(self.objects)]

    def _build_scene(self, seed: int, table_top: bool, basket_model: BasketModel,
                     profile: str, camera_pose: Optional[np.ndarray],
                     chosen: List[ObjectSource], rng: np.random.Generator) -> ResetReport:
        """Replace the world by a new scene (see :meth:`reset`); ValueError when nothing of
        it stays in the basket (the caller then restores the previous scene)."""
        s = self.settings
        self.seed = seed
        self.capture_count = 0
        self.camera_profile_name = profile
        self.camera_pose_override = camera_pose
        self._build_world(table_top, basket_model)
        for index, source in enumerate(chosen):
            position, orientation = self._drop_pose(rng, index)
            body = self._load_object(source, position, orientation)
            self.objects[body] = source.name
            self.removed[body] = False
            self.body_names[body] = source.name
            self.object_recipes[body] = source
        self.last_settle_steps = self._settle(s.settle_max_steps)
        # an object that bounced out (or lies on the rim) is dropped again, up to 3 times
        strays: List[int] = []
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
            strays = [b for b in sorted(self.objects) if not self.object_in_basket(b)]
        where = 'on the table' if self.basket is None else 'in the basket'
        if len(strays) == len(self.objects):
            raise ValueError(f'none of the {len(chosen)} objects came to rest {where} '
                             f'(all fell outside it: {", ".join(self.objects[b] for b in strays)})'
                             + ('' if self.basket is None else
                                f'; the basket ({self.basket.inner_length:.3f} x '
                                f'{self.basket.inner_width:.3f} m) is too small for them'))
        fell_outside = [self.objects[b] for b in strays]
        for body in strays:        # the scene holds what is where the reply says it is
            self.pb.removeBody(body, physicsClientId=self.client)
            for table in (self.objects, self.removed, self.body_names, self.object_recipes):
                table.pop(body, None)
        if strays:
            self.last_settle_steps += self._settle(s.settle_max_steps)
        return ResetReport(requested=len(chosen),
                           placed=[self.objects[b] for b in sorted(self.objects)],
                           fell_outside=fell_outside, settle_steps=self.last_settle_steps)

    def _snapshot(self) -> _SceneSnapshot:
        """The current scene: world settings and every object's recipe, pose and velocity."""
        objects = []
        for body in sorted(self.objects):
            position, orientation = self.pb.getBasePositionAndOrientation(
                body, physicsClientId=self.client)
            linear, angular = self.pb.getBaseVelocity(body, physicsClientId=self.client)
            objects.append((body, self.objects[body], self.object_recipes.get(body),
                            position, orientation, linear, angular, self.removed[body]))
        return _SceneSnapshot(self.table_top, self.basket, self.seed, self.capture_count,
                              self.camera_profile_name, self.camera_pose_override,
                              self.removed_count, self.last_settle_steps, self.last_reset,
                              objects)

    def _restore(self, snapshot: _SceneSnapshot) -> None:
        """Rebuild the scene of ``snapshot``: same world, objects at the same poses and
        velocities (loaded in the same order, so with the same body ids)."""
        self._build_world(snapshot.table_top, snapshot.basket)
        for (_, name, recipe, position, orientation, linear, angular,
             removed) in snapshot.objects:
            if isinstance(recipe, _BoxRecipe):
                body = self._box_body(recipe.boxes, recipe.colour, recipe.mass)
                self.pb.changeDynamics(body, -1, lateralFriction=1.0,
                                       physicsClientId=self.client)
            elif recipe is not None:
                body = self._load_object(recipe, position, orientation)
            else:   # no recipe (an object made outside this class): cannot come back
                continue
            self.pb.resetBasePositionAndOrientation(body, position, orientation,
                                                    physicsClientId=self.client)
            self.pb.resetBaseVelocity(body, linear, angular, physicsClientId=self.client)
            self.objects[body] = name
            self.removed[body] = removed
            self.body_names[body] = name
            self.object_recipes[body] = recipe
        self.seed = snapshot.seed
        self.capture_count = snapshot.capture_count
        self.camera_profile_name = snapshot.camera_profile_name
        self.camera_pose_override = snapshot.camera_pose_override
        self.removed_count = snapshot.removed_count
        self.last_settle_steps = snapshot.last_settle_steps
        self.last_reset = snapshot.last_reset
        self._warm_up_renderer()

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
        self.object_recipes[body] = _BoxRecipe([box], tuple(colour), float(mass))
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

    # --- cameras (see cell_capture) --------------------------------------------------------
    def camera_specs(self, camera: str = '') -> List[CameraSpec]:
        """The camera views a capture renders (``camera`` = '' for all, or one name:
        'primary', 'second', or 'ensenso_<i>'). ValueError for unknown names."""
        return camera_specs(self.settings, self.camera_profile_name, self.camera_pose_override,
                            camera)

    def _warm_up_renderer(self) -> None:
        warm_up_renderer(self.client, self.renderer, self.camera_specs()[0])

    def capture(self, camera: str = '') -> CaptureResult:
        """Render the camera(s) with noise and return the stitched world-frame cloud.

        The noise is drawn from the scene seed and the capture count, so the same seed and
        the same calls give the same cloud.
        """
        specs = self.camera_specs(camera)
        rng = np.random.default_rng([self.seed, self.capture_count, 7919])
        self.capture_count += 1
        return render_capture(self.client, self.renderer, specs, self.settings.camera_noise,
                              rng, self.body_names)

    # --- grasp execution (see grasp_execution) ---------------------------------------------
    def execute_grasp(self, grasp_pose: np.ndarray, opening_width: float,
                      pre_grasp_distance: Optional[float] = 0.07,
                      check_only: bool = False) -> GraspExecutionResult:
        """Execute one grasp (4x4 world_T_grasp, pads ``opening_width`` m apart, 0 = full
        stroke); see :meth:`GraspExecutor.execute`. ValueError for invalid input."""
        return self.grasping.execute(grasp_pose, opening_width, pre_grasp_distance,
                                     check_only)

    def remove_object(self, body: int) -> None:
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


def _validate_basket(basket: BasketModel) -> None:
    sizes = (basket.inner_length, basket.inner_width, basket.wall_height, basket.wall_thickness,
             basket.floor_thickness)
    if not all(np.isfinite(v) and v > 0 for v in sizes):
        raise ValueError(f'basket sizes must be positive and finite, got {sizes}')
    if not is_rigid_transform(basket.pose, 1e-4):
        raise ValueError('basket pose must be a finite rigid 4x4 transform')
