"""sensor_msgs/PointCloud2 <-> numpy.

Decode (``cloud_to_xyz``, ``read_fields``) accepts any little-endian layout: fields in any order and at any offsets,
``point_step`` padding between points and ``row_step`` padding at the end of each row, ``is_dense=False`` (NaN
points). Where the layout allows (always, for float32 x,y,z in consecutive offsets) the result is a zero-copy,
*read-only* strided view over ``msg.data``; call ``.copy()`` before modifying it. Units are whatever the publisher
used (metres in AVPLUG), the frame is ``msg.header.frame_id``.

Encode (``xyz_to_cloud``) writes float32 x, y, z at offsets 0, 4, 8, then any extra scalar fields, each at its
natural alignment; ``point_step`` is rounded up to 4 bytes, no row padding. (N,3) -> ``height`` 1; (H,W,3) ->
organized. ``is_dense`` is True iff every point is finite. Extra fields carry per-point scalars, e.g. the int8
``state`` field of the voxel map (``extra_fields={'state': states_int8}``).
"""
from __future__ import annotations

import array
from typing import Iterable, Mapping, Optional

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.stamps import StampLike, to_stamp

# PointField datatype -> little-endian numpy dtype
DATATYPE_TO_DTYPE: dict[int, np.dtype] = {
    PointField.INT8: np.dtype('i1'),
    PointField.UINT8: np.dtype('u1'),
    PointField.INT16: np.dtype('<i2'),
    PointField.UINT16: np.dtype('<u2'),
    PointField.INT32: np.dtype('<i4'),
    PointField.UINT32: np.dtype('<u4'),
    PointField.FLOAT32: np.dtype('<f4'),
    PointField.FLOAT64: np.dtype('<f8'),
}
DTYPE_TO_DATATYPE: dict[np.dtype, int] = {dt.newbyteorder('='): k for k, dt in DATATYPE_TO_DTYPE.items()}
_DATATYPE_NAMES = {PointField.INT8: 'INT8', PointField.UINT8: 'UINT8', PointField.INT16: 'INT16',
                   PointField.UINT16: 'UINT16', PointField.INT32: 'INT32', PointField.UINT32: 'UINT32',
                   PointField.FLOAT32: 'FLOAT32', PointField.FLOAT64: 'FLOAT64'}
_XYZ = ('x', 'y', 'z')


def _buffer(msg: PointCloud2) -> np.ndarray:
    """``msg.data`` (array.array / bytes / list) as a flat uint8 array, zero-copy when it supports the buffer API."""
    data = msg.data
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except (TypeError, ValueError):
        return np.asarray(data, dtype=np.uint8)  # a plain list (hand-built message): one copy


def _validated_layout(msg: PointCloud2) -> tuple[int, int, int, int, dict[str, PointField]]:
    """Check the header-level layout; returns (height, width, point_step, row_step, fields by name)."""
    if msg.is_bigendian:
        raise MessageDecodeError('PointCloud2.is_bigendian: expected False (little-endian data), got True')
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    if row_step < width * point_step:
        raise MessageDecodeError(f'PointCloud2.row_step: expected >= width * point_step = {width} * {point_step} = '
                                 f'{width * point_step}, got {row_step}')
    n_bytes = len(msg.data)
    if n_bytes != row_step * height:
        raise MessageDecodeError(f'PointCloud2.data: expected row_step * height = {row_step} * {height} = '
                                 f'{row_step * height} bytes, got {n_bytes}')
    fields: dict[str, PointField] = {}
    for f in msg.fields:
        if f.name in fields:
            raise MessageDecodeError(f'PointCloud2.fields: field {f.name!r} appears twice')
        fields[f.name] = f
    return height, width, point_step, row_step, fields


def _field_dtype(f: PointField, point_step: int) -> np.dtype:
    """Validate one field to be read (datatype, count, offset within the point); returns its numpy dtype."""
    if f.datatype not in DATATYPE_TO_DTYPE:
        raise MessageDecodeError(f'PointCloud2.fields[{f.name!r}].datatype: expected one of 1..8 (INT8..FLOAT64), '
                                 f'got {f.datatype}')
    if f.count != 1:
        raise MessageDecodeError(f'PointCloud2.fields[{f.name!r}].count: expected 1, got {f.count}')
    dt = DATATYPE_TO_DTYPE[f.datatype]
    if f.offset + dt.itemsize > point_step:
        raise MessageDecodeError(f'PointCloud2.fields[{f.name!r}].offset: {f.offset} + {dt.itemsize} bytes exceeds '
                                 f'point_step {point_step}')
    return dt


