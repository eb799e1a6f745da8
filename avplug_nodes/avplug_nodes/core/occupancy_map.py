"""Fast 3-state occupancy map of the bounded workspace (ROS-free: numpy in, numpy out; numba kernels).

Frames and units: every coordinate is in the ``world`` frame, metres (origin at the worksurface centre, z up, the
worksurface at z = 0). States: -1 unknown, 0 free, 1 occupied. 3-D arrays are indexed ``[ix, iy, iz]``, 2-D slices
``[iy, ix]`` (like nav_msgs/OccupancyGrid).

Grid
----
A dense log-odds float32 grid over the workspace box; NaN = never observed (unknown). The voxel lattice is anchored
so that voxel *centres* lie at integer multiples of the resolution: voxel k along an axis covers
``[(k - 0.5)·res, (k + 0.5)·res)``. So z = 0 lies in the MIDDLE of a layer and worksurface returns at z ≈ 0 (noise
of either sign) land in the support-plane layer. The grid covers every lattice voxel that contains a point of the
requested box ``[bounds_min_m, bounds_max_m]``; ``bounds_min_m`` / ``bounds_max_m`` report the grid's outer faces
(half a voxel beyond the requested box on a 1 cm lattice), ``origin_m`` the corner of voxel (0, 0, 0).

Insertion (OctoMap's ``insertPointCloud(..., discretize=True)`` semantics)
-------------------------------------------------------------------------
1. NaN/inf points are dropped: a no-return pixel says nothing about where free space ends (it may be a dark,
   specular or too-close surface), so carving it to max range would erase real objects.
2. Endpoints are discretized to voxel keys and deduplicated (one ray per endpoint voxel, cast to its centre).
3. An endpoint within ``max_range_m`` of the origin: free space is carved along the ray (3-D DDA, Amanatides-Woo,
   the origin voxel included, the endpoint voxel excluded) and the endpoint voxel is marked occupied. An endpoint
   beyond ``max_range_m``: free space is carved up to ``max_range_m`` only (the return proves the ray was empty that
   far), nothing is marked occupied — as OctoMap does with ``maxrange``.
4. Rays are clipped to the grid: free space is carved inside even if the origin or endpoint lies outside;
   endpoints outside the grid mark nothing.
5. Each voxel gets at most one update per scan and occupied wins over free; log-odds updates are clamped to
   ``[logit(clamp_min), logit(clamp_max)]`` so a spurious return does not freeze a voxel. A voxel is occupied iff its
   log-odds >= logit(occupancy_threshold) (OctoMap's ``isNodeOccupied``).
"""
from __future__ import annotations

import threading
from dataclasses import asdict, dataclass
from typing import Sequence, Union

import numba
import numpy as np

from avplug_nodes.core.params import ParamError, check_fields, param

UNKNOWN = np.int8(-1)
FREE = np.int8(0)
OCCUPIED = np.int8(1)

ArrayLike3 = Union[Sequence[float], np.ndarray]
BACKENDS = ('dense', 'octomap')


@dataclass(frozen=True)
class MapParams:
    """The occupancy map's parameters (the ONE place their defaults live): world frame, metres.

    The default box covers the 0.4 m x 0.4 m worksurface with a 0.1 m margin, from just below the worksurface to
    0.6 m above it (the sphere V's radius). OctoMap's own defaults give hit / miss 0.7 / 0.4 and clamping
    0.12 / 0.97 (Hornung et al. 2013)."""

    bounds_min_m: tuple = param((-0.3, -0.3, -0.03), 'lower corner x, y, z of the mapped box (m, world)', length=3)
    bounds_max_m: tuple = param((0.3, 0.3, 0.6), 'upper corner x, y, z of the mapped box (m, world)', length=3)
    resolution_m: float = param(0.01, 'voxel edge length (m); a runtime change rebuilds the map', low=0.0,
                                low_open=True, high=0.5, dynamic=True)
    max_range_m: float = param(2.0, 'returns farther than this only carve free space (m)', low=0.0, low_open=True)
    prob_hit: float = param(0.7, 'occupancy probability of a hit (OctoMap)', low=0.5, high=1.0, low_open=True,
                            high_open=True)
    prob_miss: float = param(0.4, 'occupancy probability of a miss (OctoMap)', low=0.0, high=0.5, low_open=True,
                             high_open=True)
    clamp_min: float = param(0.12, 'lower clamping probability (OctoMap)', low=0.0, high=1.0, low_open=True,
                             high_open=True)
    clamp_max: float = param(0.97, 'upper clamping probability (OctoMap)', low=0.0, high=1.0, low_open=True,
                             high_open=True)
    occupancy_threshold: float = param(0.5, 'a voxel is occupied at or above this probability', low=0.0, high=1.0,
                                       low_open=True, high_open=True)
    backend: str = param('dense', "'dense' (numba log-odds grid) or 'octomap' (octomap-python)", choices=BACKENDS)

    def __post_init__(self) -> None:
        object.__setattr__(self, 'bounds_min_m', tuple(float(v) for v in self.bounds_min_m))
        object.__setattr__(self, 'bounds_max_m', tuple(float(v) for v in self.bounds_max_m))
        check_fields(self)
        if not all(hi > lo for lo, hi in zip(self.bounds_min_m, self.bounds_max_m)):
            raise ParamError('bounds_max_m', f'must exceed bounds_min_m {list(self.bounds_min_m)} on every axis, got '
                             f'{list(self.bounds_max_m)}')
        if not self.clamp_min < self.clamp_max:
            raise ParamError('clamp_max', f'must exceed clamp_min {self.clamp_min}, got {self.clamp_max}')

    def map_kwargs(self) -> dict:
        """The map constructors' keyword arguments (every field but ``backend``)."""
        kw = asdict(self)
        kw.pop('backend')
        return kw


