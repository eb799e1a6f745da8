"""Image and CameraInfo codecs: round trips for every encoding, step padding, depth conversion, malformed input."""
from __future__ import annotations

import array

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CameraInfo, Image

from avplug_msgs_py.camera_info import camera_info_to_intrinsics, depth_image_to_points, intrinsics_to_camera_info
from avplug_msgs_py.camera_model import CameraIntrinsics, depth_to_world_points, transform_points
from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.image import array_to_image, image_to_array, image_to_depth_m, image_to_rgb
from codec_helpers import wire

FRAME = 'wrist_camera_optical_frame'



def _sample(encoding: str, rng: np.random.Generator, h=5, w=7) -> np.ndarray:
    if encoding in ('rgb8', 'bgr8'):
        return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    if encoding == 'mono8':
        return rng.integers(0, 256, (h, w), dtype=np.uint8)
    if encoding == '16UC1':
        return rng.integers(0, 65536, (h, w), dtype=np.uint16)
    a = rng.uniform(0.2, 3.0, (h, w)).astype(np.float32)
    a[rng.random((h, w)) < 0.2] = np.nan
    return a


def _padded(arr: np.ndarray, encoding: str, pad_bytes: int) -> Image:
    """An Image laid out by hand with ``pad_bytes`` of junk after every row."""
    h, w = arr.shape[:2]
    row = np.ascontiguousarray(arr).view(np.uint8).reshape(h, -1)
    rows = np.full((h, row.shape[1] + pad_bytes), 0xAB, np.uint8)
    rows[:, :row.shape[1]] = row
    data = array.array('B')
    data.frombytes(rows.reshape(-1))
    msg = Image(height=h, width=w, encoding=encoding, is_bigendian=False, step=rows.shape[1])
    msg.data = data
    return msg


@pytest.mark.parametrize('encoding', ['rgb8', 'bgr8', 'mono8', '32FC1', '16UC1'])
def test_codec_image_roundtrip(encoding):
    arr = _sample(encoding, np.random.default_rng(11))
    msg = wire(array_to_image(arr, encoding, FRAME, 123))
    assert msg.encoding == encoding and msg.step == arr.shape[1] * arr.itemsize * (3 if arr.ndim == 3 else 1)
    assert msg.header.frame_id == FRAME and msg.header.stamp.nanosec == 123 and not msg.is_bigendian
    out = image_to_array(msg, expected_encoding=encoding)
    assert out.dtype == arr.dtype and out.shape == arr.shape
    np.testing.assert_array_equal(out, arr)
    assert not out.flags.writeable  # a view of msg.data


@pytest.mark.parametrize('encoding,pad', [('rgb8', 3), ('bgr8', 5), ('mono8', 1), ('32FC1', 8), ('32FC1', 2),
                                          ('16UC1', 4), ('16UC1', 1)])
def test_codec_image_step_padding(encoding, pad):
    arr = _sample(encoding, np.random.default_rng(12))
    msg = wire(_padded(arr, encoding, pad))
    np.testing.assert_array_equal(image_to_array(msg), arr)


def test_codec_image_bgr8_stored_order_and_rgb():
    rgb = _sample('rgb8', np.random.default_rng(13))
    bgr_msg = array_to_image(np.ascontiguousarray(rgb[..., ::-1]), 'bgr8', FRAME, 0)
    np.testing.assert_array_equal(image_to_array(bgr_msg), rgb[..., ::-1])  # as stored
    np.testing.assert_array_equal(image_to_rgb(bgr_msg), rgb)
    np.testing.assert_array_equal(image_to_rgb(array_to_image(rgb, 'rgb8', FRAME, 0)), rgb)


def test_codec_image_depth_32fc1_as_is():
    depth = _sample('32FC1', np.random.default_rng(14))
    out = image_to_depth_m(wire(array_to_image(depth, '32FC1', FRAME, 0)))
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, depth)


def test_codec_image_depth_16uc1_mm_to_m():
    mm = np.array([[0, 1, 700], [1000, 1234, 65535]], dtype=np.uint16)
    out = image_to_depth_m(_padded(mm, '16UC1', 2))
    assert out.dtype == np.float32
    expected = np.array([[np.nan, 0.001, 0.7], [1.0, 1.234, 65.535]], dtype=np.float32)
    np.testing.assert_allclose(out, expected, rtol=1e-7)


