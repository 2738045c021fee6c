"""Small helpers every bin_picking node uses: guarded service callbacks, a bounded request
queue for slow services, the QoS of services and of their clients, and start-up / spin /
clean shutdown.

Imports rclpy: only for node modules, never for cores.
"""
from __future__ import annotations

import contextlib
import functools
import math
import os
import signal
import sys
import threading
import time
import traceback
from typing import Callable, Iterator, Optional, Type

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

# Requests waiting in DDS before a callback takes them. rclpy's default (depth 10, keep
# last) silently drops the oldest request when more arrive at once than the node takes:
# 16 simultaneous plan_grasps calls lost 5. 100 is far above any queue this graph builds.
SERVICE_QOS = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=100,
                         reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.VOLATILE)

# The clients of our services. A service's replies all go out on one reply topic, so every
# client of that service receives the replies to *all* its clients and rmw_fastrtps drops
# the ones that are not its own only when the client takes them, one per executor turn.
# With rclpy's default client QoS (keep last 10) a burst of more than 10 replies to other
# clients evicts a client's own reply before it is taken, silently: 16 simultaneous
# plan_grasps calls from fresh clients lost 1-2 replies in 11 of 20 rounds
# (tools/lost_replies.py). Keep all: no reply is evicted before its client has seen it (Fast
# DDS bounds the history at 5000 samples; a spun client drains it at every turn).
SERVICE_CLIENT_QOS = QoSProfile(history=QoSHistoryPolicy.KEEP_ALL, depth=SERVICE_QOS.depth,
                                reliability=QoSReliabilityPolicy.RELIABLE,
                                durability=QoSDurabilityPolicy.VOLATILE)

# State a viewer started later must still see (markers, camera pose): the last message is
# kept by the publisher and sent to every new subscriber (RViz "Transient Local").
LATCHED_QOS = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=1,
                         reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)

# A refused request because the node is busy starts with this (success=false): callers such
# as the executive tell "busy, try later or elsewhere" from "nothing to grasp".
BUSY_PREFIX = 'busy:'

SHUTDOWN_GRACE = 1.0   # s after SIGINT/SIGTERM for running work to end (an executive's result)
EXIT_DEADLINE = 1.5    # s after SIGINT/SIGTERM at most until the process ends
SPIN_PERIOD = 0.1      # s, longest wait of the main thread between signal checks

_in_flight_lock = threading.Lock()
_in_flight = 0         # guarded service callbacks running now (all nodes of this process)
_closing = threading.Event()   # set when spin_node destroys the node after a signal


def callbacks_in_flight() -> int:
    """Number of guarded service callbacks running in this process right now."""
    with _in_flight_lock:
        return _in_flight


def _count_in_flight(step: int) -> None:
    global _in_flight
    with _in_flight_lock:
        _in_flight += step


@contextlib.contextmanager
def counted_work() -> Iterator[None]:
    """Count a long callback (an action goal) as running work for the shutdown in
    :func:`spin_node` (guarded services are counted already)."""
    _count_in_flight(+1)
    try:
        yield
    finally:
        _count_in_flight(-1)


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
            _count_in_flight(+1)
            try:
                return callback(request, response)
            except ValueError as error:
                if _closing.is_set():
                    return response
                node.get_logger().warning(f'{name}: refused: {error}')
                response.success = False
                response.message = str(error)
            except Exception as error:  # keep serving whatever went wrong
                if _closing.is_set():   # the node was destroyed under it at shutdown
                    return response
                node.get_logger().error(f'{name}: internal error: {error!r}\n'
                                        + traceback.format_exc())
                response.success = False
                response.message = f'internal error in {name}: {error!r}'
            finally:
                _count_in_flight(-1)
                node.get_logger().debug(f'{name} took {time.perf_counter() - started:.3f} s')
            return response
        return wrapper
    return decorate


class Busy(ValueError):
    """A request refused because the node is busy; the message starts with BUSY_PREFIX."""


