"""The pybullet world of the simulated cell: connection, renderer, static bodies, robot.

:class:`CellWorld` connects to pybullet (headless unless ``gui``), picks the depth renderer
(EGL for one cell per process, else the tiny renderer), builds the empty world (floor,
table, basket or table top, hand and arm from ``bin_picking.hand_geometry``), loads object
files and steps the physics until the pile is at rest. It keeps the bookkeeping every
stage reads (``objects``, ``removed``, ``body_names``, ``robot_bodies``, ``hand_body``,
``arm``); :class:`~bin_picking.robot_driver.sim_cell.SimCell` adds scenes, capture and
grasps on top. World frame: z up, origin at the arm base, metres. No rclpy.
"""
from __future__ import annotations

import os
from typing import Dict, List, Optional, Tuple

import numpy as np

from bin_picking.basket_model import BasketModel
from bin_picking.hand_geometry import HandGeometry
from bin_picking.robot_driver.cell_settings import basket_of, CellSettings, FLOOR_BELOW_TABLE
from bin_picking.robot_driver.cell_settings import hand_of, load_cell_settings
from bin_picking.robot_driver.cell_settings import PARK_POSITION, TABLE_CENTRE_XY, TABLE_SIZE
from bin_picking.robot_driver.hand_body import HandBody
from bin_picking.robot_driver.object_sets import ObjectSource, resolve_object_set
from bin_picking.transforms import make_transform, matrix_to_quaternion
from bin_picking.transforms import quaternion_to_matrix, rot_x

_EGL_OWNER: Optional[int] = None       # id() of the cell rendering through the EGL plugin


class CellWorld:
    """A pybullet world with floor, table, basket (or table top), hand and arm; objects are
    added by the scene (see SimCell). Use as a context manager or call close()."""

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
        self.objects: Dict[int, str] = {}
        self.removed: Dict[int, bool] = {}
        self.object_recipes: Dict[int, object] = {}   # how each object is built again
        self.arm = None
        self._ik_twin: Optional[Tuple[int, int]] = None
        self._build_world(self.settings.table_top, basket_of(self.settings))

    # --- context manager ----------------------------------------------------------------
    def __enter__(self) -> 'CellWorld':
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
                raise RuntimeError('renderer egl requested but another cell of this '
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

    def object_pose(self, body: int) -> np.ndarray:
        """4x4 world pose of an object body (its base frame as pybullet reports it)."""
        position, orientation = self.pb.getBasePositionAndOrientation(
            body, physicsClientId=self.client)
        return make_transform(quaternion_to_matrix(orientation), position)
