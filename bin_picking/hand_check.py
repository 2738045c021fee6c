"""One hand per cell: a node that plans or checks grasps for a hand compares it with the driver's.

The hand is one choice for the whole graph (``--hand`` of the start script, ``hand:=`` of the
launch file). A node started by hand with another ``hand_profile`` than the robot driver would
plan grasps the simulated hand cannot do; this helper asks the driver's parameter service for
its ``hand_profile`` once the driver is up (without blocking start-up or a callback) and logs a
warning naming both hands when they differ.

Imports rclpy: only for node modules, never for cores.
"""
from __future__ import annotations

from typing import Callable, Optional

from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import GetParameters
from rclpy.node import Node

from bin_picking.node_support import SERVICE_CLIENT_QOS

DRIVER_NODE = 'robot_driver'       # resolved in the asking node's namespace
POLL_PERIOD = 1.0                  # s between looks for the driver's parameter service
GIVE_UP_AFTER = 600.0              # s: stop looking (a graph without a driver)


def driver_node_of_service(service_name: str) -> str:
    """The node part of a driver service name: ``/robot_driver/capture`` -> ``/robot_driver``,
    ``robot_driver/capture`` -> ``robot_driver``. A name without a node part gives the default
    driver name."""
    head, _, _ = service_name.rstrip('/').rpartition('/')
    return head if head.strip('/') else DRIVER_NODE


class HandCheck:
    """Compare ``own_hand`` with the driver's ``hand_profile`` parameter, once, in the background.

    ``on_result(driver_hand)`` (optional) is called with the driver's hand when it is known;
    the outcome is also kept in ``driver_hand`` and ``agrees``.
    """

    def __init__(self, node: Node, own_hand: str, driver_node: str = DRIVER_NODE,
                 on_result: Optional[Callable[[str], None]] = None) -> None:
        self.node = node
        self.own_hand = own_hand
        driver_node = driver_node.rstrip('/')
        if not driver_node.startswith('/'):   # relative: in this node's namespace
            driver_node = node.get_namespace().rstrip('/') + '/' + driver_node
        self.driver_node = driver_node
        self.on_result = on_result
        self.driver_hand: Optional[str] = None
        self.agrees: Optional[bool] = None
        self._client = node.create_client(GetParameters,
                                          f'{self.driver_node}/get_parameters',
                                          qos_profile=SERVICE_CLIENT_QOS)
        self._waited = 0.0
        self._pending = False
        self._timer = node.create_timer(POLL_PERIOD, self._poll)

    def _poll(self) -> None:
        """Timer: ask once the driver's parameter service is there; give up after a while."""
        if self._pending:
            return
        self._waited += POLL_PERIOD
        if self._waited > GIVE_UP_AFTER:
            self.node.get_logger().debug(
                f'hand check: no driver {self.driver_node} after {GIVE_UP_AFTER:.0f} s')
            self._stop()
            return
        if not self._client.service_is_ready():
            return
        self._pending = True
        future = self._client.call_async(GetParameters.Request(names=['hand_profile']))
        future.add_done_callback(self._answered)

    def _answered(self, future) -> None:
        """Reply of the driver: compare and warn on a mismatch."""
        self._pending = False
        try:
            values = future.result().values
        except Exception as error:  # a driver that went away: try again on the next tick
            self.node.get_logger().debug(f'hand check: {error!r}')
            return
        self._stop()
        if not values or values[0].type != ParameterType.PARAMETER_STRING:
            self.node.get_logger().warning(
                f'hand check: driver {self.driver_node} has no hand_profile parameter')
            return
        self.driver_hand = values[0].string_value
        self.agrees = self.driver_hand == self.own_hand
        if self.agrees:
            self.node.get_logger().info(
                f'hand check: hand {self.own_hand} here and on the driver {self.driver_node}')
        else:
            self.node.get_logger().warning(
                f'hand mismatch: this node plans for hand_profile {self.own_hand!r} but the '
                f'driver {self.driver_node} uses {self.driver_hand!r}; start the whole graph '
                'with one hand (empty_basket.sh --hand, or hand:= of the launch file)')
        if self.on_result is not None:
            self.on_result(self.driver_hand)

    def _stop(self) -> None:
        """Cancel the timer and drop the client."""
        if self._timer is not None:
            self._timer.cancel()
            self.node.destroy_timer(self._timer)
            self._timer = None
        if self._client is not None:
            self.node.destroy_client(self._client)
            self._client = None
