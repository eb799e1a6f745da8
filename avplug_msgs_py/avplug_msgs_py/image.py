"""sensor_msgs/Image <-> numpy for the encodings AVPLUG uses.

| encoding | array                      | meaning                                                   |
|----------|----------------------------|-----------------------------------------------------------|
| rgb8     | (H, W, 3) uint8            | colour, channels R, G, B                                  |
| bgr8     | (H, W, 3) uint8            | colour, channels B, G, R (``image_to_array`` returns them as stored) |
| mono8    | (H, W) uint8               | masks (255 = target) and grey images                      |
| 32FC1    | (H, W) float32             | depth in metres, NaN = no return                          |
| 16UC1    | (H, W) uint16              | depth in millimetres, 0 = no return (OpenNI convention)   |

Decoding honours ``step`` (row padding) and returns a zero-copy *read-only* strided view of ``msg.data``; copy it
before modifying. Multi-byte encodings must be little-endian (``is_bigendian`` False); for 1-byte encodings the
flag is irrelevant. Pixel (u, v) = (column, row); the frame is ``msg.header.frame_id`` (the camera optical frame).
"""
from __future__ import annotations

import array
from typing import Iterable, Optional, Union

import numpy as np
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.stamps import StampLike, to_stamp

# encoding -> (little-endian dtype, channels)
ENCODINGS: dict[str, tuple[np.dtype, int]] = {
    'rgb8': (np.dtype('u1'), 3),
    'bgr8': (np.dtype('u1'), 3),
    'mono8': (np.dtype('u1'), 1),
    '32FC1': (np.dtype('<f4'), 1),
    '16UC1': (np.dtype('<u2'), 1),
}
MM_PER_M = 1000.0


def _buffer(msg: Image) -> np.ndarray:
    try:
        return np.frombuffer(msg.data, dtype=np.uint8)
    except (TypeError, ValueError):
        return np.asarray(msg.data, dtype=np.uint8)  # a plain list (hand-built message): one copy


def image_to_array(msg: Image, expected_encoding: Optional[Union[str, Iterable[str]]] = None) -> np.ndarray:
    """Image -> (H, W) or (H, W, 3) array in the encoding's dtype (see the table), channels as stored.

    ``expected_encoding``: one encoding or several accepted ones; anything else is a MessageDecodeError. Also raises
    for: an unknown encoding, ``step < width * bytes_per_pixel``, data shorter or longer than ``step * height``,
    big-endian multi-byte data.
    """
    enc = msg.encoding
    if expected_encoding is not None:
        accepted = (expected_encoding,) if isinstance(expected_encoding, str) else tuple(expected_encoding)
        if enc not in accepted:
            raise MessageDecodeError(f'Image.encoding: expected {" or ".join(accepted)}, got {enc!r}')
    if enc not in ENCODINGS:
        raise MessageDecodeError(f'Image.encoding: expected one of {", ".join(ENCODINGS)}, got {enc!r}')
    dtype, channels = ENCODINGS[enc]
    if msg.is_bigendian and dtype.itemsize > 1:
        raise MessageDecodeError(f'Image.is_bigendian: expected False for {enc} (little-endian data), got True')
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    bpp = dtype.itemsize * channels
    if step < width * bpp:
        raise MessageDecodeError(f'Image.step: expected >= width * {bpp} bytes per pixel = {width * bpp} for '
                                 f'{enc}, got {step}')
    n_bytes = len(msg.data)
    if n_bytes < step * height:
        raise MessageDecodeError(f'Image.data: too short, expected step * height = {step} * {height} = '
                                 f'{step * height} bytes, got {n_bytes}')
    if n_bytes > step * height:
        raise MessageDecodeError(f'Image.data: size mismatch, expected step * height = {step} * {height} = '
                                 f'{step * height} bytes, got {n_bytes}')
    shape = (height, width) if channels == 1 else (height, width, channels)
    native = dtype.newbyteorder('=')
    if height * width == 0:
        return np.empty(shape, dtype=native)
    strides = (step, bpp) if channels == 1 else (step, bpp, dtype.itemsize)
    view = np.ndarray(shape=shape, dtype=native, buffer=_buffer(msg), offset=0, strides=strides)
    view.flags.writeable = False
    return view


def image_to_depth_m(msg: Image) -> np.ndarray:
    """Depth image -> (H, W) float32 metres, NaN = no return.

    32FC1 is returned as is (zero-copy view; NaN/inf as sent); 16UC1 millimetres -> metres with 0 -> NaN (a copy).
    """
    arr = image_to_array(msg, expected_encoding=('32FC1', '16UC1'))
    if msg.encoding == '32FC1':
        return arr
    depth = arr.astype(np.float32) / np.float32(MM_PER_M)  # a division rounds 700 mm to 0.7 exactly
    depth[arr == 0] = np.nan
    return depth


def image_to_rgb(msg: Image) -> np.ndarray:
    """rgb8 or bgr8 Image -> (H, W, 3) uint8 in R, G, B channel order (a read-only view; bgr8 by a reversed stride)."""
    arr = image_to_array(msg, expected_encoding=('rgb8', 'bgr8'))
    return arr if msg.encoding == 'rgb8' else arr[..., ::-1]


def array_to_image(arr: np.ndarray, encoding: str, frame_id: str, stamp: StampLike) -> Image:
    """Array -> Image in ``encoding`` (no row padding, little-endian). ``stamp``: Time or int nanoseconds.

    Shapes and dtypes as in the table: rgb8/bgr8 (H, W, 3) uint8 (channels written as given), mono8 (H, W) uint8
    (bool is accepted and written as 0 / 255), 32FC1 (H, W) any float (cast to float32), 16UC1 (H, W) uint16.
    ValueError otherwise.
    """
    if encoding not in ENCODINGS:
        raise ValueError(f'array_to_image: unknown encoding {encoding!r}, expected one of {", ".join(ENCODINGS)}')
    dtype, channels = ENCODINGS[encoding]
    a = np.asarray(arr)
    expected_ndim = 2 if channels == 1 else 3
    if a.ndim != expected_ndim or (channels > 1 and a.shape[2] != channels):
        want = '(H, W)' if channels == 1 else f'(H, W, {channels})'
        raise ValueError(f'array_to_image: {encoding} needs a {want} array, got shape {a.shape}')
    if encoding == 'mono8' and a.dtype == np.bool_:
        a = a.astype(np.uint8) * np.uint8(255)
    elif encoding == '32FC1':
        if a.dtype.kind != 'f':
            raise ValueError(f'array_to_image: 32FC1 needs a float array, got dtype {a.dtype}')
    elif a.dtype.newbyteorder('=') != dtype.newbyteorder('='):
        raise ValueError(f'array_to_image: {encoding} needs dtype {dtype.newbyteorder("=").name}, got {a.dtype}')
    a = np.ascontiguousarray(a, dtype=dtype)
    msg = Image()
    msg.header = Header(frame_id=frame_id, stamp=to_stamp(stamp))
    msg.height, msg.width = int(a.shape[0]), int(a.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = False
    msg.step = int(a.shape[1]) * dtype.itemsize * channels
    data = array.array('B')
    data.frombytes(a.view(np.uint8).reshape(-1))
    msg.data = data
    return msg