class RequestQueue:
    """One request at a time through a slow core, at most ``queue_length`` waiting behind it.

    A request that finds the queue full is refused at once. A waiting request is refused as
    soon as what is left of its time budget is less than a plan takes (the running average
    of the last turns), so that a request that is served is served within its budget and
    one that cannot be is told so in time, instead of being lost or answered after its
    caller gave up. Thread-safe: service callbacks run in a reentrant callback group on a
    multi-threaded executor.
    """

    def __init__(self, queue_length: int) -> None:
        self.queue_length = int(queue_length)
        self._condition = threading.Condition()
        self._running = False
        self._waiting = 0
        self.typical = 0.0     # s, running average of a turn's duration (0: none yet)

    def state(self) -> tuple:
        """(running: bool, waiting: int) right now."""
        with self._condition:
            return self._running, self._waiting

    @contextlib.contextmanager
    def turn(self, budget: float) -> Iterator[float]:
        """Wait for this request's turn; yield the seconds left of ``budget`` (s, > 0).

        Raises Busy when the queue is full, or when the turn has not come while enough of
        ``budget`` was left for a typical plan.
        """
        arrived = time.monotonic()
        deadline = arrived + budget
        with self._condition:
            if self._running and self._waiting >= self.queue_length:
                raise Busy(f'{BUSY_PREFIX} one request is being planned and {self._waiting} '
                           f'wait (queue length {self.queue_length}); refused at once, '
                           'try again later')
            self._waiting += 1
            try:
                ahead = self._waiting - 1 + int(self._running)
                while self._running:
                    latest_start = deadline - self.typical
                    remaining = latest_start - time.monotonic()
                    if remaining <= 0.0 or not self._condition.wait(remaining):
                        if self._running:
                            waited = f'{BUSY_PREFIX} waited {time.monotonic() - arrived:.2f} s ' \
                                f'behind {ahead} earlier request(s)'
                            if self.typical > 0.0:
                                raise Busy(f'{waited}; a plan takes about {self.typical:.2f} '
                                           f's, more than is left of the {budget:.2f} s time '
                                           'budget')
                            raise Busy(f'{waited} without starting: its {budget:.2f} s time '
                                       'budget is used up')
                self._running = True
            finally:
                self._waiting -= 1
        started = time.monotonic()
        try:
            yield max(1e-3, deadline - started)
        finally:
            with self._condition:
                duration = time.monotonic() - started
                self.typical = duration if self.typical == 0.0 \
                    else 0.5 * (self.typical + duration)
                self._running = False
                self._condition.notify_all()


def queued_service(queue: RequestQueue, default_budget: Callable[[], float]) -> Callable:
    """Decorator for a service callback whose request has a ``time_budget`` field (s, 0 =
    the node's own ``default_budget()``): the callback runs in its turn of ``queue``.

    A request that waited gets the rest of its budget as its ``time_budget``, so the answer
    comes within the budget it asked for; one refused raises Busy (put guarded_service
    around this decorator so that it becomes success=false with the message). A budget that
    is not a positive finite number is passed on unchanged for the core to refuse; the
    queue then waits at most ``default_budget()``.
    """
    def decorate(callback: Callable) -> Callable:
        @functools.wraps(callback)
        def wrapper(request, response):
            requested = float(request.time_budget)
            valid = math.isfinite(requested) and requested >= 0.0
            budget = requested if valid and requested > 0.0 else float(default_budget())
            arrived = time.monotonic()
            with queue.turn(budget) as remaining:
                if valid and time.monotonic() - arrived > 0.01:
                    request.time_budget = float(remaining)
                return callback(request, response)
        return wrapper
    return decorate


