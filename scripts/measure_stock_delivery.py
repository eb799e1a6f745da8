#!/usr/bin/env python3
"""How many camera frames reach a subscriber that runs with STOCK Fast DDS settings (issue 13 item 4).

A camera publisher process (what sim_bridge or a driver does: 640x480 ``rgb8`` image, ``32FC1`` depth and the organized
``PointCloud2`` — 0.9, 1.2 and 3.7 MB — built with the graph's codecs and published with
``avplug_msgs_py.qos.CAMERA_PUBLISHER_QOS``, in the environment ``ros_ws/run_graph.sh`` gives sim_bridge, i.e. with the
project's Fast DDS profile) publishes ``--rate-hz`` frames per second for ``--duration-s``, each frame with a new
stamp. A subscriber process started WITHOUT the profile (no ``FASTRTPS_DEFAULT_PROFILES_FILE``, no
``FASTDDS_BUILTIN_TRANSPORTS``: what rviz2, ``ros2 topic hz`` or a user's node gets) subscribes to the three topics
twice: best effort (rclpy's ``qos_profile_sensor_data``) and reliable (rclpy's default ``QoSProfile(depth=10)``), and
counts distinct stamps. ``--load-procs`` busy processes load the cores meanwhile. Prints one JSON line: frames
published, and per subscription the fraction received.

    .venv/bin/python scripts/measure_stock_delivery.py --duration-s 60 --rate-hz 5 --load-procs 2
    .venv/bin/python scripts/measure_stock_delivery.py --publisher-profile stock   # the same without the fix

Only one machine (loopback / shared memory); ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a free ROS_DOMAIN_ID keep it
isolated.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path

from avplug_nodes.tools.cli import one_line_error

ROOT = Path(__file__).resolve().parents[1]
TOPICS = ('/wrist_camera/color/image_raw', '/wrist_camera/depth/image_raw', '/wrist_camera/points')


def _busy(stop_at: float) -> None:
    x = 0
    while time.monotonic() < stop_at:
        x = (x * 1103515245 + 12345) % 2147483648


def publisher(args) -> int:
    import numpy as np
    import rclpy
    from sensor_msgs.msg import Image, PointCloud2

    from avplug_msgs_py import names
    from avplug_msgs_py.camera_model import CameraIntrinsics
    from avplug_msgs_py.image import array_to_image
    from avplug_msgs_py.point_cloud2 import xyz_to_cloud
    from avplug_msgs_py.qos import CAMERA_PUBLISHER_QOS
    from avplug_msgs_py.stamps import ns_to_stamp

    rclpy.init()
    node = rclpy.create_node('stock_delivery_camera')
    pubs = [node.create_publisher(Image, names.COLOR_IMAGE_TOPIC, CAMERA_PUBLISHER_QOS),
            node.create_publisher(Image, names.DEPTH_IMAGE_TOPIC, CAMERA_PUBLISHER_QOS),
            node.create_publisher(PointCloud2, names.POINTS_TOPIC, CAMERA_PUBLISHER_QOS)]
    intr = CameraIntrinsics(640, 480, 554.25, 554.25, 319.5, 239.5)
    rng = np.random.default_rng(0)
    depth = (0.6 + 0.1 * rng.random((480, 640))).astype(np.float32)
    rgb = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    xyz = intr.deproject(depth)
    # wait (bounded) until the subscriber's readers matched, so discovery is not counted as loss
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and min(p.get_subscription_count() for p in pubs) < 2:
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(1.0)
    period = 1.0 / args.rate_hz
    n = int(round(args.duration_s * args.rate_hz))
    t0 = time.monotonic()
    for i in range(n):
        st = ns_to_stamp(1_000_000_000 + i)
        of = names.CAMERA_OPTICAL_FRAME
        pubs[0].publish(array_to_image(rgb, 'rgb8', of, st))
        pubs[1].publish(array_to_image(depth, '32FC1', of, st))
        pubs[2].publish(xyz_to_cloud(xyz, of, st))
        while (delay := t0 + (i + 1) * period - time.monotonic()) > 0:
            rclpy.spin_once(node, timeout_sec=min(delay, 0.05))
    print(json.dumps({'published': n}), flush=True)
    time.sleep(2.0)  # the last frames still in flight
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def subscriber(args) -> int:
    import rclpy
    from rclpy.qos import QoSProfile, qos_profile_sensor_data
    from sensor_msgs.msg import Image, PointCloud2

    from _dds_probe import spin_until_stopped

    rclpy.init()
    node = rclpy.create_node('stock_delivery_listener')
    seen: dict[str, set] = {}
    for topic in TOPICS:
        cls = PointCloud2 if topic.endswith('points') else Image
        for label, qos in (('best_effort', qos_profile_sensor_data), ('reliable', QoSProfile(depth=10))):
            key = f'{topic} {label}'
            seen[key] = set()
            node.create_subscription(cls, topic, lambda m, k=key: seen[k].add(m.header.stamp.nanosec), qos)
    spin_until_stopped(node, Path(args.stop_file), timeout_s=args.duration_s + 90.0)
    print(json.dumps({k: len(v) for k, v in seen.items()}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.error = one_line_error('measure_stock_delivery.py')  # a bad argument: one line, exit 2
    ap.add_argument('--duration-s', type=float, default=60.0)
    ap.add_argument('--rate-hz', type=float, default=5.0)
    ap.add_argument('--load-procs', type=int, default=2)
    ap.add_argument('--publisher-profile', choices=['project', 'stock'], default='project',
                    help="the publisher's Fast DDS settings: the project's profile (as the launcher runs "
                         "sim_bridge) or stock, for comparison")
    ap.add_argument('--role', choices=['main', 'publisher', 'subscriber'], default='main', help=argparse.SUPPRESS)
    ap.add_argument('--stop-file', default='', help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.duration_s <= 0 or args.rate_hz <= 0 or args.load_procs < 0:
        print('measure_stock_delivery: --duration-s and --rate-hz must be > 0, --load-procs >= 0', file=sys.stderr)
        return 2
    if args.role == 'publisher':
        return publisher(args)
    if args.role == 'subscriber':
        return subscriber(args)

    from _dds_probe import dds_probe_env
    from domain_coordinator import domain_id

    with domain_id() as dom:
        base = dds_probe_env(dom, project_profile=False)  # the subscriber: stock, as rviz2
        pub_env = dds_probe_env(dom, project_profile=args.publisher_profile == 'project')  # as run_graph.sh's sim_bridge
        stop_file = Path(f'/tmp/stock_delivery_{os.getpid()}.stop')
        stop_file.unlink(missing_ok=True)
        common = [sys.executable, __file__, '--duration-s', str(args.duration_s), '--rate-hz', str(args.rate_hz),
                  '--stop-file', str(stop_file)]
        sub = subprocess.Popen([*common, '--role', 'subscriber'], env=base, stdout=subprocess.PIPE, text=True)
        pub = subprocess.Popen([*common, '--role', 'publisher'], env=pub_env, stdout=subprocess.PIPE, text=True)
        load = [multiprocessing.Process(target=_busy, args=(time.monotonic() + args.duration_s + 70.0,))
                for _ in range(args.load_procs)]
        for p in load:
            p.start()
        try:
            pub_out, _ = pub.communicate(timeout=args.duration_s + 120.0)
            stop_file.touch()
            sub_out, _ = sub.communicate(timeout=60.0)
        finally:
            stop_file.unlink(missing_ok=True)
            for p in load:
                p.terminate()
            for proc in (pub, sub):
                if proc.poll() is None:
                    proc.kill()
    published = json.loads(pub_out.strip().splitlines()[-1])['published']
    received = json.loads(sub_out.strip().splitlines()[-1])
    result = {'published_frames': published, 'rate_hz': args.rate_hz, 'duration_s': args.duration_s,
              'load_procs': args.load_procs, 'publisher_profile': args.publisher_profile,
              'received_fraction': {k: round(v / published, 4) for k, v in received.items()}}
    print(json.dumps(result))
    return 0


if __name__ == '__main__':
    sys.exit(main())