def _field_view(buf: np.ndarray, dtype: np.dtype, offset: int, height: int, width: int, point_step: int,
                row_step: int, channels: int = 1) -> np.ndarray:
    """Read-only strided (H, W[, channels]) view of one field (or `channels` consecutive fields) over the buffer."""
    shape = (height, width) if channels == 1 else (height, width, channels)
    strides = (row_step, point_step) if channels == 1 else (row_step, point_step, dtype.itemsize)
    if height * width == 0:
        return np.empty(shape, dtype=dtype.newbyteorder('='))
    view = np.ndarray(shape=shape, dtype=dtype, buffer=buf, offset=offset, strides=strides)
    view.flags.writeable = False
    return view


def cloud_to_xyz(msg: PointCloud2, organized: bool = False, remove_nans: bool = False) -> np.ndarray:
    """PointCloud2 -> float32 x, y, z points in ``msg.header.frame_id``.

    Returns (N, 3) with N = height * width (``organized=False``) or (height, width, 3) (``organized=True``); NaN points
    are kept (so pixel correspondence holds) unless ``remove_nans=True`` (then (M, 3) of the finite points only, a
    copy). When x, y, z sit in consecutive offsets the result is a zero-copy read-only view of ``msg.data``.

    Raises MessageDecodeError for: big-endian data, missing x/y/z, x/y/z not FLOAT32 or count != 1, a field past
    ``point_step``, ``row_step < width * point_step``, ``len(data) != row_step * height``.
    """
    if organized and remove_nans:
        raise ValueError('cloud_to_xyz: organized=True and remove_nans=True exclude each other')
    height, width, point_step, row_step, fields = _validated_layout(msg)
    for name in _XYZ:
        if name not in fields:
            raise MessageDecodeError(f'PointCloud2.fields: expected fields x, y, z, field {name!r} is missing '
                                     f'(got {sorted(fields)})')
        f = fields[name]
        if f.datatype != PointField.FLOAT32:
            raise MessageDecodeError(f'PointCloud2.fields[{name!r}].datatype: expected FLOAT32 (7), got '
                                     f'{_DATATYPE_NAMES.get(f.datatype, "unknown")} ({f.datatype})')
        _field_dtype(f, point_step)
    buf = _buffer(msg)
    f32 = DATATYPE_TO_DTYPE[PointField.FLOAT32]
    ox, oy, oz = (int(fields[n].offset) for n in _XYZ)
    if oy == ox + 4 and oz == ox + 8:
        pts = _field_view(buf, f32, ox, height, width, point_step, row_step, channels=3)
    else:  # x, y, z scattered in the point: one gather copy
        pts = np.empty((height, width, 3), dtype=np.float32)
        for i, off in enumerate((ox, oy, oz)):
            pts[..., i] = _field_view(buf, f32, off, height, width, point_step, row_step)
    if organized:
        return pts
    flat = pts.reshape(-1, 3)  # a view unless rows are padded (then numpy copies)
    return _remove_nans(flat) if remove_nans else flat


def _remove_nans(points: np.ndarray) -> np.ndarray:
    # per-column isfinite and np.compress: ~8x faster than isfinite(...).all(axis=1) + boolean row indexing
    keep = np.isfinite(points[:, 0]) & np.isfinite(points[:, 1]) & np.isfinite(points[:, 2])
    return np.compress(keep, points, axis=0)


def remove_nans(points: np.ndarray) -> np.ndarray:
    """(N, 3) or (H, W, 3) points -> (M, 3) of the points whose three coordinates are all finite (a copy)."""
    pts = np.asarray(points)
    if pts.ndim < 2 or pts.shape[-1] != 3:
        raise ValueError(f'remove_nans: expected (N, 3) or (H, W, 3) points, got shape {pts.shape}')
    return _remove_nans(pts.reshape(-1, 3))