def spin_node(node_type: Type[Node], args: Optional[list] = None,
              threads: Optional[int] = None) -> int:
    """Create ``node_type()``, spin it until SIGINT/SIGTERM or shutdown, clean up; exit code.

    The node is created, spun and destroyed in one thread of its own ("node thread"), so
    the main thread only waits and handles SIGINT and SIGTERM at once, whatever a callback
    is doing. ``threads`` (default: the node class's ``EXECUTOR_THREADS``, else 4) workers
    of a MultiThreadedExecutor run the callbacks; 1 means a SingleThreadedExecutor in the
    node thread itself (a node whose library is bound to the thread that created it, like
    pybullet's renderer).

    On SIGINT or SIGTERM (also repeated): the node's ``request_shutdown()`` is called if it
    has one, the executor keeps spinning until its ``shutdown_ready()`` says so or
    SHUTDOWN_GRACE s have passed (an executive sends its running goal a result), then the
    node is destroyed and the process ends with exit code 0 (``os._exit`` after flushing the
    output: no traceback, no interpreter teardown), within EXIT_DEADLINE s of the signal;
    work still running then (a long plan or motion) is not waited for. Without a signal
    (rclpy shut down otherwise) the exit code is returned. Invalid parameters at start-up
    (a ValueError) print their message and return 1.
    """
    stop = threading.Event()
    signals_received: list = []
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    count = int(threads or getattr(node_type, 'EXECUTOR_THREADS', 4))
    outcome = {'code': 0}

    def on_signal(signum, _frame) -> None:
        # only flags: the node thread notices within SPIN_PERIOD
        signals_received.append(signum)
        stop.set()

    def node_thread() -> None:
        executor = SingleThreadedExecutor() if count <= 1 \
            else MultiThreadedExecutor(num_threads=count)
        node = None
        try:
            try:
                node = node_type()
            except ValueError as error:  # invalid parameters at start-up
                print(f'[{node_type.__name__}] cannot start: {error}', flush=True)
                outcome['code'] = 1
                return
            executor.add_node(node)
            _spin_until(executor, node, lambda: stop.is_set() or not rclpy.ok())
            if stop.is_set():
                name = signal.Signals(signals_received[0]).name
                node.get_logger().info(f'{name} received: shutting down')
                request_shutdown = getattr(node, 'request_shutdown', None)
                if request_shutdown is not None:
                    request_shutdown()
                ready = getattr(node, 'shutdown_ready', lambda: True)
                deadline = time.monotonic() + SHUTDOWN_GRACE
                _spin_until(executor, node,
                            lambda: ready() or time.monotonic() > deadline or not rclpy.ok())
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            if stop.is_set():
                _closing.set()      # a callback still computing fails quietly from now on
            try:
                executor.shutdown(timeout_sec=0.0)
                if node is not None:
                    node.destroy_node()
            except Exception as error:  # cleanup must not turn a clean stop into a traceback
                print(f'[{node_type.__name__}] error while shutting down: {error!r}',
                      flush=True)

    previous = {number: signal.signal(number, on_signal)
                for number in (signal.SIGINT, signal.SIGTERM)}
    worker = threading.Thread(target=node_thread, name='node', daemon=True)
    worker.start()
    while worker.is_alive() and not stop.is_set():
        worker.join(SPIN_PERIOD)
    if stop.is_set():
        worker.join(max(0.0, EXIT_DEADLINE - SPIN_PERIOD))
    if worker.is_alive() or callbacks_in_flight() > 0 or stop.is_set():
        # after a signal, or with a callback still computing (a plan, a motion): end now.
        # The DDS participant is deleted first (the others see this node leave at once,
        # not after the lease); the interpreter's own teardown (0.6-0.9 s measured on a
        # loaded machine) would only delay the exit.
        if not worker.is_alive():
            try:
                rclpy.try_shutdown()
                context = rclpy.get_default_context()
                context.destroy()
            except Exception:  # the process ends either way
                pass
        sys.stdout.flush()
        sys.stderr.flush()
        _flush_c_streams()
        os._exit(outcome['code'])
    rclpy.try_shutdown()
    for number, handler in previous.items():
        signal.signal(number, handler if handler is not None else signal.SIG_DFL)
    return outcome['code']


def _flush_c_streams() -> None:
    """fflush(NULL): the ROS console output is C stdio, which os._exit does not flush."""
    try:
        import ctypes
        ctypes.CDLL(None).fflush(None)
    except Exception:  # no libc symbol: nothing more to flush
        pass


def _spin_until(executor, node: Node, done: Callable[[], bool]) -> None:
    """Spin ``executor`` until ``done()``; an exception escaping a callback is logged."""
    while not done():
        try:
            executor.spin_once(timeout_sec=SPIN_PERIOD)
        except (KeyboardInterrupt, ExternalShutdownException):
            raise
        except Exception as error:  # keep serving: a callback failed without a guard
            node.get_logger().error(f'callback failed: {error!r}\n' + traceback.format_exc())
