"""The full 3-state voxel map on the wire (VOXEL_MAP_TOPIC): a self-describing sensor_msgs/PointCloud2.

Convention (v1)
---------------
* ``header.frame_id`` = the map frame (``world``), ``header.stamp`` = the stamp of the last cloud inserted.
* ``height`` = 1; one point per *known* voxel (free or occupied) — unknown voxels are implied by absence, which keeps
  the message at a fraction of the dense grid once most voxels are unknown — plus, always, the two extreme voxels
  ``(0, 0, 0)`` and ``(nx-1, ny-1, nz-1)`` as the first two points (whatever their state, -1 included), which carry
  the grid's extent.
* Fields (little-endian, ``point_step`` 20): ``x, y, z`` float32 (voxel centre, metres, offsets 0/4/8), ``state``
  int8 (-1 unknown, 0 free, 1 occupied; offset 12), ``ix, iy, iz`` uint16 (voxel index, offsets 14/16/18).
  RViz / Foxglove show it as a cloud coloured by ``state``.
* The decoder recovers, with no out-of-band knowledge: ``shape`` = index of the second point + 1, ``resolution_m`` =
  centre spacing of the two extreme voxels along an axis with more than one voxel, ``origin_m`` = outer corner of
  voxel (0, 0, 0) = its centre - resolution / 2. Every voxel not in the cloud is unknown.
* The grid must have more than one voxel along at least one axis and fewer than 65536 along each.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sensor_msgs.msg import PointCloud2

from avplug_msgs_py import names
from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.point_cloud2 import cloud_to_xyz, read_fields, xyz_to_cloud
from avplug_msgs_py.stamps import StampLike, stamp_to_ns

_INDEX_FIELDS = ('ix', 'iy', 'iz')


@dataclass(frozen=True)
class VoxelGrid:
    """A decoded 3-state map: states int8 [ix, iy, iz]; origin_m (3,) float64 outer corner of voxel (0,0,0) in
    frame_id (m); resolution_m voxel edge (m); stamp_ns of the message."""

    states: np.ndarray
    origin_m: np.ndarray
    resolution_m: float
    frame_id: str
    stamp_ns: int


def voxel_grid_to_cloud(states: np.ndarray, origin_m, resolution_m: float, stamp: StampLike,
                        frame_id: str = names.WORLD_FRAME) -> PointCloud2:
    """int8 [ix, iy, iz] states (-1/0/1), outer corner of voxel (0,0,0) (m), voxel edge (m) -> PointCloud2 (v1).

    ``stamp``: builtin_interfaces/Time or int nanoseconds. ValueError for a bad grid, origin or resolution.
    """
    s = np.asarray(states)
    if s.ndim != 3 or min(s.shape) < 1:
        raise ValueError(f'voxel_grid_to_cloud: expected a non-empty 3-D [ix, iy, iz] grid, got shape {s.shape}')
    if max(s.shape) < 2:
        raise ValueError('voxel_grid_to_cloud: a 1x1x1 grid cannot describe its resolution')
    if max(s.shape) > 65535:
        raise ValueError(f'voxel_grid_to_cloud: grid {s.shape} exceeds 65535 voxels along an axis')
    res = float(resolution_m)
    if not (np.isfinite(res) and res > 0):
        raise ValueError(f'voxel_grid_to_cloud: resolution_m must be finite and > 0, got {resolution_m}')
    origin = np.asarray(origin_m, dtype=np.float64).reshape(-1)
    if origin.shape != (3,) or not np.isfinite(origin).all():
        raise ValueError(f'voxel_grid_to_cloud: origin_m must be 3 finite values, got {origin.tolist()}')
    s8 = s.astype(np.int8, copy=False)
    known = np.flatnonzero(s8.reshape(-1) >= 0)
    last = s8.size - 1
    # the two extreme voxels first, then every other known voxel
    body = known[(known != 0) & (known != last)]
    flat = np.concatenate([np.array([0, last], dtype=np.int64), body])
    idx = np.stack(np.unravel_index(flat, s8.shape), axis=1)
    centres = origin + (idx + 0.5) * res
    extra = {'state': s8.reshape(-1)[flat],
             'ix': idx[:, 0].astype(np.uint16), 'iy': idx[:, 1].astype(np.uint16), 'iz': idx[:, 2].astype(np.uint16)}
    return xyz_to_cloud(centres, frame_id, stamp, extra_fields=extra)


def _snap(value: float, step: float) -> float:
    """Undo float32 rounding: snap ``value`` to a multiple of ``step`` when it is within 1e-3 steps of one."""
    k = round(value / step)
    return k * step if abs(value / step - k) < 1e-3 else value


def cloud_to_voxel_grid(msg: PointCloud2) -> VoxelGrid:
    """PointCloud2 (v1 convention above) -> VoxelGrid. MessageDecodeError naming the problem for anything else."""
    fields = read_fields(msg, ('state', *_INDEX_FIELDS))
    xyz = np.asarray(cloud_to_xyz(msg), dtype=np.float64)
    n = xyz.shape[0]
    if n < 2:
        raise MessageDecodeError(f'voxel map PointCloud2: expected at least the 2 extreme voxels, got {n} points')
    idx = np.stack([np.asarray(fields[k], dtype=np.int64) for k in _INDEX_FIELDS], axis=1)
    state = np.asarray(fields['state'], dtype=np.int8)
    if idx[0].any():
        raise MessageDecodeError(f'voxel map PointCloud2: first point must be voxel (0, 0, 0), got {idx[0].tolist()}')
    shape = idx[1] + 1
    span = idx[1] - idx[0]
    axis = int(np.argmax(span))
    if span[axis] <= 0:
        raise MessageDecodeError('voxel map PointCloud2: the second point must be the far extreme voxel, got (0,0,0)')
    res = float((xyz[1, axis] - xyz[0, axis]) / span[axis])
    if not (np.isfinite(res) and res > 0):
        raise MessageDecodeError(f'voxel map PointCloud2: extreme voxels give a resolution of {res}')
    res = float(f'{res:.6g}') if abs(float(f'{res:.6g}') - res) < 1e-6 * res else res
    # centres on the z = 0 mid-layer lattice are multiples of res: undo the float32 rounding there
    centre0 = np.array([_snap(c, res) for c in xyz[0]])
    origin = centre0 - 0.5 * res
    if (idx >= shape).any():
        raise MessageDecodeError(f'voxel map PointCloud2: a voxel index exceeds the grid shape {shape.tolist()}')
    if ((state < -1) | (state > 1)).any():
        raise MessageDecodeError(f'voxel map PointCloud2.state: expected -1/0/1, got {np.unique(state)[:5].tolist()}')
    expected = origin + (idx + 0.5) * res
    err = np.abs(xyz - expected).max()
    if not err <= 0.25 * res:
        raise MessageDecodeError(f'voxel map PointCloud2: point coordinates disagree with their indices by {err:.4g} m')
    states = np.full(tuple(int(v) for v in shape), -1, dtype=np.int8)
    states[idx[:, 0], idx[:, 1], idx[:, 2]] = state
    return VoxelGrid(states=states, origin_m=origin, resolution_m=res, frame_id=msg.header.frame_id,
                     stamp_ns=stamp_to_ns(msg.header.stamp))


MESSAGE_TYPE = PointCloud2  # the message class of VOXEL_MAP_TOPIC


def msg_to_states(msg: PointCloud2) -> tuple[np.ndarray, np.ndarray, float]:
    """PointCloud2 (v1) -> (states int8 [ix, iy, iz], origin_m (3,) outer corner of voxel (0,0,0), resolution_m);
    feed straight into ``OccupancyMap.from_states``. MessageDecodeError for a malformed message."""
    g = cloud_to_voxel_grid(msg)
    return g.states, g.origin_m, g.resolution_m


def states_to_msg(states: np.ndarray, origin_m, resolution_m: float, stamp: StampLike,
                  frame_id: str = names.WORLD_FRAME) -> PointCloud2:
    """Alias of :func:`voxel_grid_to_cloud`."""
    return voxel_grid_to_cloud(states, origin_m, resolution_m, stamp, frame_id)
