"""Small helpers every bin_picking node uses: guarded service callbacks and start-up.

Imports rclpy: only for node modules, never for cores.
"""
from __future__ import annotations

import functools
import time
import traceback
from typing import Callable, Optional, Type

import rclpy
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.node import Node


def guarded_service(node: Node, name: str) -> Callable:
    """Decorator for a service callback ``(request, response) -> response``.

    A ValueError (the cores' precise input errors, PlanningError, SettingsError) becomes
    ``success=False`` with its message; any other exception too, logged with its traceback.
    The node keeps serving either way.
    """
    def decorate(callback: Callable) -> Callable:
        @functools.wraps(callback)
        def wrapper(request, response):
            started = time.perf_counter()
            try:
                return callback(request, response)
            except ValueError as error:
                node.get_logger().warning(f'{name}: refused: {error}')
                response.success = False
                response.message = str(error)
            except Exception as error:  # keep serving whatever went wrong
                node.get_logger().error(f'{name}: internal error: {error!r}\n'
                                        + traceback.format_exc())
                response.success = False
                response.message = f'internal error in {name}: {error!r}'
            node.get_logger().debug(f'{name} took {time.perf_counter() - started:.3f} s')
            return response
        return wrapper
    return decorate


def spin_node(node_type: Type[Node], args: Optional[list] = None,
              executor_factory: Optional[Callable[[], Executor]] = None) -> int:
    """Create ``node_type()``, spin it until Ctrl-C or shutdown, clean up; return exit code.

    ``executor_factory`` builds the executor (e.g. a MultiThreadedExecutor for a node whose
    callbacks wait on other services); without it the node spins on rclpy's default one.
    Invalid parameters at start-up (a ValueError) print their message and return 1.
    """
    rclpy.init(args=args)
    node = None
    executor = executor_factory() if executor_factory is not None else None
    try:
        node = node_type()
        if executor is None:
            rclpy.spin(node)
        else:
            executor.add_node(node)
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as error:  # invalid parameters at start-up
        print(f'[{node_type.__name__}] cannot start: {error}', flush=True)
        return 1
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
