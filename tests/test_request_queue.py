"""RequestQueue: one request at a time, a bounded wait, refusals in time (threads, no ROS)."""
import threading
import time

import pytest

from bin_picking.node_support import BUSY_PREFIX, Busy, RequestQueue

pytestmark = pytest.mark.ros   # node_support imports rclpy


def test_full_queue_refuses_at_once_and_waiting_requests_get_the_rest_of_their_budget():
    queue = RequestQueue(queue_length=1)
    release = threading.Event()
    started = threading.Event()
    remaining = []

    def first():
        with queue.turn(5.0):
            started.set()
            release.wait(5.0)

    def second():
        with queue.turn(5.0) as left:
            remaining.append(left)

    threads = [threading.Thread(target=first)]
    threads[0].start()
    assert started.wait(5.0)
    threads.append(threading.Thread(target=second))
    threads[1].start()
    deadline = time.monotonic() + 5.0
    while queue.state() != (True, 1):
        assert time.monotonic() < deadline
        time.sleep(0.01)
    before = time.monotonic()
    with pytest.raises(Busy) as refused:          # 1 planning + 1 waiting: full
        with queue.turn(5.0):
            pass
    assert time.monotonic() - before < 0.1
    assert str(refused.value).startswith(BUSY_PREFIX) and 'queue length 1' in str(refused.value)
    time.sleep(0.3)
    release.set()
    for thread in threads:
        thread.join(5.0)
    assert remaining and 4.0 < remaining[0] < 4.8     # 5 s budget minus the ~0.3 s waited
    assert queue.state() == (False, 0)


def test_a_request_whose_budget_runs_out_while_waiting_is_refused_then():
    queue = RequestQueue(queue_length=3)
    release = threading.Event()
    started = threading.Event()

    def first():
        with queue.turn(5.0):
            started.set()
            release.wait(5.0)

    thread = threading.Thread(target=first)
    thread.start()
    assert started.wait(5.0)
    before = time.monotonic()
    with pytest.raises(Busy) as refused:
        with queue.turn(0.3):
            pass
    assert 0.25 < time.monotonic() - before < 1.0
    assert 'time budget' in str(refused.value) and '1 earlier request' in str(refused.value)
    release.set()
    thread.join(5.0)
    assert queue.typical > 0.25                # the first turn took that long
    with queue.turn(0.3) as left:              # free again: starts at once
        assert left > 0.25


def test_a_waiting_request_with_less_budget_than_a_plan_takes_is_refused_at_once():
    queue = RequestQueue(queue_length=3)
    queue.typical = 2.0                        # plans have been taking 2 s
    release = threading.Event()
    started = threading.Event()

    def first():
        with queue.turn(5.0):
            started.set()
            release.wait(5.0)

    thread = threading.Thread(target=first)
    thread.start()
    assert started.wait(5.0)
    before = time.monotonic()
    with pytest.raises(Busy) as refused:
        with queue.turn(1.5):
            pass
    assert time.monotonic() - before < 0.1
    assert 'a plan takes about 2.00 s' in str(refused.value)
    release.set()
    thread.join(5.0)
