"""Count service replies lost to freshly created clients (issue 12, defect 3).

Starts one planner node as a process (the way ``bench robustness`` does), then for each
round creates a new client participant with ``--clients`` fresh PlanGrasps clients, waits
until every client says the service is ready, sends one request from each at once and
counts the requests not answered within ``--timeout`` s. The planner runs with
``PYTHONWARNINGS=always`` so that every reply rclpy failed to send ("failed to send
response (timeout)") is in its log, not only the first one.

    python tools/lost_replies.py --rounds 20 --clients 16 [--planner locomo_grasp_planner]
        [--rclpy-default-qos]   # the clients as before the fix

Prints one line per round and a total; exit code 0 when no reply was lost.
"""
from __future__ import annotations

import argparse
import os
import sys
import time


def main(argv=None) -> int:
    """Command line (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--planner', default='haf_grasp_planner',
                        choices=('haf_grasp_planner', 'locomo_grasp_planner'))
    parser.add_argument('--rounds', type=int, default=20)
    parser.add_argument('--clients', type=int, default=16)
    parser.add_argument('--timeout', type=float, default=10.0, help='s per round')
    parser.add_argument('--same-participant', action='store_true',
                        help='create every round\'s clients on one client node (default: a '
                             'new participant per round, as bench robustness does)')
    parser.add_argument('--rclpy-default-qos', action='store_true',
                        help="the clients with rclpy's default service QoS (keep last 10), "
                             'as before the fix, instead of node_support.SERVICE_CLIENT_QOS')
    parser.add_argument('--run-dir', default='')
    args = parser.parse_args(argv)

    os.environ['PYTHONWARNINGS'] = 'always'   # inherited by the planner process only
    from bin_picking.benchmarks.node_graph import GraphClient, NodeGraph
    from bin_picking.benchmarks.robustness import plan_request
    from bin_picking_interfaces.srv import PlanGrasps
    service = f'/{args.planner}/plan_grasps'
    qos_profile = None
    if args.rclpy_default_qos:
        from rclpy.qos import qos_profile_services_default as qos_profile
    lost_total = sent_total = 0
    with NodeGraph(args.run_dir) as graph:
        graph.start(args.planner)
        os.environ.pop('PYTHONWARNINGS')
        print(f'ROS_DOMAIN_ID {graph.domain_id}, logs in {graph.run_dir}', file=sys.stderr)
        shared = GraphClient('lost_replies_shared') if args.same_participant else None
        try:
            probe = shared or GraphClient('lost_replies_probe')
            if probe.wait_for_nodes(graph, [args.planner], 120.0):
                print('the planner did not come up', file=sys.stderr)
                return 3
            if probe.call(PlanGrasps, service, plan_request(time_budget=2.0), 60.0)[0] is None:
                print('the planner did not answer a first request', file=sys.stderr)
                return 3
            if probe is not shared:
                probe.close()
            for round_index in range(args.rounds):
                client = shared or GraphClient('lost_replies_round')
                try:
                    started = time.monotonic()
                    replies = client.call_many(
                        PlanGrasps, service,
                        [plan_request(time_budget=2.0) for _ in range(args.clients)],
                        args.timeout, qos_profile=qos_profile)
                finally:
                    if client is not shared:
                        client.close()
                lost = sum(1 for reply, _ in replies if reply is None)
                served = sum(1 for reply, _ in replies if reply is not None and reply.success)
                answered = [seconds for reply, seconds in replies if reply is not None]
                lost_total += lost
                sent_total += len(replies)
                print(f'round {round_index:2d}: {served} served, '
                      f'{len(answered) - served} refused, {lost} lost; last answer '
                      f'{max(answered, default=0.0):.2f} s; round '
                      f'{time.monotonic() - started:.1f} s', flush=True)
        finally:
            if shared is not None:
                shared.close()
        codes = graph.stop()
        dropped = graph.output(args.planner).count('failed to send response')
    print(f'total: {lost_total} of {sent_total} requests lost '
          f'({100.0 * lost_total / max(1, sent_total):.1f} %); planner log: {dropped} '
          f'"failed to send response"; planner exit code {codes.get(args.planner)}')
    return 0 if lost_total == 0 else 1


if __name__ == '__main__':
    raise SystemExit(main())