_MAP_DEFAULTS = MapParams()


def make_map(params: MapParams = _MAP_DEFAULTS):
    """The occupancy map of ``params.backend``: ``OccupancyMap`` (dense) or ``OctomapOccupancyMap``."""
    if params.backend == 'octomap':
        from avplug_nodes.core.octomap_map import OctomapOccupancyMap

        return OctomapOccupancyMap(**params.map_kwargs())
    return OccupancyMap(**params.map_kwargs())


@dataclass(frozen=True)
class SupportPlaneSlice:
    """The voxel layer that contains z = 0, as a 2-D grid (a slice, never a projection of the column above).

    states: int8 [iy, ix] (-1 unknown, 0 free, 1 occupied); origin_xy: (2,) world x, y (m) of the outer corner of
    cell (0, 0); resolution_m: cell edge (m); z_m: world z (m) of the layer's centre (0.0 on the default lattice).
    """

    states: np.ndarray
    origin_xy: np.ndarray
    resolution_m: float
    z_m: float


@dataclass(frozen=True)
class RaycastResult:
    """Answer of :meth:`OccupancyMap.raycast` for N rays (all distances in metres along the unit direction).

    hit: bool (N,), an occupied voxel was entered within the max length; hit_distance_m: (N,) distance at which the
    ray enters that voxel (0 if the origin is inside it; inf if no hit); hit_point: (N, 3) world point where it enters
    (NaN if no hit); hit_voxel: (N, 3) int64 [ix, iy, iz] of the hit voxel (-1 if no hit); unknown_count: (N,) int64
    number of unknown voxels inside the grid entered before the hit / max length / grid exit (the origin voxel
    counts); first_unknown_distance_m: (N,) entry distance of the first unknown voxel (inf if none).
    """

    hit: np.ndarray
    hit_distance_m: np.ndarray
    hit_point: np.ndarray
    hit_voxel: np.ndarray
    unknown_count: np.ndarray
    first_unknown_distance_m: np.ndarray


def logit(p: float) -> float:
    """Log-odds of a probability in (0, 1)."""
    return float(np.log(p / (1.0 - p)))


def grid_geometry(bounds_min_m: ArrayLike3, bounds_max_m: ArrayLike3, resolution_m: float):
    """Lattice geometry shared by both backends: (corner_m (3,) float64 of voxel (0,0,0), shape (3,) int64).

    Voxel k covers [(k - 0.5)·res, (k + 0.5)·res) on the global lattice, so z = 0 is mid-layer.
    """
    bmin = np.asarray(bounds_min_m, dtype=np.float64).reshape(-1)
    bmax = np.asarray(bounds_max_m, dtype=np.float64).reshape(-1)
    if bmin.shape != (3,) or bmax.shape != (3,):
        raise ValueError(f'bounds must be 3 numbers each, got {bmin.tolist()} and {bmax.tolist()}')
    if not (np.isfinite(bmin).all() and np.isfinite(bmax).all()):
        raise ValueError('bounds must be finite')
    if not np.all(bmax > bmin):
        raise ValueError(f'bounds_max_m {bmax.tolist()} must exceed bounds_min_m {bmin.tolist()} on every axis')
    res = float(resolution_m)
    if not (np.isfinite(res) and res > 0):
        raise ValueError(f'resolution_m must be a positive number, got {resolution_m}')
    # the tiny epsilon keeps -0.3 / 0.01 = -29.999999999999996 from changing which voxel a face falls in
    i_min = np.floor(bmin / res + 0.5 + 1e-9).astype(np.int64)
    i_max = np.floor(bmax / res + 0.5 - 1e-9).astype(np.int64)
    shape = i_max - i_min + 1
    if np.prod(shape) > 400_000_000:
        raise ValueError(f'grid of {shape.tolist()} voxels is too large; raise resolution_m')
    corner = (i_min.astype(np.float64) - 0.5) * res
    return corner, shape


# ------------------------------------------------------------------------------------------------ numba kernels
_KEY_OFFSET = 1 << 20  # keys relative to the origin voxel are packed in 21 bits per axis
_EMPTY = np.int64(-1)
# Below this many rays a kernel runs on one thread: thread start-up costs more than it saves for a few thousand
# short rays on a busy machine.
PARALLEL_MIN_RAYS = 20_000
# numba's default 'workqueue' threading layer must not be entered from two Python threads at once (a node with a
# multi-threaded executor may call the map from several callbacks): parallel kernels run under this lock.
_PARALLEL_LOCK = threading.Lock()