def test_codec_image_mono8_bool_mask():
    mask = np.array([[True, False], [False, True]])
    out = image_to_array(array_to_image(mask, 'mono8', FRAME, 0), expected_encoding='mono8')
    np.testing.assert_array_equal(out, np.array([[255, 0], [0, 255]], np.uint8))


def test_codec_image_32fc1_from_float64():
    depth = np.linspace(0.1, 2.0, 12).reshape(3, 4)
    np.testing.assert_array_equal(image_to_depth_m(array_to_image(depth, '32FC1', FRAME, 0)),
                                  depth.astype(np.float32))


def test_codec_image_big_endian_mono8_is_fine():
    arr = _sample('mono8', np.random.default_rng(15))
    msg = array_to_image(arr, 'mono8', FRAME, 0)
    msg.is_bigendian = True  # irrelevant for 1-byte pixels
    np.testing.assert_array_equal(image_to_array(msg), arr)


def test_codec_image_encode_rejects_bad_inputs():
    with pytest.raises(ValueError, match='unknown encoding'):
        array_to_image(np.zeros((2, 2), np.uint8), 'yuv422', FRAME, 0)
    with pytest.raises(ValueError, match=r'\(H, W, 3\)'):
        array_to_image(np.zeros((2, 2), np.uint8), 'rgb8', FRAME, 0)
    with pytest.raises(ValueError, match='dtype uint16'):
        array_to_image(np.zeros((2, 2), np.float32), '16UC1', FRAME, 0)
    with pytest.raises(ValueError, match='float'):
        array_to_image(np.zeros((2, 2), np.uint16), '32FC1', FRAME, 0)


# -------------------------------------------------------------------------------------------------- malformed input
def test_codec_image_malformed_unknown_encoding():
    msg = array_to_image(np.zeros((2, 2), np.uint8), 'mono8', FRAME, 0)
    msg.encoding = 'yuv422'
    with pytest.raises(MessageDecodeError, match=r"Image\.encoding: expected one of .*got 'yuv422'"):
        image_to_array(msg)


def test_codec_image_malformed_unexpected_encoding():
    msg = array_to_image(np.zeros((2, 2, 3), np.uint8), 'rgb8', FRAME, 0)
    with pytest.raises(MessageDecodeError, match=r"Image\.encoding: expected 32FC1 or 16UC1, got 'rgb8'"):
        image_to_depth_m(msg)
    with pytest.raises(MessageDecodeError, match=r"Image\.encoding: expected mono8, got 'rgb8'"):
        image_to_array(msg, expected_encoding='mono8')
    with pytest.raises(MessageDecodeError, match=r"Image\.encoding: expected rgb8 or bgr8, got 'mono8'"):
        image_to_rgb(array_to_image(np.zeros((2, 2), np.uint8), 'mono8', FRAME, 0))


def test_codec_image_malformed_step_too_small():
    msg = array_to_image(np.zeros((3, 4), np.float32), '32FC1', FRAME, 0)
    msg.step = 15
    with pytest.raises(MessageDecodeError, match=r'Image\.step: expected >= width \* 4 bytes per pixel = 16'):
        image_to_array(msg)


def test_codec_image_malformed_data_too_short():
    msg = array_to_image(np.zeros((3, 4, 3), np.uint8), 'rgb8', FRAME, 0)
    msg.data = msg.data[:-3]
    with pytest.raises(MessageDecodeError, match=r'Image\.data: too short, expected .* = 36 bytes, got 33'):
        image_to_array(msg)


def test_codec_image_malformed_data_size_mismatch():
    msg = array_to_image(np.zeros((3, 4), np.uint16), '16UC1', FRAME, 0)
    msg.height = 2  # data now longer than step * height
    with pytest.raises(MessageDecodeError, match=r'Image\.data: size mismatch, expected .* = 16 bytes, got 24'):
        image_to_array(msg)


@pytest.mark.parametrize('encoding', ['32FC1', '16UC1'])
def test_codec_image_malformed_big_endian_multibyte(encoding):
    msg = array_to_image(_sample(encoding, np.random.default_rng(16)), encoding, FRAME, 0)
    msg.is_bigendian = True
    with pytest.raises(MessageDecodeError, match=rf'Image\.is_bigendian: expected False for {encoding}'):
        image_to_depth_m(msg)


# --------------------------------------------------------------------------------------------------- CameraInfo
INTR = CameraIntrinsics(width=640, height=480, fx=554.25, fy=554.25, cx=320.0, cy=240.0)


