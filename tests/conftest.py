"""Test isolation for bin_picking.

Every pytest run gets its own ROS_DOMAIN_ID, localhost-only UDP-only Fast DDS transport
(the start script's profile: no /dev/shm segments) and a temporary ROS_LOG_DIR, set before
any rclpy.init. Fixtures give in-process ROS tests their own Context and executor, and start
node executables as separate processes that are always killed (whole process group).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Iterator, List, Optional

import pytest

REPO = Path(__file__).resolve().parent.parent
# ../shared beside the project; from a git worktree in <root>/wt/<name>, <root>/shared
SHARED_PCD_DIR = next((folder for folder in (REPO.parent / 'shared' / 'data' / 'haf_grasping_pcd',
                                             REPO.parent.parent / 'shared' / 'data'
                                             / 'haf_grasping_pcd') if folder.is_dir()),
                      REPO.parent / 'shared' / 'data' / 'haf_grasping_pcd')

_LOG_DIR = tempfile.mkdtemp(prefix='bin_picking_ros_log_')
os.environ['ROS_DOMAIN_ID'] = os.environ.get('BIN_PICKING_TEST_DOMAIN_ID',
                                             str(1 + os.getpid() % 100))
os.environ.pop('ROS_LOCALHOST_ONLY', None)
os.environ['ROS_LOG_DIR'] = _LOG_DIR
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
# the start script's Fast DDS profile: UDP on 127.0.0.1 only (no /dev/shm segments; under
# ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST rmw_fastrtps would add shared memory), 3 s lease
from bin_picking.executive.dds_profile import profile_environment, write_profile  # noqa: E402
DDS_PROFILE = write_profile(Path(_LOG_DIR) / 'fastdds_profile.xml')
os.environ.update(profile_environment(DDS_PROFILE))


_SHM = Path('/dev/shm')
_SHM_AT_START = set(os.listdir(_SHM)) if _SHM.is_dir() else set()


def _shm_segments_in_use() -> set:
    """Paths under /dev/shm that some live process has open or mapped."""
    in_use = set()
    for proc in Path('/proc').iterdir():
        if not proc.name.isdigit():
            continue
        try:
            in_use.update(line.split(None, 5)[5].strip() for line in
                          (proc / 'maps').read_text().splitlines()
                          if '/dev/shm/' in line and len(line.split(None, 5)) == 6)
            in_use.update(os.readlink(fd) for fd in (proc / 'fd').iterdir())
        except (OSError, IndexError):
            continue
    return in_use


def pytest_sessionfinish(session, exitstatus):
    """Remove Fast DDS shared-memory segments this run left behind (a node killed with
    SIGKILL in a fault test cannot clean up its own): only segments that appeared during
    the run and that no live process has open."""
    if not _SHM.is_dir():
        return
    in_use = _shm_segments_in_use()
    for name in set(os.listdir(_SHM)) - _SHM_AT_START:
        path = _SHM / name
        if 'fastrtps_' in name and str(path) not in in_use:
            try:
                path.unlink()
            except OSError:
                pass


def installed_executable(name: str) -> Path:
    """Path of a node launcher installed for ``ros2 run`` (``<prefix>/lib/bin_picking``)."""
    return Path(sys.prefix) / 'lib' / 'bin_picking' / name


@pytest.fixture
def haf_pcd_dir() -> Path:
    """The real Kinect clouds of haf_grasping (../shared/data/haf_grasping_pcd), or skip."""
    if not SHARED_PCD_DIR.is_dir():
        pytest.skip(f'real clouds not available: {SHARED_PCD_DIR} is absent')
    return SHARED_PCD_DIR


@pytest.fixture
def ros_context():
    """An initialised rclpy Context of its own, shut down after the test."""
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


@pytest.fixture
def ros_executor(ros_context):
    """A SingleThreadedExecutor on the test's own Context."""
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor(context=ros_context)
    yield executor
    executor.shutdown(timeout_sec=2.0)


def spin_until_done(executor, future, timeout: float):
    """Spin ``executor`` until ``future`` is done; fail the test after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not future.done():
        if time.monotonic() > deadline:
            pytest.fail(f'timed out after {timeout} s waiting for a ROS future')
        executor.spin_once(timeout_sec=0.05)
    return future.result()


def call_service(node, executor, service_type, name: str, request, timeout: float = 30.0):
    """Call a service from ``node`` (waiting up to ``timeout`` s for it) and return the reply."""
    from bin_picking.node_support import SERVICE_CLIENT_QOS
    client = node.create_client(service_type, name, qos_profile=SERVICE_CLIENT_QOS)
    deadline = time.monotonic() + timeout
    while not client.wait_for_service(timeout_sec=0.1):
        executor.spin_once(timeout_sec=0.0)
        if time.monotonic() > deadline:
            pytest.fail(f'service {name} did not appear within {timeout} s')
    future = client.call_async(request)
    remaining = max(1.0, deadline - time.monotonic())
    result = spin_until_done(executor, future, remaining)
    node.destroy_client(client)
    return result


class NodeProcess:
    """A node executable in its own process group (killed with the whole group)."""

    def __init__(self, executable: str, arguments: Optional[List[str]] = None,
                 env: Optional[dict] = None):
        path = installed_executable(executable)
        if not path.exists():
            raise FileNotFoundError(f'{path} is not installed')
        self.log_path = Path(_LOG_DIR) / f'{executable}-{time.monotonic_ns()}.out'
        self._log = open(self.log_path, 'w')
        self.process = subprocess.Popen(
            [str(path)] + list(arguments or []), stdout=self._log, stderr=subprocess.STDOUT,
            env=dict(os.environ, **(env or {})), start_new_session=True)

    def output(self) -> str:
        """What the process printed so far."""
        self._log.flush()
        return self.log_path.read_text()

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT the group, then SIGKILL after ``timeout`` s; return the exit code."""
        if self.process.poll() is None:
            try:
                os.killpg(self.process.pid, signal.SIGINT)
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=timeout)
            except ProcessLookupError:
                pass
        self._log.close()
        return self.process.returncode


@pytest.fixture
def start_node() -> Iterator:
    """Factory fixture: ``start_node('robot_driver', ['--ros-args', ...])`` -> NodeProcess."""
    started: List[NodeProcess] = []

    def start(executable: str, arguments: Optional[List[str]] = None,
              env: Optional[dict] = None) -> NodeProcess:
        node_process = NodeProcess(executable, arguments, env)
        started.append(node_process)
        return node_process

    yield start
    for node_process in started:
        node_process.stop()