def cell_keys(points: np.ndarray, spacing_m: float) -> np.ndarray:
    """One int64 per ``spacing_m`` voxel of each point ((N, 3) metres; voxels of a grid anchored at 0, within
    +-2^20 cells of the origin: +-3 km at 3 mm), for 1-D ``np.unique`` / ``np.isin`` over voxels."""
    g = np.floor(np.asarray(points, dtype=np.float64) / spacing_m).astype(np.int64) + (1 << 20)
    return (g[:, 0] << 42) | (g[:, 1] << 21) | g[:, 2]


@numba.njit(cache=True)
def _dedupe_endpoints(points, origin_g, inv_res, corner, pull_in_g, seen):
    """Discretize finite points to grid keys (relative to voxel (0,0,0)) and keep one per voxel.

    points: (N, 3) float32 world; origin_g: sensor origin in grid units; seen: uint8 grid scratch (all 0 on entry
    and on return). Returns (M, 3) int64 unique keys. Points farther than ``pull_in_g`` grid units from the origin
    are pulled in along their ray first (they are max-range rays anyway), which bounds the keys for packing.
    In-grid keys are deduplicated with the dense ``seen`` grid (cache friendly); the rest with a hash set.
    """
    n = points.shape[0]
    nx, ny, nz = seen.shape
    keys = np.empty((n, 3), dtype=np.int64)
    out_keys = np.empty((n, 3), dtype=np.int64)
    out_packed = np.empty(n, dtype=np.int64)
    ko0 = np.int64(np.floor(origin_g[0]))
    ko1 = np.int64(np.floor(origin_g[1]))
    ko2 = np.int64(np.floor(origin_g[2]))
    m = 0
    n_out = 0
    for i in range(n):
        x = points[i, 0]
        y = points[i, 1]
        z = points[i, 2]
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
            continue
        gx = (np.float64(x) - corner[0]) * inv_res
        gy = (np.float64(y) - corner[1]) * inv_res
        gz = (np.float64(z) - corner[2]) * inv_res
        dx = gx - origin_g[0]
        dy = gy - origin_g[1]
        dz = gz - origin_g[2]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 > pull_in_g * pull_in_g:
            sc = pull_in_g / np.sqrt(d2)
            gx = origin_g[0] + dx * sc
            gy = origin_g[1] + dy * sc
            gz = origin_g[2] + dz * sc
        k0 = np.int64(np.floor(gx))
        k1 = np.int64(np.floor(gy))
        k2 = np.int64(np.floor(gz))
        if 0 <= k0 < nx and 0 <= k1 < ny and 0 <= k2 < nz:
            if seen[k0, k1, k2] == 0:
                seen[k0, k1, k2] = 1
                keys[m, 0] = k0
                keys[m, 1] = k1
                keys[m, 2] = k2
                m += 1
        else:
            out_keys[n_out, 0] = k0
            out_keys[n_out, 1] = k1
            out_keys[n_out, 2] = k2
            out_packed[n_out] = (((k0 - ko0 + _KEY_OFFSET) << 42) | ((k1 - ko1 + _KEY_OFFSET) << 21)
                                 | (k2 - ko2 + _KEY_OFFSET))
            n_out += 1
    for j in range(m):
        seen[keys[j, 0], keys[j, 1], keys[j, 2]] = 0
    if n_out:
        size = 1
        while size < 2 * n_out + 2:
            size *= 2
        mask = size - 1
        table = np.full(size, _EMPTY, dtype=np.int64)
        for i in range(n_out):
            packed = out_packed[i]
            h = ((packed * np.int64(-7046029254386353131)) >> 17) & mask
            while True:
                v = table[h]
                if v == _EMPTY:
                    table[h] = packed
                    keys[m, 0] = out_keys[i, 0]
                    keys[m, 1] = out_keys[i, 1]
                    keys[m, 2] = out_keys[i, 2]
                    m += 1
                    break
                if v == packed:
                    break
                h = (h + 1) & mask
    return keys[:m]


@numba.njit(cache=True, inline='always')
def _axis_setup(c, o, d):
    """DDA set-up along one axis (grid units): (step, t_max, t_delta) for voxel index c, origin o, direction d."""
    if d > 0.0:
        return 1, (c + 1 - o) / d, 1.0 / d
    if d < 0.0:
        return -1, (c - o) / d, -1.0 / d
    return 0, np.inf, np.inf


@numba.njit(cache=True, inline='always')
def _slab(o, d, n, t_in, t_out):
    """Clip the ray parameter interval [t_in, t_out] to the slab [0, n) of one axis; (t_in, t_out, ok)."""
    if d != 0.0:
        t1 = (0.0 - o) / d
        t2 = (n - o) / d
        if t1 > t2:
            t1, t2 = t2, t1
        return max(t_in, t1), min(t_out, t2), True
    return t_in, t_out, 0.0 <= o < n


