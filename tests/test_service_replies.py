"""Every client gets its reply when many clients call one service at once (issue 12.3).

A service's replies all go out on one reply topic, so each reply reaches every client of the
service, and rmw_fastrtps drops the replies that are not a client's own only when that client
takes them. The test makes a burst of replies deterministic: 16 clients send one request
each, the client node is not spun until the server has answered all 16 and the replies had
time to arrive, then it is spun. With rclpy's default client QoS (keep last 10) the 6 replies
that came first are evicted from every client's history before their clients see them (what
lost 1-2 of 16 plan_grasps replies in ``bench robustness``); with
``node_support.SERVICE_CLIENT_QOS`` (keep all), which every bin_picking client uses, none is.
"""
from __future__ import annotations

import threading
import time

import pytest

pytestmark = pytest.mark.ros

CLIENTS = 16
SERVICE = '/service_replies_probe'


@pytest.fixture
def trigger_server():
    """A Trigger service (the nodes' SERVICE_QOS) on a Context of its own, spun in a
    thread; yields the list of requests it answered."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_srvs.srv import Trigger

    from bin_picking.node_support import SERVICE_QOS
    context = Context()
    rclpy.init(context=context)
    node = Node('service_replies_server', context=context)
    answered = []

    def answer(request, response):
        answered.append(time.monotonic())
        response.success = True
        response.message = f'reply {len(answered)}'
        return response
    node.create_service(Trigger, SERVICE, answer, qos_profile=SERVICE_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        yield answered
    finally:
        stop.set()
        thread.join(timeout=5.0)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def lost_in_a_burst(ros_context, ros_executor, answered, qos_profile) -> int:
    """Requests of :data:`CLIENTS` fresh clients (``qos_profile``) whose reply never came,
    when all replies arrive before the client node is spun again."""
    from rclpy.node import Node
    from std_srvs.srv import Trigger
    node = Node('service_replies_client', context=ros_context)
    ros_executor.add_node(node)
    clients = [node.create_client(Trigger, SERVICE, qos_profile=qos_profile)
               for _ in range(CLIENTS)]
    deadline = time.monotonic() + 30.0
    while not all(client.service_is_ready() for client in clients):
        assert time.monotonic() < deadline, 'the probe service did not come up'
        ros_executor.spin_once(timeout_sec=0.05)
    before = len(answered)
    futures = [client.call_async(Trigger.Request()) for client in clients]
    deadline = time.monotonic() + 30.0
    while len(answered) < before + CLIENTS:   # not spinning the clients meanwhile
        assert time.monotonic() < deadline, f'the server answered {len(answered) - before}'
        time.sleep(0.01)
    time.sleep(1.0)   # the replies travel to every client's reader (ms on localhost)
    deadline = time.monotonic() + 5.0
    while not all(future.done() for future in futures) and time.monotonic() < deadline:
        ros_executor.spin_once(timeout_sec=0.02)
    lost = sum(1 for future in futures if not future.done())
    for future in futures:
        assert not future.done() or future.result().success
    ros_executor.remove_node(node)
    node.destroy_node()
    return lost


def test_a_burst_of_replies_reaches_every_client(ros_context, ros_executor, trigger_server):
    from bin_picking.node_support import SERVICE_CLIENT_QOS
    assert lost_in_a_burst(ros_context, ros_executor, trigger_server, SERVICE_CLIENT_QOS) == 0


def test_rclpy_default_client_qos_loses_replies_in_that_burst(ros_context, ros_executor,
                                                              trigger_server):
    """The same burst with the clients as they were before the fix: replies are lost (so
    the test above reproduces the defect, and tells when rclpy/Fast DDS stop needing it)."""
    from rclpy.qos import qos_profile_services_default
    assert qos_profile_services_default.depth < CLIENTS
    assert lost_in_a_burst(ros_context, ros_executor, trigger_server,
                           qos_profile_services_default) > 0


def test_shipped_clients_keep_every_reply(ros_context):
    """The benchmark's GraphClient and the executive's ServiceCaller use SERVICE_CLIENT_QOS."""
    import threading as _threading

    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.node import Node
    from std_srvs.srv import Trigger

    from bin_picking.benchmarks.node_graph import GraphClient
    from bin_picking.executive.executive_node import ServiceCaller
    from bin_picking.node_support import SERVICE_CLIENT_QOS
    graph_client = GraphClient('service_replies_graph_client', context=ros_context)
    try:
        assert graph_client.client(Trigger, SERVICE).qos_profile == SERVICE_CLIENT_QOS
    finally:
        graph_client.close()
    node = Node('service_replies_caller', context=ros_context)
    try:
        caller = ServiceCaller(node, Trigger, SERVICE, ReentrantCallbackGroup(),
                               _threading.Event())
        assert caller.client.qos_profile == SERVICE_CLIENT_QOS
    finally:
        node.destroy_node()
