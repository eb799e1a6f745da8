"""The robot's known fixed surroundings ("workcell"), ROS-free: boxes in the world frame (metres).

A robot that works at a counter knows where its counter, back wall and wall cabinet are (a planning-scene model, as
MoveIt keeps one); it does not know where the clutter is. The grasp planner sweeps its approach and its 0.3 m lift
against these surfaces (``suction_grasp``, parameter ``workcell``), which is how it avoids lifting into a cabinet
it has never seen from below. The simulator builds its fixed bodies from the same boxes (``sim_bridge.scene``), so
there is one definition.

World frame as in ``sim_bridge.scene``: origin at the worksurface centre, z up, worksurface at z = 0.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np


@dataclass(frozen=True)
class WorkcellBox:
    """An axis-aligned box: ``name``, ``centre_m`` (x, y, z) and ``size_m`` (full extents), world frame."""

    name: str
    centre_m: tuple[float, float, float]
    size_m: tuple[float, float, float]


WORKCELLS: dict[str, tuple[WorkcellBox, ...]] = {
    'none': (),
    # a 0.6 m x 0.6 m table slab, top at z = 0
    'tabletop': (WorkcellBox('table', (0.0, 0.0, -0.015), (0.6, 0.6, 0.03)),),
    # counter slab x in [-0.5, 0.3], back wall x <= -0.3, wall cabinet x in [-0.5, 0.1], z in [0.5, 0.85]
    'counter': (WorkcellBox('counter', (-0.1, 0.0, -0.015), (0.8, 1.4, 0.03)),
                WorkcellBox('back_wall', (-0.4, 0.0, 0.425), (0.2, 1.4, 0.85)),
                WorkcellBox('cabinet', (-0.2, 0.0, 0.675), (0.6, 1.4, 0.35))),
}
WORKCELLS['physical_counter'] = WORKCELLS['counter']


def workcell_boxes(name: str) -> tuple[WorkcellBox, ...]:
    """The boxes of a named workcell (``WORKCELLS``); ValueError naming the choices otherwise."""
    if name not in WORKCELLS:
        raise ValueError(f'workcell must be one of {", ".join(WORKCELLS)}, got {name!r}')
    return WORKCELLS[name]


@lru_cache(maxsize=16)
def _surface_points(name: str, spacing_m: float) -> np.ndarray:
    pts = []
    for box in workcell_boxes(name):
        c, h = np.asarray(box.centre_m), 0.5 * np.asarray(box.size_m)
        for axis in range(3):
            u, v = [a for a in range(3) if a != axis]
            nu = max(int(np.ceil(2 * h[u] / spacing_m)) + 1, 2)
            nv = max(int(np.ceil(2 * h[v] / spacing_m)) + 1, 2)
            gu, gv = np.meshgrid(np.linspace(-h[u], h[u], nu), np.linspace(-h[v], h[v], nv), indexing='ij')
            for sign in (-1.0, 1.0):
                face = np.empty((gu.size, 3))
                face[:, axis] = sign * h[axis]
                face[:, u], face[:, v] = gu.ravel(), gv.ravel()
                pts.append(face + c)
    out = np.concatenate(pts) if pts else np.zeros((0, 3))
    out.setflags(write=False)
    return out


def workcell_surface_points(name: str, spacing_m: float = 0.005) -> np.ndarray:
    """(N, 3) read-only world points on every face of the workcell's boxes, at most ``spacing_m`` apart (a swept
    gripper part wider than the spacing cannot pass a face between them)."""
    return _surface_points(name, float(spacing_m))


def first_hit_distance_m(name: str, origins_m: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(N,) distance (m, along each unit direction) from each origin to the first face of the workcell's boxes that
    the ray meets ahead of it; inf where it meets none (slab test, world frame). origins_m: (3,) or (N, 3);
    directions: (N, 3) unit vectors."""
    return first_hit(name, origins_m, directions)[0]


def first_hit(name: str, origins_m: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((N,) distance, (N, 3) unit outward normal of the face met) of ``first_hit_distance_m``; the normal is
    ``-direction`` where the origin is inside a box and nan where the ray meets nothing (world frame)."""
    d = np.ascontiguousarray(np.asarray(directions, dtype=np.float64).reshape(-1, 3))
    o = np.ascontiguousarray(np.broadcast_to(np.asarray(origins_m, dtype=np.float64), d.shape))
    return _first_hit(o, d, *_box_arrays(name))


@lru_cache(maxsize=None)
def _box_arrays(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(B, 3) centres and (B, 3) half sizes of the workcell's boxes (read-only)."""
    boxes = workcell_boxes(name)
    centres = np.array([b.centre_m for b in boxes], dtype=np.float64).reshape(-1, 3)
    halves = 0.5 * np.array([b.size_m for b in boxes], dtype=np.float64).reshape(-1, 3)
    centres.setflags(write=False)
    halves.setflags(write=False)
    return centres, halves


@numba.njit(cache=True, error_model='numpy')
def _first_hit(o: np.ndarray, d: np.ndarray, centres: np.ndarray, halves: np.ndarray) -> tuple:
    """``first_hit`` per ray (slab test): with t1 / t2 the distances to a box's two faces on an axis, a ray enters
    it at t_in = max over axes of min(t1, t2) and leaves at t_out = min of max(t1, t2) (1 / 0 = +-inf: a ray
    parallel to a slab is never bounded by it; one parallel and on the slab's face, 0 * inf = nan, takes no bound
    from it; any other nan spoils the box, as numpy's min / max propagate it); hit when t_out >= t_in and t_out > 0,
    at max(t_in, 0). The face entered is on the axis whose bound is met last (the first such axis)."""
    n = d.shape[0]
    best = np.full(n, np.inf)
    normal = np.full((n, 3), np.nan)
    for i in range(n):
        for b in range(centres.shape[0]):
            t_in = -np.inf
            t_out = np.inf
            axis = 0
            spoiled = False
            for a in range(3):
                inv = 1.0 / d[i, a]
                t1 = (centres[b, a] - halves[b, a] - o[i, a]) * inv
                t2 = (centres[b, a] + halves[b, a] - o[i, a]) * inv
                if np.isnan(t1):
                    continue  # parallel to this slab and on its face: no bound (entry -inf, exit +inf)
                if np.isnan(t2):
                    spoiled = True
                    break
                lo = min(t1, t2)
                hi = max(t1, t2)
                if lo > t_in:
                    t_in = lo
                    axis = a
                t_out = min(t_out, hi)
            if spoiled or not (t_out >= t_in and t_out > 0.0):
                continue
            t = t_in if t_in > 0.0 else 0.0
            if t < best[i]:
                best[i] = t
                if t_in > 0.0:
                    normal[i, 0] = 0.0
                    normal[i, 1] = 0.0
                    normal[i, 2] = 0.0
                    normal[i, axis] = -np.sign(d[i, axis])
                else:
                    normal[i, 0] = -d[i, 0]
                    normal[i, 1] = -d[i, 1]
                    normal[i, 2] = -d[i, 2]
    return best, normal