@numba.njit(cache=True, inline='always')
def _mark_free_ray(mark, ox, oy, oz, ex, ey, ez):
    """Carve one ray (grid units) origin -> end: mark 0 -> 1 for every grid voxel traversed, origin voxel included,
    end voxel excluded (OctoMap's computeRayKeys), clipped to the grid. Voxels marked 2 (occupied) are kept."""
    nx, ny, nz = mark.shape
    dx = ex - ox
    dy = ey - oy
    dz = ez - oz
    length = np.sqrt(dx * dx + dy * dy + dz * dz)
    if length <= 0.0:
        return
    dx /= length
    dy /= length
    dz /= length
    k0 = np.int64(np.floor(ex))
    k1 = np.int64(np.floor(ey))
    k2 = np.int64(np.floor(ez))
    c0 = np.int64(np.floor(ox))
    c1 = np.int64(np.floor(oy))
    c2 = np.int64(np.floor(oz))
    if c0 < 0 or c0 >= nx or c1 < 0 or c1 >= ny or c2 < 0 or c2 >= nz:
        # origin outside the grid: enter it through the slab intersection
        t_in, t_out, ok0 = _slab(ox, dx, nx, 0.0, length)
        t_in, t_out, ok1 = _slab(oy, dy, ny, t_in, t_out)
        t_in, t_out, ok2 = _slab(oz, dz, nz, t_in, t_out)
        if not (ok0 and ok1 and ok2) or t_in >= t_out:
            return
        c0 = min(max(np.int64(np.floor(ox + dx * t_in)), 0), nx - 1)
        c1 = min(max(np.int64(np.floor(oy + dy * t_in)), 0), ny - 1)
        c2 = min(max(np.int64(np.floor(oz + dz * t_in)), 0), nz - 1)
    if c0 == k0 and c1 == k1 and c2 == k2:
        return
    s0, tm0, td0 = _axis_setup(c0, ox, dx)
    s1, tm1, td1 = _axis_setup(c1, oy, dy)
    s2, tm2, td2 = _axis_setup(c2, oz, dz)
    if mark[c0, c1, c2] == 0:
        mark[c0, c1, c2] = 1
    for _ in range(nx + ny + nz + 3):
        # OctoMap's tie-breaking, so both backends walk the same voxels
        if tm0 < tm1:
            if tm0 < tm2:
                c0 += s0
                tm0 += td0
                if c0 < 0 or c0 >= nx:
                    return
            else:
                c2 += s2
                tm2 += td2
                if c2 < 0 or c2 >= nz:
                    return
        else:
            if tm1 < tm2:
                c1 += s1
                tm1 += td1
                if c1 < 0 or c1 >= ny:
                    return
            else:
                c2 += s2
                tm2 += td2
                if c2 < 0 or c2 >= nz:
                    return
        if c0 == k0 and c1 == k1 and c2 == k2:
            return
        if min(tm0, min(tm1, tm2)) > length:
            return
        if mark[c0, c1, c2] == 0:
            mark[c0, c1, c2] = 1


@numba.njit(cache=True)
def _ray_ends(mark, keys, origin_g, max_range_g):
    """Mark in-range endpoint voxels occupied (2) and return each ray's end (grid units): the endpoint voxel's
    centre, or the point at max range for an endpoint beyond it."""
    nx, ny, nz = mark.shape
    m = keys.shape[0]
    ends = np.empty((m, 3), dtype=np.float64)
    for i in range(m):
        cx = keys[i, 0] + 0.5
        cy = keys[i, 1] + 0.5
        cz = keys[i, 2] + 0.5
        dx = cx - origin_g[0]
        dy = cy - origin_g[1]
        dz = cz - origin_g[2]
        d = np.sqrt(dx * dx + dy * dy + dz * dz)
        if d <= max_range_g:
            ends[i, 0] = cx
            ends[i, 1] = cy
            ends[i, 2] = cz
            k0 = keys[i, 0]
            k1 = keys[i, 1]
            k2 = keys[i, 2]
            if 0 <= k0 < nx and 0 <= k1 < ny and 0 <= k2 < nz:
                mark[k0, k1, k2] = 2
        else:
            sc = max_range_g / d
            ends[i, 0] = origin_g[0] + dx * sc
            ends[i, 1] = origin_g[1] + dy * sc
            ends[i, 2] = origin_g[2] + dz * sc
    return ends


@numba.njit(cache=True)
def _carve_rays_serial(mark, origin_g, ends):
    for i in range(ends.shape[0]):
        _mark_free_ray(mark, origin_g[0], origin_g[1], origin_g[2], ends[i, 0], ends[i, 1], ends[i, 2])


@numba.njit(cache=True, parallel=True)
def _carve_rays_parallel(mark, origin_g, ends):
    # benign race: concurrent rays only ever write 1 over 0, never touch a 2
    for i in numba.prange(ends.shape[0]):
        _mark_free_ray(mark, origin_g[0], origin_g[1], origin_g[2], ends[i, 0], ends[i, 1], ends[i, 2])


@numba.njit(cache=True)
def _apply_marks(logodds, mark, l_hit, l_miss, l_min, l_max):
    """One clamped log-odds update per marked voxel (2 = hit, 1 = miss); clears the marks."""
    lo = logodds.reshape(-1)
    mk = mark.reshape(-1)
    for i in range(mk.shape[0]):
        k = mk[i]
        if k == 0:
            continue
        v = lo[i]
        if np.isnan(v):
            v = np.float32(0.0)
        v = v + (l_hit if k == 2 else l_miss)
        lo[i] = min(max(v, l_min), l_max)
        mk[i] = 0


