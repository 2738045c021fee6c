"""Start-up check of the node launchers in lib/bin_picking (no rclpy imported here).

With ROS 2 from PyPI wheels, the package ``ros_wheels_bootstrapper`` re-executes Python once
with LD_LIBRARY_PATH pointing at the wheels' libraries and marks the environment as done. A
launcher started from *another* such environment (for example ``ros2 run`` from a second
venv) inherits that mark and the other environment's library path, so this interpreter's own
generated interfaces fail to load. The check below notices that case and redoes the
bootstrap for this interpreter. Under a regular ROS install (no bootstrapper) it does nothing.
"""
import importlib.util
import os
import sys

_GUARD = '_BIN_PICKING_LAUNCHER_REBOOTSTRAPPED'


def ensure_own_ros_libraries() -> None:
    """Re-exec this interpreter with its own ROS wheel libraries if another venv's are set."""
    if os.environ.get(_GUARD) or importlib.util.find_spec('ros_wheels_bootstrapper') is None:
        return
    own_lib = os.path.join(sys.prefix, 'lib')
    library_path = os.environ.get('LD_LIBRARY_PATH', '').split(os.pathsep)
    if own_lib in library_path:
        return
    environment = dict(os.environ)
    environment.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    environment.pop('LD_LIBRARY_PATH', None)
    environment[_GUARD] = '1'
    os.execve(sys.executable, [sys.executable] + sys.argv, environment)
