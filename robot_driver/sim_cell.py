"""The simulated bin-picking cell: arm, hand, depth cameras, basket and a pile of objects.

Pure module (pybullet + numpy, no rclpy), used by the ``robot_driver`` node, tests,
benchmarks and training-data generation. World frame: z up, origin at the arm base, metres.

:class:`SimCell` is the cell; its documented stages live in their own modules:

- settings and what derives from them (hand, basket): :mod:`.cell_settings`;
- the pybullet world (connection, renderer, table, basket, robot, object files, settling):
  :mod:`.cell_world`;
- scenes (seeded pile, refused resets restored exactly) and ground truth: here;
- capture (camera views, rendering, noise, stitched cloud): :mod:`.cell_capture`;
- grasp execution (reachability, motion, approach, close, lift, hold, verdict):
  :mod:`.grasp_execution`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Tuple

import numpy as np

from bin_picking.basket_model import BasketModel
from bin_picking.robot_driver import camera as cameras
from bin_picking.robot_driver.cell_capture import CameraSpec, CaptureResult, camera_specs
from bin_picking.robot_driver.cell_capture import render_capture, warm_up_renderer
from bin_picking.robot_driver.cell_settings import basket_of, CellSettings, hand_of
from bin_picking.robot_driver.cell_settings import load_cell_settings, NODE_NAME
from bin_picking.robot_driver.cell_world import CellWorld
from bin_picking.robot_driver.grasp_execution import GraspExecutionResult, GraspExecutor
from bin_picking.robot_driver.grasp_execution import validate_grasp_pose
from bin_picking.robot_driver.object_sets import check_source, ObjectSource
from bin_picking.transforms import is_rigid_transform, matrix_to_quaternion, rot_z

# what the rest of the package imports from here
__all__ = ['basket_of', 'CaptureResult', 'CellSettings', 'GraspExecutionResult', 'hand_of',
           'load_cell_settings', 'NODE_NAME', 'ObjectTruth', 'ResetReport', 'SceneState',
           'SimCell', 'validate_grasp_pose']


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


class SimCell(CellWorld):
    """The simulated cell: a :class:`~.cell_world.CellWorld` with seeded scenes (reset,
    snapshot and restore of a refused reset), capture, grasp execution and ground truth.

    Headless (DIRECT) unless ``settings.gui``. Use as a context manager or call close().
    """

    def __init__(self, settings: Optional[CellSettings] = None):
        super().__init__(settings)
        self.camera_profile_name = self.settings.camera_profile
        self.camera_pose_override: Optional[np.ndarray] = None
        self.seed = 0
        self.capture_count = 0
        self.last_settle_steps = 0
        self.last_reset: Optional[ResetReport] = None
        self.grasping = GraspExecutor(self)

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
        fell_outside: List[str] = []
        for _ in range(3):   # the scene holds what is where the reply says it is
            fell_outside += [self.objects[b] for b in strays]
            for body in strays:
                self.pb.removeBody(body, physicsClientId=self.client)
                for table in (self.objects, self.removed, self.body_names,
                              self.object_recipes):
                    table.pop(body, None)
            if not strays:
                break
            # what leant on a removed object may slide: settle, look again
            self.last_settle_steps += self._settle(s.settle_max_steps)
            strays = [b for b in sorted(self.objects) if not self.object_in_basket(b)]
        if not self.objects:
            raise ValueError(f'none of the {len(chosen)} objects stayed {where}')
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

    def push(self, push_pose: np.ndarray, direction, distance: float, opening: float = 0.0,
             descent: Optional[float] = None, check_only: bool = False
             ) -> GraspExecutionResult:
        """A recovery push (issue 14) by the arm; see :meth:`GraspExecutor.push`."""
        return self.grasping.push(push_pose, direction, distance, opening, descent,
                                  check_only)

    @property
    def motion(self):
        """The arm's motion planning and execution (a CellMotion, built on first use and kept
        across resets); None in floating-hand mode."""
        if self.arm is None:
            return None
        if getattr(self, '_motion', None) is None:
            from bin_picking.robot_driver.arm_motion import CellMotion
            self._motion = CellMotion(self)
        return self._motion

    def mark_removed(self, body: int) -> None:
        """Count an object that the arm carried out of the basket and released as removed."""
        if not self.removed.get(body, True):
            self.removed[body] = True
            self.removed_count += 1

    # --- ground truth ---------------------------------------------------------------------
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