@numba.njit(cache=True)
def _states_from_logodds(logodds, thr, out):
    lo = logodds.reshape(-1)
    o = out.reshape(-1)
    for i in range(lo.shape[0]):
        v = lo[i]
        if np.isnan(v):
            o[i] = -1
        elif v >= thr:
            o[i] = 1
        else:
            o[i] = 0


@numba.njit(cache=True, inline='always')
def _cast_one(flat, nx, ny, nz, origins_g, dirs, max_len_g, stop_at_unknown, r,
              hit, hit_t, hit_voxel, unknown_count, first_unknown_t):
    """Walk ray r (grid units) through the flat C-ordered int8 state grid; writes row r of the outputs."""
    hit[r] = False
    hit_t[r] = np.inf
    hit_voxel[r, 0] = -1
    hit_voxel[r, 1] = -1
    hit_voxel[r, 2] = -1
    unknown_count[r] = 0
    first_unknown_t[r] = np.inf
    ox = origins_g[r, 0]
    oy = origins_g[r, 1]
    oz = origins_g[r, 2]
    dx = dirs[r, 0]
    dy = dirs[r, 1]
    dz = dirs[r, 2]
    lmax = max_len_g[r]
    if not (np.isfinite(ox) and np.isfinite(oy) and np.isfinite(oz)):
        return
    if not (np.isfinite(dx) and np.isfinite(dy) and np.isfinite(dz)):
        return
    if (dx == 0.0 and dy == 0.0 and dz == 0.0) or not (lmax >= 0.0):
        return
    t_in, t_out, ok0 = _slab(ox, dx, nx, 0.0, lmax)
    t_in, t_out, ok1 = _slab(oy, dy, ny, t_in, t_out)
    t_in, t_out, ok2 = _slab(oz, dz, nz, t_in, t_out)
    if not (ok0 and ok1 and ok2) or t_in > t_out or (t_in == t_out and t_in > 0.0):
        return
    c0 = min(max(np.int64(np.floor(ox + dx * t_in)), 0), nx - 1)
    c1 = min(max(np.int64(np.floor(oy + dy * t_in)), 0), ny - 1)
    c2 = min(max(np.int64(np.floor(oz + dz * t_in)), 0), nz - 1)
    s0, tm0, td0 = _axis_setup(c0, ox, dx)
    s1, tm1, td1 = _axis_setup(c1, oy, dy)
    s2, tm2, td2 = _axis_setup(c2, oz, dz)
    t_entry = t_in
    n_unknown = 0
    # flat index into the C-contiguous grid, advanced by one stride per step (no 3-D index arithmetic)
    fi = (c0 * ny + c1) * nz + c2
    inc0 = s0 * ny * nz
    inc1 = s1 * nz
    inc2 = s2
    for _ in range(nx + ny + nz + 3):
        s = flat[fi]
        if s != 0:
            if s == 1:
                hit[r] = True
                hit_t[r] = t_entry
                hit_voxel[r, 0] = c0
                hit_voxel[r, 1] = c1
                hit_voxel[r, 2] = c2
                break
            if n_unknown == 0:
                first_unknown_t[r] = t_entry
            n_unknown += 1
            if stop_at_unknown:
                break
        if tm0 < tm1:
            if tm0 < tm2:
                t_entry = tm0
                c0 += s0
                if t_entry > lmax or c0 < 0 or c0 >= nx:
                    break
                tm0 += td0
                fi += inc0
            else:
                t_entry = tm2
                c2 += s2
                if t_entry > lmax or c2 < 0 or c2 >= nz:
                    break
                tm2 += td2
                fi += inc2
        else:
            if tm1 < tm2:
                t_entry = tm1
                c1 += s1
                if t_entry > lmax or c1 < 0 or c1 >= ny:
                    break
                tm1 += td1
                fi += inc1
            else:
                t_entry = tm2
                c2 += s2
                if t_entry > lmax or c2 < 0 or c2 >= nz:
                    break
                tm2 += td2
                fi += inc2
    unknown_count[r] = n_unknown


@numba.njit(cache=True)
def _raycast_serial(states, origins_g, dirs, max_len_g, stop_at_unknown,
                    hit, hit_t, hit_voxel, unknown_count, first_unknown_t):
    nx, ny, nz = states.shape
    flat = states.reshape(-1)
    for r in range(origins_g.shape[0]):
        _cast_one(flat, nx, ny, nz, origins_g, dirs, max_len_g, stop_at_unknown, r,
                  hit, hit_t, hit_voxel, unknown_count, first_unknown_t)


@numba.njit(cache=True, parallel=True)
def _raycast_parallel(states, origins_g, dirs, max_len_g, stop_at_unknown,
                      hit, hit_t, hit_voxel, unknown_count, first_unknown_t):
    nx, ny, nz = states.shape
    flat = states.reshape(-1)
    for r in numba.prange(origins_g.shape[0]):
        _cast_one(flat, nx, ny, nz, origins_g, dirs, max_len_g, stop_at_unknown, r,
                  hit, hit_t, hit_voxel, unknown_count, first_unknown_t)


