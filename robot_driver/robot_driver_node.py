"""ROS 2 node ``robot_driver``: the simulated bin-picking cell behind four services.

Services (all in the node's namespace):
- ``~/reset_scene`` (ResetScene): new pile from a seed, with optional overrides;
- ``~/capture`` (Capture): render the camera(s); the world-frame cloud is returned and also
  published on ``~/points`` (PointCloud2) with ``~/camera_info`` (CameraInfo);
- ``~/execute_grasp`` (ExecuteGrasp): pre-grasp, approach, close, lift, hold, verdict;
  ``opening_width`` 0 means the full stroke. With ``mode`` ``push`` (a recovery push, arm
  only: refused with the floating hand) it descends to ``grasp_pose``, pushes straight along
  the horizontal ``push_direction`` by ``push_distance`` m (at most the parameter
  ``max_push_distance``), rises and returns to park; there ``opening_width`` is the pad
  distance held during the push and 0 means closed fingers. An unknown mode is refused;
- ``~/scene_state`` (SceneState): ground truth, for evaluation only.

Topics: ``~/points`` and ``~/camera_info`` (the last capture) and ``~/camera_pose``
(PoseStamped, world frame: the primary camera's optical frame, published at start and after
every reset) are transient-local, so a viewer started later gets the current state. Where
``tf2_ros`` imports (a ROS install), the same pose is also the static transform
``world`` -> ``camera_optical_frame``.

A default-constructed request means the driver's parameters (``ResetScene{}``: a scene of
the configured object count and set, seed 0).

Topics (latched): ``~/joint_states`` (sensor_msgs/JointState, the arm after every reset and
grasp execution) and ``~/trajectory`` (trajectory_msgs/JointTrajectory, the motion executed
by the last grasp: measured joint positions with their times from its start).

Thin node: parameters come from ``config/robot_driver.yaml`` through ``declare_settings``;
all the work happens in :mod:`bin_picking.robot_driver.sim_cell`. Bad requests are answered
with ``success=false`` and a message; the scene is left as it was.
"""
from __future__ import annotations

import time

from builtin_interfaces.msg import Duration
import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, JointState, PointCloud2
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from bin_picking.motion_planning import JOINT_NAMES
from bin_picking.node_support import LATCHED_QOS, SERVICE_QOS, guarded_service, spin_node
from bin_picking.ros_conversions import basket_to_msg, make_header, matrix_to_pose
from bin_picking.ros_conversions import matrix_to_pose_stamped, msg_to_basket, pose_to_matrix
from bin_picking.ros_conversions import xyz_to_cloud
from bin_picking.ros_parameters import declare_settings
from bin_picking.robot_driver.cell_capture import CaptureResult
from bin_picking.robot_driver.cell_settings import CellSettings, NODE_NAME
from bin_picking.robot_driver.sim_cell import SimCell
from bin_picking_interfaces.msg import Basket, ObjectState
from bin_picking_interfaces.srv import Capture, ExecuteGrasp, ResetScene, SceneState

OPTICAL_FRAME = 'camera_optical_frame'


def camera_info_of(capture: CaptureResult, header) -> CameraInfo:
    """sensor_msgs/CameraInfo of the primary camera (pinhole, no distortion)."""
    k = capture.intrinsics
    info = CameraInfo(header=header, width=capture.width, height=capture.height,
                      distortion_model='plumb_bob')
    info.d = [0.0] * 5
    info.k = [float(v) for v in k.reshape(-1)]
    info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    info.p = [float(k[0, 0]), 0.0, float(k[0, 2]), 0.0, 0.0, float(k[1, 1]), float(k[1, 2]),
              0.0, 0.0, 0.0, 1.0, 0.0]
    return info


def trajectory_msg(executed, header) -> JointTrajectory:
    """trajectory_msgs/JointTrajectory of an attempt's ExecutedMotion (measured positions,
    commanded velocities, time from the attempt's start)."""
    message = JointTrajectory(header=header, joint_names=list(executed.joint_names))
    for t, positions, velocities in zip(executed.times, executed.positions,
                                        executed.velocities):
        seconds = int(t)
        message.points.append(JointTrajectoryPoint(
            positions=[float(v) for v in positions],
            velocities=[float(v) for v in velocities],
            time_from_start=Duration(sec=seconds, nanosec=int(round((t - seconds) * 1e9))
                                     % 1000000000)))
    return message


