"""The bin_picking nodes as real processes, for the benchmarks that go through the ROS graph.

:class:`NodeGraph` starts node executables the way ``scripts/empty_basket.sh`` does: each in
its own process group and session, with its installed ``config/<node>.yaml``, its own log
file, localhost-only discovery and UDP-only Fast DDS, in a free ROS domain held with a lock
for the life of the graph. Stopping sends SIGINT to every group, then SIGKILL to the ones
still alive after a grace period. :class:`GraphClient` is an rclpy node of its own Context
with blocking service calls and EmptyBasket goals (the graph's nodes answer in other
processes, so nothing here spins them). Its service clients (the action's too) keep every
reply (``node_support.SERVICE_CLIENT_QOS``): with rclpy's default a burst of replies to
other clients of the same service evicts a client's own reply.

Imports rclpy only inside :class:`GraphClient`: starting processes needs no ROS import.
"""
from __future__ import annotations

import fcntl
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, IO, List, Optional, Sequence, Tuple

NODE_NAMES = ('robot_driver', 'basket_detector', 'haf_grasp_planner', 'locomo_grasp_planner',
              'executive')
# the service (or the action's send_goal service) that shows a node is up
READY_SERVICES = {
    'robot_driver': '/robot_driver/scene_state',
    'basket_detector': '/basket_detector/detect_basket',
    'haf_grasp_planner': '/haf_grasp_planner/plan_grasps',
    'locomo_grasp_planner': '/locomo_grasp_planner/plan_grasps',
    'executive': '/executive/empty_basket/_action/send_goal',
}


def _domain_in_use(domain: int) -> bool:
    """True when a UDP socket is bound in the domain's port range (7400 + 250 d ...)."""
    low, high = 7400 + 250 * domain, 7400 + 250 * domain + 249
    try:
        listing = subprocess.run(['ss', '-Huan'], capture_output=True, text=True,
                                 timeout=5.0).stdout
    except (OSError, subprocess.SubprocessError):
        return False
    for line in listing.splitlines():
        parts = line.split()
        if len(parts) < 4:
            continue
        port = parts[3].rsplit(':', 1)[-1]
        if port.isdigit() and low <= int(port) <= high:
            return True
    return False