def raycast_states(states: np.ndarray, corner_m: np.ndarray, resolution_m: float, origins: np.ndarray,
                   directions: np.ndarray, max_lengths, stop_at_unknown: bool = False) -> RaycastResult:
    """Cast N rays through an int8 [ix, iy, iz] state grid whose voxel (0,0,0) has its outer corner at corner_m.

    origins (N,3) world m; directions (N,3) (normalized here; a zero or non-finite direction gives no hit);
    max_lengths (N,) or scalar metres (inf = to the grid's edge). Traversal is clipped to the grid; voxels outside it
    count as nothing. With ``stop_at_unknown`` a ray stops at the first unknown voxel (that voxel is counted, hit
    stays False unless an occupied voxel came first). See :class:`RaycastResult`.
    """
    o = np.ascontiguousarray(np.asarray(origins, dtype=np.float64).reshape(-1, 3))
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    if d.shape[0] != o.shape[0]:
        if o.shape[0] == 1:
            o = np.ascontiguousarray(np.broadcast_to(o, d.shape))
        else:
            raise ValueError(f'{o.shape[0]} origins but {d.shape[0]} directions')
    n_rays = d.shape[0]
    with np.errstate(invalid='ignore', divide='ignore'):
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        d = np.ascontiguousarray(np.where(norm > 0, d / norm, 0.0))
    lengths = np.asarray(max_lengths, dtype=np.float64)
    lengths = np.ascontiguousarray(np.broadcast_to(lengths, (n_rays,)) if lengths.ndim == 0 else lengths.reshape(-1))
    if lengths.shape[0] != n_rays:
        raise ValueError(f'{lengths.shape[0]} max lengths for {n_rays} rays')
    inv_res = 1.0 / resolution_m
    origins_g = (o - np.asarray(corner_m, dtype=np.float64)) * inv_res
    hit = np.empty(n_rays, dtype=np.bool_)
    hit_t = np.empty(n_rays, dtype=np.float64)
    hit_voxel = np.empty((n_rays, 3), dtype=np.int64)
    unknown_count = np.empty(n_rays, dtype=np.int64)
    first_unknown_t = np.empty(n_rays, dtype=np.float64)
    if n_rays:
        kernel_args = (np.ascontiguousarray(states, dtype=np.int8), origins_g, d, lengths * inv_res,
                       bool(stop_at_unknown), hit, hit_t, hit_voxel, unknown_count, first_unknown_t)
        if n_rays >= PARALLEL_MIN_RAYS and numba.get_num_threads() > 1:
            with _PARALLEL_LOCK:
                _raycast_parallel(*kernel_args)
        else:
            _raycast_serial(*kernel_args)
    hit_distance = hit_t * resolution_m
    hit_point = np.where(hit[:, None], o + d * np.where(hit, hit_distance, 0.0)[:, None], np.nan)
    return RaycastResult(hit=hit, hit_distance_m=hit_distance, hit_point=hit_point, hit_voxel=hit_voxel,
                         unknown_count=unknown_count, first_unknown_distance_m=first_unknown_t * resolution_m)


