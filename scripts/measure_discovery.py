#!/usr/bin/env python3
"""How long a process that joins a running graph takes to discover it, under a Fast DDS profile (issue 13).

A server process (a node with a ``std_srvs/Trigger`` service and a latched publisher, as a graph node has) runs; then
``--joins`` processes start one after another, each creating a node with a client of that service and counting
publishers of that topic, and report the seconds from the node's creation until both are discovered. ``--profile``
sets both sides: the project's profile (``avplug_msgs_py.FASTDDS_PROFILES_FILE``, as the launcher and the test suite
run every node), stock Fast DDS, or ``mixed``: the server on the project's profile and the joiners stock, as a user's
rviz2 or own node joins our graph. Prints one JSON line: each join's seconds, the median and the maximum.

    .venv/bin/python scripts/measure_discovery.py --joins 10
    .venv/bin/python scripts/measure_discovery.py --joins 10 --profile stock   # Fast DDS's default announcements
    .venv/bin/python scripts/measure_discovery.py --joins 10 --profile mixed   # a stock process joins our graph
    .venv/bin/python scripts/measure_discovery.py --joins 20 --range subnet    # ROS 2's default discovery range

A free ROS_DOMAIN_ID (domain_coordinator) and, by default, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (as the launcher and
the suite run) keep it isolated; ``--range subnet`` measures ROS 2's default range instead (same domain isolation).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from avplug_nodes.tools.cli import one_line_error

SERVICE = '/avplug_discovery_probe/reset'
TOPIC = '/avplug_discovery_probe/status'
JOIN_TIMEOUT_S = 30.0  # Fast DDS's default announcement period is 3 s: 10x that


def server(args) -> int:
    import rclpy
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from _dds_probe import spin_until_stopped
    from avplug_msgs_py.qos import LATCHED_QOS

    rclpy.init()
    node = rclpy.create_node('discovery_probe_server')
    node.create_service(Trigger, SERVICE, lambda _req, resp: resp)
    node.create_publisher(String, TOPIC, LATCHED_QOS).publish(String(data='up'))
    print('ready', flush=True)
    spin_until_stopped(node, Path(args.stop_file), timeout_s=args.joins * (JOIN_TIMEOUT_S + 10.0) + 30.0)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def join(_args) -> int:
    import rclpy
    from std_srvs.srv import Trigger

    rclpy.init()
    node = rclpy.create_node('discovery_probe_joiner')
    t0 = time.monotonic()
    client = node.create_client(Trigger, SERVICE)
    found = None
    while time.monotonic() - t0 < JOIN_TIMEOUT_S:
        rclpy.spin_once(node, timeout_sec=0.01)
        if client.service_is_ready() and node.count_publishers(TOPIC) > 0:
            found = time.monotonic() - t0
            break
    print(json.dumps({'join_s': found}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.error = one_line_error('measure_discovery.py')  # a bad argument: one line, exit 2
    ap.add_argument('--joins', type=int, default=10)
    ap.add_argument('--profile', choices=['project', 'stock', 'mixed'], default='project',
                    help="Fast DDS settings: the project's profile everywhere, stock everywhere, or mixed "
                         "(the server on the project's profile, the joiners stock)")
    ap.add_argument('--range', choices=['localhost', 'subnet'], default='localhost',
                    help='ROS_AUTOMATIC_DISCOVERY_RANGE of every process (the launcher sets LOCALHOST)')
    ap.add_argument('--role', choices=['main', 'server', 'join'], default='main', help=argparse.SUPPRESS)
    ap.add_argument('--stop-file', default='', help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.joins < 1:
        print('measure_discovery: --joins must be >= 1', file=sys.stderr)
        return 2
    if args.role == 'server':
        return server(args)
    if args.role == 'join':
        return join(args)

    from _dds_probe import dds_probe_env
    from domain_coordinator import domain_id

    with domain_id() as dom:
        server_env = dds_probe_env(dom, args.profile in ('project', 'mixed'), args.range.upper())
        join_env = dds_probe_env(dom, args.profile == 'project', args.range.upper())
        stop_file = Path(f'/tmp/discovery_probe_{os.getpid()}.stop')
        stop_file.unlink(missing_ok=True)
        common = [sys.executable, __file__, '--joins', str(args.joins), '--stop-file', str(stop_file)]
        srv = subprocess.Popen([*common, '--role', 'server'], env=server_env, stdout=subprocess.PIPE, text=True)
        joins: list[float | None] = []
        try:
            if srv.stdout.readline().strip() != 'ready':
                print('measure_discovery: the server did not start', file=sys.stderr)
                return 1
            time.sleep(2.0)  # past the server's own initial announcements: a graph that is already running
            for _ in range(args.joins):
                out = subprocess.run([*common, '--role', 'join'], env=join_env, capture_output=True, text=True,
                                     timeout=JOIN_TIMEOUT_S + 30.0).stdout
                joins.append(json.loads(out.strip().splitlines()[-1])['join_s'])
        finally:
            stop_file.touch()
            try:
                srv.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                srv.kill()
            stop_file.unlink(missing_ok=True)
    found = [s for s in joins if s is not None]
    print(json.dumps({'profile': args.profile, 'range': args.range, 'joins': len(joins),
                      'not_found': len(joins) - len(found),
                      'join_s': [None if s is None else round(s, 3) for s in joins],
                      'median_s': round(statistics.median(found), 3) if found else None,
                      'max_s': round(max(found), 3) if found else None}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
