"""`avplug-bench decode`: median decode time of a 640x480 PointCloud2 and a 640x480 32FC1 Image.

The messages are built with the AVPLUG encoders and passed once through rclpy's (de)serialisation, so ``msg.data``
is exactly what a subscriber callback gets (an ``array.array``). Timed: ``cloud_to_xyz(msg)`` (organized float32
x, y, z, point_step 12, ~10 % NaN) and ``image_to_depth_m(msg)`` (32FC1). Both are zero-copy views, so also reported
(not the headline): the same with a contiguous copy forced, ``remove_nans=True``, a cloud with a padded layout
(point_step 24, row padding), a 16UC1 image (a converting copy), the encoders, and rclpy deserialisation.
Last stdout line: one JSON object.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from typing import Callable

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--repeats', type=int, default=300, help='timed repetitions per figure (median reported)')
    parser.add_argument('--warmup', type=int, default=10, help='untimed repetitions first')
    parser.add_argument('--width', type=int, default=640)
    parser.add_argument('--height', type=int, default=480)
    parser.add_argument('--seed', type=int, default=0)


def _median_ms(fn: Callable[[], object], repeats: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def _through_rclpy(msg):
    from rclpy.serialization import deserialize_message, serialize_message

    return deserialize_message(serialize_message(msg), type(msg))


def _row_padded(msg, pad_bytes: int):
    """The same cloud with ``pad_bytes`` of padding after every row (row_step > width * point_step)."""
    import array

    rows = np.zeros((msg.height, msg.row_step + pad_bytes), np.uint8)
    rows[:, :msg.row_step] = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.row_step)
    msg.row_step += pad_bytes
    data = array.array('B')
    data.frombytes(rows.reshape(-1))
    msg.data = data
    return msg


def main(args: argparse.Namespace) -> int:
    for name in ('repeats', 'width', 'height'):
        if getattr(args, name) <= 0:
            print(f'avplug-bench decode: error: --{name} must be > 0, got {getattr(args, name)}', file=sys.stderr)
            return 2
    if args.warmup < 0:
        print(f'avplug-bench decode: error: --warmup must be >= 0, got {args.warmup}', file=sys.stderr)
        return 2
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Image, PointCloud2

    from avplug_msgs_py.image import array_to_image, image_to_depth_m
    from avplug_msgs_py.point_cloud2 import cloud_to_xyz, xyz_to_cloud

    rng = np.random.default_rng(args.seed)
    h, w = args.height, args.width
    pts = rng.uniform(-0.5, 1.5, size=(h, w, 3)).astype(np.float32)
    pts[rng.random((h, w)) < 0.1] = np.nan
    depth_m = pts[..., 2].copy()
    cloud = _through_rclpy(xyz_to_cloud(pts, 'wrist_camera_optical_frame', 1))
    image = _through_rclpy(array_to_image(depth_m, '32FC1', 'wrist_camera_optical_frame', 1))
    padded = _through_rclpy(_row_padded(xyz_to_cloud(
        pts, 'wrist_camera_optical_frame', 1,
        extra_fields={'state': np.zeros((h, w), np.int8), 'range_m': np.zeros((h, w))}), pad_bytes=64))
    mm = np.nan_to_num(depth_m * 1000.0, nan=0.0).clip(0, 65535).astype(np.uint16)
    image16 = _through_rclpy(array_to_image(mm, '16UC1', 'wrist_camera_optical_frame', 1))
    assert np.array_equal(cloud_to_xyz(cloud, organized=True), pts, equal_nan=True)
    assert np.array_equal(cloud_to_xyz(padded, organized=True), pts, equal_nan=True)
    assert np.array_equal(image_to_depth_m(image), depth_m, equal_nan=True)

    r, wu = args.repeats, args.warmup
    cloud_ser, image_ser = serialize_message(cloud), serialize_message(image)
    figures = {
        'pointcloud2_decode_ms_median': _median_ms(lambda: cloud_to_xyz(cloud), r, wu),
        'image_32fc1_decode_ms_median': _median_ms(lambda: image_to_depth_m(image), r, wu),
    }
    extra = {
        'pointcloud2_decode_organized_ms_median': _median_ms(lambda: cloud_to_xyz(cloud, organized=True), r, wu),
        'pointcloud2_decode_contiguous_copy_ms_median':
            _median_ms(lambda: np.ascontiguousarray(cloud_to_xyz(cloud)), r, wu),
        'pointcloud2_decode_remove_nans_ms_median': _median_ms(lambda: cloud_to_xyz(cloud, remove_nans=True), r, wu),
        'pointcloud2_padded_decode_ms_median': _median_ms(lambda: cloud_to_xyz(padded), r, wu),
        'image_32fc1_decode_contiguous_copy_ms_median':
            _median_ms(lambda: np.ascontiguousarray(image_to_depth_m(image)), r, wu),
        'image_16uc1_decode_ms_median': _median_ms(lambda: image_to_depth_m(image16), r, wu),
        'pointcloud2_encode_ms_median': _median_ms(lambda: xyz_to_cloud(pts, 'f', 1), max(r // 10, 5), min(wu, 2)),
        'image_32fc1_encode_ms_median':
            _median_ms(lambda: array_to_image(depth_m, '32FC1', 'f', 1), max(r // 10, 5), min(wu, 2)),
        'rclpy_deserialize_pointcloud2_ms_median':
            _median_ms(lambda: deserialize_message(cloud_ser, PointCloud2), max(r // 10, 5), min(wu, 2)),
        'rclpy_deserialize_image_ms_median':
            _median_ms(lambda: deserialize_message(image_ser, Image), max(r // 10, 5), min(wu, 2)),
    }
    for k, v in {**figures, **extra}.items():
        print(f'{k:48s} {v:9.4f}')
    result = {**{k: round(v, 4) for k, v in figures.items()}, 'width': w, 'height': h, 'repeats': r,
              'padded_point_step': int(padded.point_step), 'padded_row_step': int(padded.row_step),
              'extra': {k: round(v, 4) for k, v in extra.items()}}
    print(json.dumps(result))
    return 0