def lookup_states(states: np.ndarray, corner_m: np.ndarray, resolution_m: float, points) -> np.ndarray:
    """int8 (N,) state of each world point in a [ix, iy, iz] grid; outside the grid or non-finite -> -1."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.full(p.shape[0], UNKNOWN, dtype=np.int8)
    with np.errstate(invalid='ignore'):
        g = np.floor((p - corner_m) / resolution_m)
        inside = np.isfinite(g).all(axis=1) & (g >= 0).all(axis=1) & (g < np.asarray(states.shape)).all(axis=1)
    idx = g[inside].astype(np.int64)
    out[inside] = states[idx[:, 0], idx[:, 1], idx[:, 2]]
    return out


def slice_of_states(states: np.ndarray, corner_m: np.ndarray, resolution_m: float) -> SupportPlaneSlice:
    """The layer of an [ix, iy, iz] grid that contains z = 0, as [iy, ix]."""
    k = int(np.floor((0.0 - corner_m[2]) / resolution_m))
    if not 0 <= k < states.shape[2]:
        raise ValueError(f'the grid (z from {corner_m[2]:.3f} m, {states.shape[2]} layers) does not contain z = 0')
    return SupportPlaneSlice(states=np.ascontiguousarray(states[:, :, k].T), origin_xy=np.array(corner_m[:2]),
                             resolution_m=float(resolution_m), z_m=float(corner_m[2] + (k + 0.5) * resolution_m))


class GridGeometry:
    """Geometry of a map over a regular voxel grid and the queries on its state grid, shared by both backends.

    A backend provides ``_corner``, ``_shape``, ``_res`` and ``_state_grid()`` (int8 [ix, iy, iz] states).
    """

    _corner: np.ndarray
    _shape: tuple
    _res: float

    @property
    def resolution_m(self) -> float:
        return self._res

    @property
    def shape(self) -> tuple:
        """(nx, ny, nz) voxels."""
        return self._shape

    @property
    def origin_m(self) -> np.ndarray:
        """World position (m) of the outer corner of voxel (0, 0, 0)."""
        return self._corner.copy()

    @property
    def bounds_min_m(self) -> np.ndarray:
        """Outer faces of the grid (m), min side."""
        return self._corner.copy()

    @property
    def bounds_max_m(self) -> np.ndarray:
        """Outer faces of the grid (m), max side."""
        return self._corner + np.asarray(self._shape) * self._res

    def voxel_centers(self, indices: np.ndarray) -> np.ndarray:
        """(N, 3) int [ix, iy, iz] -> (N, 3) float64 world centres (m)."""
        return self._corner + (np.asarray(indices, dtype=np.float64) + 0.5) * self._res

    def occupied_centers(self) -> np.ndarray:
        """(K, 3) float64 world centres (m) of the occupied voxels."""
        return self.voxel_centers(np.argwhere(self._state_grid() == OCCUPIED))

    def support_plane_slice(self) -> SupportPlaneSlice:
        """The voxel layer containing z = 0 (a slice, not a projection)."""
        return slice_of_states(self._state_grid(), self._corner, self._res)

    def raycast(self, origins: np.ndarray, directions: np.ndarray, max_lengths=np.inf,
                stop_at_unknown: bool = False) -> RaycastResult:
        """First occupied voxel along each ray and the unknown voxels before it; see :func:`raycast_states`."""
        return raycast_states(self._state_grid(), self._corner, self._res, origins, directions, max_lengths,
                              stop_at_unknown)


class OccupancyMap(GridGeometry):
    """Dense log-odds occupancy grid over a bounded workspace; see the module docstring for the semantics.

    Probabilities as octomap_server's defaults (hit 0.7, miss 0.4, clamping 0.12 / 0.97). ``max_range_m`` bounds
    the inserted beams (see the module docstring).
    """

    def __init__(self, bounds_min_m: ArrayLike3 = _MAP_DEFAULTS.bounds_min_m,
                 bounds_max_m: ArrayLike3 = _MAP_DEFAULTS.bounds_max_m, resolution_m: float = _MAP_DEFAULTS.resolution_m,
                 prob_hit: float = _MAP_DEFAULTS.prob_hit, prob_miss: float = _MAP_DEFAULTS.prob_miss,
                 clamp_min: float = _MAP_DEFAULTS.clamp_min, clamp_max: float = _MAP_DEFAULTS.clamp_max,
                 max_range_m: float = _MAP_DEFAULTS.max_range_m,
                 occupancy_threshold: float = _MAP_DEFAULTS.occupancy_threshold):
        corner, shape = grid_geometry(bounds_min_m, bounds_max_m, resolution_m)
        self._setup(corner, shape, float(resolution_m), prob_hit, prob_miss, clamp_min, clamp_max, max_range_m,
                    occupancy_threshold)

    def _setup(self, corner, shape, resolution_m, prob_hit, prob_miss, clamp_min, clamp_max, max_range_m,
               occupancy_threshold) -> None:
        for name, p in (('prob_hit', prob_hit), ('prob_miss', prob_miss), ('clamp_min', clamp_min),
                        ('clamp_max', clamp_max), ('occupancy_threshold', occupancy_threshold)):
            if not 0.0 < float(p) < 1.0:
                raise ValueError(f'{name} must be in (0, 1), got {p}')
        if not prob_hit > 0.5 > prob_miss:
            raise ValueError(f'need prob_hit > 0.5 > prob_miss, got {prob_hit} and {prob_miss}')
        if not clamp_min < clamp_max:
            raise ValueError(f'clamp_min {clamp_min} must be below clamp_max {clamp_max}')
        max_range_m = float(max_range_m)
        if not (np.isfinite(max_range_m) and max_range_m > 0):
            raise ValueError(f'max_range_m must be a positive finite number, got {max_range_m}')
        if max_range_m / resolution_m > (1 << 18):
            raise ValueError(f'max_range_m / resolution_m = {max_range_m / resolution_m:.0f} is too large')
        self._corner = np.asarray(corner, dtype=np.float64)
        self._shape = tuple(int(s) for s in shape)
        self._res = float(resolution_m)
        self.prob_hit, self.prob_miss = float(prob_hit), float(prob_miss)
        self.clamp_min, self.clamp_max = float(clamp_min), float(clamp_max)
        self.max_range_m = max_range_m
        self.occupancy_threshold = float(occupancy_threshold)
        self._l_hit = np.float32(logit(prob_hit))
        self._l_miss = np.float32(logit(prob_miss))
        self._l_min = np.float32(logit(clamp_min))
        self._l_max = np.float32(logit(clamp_max))
        self._l_thr = np.float32(logit(occupancy_threshold))
        self._logodds = np.full(self._shape, np.nan, dtype=np.float32)
        self._mark = np.zeros(self._shape, dtype=np.uint8)
        self._seen = np.zeros(self._shape, dtype=np.uint8)
        self._states = np.full(self._shape, UNKNOWN, dtype=np.int8)
        self._states_valid = True
        self.scan_count = 0

    # ------------------------------------------------------------------------------------------- geometry
    @property
    def voxel_count(self) -> int:
        """Number of voxels the map holds (the whole dense grid)."""
        return int(np.prod(self._shape))

    @property
    def memory_bytes(self) -> int:
        """Bytes of the map's arrays (log-odds, state cache, per-scan marks)."""
        return int(self._logodds.nbytes + self._mark.nbytes + self._seen.nbytes + self._states.nbytes)

    # ------------------------------------------------------------------------------------------- updates
    def insert_scan(self, points_world: np.ndarray, origin_world: ArrayLike3) -> None:
        """Insert one scan: (N, 3) world points (m) seen from the sensor origin (3,) (m). NaN/inf dropped."""
        pts = np.ascontiguousarray(np.asarray(points_world, dtype=np.float32).reshape(-1, 3))
        origin = np.asarray(origin_world, dtype=np.float64).reshape(-1)
        if origin.shape != (3,) or not np.isfinite(origin).all():
            raise ValueError(f'origin_world must be 3 finite numbers, got {origin.tolist()}')
        if pts.shape[0] == 0:
            return
        inv_res = 1.0 / self._res
        origin_g = (origin - self._corner) * inv_res
        max_range_g = self.max_range_m * inv_res
        keys = _dedupe_endpoints(pts, origin_g, inv_res, self._corner, 2.0 * max_range_g + 2.0, self._seen)
        if keys.shape[0] == 0:
            return
        ends = _ray_ends(self._mark, keys, origin_g, max_range_g)
        if keys.shape[0] >= PARALLEL_MIN_RAYS and numba.get_num_threads() > 1:
            with _PARALLEL_LOCK:
                _carve_rays_parallel(self._mark, origin_g, ends)
        else:
            _carve_rays_serial(self._mark, origin_g, ends)
        _apply_marks(self._logodds, self._mark, self._l_hit, self._l_miss, self._l_min, self._l_max)
        self._states_valid = False
        self.scan_count += 1

    def reset(self) -> None:
        """Forget everything: every voxel unknown again (the planner's recovery mode)."""
        self._logodds.fill(np.nan)
        self._mark.fill(0)
        self._states.fill(UNKNOWN)
        self._states_valid = True
        self.scan_count = 0

    # ------------------------------------------------------------------------------------------- queries
    def _state_grid(self) -> np.ndarray:
        if not self._states_valid:
            _states_from_logodds(self._logodds, self._l_thr, self._states)
            self._states_valid = True
        return self._states

    def to_states(self) -> np.ndarray:
        """int8 [ix, iy, iz] copy of the 3-state grid."""
        return self._state_grid().copy()

    def log_odds(self) -> np.ndarray:
        """float32 [ix, iy, iz] copy of the log-odds (NaN = unknown)."""
        return self._logodds.copy()

    def counts(self) -> dict:
        """Voxels per state: {'unknown', 'free', 'occupied'}."""
        s = self._state_grid()
        occ = int(np.count_nonzero(s == OCCUPIED))
        unk = int(np.count_nonzero(s == UNKNOWN))
        return {'unknown': unk, 'free': s.size - occ - unk, 'occupied': occ}

    def states(self, points: np.ndarray) -> np.ndarray:
        """int8 (N,) state at each (N, 3) world point (m); outside the grid or non-finite -> -1."""
        return lookup_states(self._state_grid(), self._corner, self._res, points)

    # ------------------------------------------------------------------------------------------- wire form
    @classmethod
    def from_states(cls, states: np.ndarray, origin_m: ArrayLike3, resolution_m: float, **params) -> 'OccupancyMap':
        """A map holding a received int8 [ix, iy, iz] grid; origin_m = outer corner of voxel (0,0,0) (world, m).

        Known voxels get the log-odds of a single hit / miss (so later insertions still move them); ``params`` are
        the constructor's probability / range keywords.
        """
        s = np.asarray(states)
        if s.ndim != 3 or min(s.shape) < 1:
            raise ValueError(f'states must be a non-empty 3-D [ix, iy, iz] array, got shape {s.shape}')
        corner = np.asarray(origin_m, dtype=np.float64).reshape(-1)
        if corner.shape != (3,) or not np.isfinite(corner).all():
            raise ValueError(f'origin_m must be 3 finite numbers, got {corner.tolist()}')
        if not (np.isfinite(resolution_m) and resolution_m > 0):
            raise ValueError(f'resolution_m must be positive, got {resolution_m}')
        kw = dict(prob_hit=0.7, prob_miss=0.4, clamp_min=0.12, clamp_max=0.97, max_range_m=2.0,
                  occupancy_threshold=0.5)
        unknown_keys = set(params) - set(kw)
        if unknown_keys:
            raise TypeError(f'unexpected parameters {sorted(unknown_keys)}')
        kw.update(params)
        m = cls.__new__(cls)
        m._setup(corner, np.asarray(s.shape), float(resolution_m), **kw)
        s8 = s.astype(np.int8, copy=False)
        m._logodds[s8 == OCCUPIED] = m._l_hit
        m._logodds[s8 == FREE] = m._l_miss
        m._states_valid = False
        return m
