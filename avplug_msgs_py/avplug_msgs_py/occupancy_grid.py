"""nav_msgs/OccupancyGrid <-> int8 grid indexed ``[iy, ix]`` (row = y), with origin and resolution.

Cell values on the wire: -1 unknown, 0 free, 100 occupied (any 0..100 is a legal occupancy probability in percent).
Cores use -1 / 0 / 1: convert with ``states_to_grid_values`` / ``grid_values_to_states``. Cell (iy, ix) covers
``origin + [ix, iy] * resolution_m`` to ``+ resolution_m`` in ``header.frame_id`` (the world frame for the support
plane); the origin's orientation must be the identity (rotated grids are not used in AVPLUG).
"""
from __future__ import annotations

import array

import numpy as np
from geometry_msgs.msg import Point, Pose, Quaternion
from nav_msgs.msg import MapMetaData, OccupancyGrid
from std_msgs.msg import Header

from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.stamps import StampLike, to_stamp

UNKNOWN, FREE, OCCUPIED = -1, 0, 100
_IDENTITY_TOL = 1e-6


def _bad_values(grid: np.ndarray) -> np.ndarray:
    return (grid < -1) | (grid > 100)


def occupancy_grid_to_array(msg: OccupancyGrid) -> tuple[np.ndarray, np.ndarray, float]:
    """OccupancyGrid -> (grid int8 (height, width) [iy, ix] read-only view, origin_xyz (3,) float64 m,
    resolution_m). MessageDecodeError for: len(data) != width * height, resolution not finite > 0, values outside
    {-1} U [0, 100], a non-finite or rotated origin."""
    info = msg.info
    width, height = int(info.width), int(info.height)
    res = float(info.resolution)
    if not np.isfinite(res) or res <= 0:
        raise MessageDecodeError(f'OccupancyGrid.info.resolution: expected a finite value > 0, got {res}')
    if len(msg.data) != width * height:
        raise MessageDecodeError(f'OccupancyGrid.data: expected width * height = {width} * {height} = '
                                 f'{width * height} cells, got {len(msg.data)}')
    o = info.origin
    origin = np.array([o.position.x, o.position.y, o.position.z], dtype=np.float64)
    if not np.isfinite(origin).all():
        raise MessageDecodeError(f'OccupancyGrid.info.origin.position: expected finite, got {origin.tolist()}')
    q = np.array([o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w])
    if not (np.abs(q[:3]).max() <= _IDENTITY_TOL and abs(abs(q[3]) - 1.0) <= _IDENTITY_TOL):
        raise MessageDecodeError(f'OccupancyGrid.info.origin.orientation: expected identity (0, 0, 0, 1), got '
                                 f'{q.tolist()}')
    try:
        grid = np.frombuffer(msg.data, dtype=np.int8)
    except (TypeError, ValueError):
        grid = np.asarray(msg.data, dtype=np.int64)  # a plain list: check range before narrowing
        if _bad_values(grid).any():
            bad = grid[_bad_values(grid)][:5].tolist()
            raise MessageDecodeError(f'OccupancyGrid.data: expected values in {{-1}} U [0, 100], got {bad}')
        grid = grid.astype(np.int8)
    grid = grid.reshape(height, width)
    bad_mask = _bad_values(grid)
    if bad_mask.any():
        raise MessageDecodeError(f'OccupancyGrid.data: expected values in {{-1}} U [0, 100], got '
                                 f'{int(bad_mask.sum())} cells outside, e.g. {grid[bad_mask][:5].tolist()}')
    grid.flags.writeable = False
    return grid, origin, res


def array_to_occupancy_grid(grid: np.ndarray, resolution_m: float, origin_xyz, frame_id: str,
                            stamp: StampLike) -> OccupancyGrid:
    """int (height, width) grid [iy, ix] with values in {-1} U [0, 100] -> OccupancyGrid (map_load_time = stamp).
    ValueError for a bad shape, values, resolution or origin."""
    g = np.asarray(grid)
    if g.ndim != 2 or g.dtype.kind not in 'iu':
        raise ValueError(f'array_to_occupancy_grid: expected a 2-D integer grid, got shape {g.shape} dtype {g.dtype}')
    if _bad_values(g).any():
        raise ValueError(f'array_to_occupancy_grid: values must be in {{-1}} U [0, 100], got '
                         f'{np.unique(g[_bad_values(g)])[:5].tolist()}')
    res = float(resolution_m)
    if not np.isfinite(res) or res <= 0:
        raise ValueError(f'array_to_occupancy_grid: resolution_m must be finite and > 0, got {resolution_m}')
    origin = np.asarray(origin_xyz, dtype=np.float64).reshape(-1)
    if origin.size == 2:
        origin = np.append(origin, 0.0)
    if origin.size != 3 or not np.isfinite(origin).all():
        raise ValueError(f'array_to_occupancy_grid: origin_xyz must be 3 finite values, got {origin.tolist()}')
    t = to_stamp(stamp)
    msg = OccupancyGrid()
    msg.header = Header(frame_id=frame_id, stamp=t)
    msg.info = MapMetaData(map_load_time=t, resolution=res, width=int(g.shape[1]), height=int(g.shape[0]),
                           origin=Pose(position=Point(x=origin[0], y=origin[1], z=origin[2]),
                                       orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)))
    data = array.array('b')
    data.frombytes(np.ascontiguousarray(g, dtype=np.int8).reshape(-1))
    msg.data = data
    return msg


def states_to_grid_values(states: np.ndarray) -> np.ndarray:
    """Core states (-1 unknown, 0 free, 1 occupied) -> OccupancyGrid values (-1, 0, 100), int8."""
    s = np.asarray(states)
    out = np.full(s.shape, UNKNOWN, dtype=np.int8)
    out[s == 0] = FREE
    out[s == 1] = OCCUPIED
    return out


def grid_values_to_states(values: np.ndarray, occupied_threshold: int = 50) -> np.ndarray:
    """OccupancyGrid values -> core states int8: -1 unknown, 1 where value >= occupied_threshold, else 0 free."""
    v = np.asarray(values)
    return np.where(v < 0, -1, np.where(v >= occupied_threshold, 1, 0)).astype(np.int8)
