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
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    o = np.broadcast_to(np.asarray(origins_m, dtype=np.float64), d.shape)
    best = np.full(d.shape[0], np.inf)
    normal = np.full(d.shape, np.nan)
    rows = np.arange(d.shape[0])
    with np.errstate(divide='ignore', invalid='ignore'):
        inv = 1.0 / d  # +-inf along an axis the ray is parallel to: that slab never bounds it
        for box in workcell_boxes(name):
            c, h = np.asarray(box.centre_m), 0.5 * np.asarray(box.size_m)
            t1, t2 = (c - h - o) * inv, (c + h - o) * inv
            # a ray parallel to a slab and inside it gives nan (0 * inf): no bound from that axis
            entry = np.where(np.isnan(t1), -np.inf, np.minimum(t1, t2))
            t_in = entry.max(axis=1)
            t_out = np.where(np.isnan(t1), np.inf, np.maximum(t1, t2)).min(axis=1)
            t = np.where(t_in > 0.0, t_in, 0.0)  # an origin inside the box: it is hit at once
            hit = (t_out >= t_in) & (t_out > 0.0)
            nearer = hit & (t < best)
            best = np.where(nearer, t, best)
            # the face entered is on the slab that bounds the entry last; it faces against the ray
            axis = entry.argmax(axis=1)
            n = np.zeros_like(d)
            n[rows, axis] = -np.sign(d[rows, axis])
            n = np.where((t_in > 0.0)[:, None], n, -d)
            normal = np.where(nearer[:, None], n, normal)
    return best, normal
