"""Constructed planning scenarios for the graspability-gain tests (``test_planner_graspability_gain.py``), and the
recorder of their plans.

``record_plans(make_planner)`` runs every scenario of ``SCENARIOS`` with a planner built by
``make_planner(sphere, mesh)`` and returns ``{key: array}``: per plan its status, ranked views (positions, look-at
points), gains and scores. ``data/avplug_plans_before_graspability.npz`` holds what the planner answered before the
graspability gain existed (recorded from the unmodified ``view_planner.py``); the tests check that the default
planner and the gain switched off still answer exactly that. To re-record after a deliberate change of the
default plans: ``.venv/bin/python test/planner/graspability_scenarios.py --record``.

Maps: ``planner_fakes.GridBuilder`` (1 cm, voxel centres on multiples of the resolution, layer 0 holds z = 0).
Targets: the bulb stand-in (``planner_fakes.bulb_mesh``) and a cracker-box-sized box (158 x 60 x 210 mm, YCB 003).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import trimesh

if __package__ in (None, ''):
    sys.path.insert(0, str(Path(__file__).resolve().parent))
from planner_fakes import GridBuilder, bulb_mesh  # noqa: E402

from avplug_nodes.core.sphere import SCENE_SPHERES, View  # noqa: E402

FIXTURE = Path(__file__).resolve().parent / 'data' / 'avplug_plans_before_graspability.npz'
TABLETOP = SCENE_SPHERES['tabletop']
COUNTER = SCENE_SPHERES['counter']
BOX_EXTENTS = (0.158, 0.06, 0.21)  # YCB 003_cracker_box (x, y, z), metres


def box_mesh(extents=BOX_EXTENTS, T_world_object: np.ndarray = None) -> trimesh.Trimesh:
    """A box of ``extents`` resting on z = 0 (object frame: centred in x, y, base at z = 0), optionally posed."""
    m = trimesh.creation.box(extents=extents)
    m.apply_translation([0.0, 0.0, extents[2] / 2.0])
    if T_world_object is not None:
        m.apply_transform(T_world_object)
    return m


def lying_box_pose(x: float = 0.0, y: float = 0.0, yaw_deg: float = 0.0) -> np.ndarray:
    """T_world_object of the box lying on its large face (158 x 210 mm up, 60 mm tall): the object's y axis vertical."""
    R = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # object y -> world z
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    T = np.eye(4)
    T[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ R
    # the box's centre (object (0, 0, 105 mm)) at (x, y, 30 mm): its large face rests on z = 0
    centre = T[:3, :3] @ np.array([0.0, 0.0, BOX_EXTENTS[2] / 2.0])
    T[:3, 3] = np.array([x, y, BOX_EXTENTS[1] / 2.0]) - centre
    return T


def visible_box_points(mesh_world: trimesh.Trimesh, camera: np.ndarray, spacing_m: float = 0.003,
                       keep=None) -> np.ndarray:
    """Points on a grid of ``spacing_m`` on every face of a (convex) box mesh that faces ``camera``: what a depth
    camera there sees of it, without occluders; ``keep(points) -> bool mask`` cuts the visible part further."""
    out = []
    facets = mesh_world.facets
    for fi, faces in enumerate(facets):
        n = mesh_world.facets_normal[fi]
        verts = np.unique(mesh_world.faces[faces].reshape(-1))
        P = mesh_world.vertices[verts]
        if n @ (camera - P.mean(axis=0)) <= 0:
            continue
        # two in-plane edge directions of the rectangle
        d = P - P[0]
        lens = np.linalg.norm(d, axis=1)
        order = np.argsort(lens)
        e1 = d[order[1]]
        e2 = d[order[2]]
        u = np.linspace(0.0, 1.0, max(2, int(np.linalg.norm(e1) / spacing_m) + 1))
        v = np.linspace(0.0, 1.0, max(2, int(np.linalg.norm(e2) / spacing_m) + 1))
        U, V = np.meshgrid(u[1:-1], v[1:-1])
        pts = P[0] + U.reshape(-1, 1) * e1 + V.reshape(-1, 1) * e2
        out.append(pts)
    pts = np.concatenate(out) if out else np.zeros((0, 3))
    if keep is not None and len(pts):
        pts = pts[keep(pts)]
    return pts


def _occupy(builder: GridBuilder, points: np.ndarray, value: int = 1) -> GridBuilder:
    """Set the voxels holding ``points`` to ``value``."""
    idx = np.floor((points - builder.corner) / builder.res).astype(np.int64)
    ok = np.all((idx >= 0) & (idx < np.array(builder.states.shape)), axis=1)
    idx = idx[ok]
    builder.states[idx[:, 0], idx[:, 1], idx[:, 2]] = value
    return builder


def solid_box_voxels(builder: GridBuilder, T_world_object: np.ndarray, extents=BOX_EXTENTS,
                     value: int = 1) -> GridBuilder:
    """Set every voxel that the posed box (``box_mesh``'s object frame) overlaps to ``value``: its centre inside the
    box grown by half a voxel."""
    X, Y, Z = np.meshgrid(builder.xs, builder.xs, builder.zs, indexing='ij')
    c = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    T = np.asarray(T_world_object, dtype=np.float64)
    local = (c - T[:3, 3]) @ T[:3, :3] - np.array([0.0, 0.0, extents[2] / 2.0])
    inside = np.all(np.abs(local) <= np.asarray(extents) / 2.0 + builder.res / 2.0, axis=1)
    inside &= c[:, 2] > builder.res / 2.0  # the support-plane layer stays as it is
    builder.states.reshape(-1)[inside] = value
    return builder


def bulb_points(centre=(0.02, -0.03, 0.07), radius: float = 0.03, camera=None, n: int = 400) -> np.ndarray:
    """Points on the camera-facing cap of a sphere (the bulb's glass)."""
    rng = np.random.default_rng(7)
    d = rng.normal(size=(n * 3, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    c = np.asarray(centre, dtype=np.float64)
    if camera is not None:
        d = d[(d @ (np.asarray(camera) - c)) > 0.3 * np.linalg.norm(np.asarray(camera) - c)]
    return (c + radius * d)[:n]


# ------------------------------------------------------------------------------------------------------ scenarios
def _cluttered(builder: GridBuilder) -> GridBuilder:
    """Two occluders and the unknown shadows behind them (from a camera at +x)."""
    builder.box((-0.12, -0.06), (0.05, 0.12), (0.0, 0.15), 1)
    builder.box((-0.20, -0.13), (0.05, 0.12), (0.0, 0.15), -1)
    builder.box((0.06, 0.10), (-0.16, -0.10), (0.0, 0.10), 1)
    builder.box((0.06, 0.10), (-0.25, -0.17), (0.0, 0.10), -1)
    return builder


def _scenario_bulb_partial():
    cur = TABLETOP.view(40.0, 10.0)
    g = _cluttered(GridBuilder(fill=0).plane(1))
    g.box((-0.05, 0.0), (-0.09, 0.03), (0.0, 0.12), -1)  # unknown around the target's far side
    pts = bulb_points(camera=cur.p)
    _occupy(g, pts)
    occ = g.build()
    return 'bulb', TABLETOP, occ, cur, [pts, pts, np.zeros((0, 3)), 'refuse', np.zeros((0, 3))]


def _scenario_bulb_full():
    cur = TABLETOP.view(55.0, -30.0)
    g = _cluttered(GridBuilder(fill=0).plane(1))
    g.box((-0.02, 0.06), (-0.18, -0.06), (0.0, 0.10), -1)
    return 'bulb', TABLETOP, g.build(), cur, [np.zeros((0, 3))] * 3


def _scenario_all_known_with_target():
    cur = TABLETOP.view(30.0, 0.0)
    g = GridBuilder(fill=0).plane(1)
    pts = bulb_points(centre=(0.0, 0.0, 0.07), camera=cur.p)
    _occupy(g, pts)
    return 'bulb', TABLETOP, g.build(), cur, [pts, pts]


def _scenario_all_known_no_target():
    cur = TABLETOP.view(30.0, 0.0)
    return 'bulb', TABLETOP, GridBuilder(fill=0).plane(1).build(), cur, [np.zeros((0, 3))] * 2


def _scenario_box_partial():
    cur = TABLETOP.view(60.0, 20.0)
    T = lying_box_pose(0.02, -0.02, 15.0)
    mw = box_mesh(T_world_object=T)
    g = _cluttered(GridBuilder(fill=0).plane(1))
    g.box((-0.12, -0.07), (-0.12, 0.08), (0.0, 0.08), -1)  # the box's far side unknown
    solid_box_voxels(g, T)
    pts = visible_box_points(mw, cur.p, keep=lambda p: p[:, 1] > -0.06)  # its -y end hidden
    return 'box', TABLETOP, g.build(), cur, [pts, pts, np.zeros((0, 3))]


def _scenario_counter_partial():
    cur = COUNTER.view(70.0, -20.0)
    g = _cluttered(GridBuilder(fill=0).plane(1))
    g.box((-0.06, 0.02), (-0.10, 0.04), (0.0, 0.12), -1)
    pts = bulb_points(centre=(0.03, 0.0, 0.07), camera=cur.p)
    _occupy(g, pts)
    return 'bulb', COUNTER, g.build(), cur, [pts, np.zeros((0, 3))]


SCENARIOS = {
    'bulb_partial': _scenario_bulb_partial,
    'bulb_full': _scenario_bulb_full,
    'all_known_with_target': _scenario_all_known_with_target,
    'all_known_no_target': _scenario_all_known_no_target,
    'box_partial': _scenario_box_partial,
    'counter_partial': _scenario_counter_partial,
}
MESHES = {'bulb': bulb_mesh, 'box': box_mesh}
STATUS_CODES = ('ok', 'zero_gain', 'exhausted')


def run_scenario(name: str, make_planner, meshes: dict = None) -> list:
    """The plans of one scenario: [(status, positions (k, 3), look_at (k, 3), gains (k,), scores (k,)), ...].

    Steps: each entry of the scenario's list is a plan with those target points (the camera then moves to the best
    view), or 'refuse' (the planner is told its last best view was refused)."""
    kind, sphere, occ, cur, steps = SCENARIOS[name]()
    mesh = (meshes or {}).get(kind) or MESHES[kind]()
    planner = make_planner(sphere, mesh)
    planner.reset(cur)
    rng = np.random.default_rng(sum(map(ord, name)))  # a fixed seed per scenario
    out, last = [], None
    for step in steps:
        if isinstance(step, str):
            if last is not None and last.views:
                planner.note_refused(last.views[0])
            continue
        plan = planner.plan(occ, step, cur, rng)
        out.append((plan.status, np.array([v.p for v in plan.views]).reshape(-1, 3),
                    np.array([v.c for v in plan.views]).reshape(-1, 3), np.asarray(plan.gains, dtype=np.float64),
                    np.asarray(plan.scores, dtype=np.float64)))
        if plan.status == 'ok':
            cur = plan.views[0]
        last = plan
    return out


def record_plans(make_planner, meshes: dict = None) -> dict:
    """{'<scenario>/<i>/<field>': array} for every plan of every scenario."""
    rec = {}
    for name in SCENARIOS:
        for i, (status, P, C, g, s) in enumerate(run_scenario(name, make_planner, meshes)):
            rec[f'{name}/{i}/status'] = np.array(STATUS_CODES.index(status))
            rec[f'{name}/{i}/positions'] = P
            rec[f'{name}/{i}/look_at'] = C
            rec[f'{name}/{i}/gains'] = g
            rec[f'{name}/{i}/scores'] = s
    return rec


if __name__ == '__main__':
    if '--record' not in sys.argv[1:]:
        print(__doc__)
        sys.exit(0)
    from avplug_nodes.core.view_planner import AvplugParams, AvplugPlanner

    recorded = record_plans(lambda sphere, mesh: AvplugPlanner(sphere, mesh, AvplugParams(graspability_gain=False)))
    FIXTURE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(FIXTURE, **recorded)
    print(f'wrote {FIXTURE}: {len(recorded)} arrays')