def hold_free_domain() -> Tuple[int, IO]:
    """(domain id, open lock file): a ROS domain in 1-100 that no other holder of the
    start script's lock uses and where no UDP port is bound. Keep the file open while the
    domain is in use. Raises RuntimeError when none is free."""
    domains = list(range(1, 101))
    random.shuffle(domains)
    for domain in domains:
        stream = open(f'/tmp/bin_picking_domain_{domain}.lock', 'w')
        try:
            fcntl.flock(stream, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            stream.close()
            continue
        if _domain_in_use(domain):
            stream.close()
            continue
        return domain, stream
    raise RuntimeError('no free ROS_DOMAIN_ID in 1-100')


def installed_node(name: str) -> Path:
    """The launcher of node ``name`` in this interpreter's prefix (``lib/bin_picking``)."""
    return Path(sys.prefix) / 'lib' / 'bin_picking' / name


def installed_config(name: str) -> Path:
    """The installed parameter file of node ``name`` (``share/bin_picking/config``)."""
    return Path(sys.prefix) / 'share' / 'bin_picking' / 'config' / f'{name}.yaml'


@dataclass
class NodeProcessInfo:
    """One started node: its process, log file and the offset its log was read to."""

    name: str
    process: subprocess.Popen
    log_path: Path
    read_offset: int = 0


class NodeGraph:
    """Node processes in one ROS domain (see the module docstring). A context manager.

    ``run_dir``: where logs go (a new temporary folder when empty). ``domain_id``: None
    picks a free one (and sets ``ROS_DOMAIN_ID`` for this process too, so that clients
    created afterwards see the graph).
    """

    def __init__(self, run_dir: str = '', domain_id: Optional[int] = None) -> None:
        self.run_dir = Path(run_dir) if run_dir else Path(
            tempfile.mkdtemp(prefix='bin_picking_graph_'))
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._lock: Optional[IO] = None
        if domain_id is None and not os.environ.get('ROS_DOMAIN_ID'):
            domain_id, self._lock = hold_free_domain()
        if domain_id is not None:
            os.environ['ROS_DOMAIN_ID'] = str(domain_id)
        self.domain_id = int(os.environ['ROS_DOMAIN_ID'])
        os.environ.pop('ROS_LOCALHOST_ONLY', None)
        if not os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE'):
            # the start script's profile: UDP on 127.0.0.1 only, nothing in /dev/shm
            from bin_picking.executive.dds_profile import profile_environment, write_profile
            os.environ.update(profile_environment(
                write_profile(self.run_dir / 'fastdds_profile.xml')))
        os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
        os.environ.setdefault('ROS_LOG_DIR', str(self.run_dir / 'ros_log'))
        self.nodes: Dict[str, NodeProcessInfo] = {}

    def __enter__(self) -> 'NodeGraph':
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self, name: str, parameters: Sequence[str] = (),
              executable: str = '') -> NodeProcessInfo:
        """Start node ``executable`` (default ``name``) with its installed config file and
        ``-p name:=value`` overrides; its output goes to ``<run_dir>/<name>.log``."""
        executable = executable or name
        path = installed_node(executable)
        if not path.exists():
            raise FileNotFoundError(f'{path} is not installed (run tools/bootstrap.sh)')
        arguments = [str(path), '--ros-args']
        config = installed_config(executable)
        if config.is_file():
            arguments += ['--params-file', str(config)]
        for parameter in parameters:
            arguments += ['-p', parameter]
        log_path = self.run_dir / f'{name}.log'
        with open(log_path, 'w') as log:
            process = subprocess.Popen(arguments, stdout=log, stderr=subprocess.STDOUT,
                                       env=dict(os.environ, PYTHONSAFEPATH='1'),
                                       start_new_session=True)
        info = NodeProcessInfo(name, process, log_path)
        self.nodes[name] = info
        return info

    def new_output(self, name: str) -> str:
        """What node ``name`` printed since the last call (for checks of its log)."""
        info = self.nodes[name]
        with open(info.log_path, errors='replace') as stream:
            stream.seek(info.read_offset)
            text = stream.read()
            info.read_offset = stream.tell()
        return text

    def output(self, name: str) -> str:
        """Everything node ``name`` printed so far."""
        return self.nodes[name].log_path.read_text(errors='replace')

    def dead_nodes(self) -> List[str]:
        """Names of the started nodes whose process has exited."""
        return [name for name, info in self.nodes.items() if info.process.poll() is not None]

    def stop(self, grace: float = 5.0) -> Dict[str, Optional[int]]:
        """SIGINT every process group, SIGKILL those alive after ``grace`` s; exit codes."""
        for info in self.nodes.values():
            if info.process.poll() is None:
                try:
                    os.killpg(info.process.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace
        for info in self.nodes.values():
            try:
                info.process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(info.process.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                info.process.wait(timeout=grace)
        codes = {name: info.process.returncode for name, info in self.nodes.items()}
        if self._lock is not None:
            self._lock.close()
            self._lock = None
        return codes


class GraphClient:
    """An rclpy node on its own Context that calls the graph's services and action.

    Calls block; the node is spun by this object while it waits. Every call returns the
    reply (or None when none came within the timeout) and the wall time it took, s.
    """

    def __init__(self, name: str = 'bin_picking_graph_client', context=None) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self._own_context = context is None
        self.context = context if context is not None else Context()
        if self._own_context:
            rclpy.init(context=self.context)
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._clients: Dict[str, object] = {}

    def close(self) -> None:
        """Destroy the node (and the Context when this object created it)."""
        import rclpy
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        if self._own_context:
            rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> 'GraphClient':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def spin_for(self, seconds: float) -> None:
        """Process callbacks for ``seconds`` s."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))

    def client(self, service_type, name: str):
        """A (cached) service client of ``service_type`` for ``name``."""
        from bin_picking.node_support import SERVICE_CLIENT_QOS
        key = f'{name}:{service_type.__name__}'
        if key not in self._clients:
            self._clients[key] = self.node.create_client(service_type, name,
                                                         qos_profile=SERVICE_CLIENT_QOS)
        return self._clients[key]

    def wait_for_services(self, names: Sequence[Tuple[str, object]], timeout: float
                          ) -> List[str]:
        """Names (of ``(name, type)`` pairs) not ready after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        missing = [name for name, _ in names]
        while missing and time.monotonic() < deadline:
            missing = [name for name, kind in names
                       if not self.client(kind, name).service_is_ready()]
            if missing:
                self.executor.spin_once(timeout_sec=0.1)
        return missing

    def wait_for_nodes(self, graph: NodeGraph, names: Sequence[str], timeout: float
                       ) -> List[str]:
        """Start-up wait: the node names whose ready service (:data:`READY_SERVICES`) did
        not appear within ``timeout`` s, or whose process exited meanwhile."""
        deadline = time.monotonic() + timeout
        while True:
            dead = [name for name in graph.dead_nodes() if name in names]
            if dead:
                return sorted(dead)
            found = dict(self.node.get_service_names_and_types())
            missing = [name for name in names
                       if READY_SERVICES.get(name, f'/{name}/list_parameters') not in found]
            if not missing or time.monotonic() > deadline:
                return missing
            self.executor.spin_once(timeout_sec=0.2)

    def call(self, service_type, name: str, request, timeout: float
             ) -> Tuple[Optional[object], float]:
        """(reply or None, seconds): one call; the wait for the service counts."""
        client = self.client(service_type, name)
        started = time.monotonic()
        deadline = started + timeout
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                return None, time.monotonic() - started
            self.executor.spin_once(timeout_sec=0.05)
        future = client.call_async(request)
        while not future.done():
            if time.monotonic() > deadline:
                client.remove_pending_request(future)
                return None, time.monotonic() - started
            self.executor.spin_once(timeout_sec=0.02)
        return future.result(), time.monotonic() - started

    def call_many(self, service_type, name: str, requests: Sequence[object], timeout: float,
                  qos_profile=None) -> List[Tuple[Optional[object], float]]:
        """Send ``requests`` at once from as many separate clients; (reply or None, s from
        the common start) for each, None after ``timeout`` s. ``qos_profile``: the clients'
        QoS (default ``SERVICE_CLIENT_QOS``; another one only to measure what it loses)."""
        from bin_picking.node_support import SERVICE_CLIENT_QOS
        qos_profile = qos_profile or SERVICE_CLIENT_QOS
        clients = [self.node.create_client(service_type, name, qos_profile=qos_profile)
                   for _ in requests]
        try:
            deadline = time.monotonic() + timeout
            while not all(c.service_is_ready() for c in clients):
                if time.monotonic() > deadline:
                    return [(None, timeout) for _ in requests]
                self.executor.spin_once(timeout_sec=0.05)
            started = time.monotonic()
            futures = [c.call_async(r) for c, r in zip(clients, requests)]
            finished: Dict[int, float] = {}
            deadline = started + timeout
            while len(finished) < len(futures) and time.monotonic() < deadline:
                self.executor.spin_once(timeout_sec=0.02)
                for index, future in enumerate(futures):
                    if index not in finished and future.done():
                        finished[index] = time.monotonic() - started
            return [(futures[i].result(), finished[i]) if i in finished
                    else (None, time.monotonic() - started) for i in range(len(futures))]
        finally:
            for c in clients:
                self.node.destroy_client(c)

    def send_goal(self, goal, timeout: float, result_timeout: float = 0.0,
                  cancel: bool = False, action_name: str = '/executive/empty_basket'):
        """Send an EmptyBasket goal. Returns (accepted or None when the server did not
        answer, status, result, seconds to the goal response). ``result_timeout`` > 0
        waits that long for the result (status None when none came); ``cancel`` cancels
        the goal as soon as it is accepted and waits for its result."""
        from rclpy.action import ActionClient

        from bin_picking.node_support import SERVICE_CLIENT_QOS
        from bin_picking_interfaces.action import EmptyBasket
        client = ActionClient(self.node, EmptyBasket, action_name,
                              goal_service_qos_profile=SERVICE_CLIENT_QOS,
                              result_service_qos_profile=SERVICE_CLIENT_QOS,
                              cancel_service_qos_profile=SERVICE_CLIENT_QOS)
        try:
            started = time.monotonic()
            deadline = started + timeout
            while not client.server_is_ready():
                if time.monotonic() > deadline:
                    return None, None, None, time.monotonic() - started
                self.executor.spin_once(timeout_sec=0.05)
            started = time.monotonic()
            send = client.send_goal_async(goal)
            while not send.done():
                if time.monotonic() > started + timeout:
                    return None, None, None, time.monotonic() - started
                self.executor.spin_once(timeout_sec=0.02)
            answered = time.monotonic() - started
            handle = send.result()
            if handle is None or not handle.accepted:
                return False, None, None, answered
            if not cancel and result_timeout <= 0:
                return True, None, None, answered
            if cancel:
                handle.cancel_goal_async()
            result = handle.get_result_async()
            wait = result_timeout if result_timeout > 0 else 30.0
            end = time.monotonic() + wait
            while not result.done() and time.monotonic() < end:
                self.executor.spin_once(timeout_sec=0.05)
            if not result.done():
                return True, None, None, answered
            return True, result.result().status, result.result().result, answered
        finally:
            client.destroy()