class RobotDriverNode(Node):
    """The simulated cell as a ROS 2 node (see the module docstring)."""

    # one thread creates the cell and runs every callback: pybullet's EGL renderer is bound
    # to the thread that created it (a capture from another thread hangs)
    EXECUTOR_THREADS = 1

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        self.settings: CellSettings = declare_settings(self, CellSettings, NODE_NAME)
        self.cell = SimCell(self.settings)
        names = self.cell.reset(seed=0)
        self.points_publisher = self.create_publisher(PointCloud2, '~/points', LATCHED_QOS)
        self.info_publisher = self.create_publisher(CameraInfo, '~/camera_info', LATCHED_QOS)
        self.camera_pose_publisher = self.create_publisher(PoseStamped, '~/camera_pose',
                                                           LATCHED_QOS)
        self.static_broadcaster = _static_broadcaster(self)
        self._publish_camera_pose()
        self.joint_state_publisher = self.create_publisher(JointState, '~/joint_states',
                                                           LATCHED_QOS)
        self.trajectory_publisher = self.create_publisher(JointTrajectory, '~/trajectory',
                                                          LATCHED_QOS)
        self.publish_joint_state()
        self.create_service(ResetScene, '~/reset_scene',
                            guarded_service(self, 'reset_scene')(self.reset_scene),
                            qos_profile=SERVICE_QOS)
        self.create_service(Capture, '~/capture', guarded_service(self, 'capture')(self.capture),
                            qos_profile=SERVICE_QOS)
        self.create_service(ExecuteGrasp, '~/execute_grasp',
                            guarded_service(self, 'execute_grasp')(self.execute_grasp),
                            qos_profile=SERVICE_QOS)
        self.create_service(SceneState, '~/scene_state',
                            guarded_service(self, 'scene_state')(self.scene_state),
                            qos_profile=SERVICE_QOS)
        mode = 'floating hand' if self.settings.floating_hand else 'KUKA iiwa'
        self.get_logger().info(
            f'simulated cell ready ({mode}, {self.cell.hand.name} hand, '
            f'{self.settings.camera_profile} camera, {len(names)} objects, seed 0)')

    def publish_joint_state(self) -> None:
        """Publish the arm's joint positions (nothing in floating-hand mode)."""
        if self.cell.arm is None:
            return
        message = JointState(header=self._header(), name=list(JOINT_NAMES),
                             position=[float(v) for v in self.cell.arm.joints()])
        self.joint_state_publisher.publish(message)

    def _header(self, frame_id: str = ''):
        return make_header(frame_id or self.settings.frame_id, self.get_clock().now().to_msg())

    def _publish_camera_pose(self) -> None:
        """The primary camera's optical frame in the world frame: ``~/camera_pose`` and, with
        tf2_ros, the static transform world -> camera_optical_frame."""
        pose = self.cell.camera_specs()[0].pose
        message = matrix_to_pose_stamped(pose, self._header())
        self.camera_pose_publisher.publish(message)
        if self.static_broadcaster is not None:
            from geometry_msgs.msg import TransformStamped
            transform = TransformStamped(header=message.header, child_frame_id=OPTICAL_FRAME)
            position = message.pose.position
            transform.transform.translation.x = position.x
            transform.transform.translation.y = position.y
            transform.transform.translation.z = position.z
            transform.transform.rotation = message.pose.orientation
            self.static_broadcaster.sendTransform(transform)

    # --- services ------------------------------------------------------------------------
    def reset_scene(self, request: ResetScene.Request, response: ResetScene.Response
                    ) -> ResetScene.Response:
        """New scene: ``table_top`` true forces the table-top mode; false keeps the
        parameter. object_count 0 or negative and empty strings mean the parameters' values,
        so ``ResetScene{}`` is a scene as configured (seed 0)."""
        count = None if request.object_count <= 0 else int(request.object_count)
        basket = msg_to_basket(request.basket) if request.override_basket else None
        if basket is not None and request.basket.header.frame_id not in (
                '', self.settings.frame_id):
            raise ValueError(f'basket must be given in the {self.settings.frame_id!r} frame, '
                             f'not {request.basket.header.frame_id!r}')
        camera_pose = pose_to_matrix(request.camera_pose) if request.override_camera_pose \
            else None
        started = time.perf_counter()
        names = self.cell.reset(seed=int(request.seed), object_count=count,
                                object_set=request.object_set or None, basket=basket,
                                table_top=True if request.table_top else None,
                                camera_profile=request.camera_profile or None,
                                camera_pose=camera_pose)
        response.settle_time = time.perf_counter() - started
        response.object_names = names
        self._publish_camera_pose()
        response.success = True
        where = 'on the table' if self.cell.basket is None else 'in the basket'
        response.message = (f'{self.cell.last_reset.describe(where)}; settled in '
                            f'{response.settle_time:.2f} s (seed {request.seed})')
        self.get_logger().info('reset_scene: ' + response.message)
        self.publish_joint_state()
        return response

    def capture(self, request: Capture.Request, response: Capture.Response
                ) -> Capture.Response:
        """Render, return the world-frame cloud and publish it with the camera info."""
        capture = self.cell.capture(request.camera)
        header = self._header()
        response.cloud = xyz_to_cloud(capture.points, header)
        response.camera_info = camera_info_of(capture, self._header(OPTICAL_FRAME))
        response.camera_pose = matrix_to_pose_stamped(capture.camera_pose, header)
        self.points_publisher.publish(response.cloud)
        self.info_publisher.publish(response.camera_info)
        response.success = True
        response.message = (f'{len(capture.points)} points from '
                            f'{", ".join(capture.camera_names)}')
        return response

    def execute_grasp(self, request: ExecuteGrasp.Request, response: ExecuteGrasp.Response
                      ) -> ExecuteGrasp.Response:
        """Execute (or with check_only, only check) one grasp given in the world frame; with
        mode push, a recovery push from that pose instead (issue 14)."""
        response.outcome = ExecuteGrasp.Request.OUTCOME_INVALID_REQUEST  # until it is valid
        response.phase = ExecuteGrasp.Request.PHASE_VALIDATION
        frame = request.grasp_pose.header.frame_id
        if frame not in ('', self.settings.frame_id):
            raise ValueError(f'grasp pose must be in the {self.settings.frame_id!r} frame, '
                             f'not {frame!r} (the driver has no TF)')
        pose = pose_to_matrix(request.grasp_pose.pose)
        if request.mode == ExecuteGrasp.Request.MODE_PUSH:
            direction = request.push_direction
            outcome = self.cell.push(pose, [direction.x, direction.y, direction.z],
                                     float(request.push_distance),
                                     float(request.opening_width),
                                     float(request.pre_grasp_distance) or None,
                                     bool(request.check_only))
        elif request.mode in ('', ExecuteGrasp.Request.MODE_GRASP):
            outcome = self.cell.execute_grasp(pose, float(request.opening_width),
                                              float(request.pre_grasp_distance) or None,
                                              bool(request.check_only))
        else:
            raise ValueError(f'unknown execute_grasp mode {request.mode!r}: use '
                             f'{ExecuteGrasp.Request.MODE_GRASP!r} or '
                             f'{ExecuteGrasp.Request.MODE_PUSH!r}')
        response.success = True
        response.outcome = str(outcome.outcome)
        response.reachable = outcome.reachable
        response.held_objects = list(outcome.held_objects)
        response.touched_objects = list(outcome.touched_objects)
        response.phase = str(outcome.phase)
        response.execution_time = float(outcome.duration)
        response.message = outcome.message
        response.plan_failure = str(outcome.plan_failure)
        times = outcome.motion_times
        response.plan_time = float(times.get('plan', 0.0))
        response.transit_time = float(times.get('transit', 0.0))
        response.approach_time = float(times.get('approach', 0.0))
        response.close_time = float(times.get('close', 0.0))
        response.lift_time = float(times.get('lift', 0.0))
        response.transfer_time = float(times.get('transfer', 0.0))
        if outcome.executed is not None and outcome.executed.times:
            response.trajectory = trajectory_msg(outcome.executed, self._header())
            self.trajectory_publisher.publish(response.trajectory)
        self.publish_joint_state()
        self.get_logger().info(f'execute_grasp: {outcome.outcome}: {outcome.message} '
                               f'({outcome.duration:.2f} s)')
        return response

    def scene_state(self, request: SceneState.Request, response: SceneState.Response
                    ) -> SceneState.Response:
        """Ground truth of the scene (evaluation only)."""
        state = self.cell.scene_state()
        response.objects = [ObjectState(name=o.name, id=int(o.body_id),
                                        pose=matrix_to_pose(o.pose), in_basket=bool(o.in_basket))
                            for o in state.objects]
        response.objects_in_basket = int(state.objects_in_basket)
        response.objects_removed = int(state.objects_removed)
        response.table_top = bool(state.table_top)
        response.basket = (basket_to_msg(state.basket, self._header()) if state.basket is not None
                           else Basket(header=self._header(), pose=matrix_to_pose(np.eye(4))))
        response.success = True
        response.message = (f'{state.objects_in_basket} of {len(state.objects)} objects in the '
                            f'basket, {state.objects_removed} removed')
        return response

    def destroy_node(self) -> None:
        """Close the simulation, then the node."""
        self.cell.close()
        super().destroy_node()


def _static_broadcaster(node: Node):
    """A tf2_ros StaticTransformBroadcaster where tf2_ros imports (a ROS install), else None
    (the PyPI wheels have no tf2_ros; ``~/camera_pose`` carries the same pose)."""
    try:
        from tf2_ros.static_transform_broadcaster import StaticTransformBroadcaster
    except ImportError:
        return None
    return StaticTransformBroadcaster(node)


def main(args=None) -> int:
    """Entry point of the ``robot_driver`` executable."""
    return spin_node(RobotDriverNode, args)