def read_fields(msg: PointCloud2, names: Iterable[str], organized: bool = False) -> dict[str, np.ndarray]:
    """Scalar fields of a PointCloud2 by name, each in its own dtype (any PointField datatype, count 1).

    Returns {name: (N,) array} (or (height, width) with ``organized=True``), zero-copy read-only views when rows are
    not padded. Raises MessageDecodeError for a missing field or any layout error ``cloud_to_xyz`` checks.
    """
    names = [names] if isinstance(names, str) else list(names)
    height, width, point_step, row_step, fields = _validated_layout(msg)
    buf = _buffer(msg)
    out: dict[str, np.ndarray] = {}
    for name in names:
        if name not in fields:
            raise MessageDecodeError(f'PointCloud2.fields: field {name!r} is missing (got {sorted(fields)})')
        f = fields[name]
        dt = _field_dtype(f, point_step)
        view = _field_view(buf, dt, int(f.offset), height, width, point_step, row_step)
        if dt.byteorder == '<' and dt.itemsize > 1 and np.little_endian:
            view = view.view(dt.newbyteorder('='))  # same bytes, native-order dtype label
        out[name] = view if organized else view.reshape(-1)
    return out


def _make_fields(extra: Mapping[str, np.ndarray]) -> tuple[list[PointField], np.dtype]:
    names, formats, offsets, fields = [], [], [], []
    offset = 0
    for name in (*_XYZ, *extra):
        dt = np.dtype(np.float32) if name in _XYZ else np.asarray(extra[name]).dtype.newbyteorder('=')
        if dt not in DTYPE_TO_DATATYPE:
            raise ValueError(f'xyz_to_cloud: extra field {name!r} has dtype {dt}, expected one of '
                             f'int8/uint8/int16/uint16/int32/uint32/float32/float64')
        offset = -(-offset // dt.itemsize) * dt.itemsize  # natural alignment of each field
        fields.append(PointField(name=name, offset=offset, datatype=DTYPE_TO_DATATYPE[dt], count=1))
        names.append(name)
        formats.append(dt.newbyteorder('<'))
        offsets.append(offset)
        offset += dt.itemsize
    point_step = -(-offset // 4) * 4
    return fields, np.dtype({'names': names, 'formats': formats, 'offsets': offsets, 'itemsize': point_step})


def xyz_to_cloud(points: np.ndarray, frame_id: str, stamp: StampLike,
                 extra_fields: Optional[Mapping[str, np.ndarray]] = None) -> PointCloud2:
    """(N, 3) or (H, W, 3) points (any float dtype, cast to float32) in ``frame_id`` -> PointCloud2.

    ``stamp``: builtin_interfaces/Time or int nanoseconds. ``extra_fields``: {name: array of shape (N,) or (H, W)}
    of any int8..float64 dtype, written after x, y, z. ValueError for bad shapes or dtypes.
    """
    pts = np.asarray(points)
    if pts.ndim not in (2, 3) or pts.shape[-1] != 3:
        raise ValueError(f'xyz_to_cloud: expected (N, 3) or (H, W, 3) points, got shape {pts.shape}')
    if pts.dtype.kind not in 'fiu':
        raise ValueError(f'xyz_to_cloud: expected numeric points, got dtype {pts.dtype}')
    height, width = (1, pts.shape[0]) if pts.ndim == 2 else pts.shape[:2]
    extra = dict(extra_fields or {})
    for name, values in extra.items():
        if name in _XYZ:
            raise ValueError(f'xyz_to_cloud: extra field {name!r} clashes with x, y, z')
        if np.asarray(values).size != height * width:
            raise ValueError(f'xyz_to_cloud: extra field {name!r} has {np.asarray(values).size} values for '
                             f'{height * width} points')
    fields, dtype = _make_fields(extra)
    pts32 = pts.astype(np.float32, copy=False).reshape(-1, 3)
    data = array.array('B')
    if not extra:
        data.frombytes(np.ascontiguousarray(pts32, dtype='<f4').view(np.uint8).reshape(-1))
    else:
        rec = np.zeros(height * width, dtype=dtype)
        for i, name in enumerate(_XYZ):
            rec[name] = pts32[:, i]
        for name, values in extra.items():
            rec[name] = np.asarray(values).reshape(-1)
        data.frombytes(rec.view(np.uint8).reshape(-1))
    msg = PointCloud2()
    msg.header = Header(frame_id=frame_id, stamp=to_stamp(stamp))
    msg.height, msg.width = int(height), int(width)
    msg.fields = fields
    msg.is_bigendian = False
    msg.point_step = dtype.itemsize
    msg.row_step = dtype.itemsize * int(width)
    msg.data = data
    msg.is_dense = bool(np.isfinite(pts32).all())
    return msg