def test_codec_camera_info_roundtrip():
    msg = wire(intrinsics_to_camera_info(INTR, FRAME, 5))
    assert msg.distortion_model == 'plumb_bob' and list(msg.d) == [0.0] * 5
    np.testing.assert_array_equal(np.asarray(msg.r).reshape(3, 3), np.eye(3))
    np.testing.assert_array_equal(np.asarray(msg.p).reshape(3, 4), np.hstack([INTR.K, np.zeros((3, 1))]))
    assert camera_info_to_intrinsics(msg) == INTR


def test_codec_camera_info_depth_to_points():
    rng = np.random.default_rng(17)
    intr = CameraIntrinsics(width=8, height=6, fx=10.0, fy=12.0, cx=3.5, cy=2.5)
    depth = rng.uniform(0.5, 1.5, (6, 8)).astype(np.float32)
    depth[0, 0] = np.nan
    pts = depth_image_to_points(array_to_image(depth, '32FC1', FRAME, 0), intrinsics_to_camera_info(intr, FRAME, 0))
    assert pts.shape == (6, 8, 3) and np.isnan(pts[0, 0]).all()
    np.testing.assert_allclose(pts[2, 5], [(5 - 3.5) / 10.0 * depth[2, 5], (2 - 2.5) / 12.0 * depth[2, 5],
                                           depth[2, 5]], rtol=1e-6)
    with pytest.raises(MessageDecodeError, match=r'Image\.height/width: expected 6x8'):
        depth_image_to_points(array_to_image(depth[:5], '32FC1', FRAME, 0), intrinsics_to_camera_info(intr, FRAME, 0))


def test_camera_model_world_points_are_the_deprojected_valid_pixels():
    """depth_to_world_points deprojects only the valid pixels: the very float32 points of ``deproject`` + mask +
    transform, in row-major order; NaN, inf, 0 and negative depths give no point."""
    rng = np.random.default_rng(5)
    intr = CameraIntrinsics(width=64, height=48, fx=55.4, fy=55.4, cx=31.5, cy=23.5)
    depth = rng.uniform(0.3, 2.0, (48, 64)).astype(np.float32)
    depth[rng.random((48, 64)) < 0.4] = np.nan
    depth[0, :4], depth[1, :3], depth[2, 2], depth[3, 31] = 0.0, -1.0, np.inf, -np.inf
    T = np.eye(4)
    T[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    T[:3, 3] = (0.1, -0.2, 0.9)
    organized = intr.deproject(depth).reshape(-1, 3)
    expected = transform_points(T, organized[np.isfinite(organized).all(axis=1) & (organized[:, 2] > 0)])
    got = depth_to_world_points(depth, intr, T)
    assert got.dtype == np.float32 and got.shape == (int((np.isfinite(depth) & (depth > 0)).sum()), 3)
    np.testing.assert_array_equal(got, expected.astype(np.float32))
    with pytest.raises(ValueError, match='depth image is'):
        depth_to_world_points(depth[:5], intr, T)


def _info_with_k(**changes) -> CameraInfo:
    msg = intrinsics_to_camera_info(INTR, FRAME, 0)
    k = np.asarray(msg.k, dtype=np.float64).copy()
    for index, value in changes.items():
        k[int(index[1:])] = value
    msg.k = k
    return msg


@pytest.mark.parametrize('changes,pattern', [
    ({'k0': 0.0}, r'CameraInfo\.k: expected fx > 0 and fy > 0'),
    ({'k4': -1.0}, r'CameraInfo\.k: expected fx > 0 and fy > 0'),
    ({'k1': 0.5}, r'CameraInfo\.k: expected zero skew'),
    ({'k8': 0.0}, r'CameraInfo\.k: expected k\[3\], k\[6\], k\[7\], k\[8\]'),
    ({'k2': float('nan')}, r'CameraInfo\.k: expected finite values'),
])
def test_codec_camera_info_malformed_k(changes, pattern):
    with pytest.raises(MessageDecodeError, match=pattern):
        camera_info_to_intrinsics(_info_with_k(**changes))


@pytest.mark.parametrize('width,height', [(0, 480), (640, 0)])
def test_codec_camera_info_malformed_size(width, height):
    msg = intrinsics_to_camera_info(INTR, FRAME, 0)
    msg.width, msg.height = width, height
    with pytest.raises(MessageDecodeError, match=r'CameraInfo\.width/height: expected > 0'):
        camera_info_to_intrinsics(msg)
