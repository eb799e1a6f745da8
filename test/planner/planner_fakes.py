"""Constructed maps and a stand-in target mesh for the planner tests (the real OccupancyMap over known states)."""
from __future__ import annotations

import numpy as np
import trimesh

from avplug_nodes.core.occupancy_map import OccupancyMap


class GridBuilder:
    """A dense [ix, iy, iz] state grid on the map's lattice (voxel centres at multiples of res; layer 0 holds z = 0).

    x, y span [-half_xy, half_xy] (centres), z from 0 to z_top (centres).
    """

    def __init__(self, res: float = 0.01, half_xy: float = 0.25, z_top: float = 0.30, fill: int = -1):
        self.res = res
        self.n = int(round(2 * half_xy / res)) + 1
        self.nz = int(round(z_top / res)) + 1
        self.corner = np.array([-half_xy - res / 2, -half_xy - res / 2, -res / 2])
        self.states = np.full((self.n, self.n, self.nz), fill, dtype=np.int8)
        self.xs = self.corner[0] + (np.arange(self.n) + 0.5) * res
        self.zs = self.corner[2] + (np.arange(self.nz) + 0.5) * res

    def box(self, x, y, z, value: int) -> 'GridBuilder':
        """Set the voxels whose centres lie in [x0, x1] x [y0, y1] x [z0, z1] (metres)."""
        e = 1e-9
        ix = (self.xs >= x[0] - e) & (self.xs <= x[1] + e)
        iy = (self.xs >= y[0] - e) & (self.xs <= y[1] + e)
        iz = (self.zs >= z[0] - e) & (self.zs <= z[1] + e)
        self.states[np.ix_(ix, iy, iz)] = value
        return self

    def plane(self, value: int) -> 'GridBuilder':
        self.states[:, :, 0] = value
        return self

    def build(self) -> OccupancyMap:
        return OccupancyMap.from_states(self.states.copy(), self.corner, self.res)


def bulb_mesh() -> trimesh.Trimesh:
    """A19-like stand-in: 60 mm sphere on a 26 mm x 45 mm base, ~100 mm long, base down at z = 0."""
    s = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
    s.apply_translation([0, 0, 0.07])
    c = trimesh.creation.cylinder(radius=0.013, height=0.045, sections=24)
    c.apply_translation([0, 0, 0.0225])
    return trimesh.util.concatenate([s, c])
