"""Planned arm motion in the simulated cell: the driver's planner and trajectory following.

:class:`CellMotion` holds one :class:`bin_picking.motion_planning.ArmMotionPlanner` per
cell (kept across resets: loading the arm model takes about a second) and gives it the
cell's ground truth as its world: the basket boxes, the table box and the objects' surfaces
seen from above (a grid of vertical rays, one per octree cell, over the basket and the
drop-off area; what a perfect top camera would see). :meth:`CellMotion.follow` executes a
:class:`~bin_picking.motion_planning.JointTrajectory` by position control: at every physics
step the joint servos get the trajectory's position and velocity at that time, and the
summed contact force between the robot and anything but the allowed bodies is watched.

Nothing is placed kinematically: the arm moves only through its motors. World frame, m,
rad, s. No rclpy.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, List, Optional, Sequence, Set, Tuple

import numpy as np

from bin_picking.hand_geometry import OrientedBox
from bin_picking.motion_planning import (JOINT_NAMES, ArmMotionPlanner, JointTrajectory,
                                         MotionWorld, motion_settings_from, table_slab)
from bin_picking.robot_driver.cell_settings import TABLE_CENTRE_XY, TABLE_SIZE
from bin_picking.transforms import invert_transform

RAY_BATCH = 8000          # rays per pybullet rayTestBatch call
# m, offsets of the successive drop-off positions from ``drop_off_position``: all of them
# towards -x and -y, away from the camera's view of the work area (a top view 1 m above the
# basket centre sees the table down to x 0.205 m and y -0.527 m): with the earlier +8 cm in
# x the second removed object lay at (0.23, -0.55) m, in view, and in table-top scenes the
# loop saw it and tried to pick it again (issue 14, household-train pile)
DROP_OFF_GRID = ((-0.04, 0.0), (-0.12, 0.0), (-0.04, -0.08), (-0.12, -0.08), (-0.20, 0.0),
                 (-0.20, -0.08))


@dataclass
class ExecutedMotion:
    """What the arm did during one attempt: samples of the measured joint positions."""

    joint_names: Tuple[str, ...] = JOINT_NAMES
    times: List[float] = field(default_factory=list)           # s of simulated time
    positions: List[np.ndarray] = field(default_factory=list)  # (7,) rad
    velocities: List[np.ndarray] = field(default_factory=list)  # (7,) rad/s
    segments: List[Tuple[str, float, float]] = field(default_factory=list)  # name, start, end

    def add(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> None:
        """Record one sample."""
        self.times.append(float(t))
        self.positions.append(np.asarray(positions, dtype=float).copy())
        self.velocities.append(np.asarray(velocities, dtype=float).copy())


@dataclass
class FollowResult:
    """How following one trajectory ended: ``contact`` true when the force limit was
    exceeded (``force`` N, ``touched`` names, at ``fraction`` of the segment)."""

    steps: int
    contact: bool = False
    force: float = 0.0
    touched: List[str] = field(default_factory=list)
    fraction: float = 1.0
    tracking_error: float = 0.0     # rad, largest joint error from the commanded path


class CellMotion:
    """The driver's motion planning and execution for one SimCell with an arm."""

    def __init__(self, cell) -> None:
        self.cell = cell
        # the hand may meet the objects on the straight approach and lift: the physics
        # judges those contacts (collision_on_approach); the arm links are always checked
        self.settings = motion_settings_from(cell.settings, straight_cloud_exempt='hand')
        self.planner = ArmMotionPlanner(cell.hand, self.settings)
        # one ray per octree cell: finer rays cost more (0.1 s CPU at half the cell) and
        # fill the same cells
        self.ray_spacing = self.settings.cloud_resolution

    # --- the ground-truth world ------------------------------------------------------
    def drop_off_position(self) -> np.ndarray:
        """The TCP position (world m) where the next removed object is released."""
        offset = DROP_OFF_GRID[self.cell.removed_count % len(DROP_OFF_GRID)]
        return np.asarray(self.settings.drop_off_position) + [offset[0], offset[1], 0.0]

    def object_points(self, exclude: Sequence[int] = ()) -> np.ndarray:
        """(N, 3) world points on the objects' upper surfaces (vertical rays over the basket
        and the drop-off area), without the bodies in ``exclude``."""
        cell = self.cell
        pb = cell.pb
        regions = []
        if cell.basket is not None:
            corners = np.vstack([box.corners() for box in cell.basket.boxes()])
            regions.append((corners[:, :2].min(axis=0), corners[:, :2].max(axis=0)))
        else:
            x, y = cell.settings.basket_position[:2]
            regions.append((np.array([x - 0.4, y - 0.4]), np.array([x + 0.4, y + 0.4])))
        drop = np.asarray(self.settings.drop_off_position[:2])
        offsets = np.asarray(DROP_OFF_GRID)
        regions.append((drop + offsets.min(axis=0) - 0.12,   # the six places +- 12 cm
                        drop + offsets.max(axis=0) + 0.12))
        top = cell.settings.table_height + 1.2
        bottom = cell.settings.table_height - 0.01
        starts, ends = [], []
        for low, high in regions:
            xs = np.arange(low[0], high[0] + 1e-9, self.ray_spacing)
            ys = np.arange(low[1], high[1] + 1e-9, self.ray_spacing)
            grid = np.stack(np.meshgrid(xs, ys, indexing='ij'), -1).reshape(-1, 2)
            starts.append(np.column_stack([grid, np.full(len(grid), top)]))
            ends.append(np.column_stack([grid, np.full(len(grid), bottom)]))
        starts, ends = np.vstack(starts), np.vstack(ends)
        objects = set(cell.objects) - set(exclude)
        points = []
        for first in range(0, len(starts), RAY_BATCH):
            hits = pb.rayTestBatch(starts[first:first + RAY_BATCH].tolist(),
                                   ends[first:first + RAY_BATCH].tolist(),
                                   physicsClientId=cell.client)
            points.extend(hit[3] for hit in hits if hit[0] in objects)
        return np.asarray(points, dtype=float).reshape(-1, 3)

    def update_world(self, exclude: Sequence[int] = (), with_objects: bool = True) -> None:
        """Give the planner the cell's ground truth (objects in ``exclude`` left out; only
        the basket and the table without ``with_objects``)."""
        cell = self.cell
        table = table_slab(cell.settings.table_height, TABLE_CENTRE_XY, TABLE_SIZE[:2],
                           TABLE_SIZE[2])
        points = self.object_points(exclude) if with_objects else None
        self.planner.set_world(MotionWorld(basket=cell.basket, table=table, points=points))

    def held_box(self, bodies: Sequence[int], grasp_pose: np.ndarray) -> Optional[OrientedBox]:
        """The bounding box, in the grasp frame, of the held bodies' world AABBs (m)."""
        if not bodies:
            return None
        pb, c = self.cell.pb, self.cell.client
        corners = []
        for body in bodies:
            low, high = (np.asarray(v) for v in pb.getAABB(body, physicsClientId=c))
            corners.append(np.array([[x, y, z] for x in (low[0], high[0])
                                     for y in (low[1], high[1]) for z in (low[2], high[2])]))
        grasp_T_world = invert_transform(grasp_pose)
        local = np.vstack(corners) @ grasp_T_world[:3, :3].T + grasp_T_world[:3, 3]
        low, high = local.min(axis=0), local.max(axis=0)
        return OrientedBox('held', tuple((low + high) / 2.0), tuple((high - low) / 2.0))

    # --- execution -------------------------------------------------------------------
    def follow(self, trajectory: JointTrajectory, record: ExecutedMotion, clock: float,
               watch: bool = True, ignore: Set[int] = frozenset(),
               force_limit: Optional[float] = None,
               on_step: Optional[Callable[[], None]] = None) -> FollowResult:
        """Drive the arm along ``trajectory`` in real (simulated) time from simulated time
        ``clock`` (s, for the record), then let it settle on the last point.

        ``watch``: stop when the summed normal force between the robot and any body not in
        ``ignore`` exceeds ``force_limit`` (N, default the cell's collision force).
        """
        cell = self.cell
        dt = cell.settings.time_step
        limit = cell.settings.collision_force if force_limit is None else force_limit
        steps = int(np.ceil(trajectory.duration / dt))
        start_time = clock
        worst = 0.0
        for step in range(1, steps + 13):
            t = min(step * dt, trajectory.duration)
            target, velocity = trajectory.sample(t)
            cell.arm.command(target, velocity)
            cell.pb.stepSimulation(physicsClientId=cell.client)
            if on_step is not None:
                on_step()
            measured = cell.arm.joints()
            worst = max(worst, float(np.max(np.abs(measured - target))))
            if step % 4 == 0 or step >= steps:
                record.add(clock + step * dt, measured, velocity)
            if watch:
                force, touched = self.contact_force(ignore)
                if force > limit:
                    record.segments.append((trajectory.name, start_time, clock + step * dt))
                    return FollowResult(step, True, force, touched,
                                        min(1.0, step / max(steps, 1)), worst)
        record.segments.append((trajectory.name, start_time, clock + (steps + 12) * dt))
        return FollowResult(steps + 12, tracking_error=worst)

    def contact_force(self, ignore: Set[int] = frozenset()) -> Tuple[float, List[str]]:
        """Summed normal force (N) between the robot and every body not in ``ignore``, and
        the names of those bodies."""
        cell = self.cell
        total, touched = 0.0, set()
        for robot in cell.robot_bodies:
            for point in cell.pb.getContactPoints(bodyA=robot, physicsClientId=cell.client):
                other = point[2]
                if other in cell.robot_bodies or other in ignore:
                    continue
                total += point[9]
                touched.add(cell.body_names.get(other, str(other)))
        return total, sorted(touched)
