"""Any-aim solvability search (``avplug-bench solvable --aims any``): is the target graspable, at the scene's start
state, from any camera pose on V, not only from the lattice probe's two aims per position? Dex-Net 3.0 oracle only:
its grasps are known before any view is rendered, so the search runs from the grasps out to the views that could
offer them, and renders only those.

Candidate views (``candidate_views``): camera positions = the GridSearch lattice's positions plus ``num_positions``
points uniform by area on V's allowed patch (``view_planner.fibonacci_patch_points``); per position, look-at points =
a ``look_at_step_m`` grid over the worksurface (its centre included) and the point whose optical axis passes through
the target's true centre (``rollouts.aim_through``). So the lattice probe's two poses per position are among them.

A view can offer a grasp (contact x, approach a) only when (necessary conditions, vectorized over all views,
``offering_views``): its optical axis is within psi of a (the oracle's alignment test) and x lies inside the image's
circumscribed cone (half-angle: the half-diagonal FOV; visibility proper is the rendered depth's test). For each of
the oracle's robust grasps in the target's true pose (``SimGraspOracle.robust_grasps_world``), best quality first:

1. its tool path (``grasp_execution.tool_path_blocked``: the approach from the camera's standoff, then the lift;
   exact, against the true scene) is checked from up to ``paths_per_grasp`` of those views: the one whose camera is
   nearest the contact along a first (the approach sweep grows with the standoff, so it is the likeliest to be
   free), then views spread over the rest (the tool's roll follows the camera's x axis, and its camera body is not
   round);
2. from each view whose path is free and that the camera can take (``SimWorld.move_to``: on V, in free space,
   reachable by the run's arm) the frame is rendered and the run's own judge asked (``rollouts.judged_world``: an
   episode's first grasp plan from that frame, with its own grasp order and checks), at most ``renders_per_grasp``
   per grasp and ``max_renders`` per scene.

The first view the judge accepts makes the scene solvable. Still a sample of V and of the aims, so "unsolvable" stays
evidence, not proof, but over ~80 aims at each of ~1,800 positions on the counter instead of 2 at each of 259.
Units: metres, degrees; world frame (z up, worksurface at z = 0).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from avplug_nodes.core.params import check_fields, param


@dataclass(frozen=True)
class AimSearchParams:
    """The any-aim search's sampling (module docstring)."""

    num_positions: int = param(1500, 'camera positions uniform by area on V, besides the lattice positions', low=1)
    look_at_step_m: float = param(0.05, 'look-at grid spacing over the worksurface (m)', low=0.0, low_open=True)
    paths_per_grasp: int = param(4, "views per grasp whose tool path is checked", low=1)
    renders_per_grasp: int = param(4, 'views per grasp rendered and judged (those with a free path)', low=1)
    max_renders: int = param(400, 'rendered views per scene at most', low=1)

    def __post_init__(self) -> None:
        check_fields(self)


def look_at_grid(half_extent_m: float, step_m: float) -> np.ndarray:
    """K x 3 look-at points on the worksurface |x|, |y| <= half_extent_m (z = 0), spacing at most ``step_m``, the
    centre and the edges included."""
    n = int(np.ceil(half_extent_m / step_m))
    g = np.linspace(-half_extent_m, half_extent_m, 2 * n + 1)
    x, y = np.meshgrid(g, g, indexing='ij')
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)


def candidate_views(sphere, lattice_positions_m: np.ndarray, target_centre_m: np.ndarray,
                    params: AimSearchParams = AimSearchParams()) -> tuple[np.ndarray, np.ndarray]:
    """(positions N x 3 on V, look-at points N x 3 on the worksurface) of every candidate view (module docstring)."""
    from avplug_nodes.core.view_planner import fibonacci_patch_points
    from sim_bridge.bench.rollouts import aim_through

    P = np.concatenate([np.asarray(lattice_positions_m, dtype=np.float64).reshape(-1, 3),
                        fibonacci_patch_points(sphere, params.num_positions)])
    grid = look_at_grid(sphere.worksurface_half_extent_m, params.look_at_step_m)
    aims = np.array([aim_through(p, target_centre_m, sphere) for p in P]).reshape(-1, 1, 3)
    looks = np.concatenate([np.broadcast_to(grid, (len(P),) + grid.shape), aims], axis=1)
    return np.repeat(P, looks.shape[1], axis=0), looks.reshape(-1, 3)


def half_diagonal_fov_deg(intrinsics) -> float:
    """Half-angle of the cone that circumscribes the image (degrees): every visible point lies inside it."""
    half_diag_px = np.hypot(max(intrinsics.cx, intrinsics.width - intrinsics.cx) / intrinsics.fx,
                            max(intrinsics.cy, intrinsics.height - intrinsics.cy) / intrinsics.fy)
    return float(np.degrees(np.arctan(half_diag_px)))


def offering_views(positions_m: np.ndarray, axes: np.ndarray, contact_m: np.ndarray, approach: np.ndarray,
                   psi_deg: float, fov_half_deg: float) -> np.ndarray:
    """Indices of the views (positions N x 3, unit optical axes N x 3) whose axis is within ``psi_deg`` of
    ``approach`` (unit) and whose circumscribed FOV cone holds ``contact_m``: the views that can offer the grasp."""
    aligned = np.flatnonzero(axes @ approach >= np.cos(np.radians(psi_deg)))
    d = contact_m[None, :] - positions_m[aligned]
    dist = np.linalg.norm(d, axis=1)
    inside = (d * axes[aligned]).sum(axis=1) >= np.cos(np.radians(fov_half_deg)) * dist
    return aligned[inside & (dist > 1e-9)]


def spread_picks(order: np.ndarray, k: int) -> np.ndarray:
    """The first of ``order`` and up to k - 1 more spread evenly over the rest (no repeats)."""
    if len(order) <= k:
        return order
    pick = np.unique(np.linspace(0, len(order) - 1, k).round().astype(np.int64))
    return order[pick]


def search(world, oracle, judge, params: AimSearchParams = AimSearchParams()) -> dict:
    """The grasp-driven search over a built ``SimWorld`` (module docstring) with a ``SimGraspOracle`` (kind
    'dexnet3') and the run's judge (frame -> bool). Returns ``solvable``, ``first_graspable_view`` ({position,
    look_at} or None), ``views`` (candidates), ``grasps`` (robust), ``grasps_offered`` (by some candidate view),
    ``grasps_path_free`` (a free tool path from some checked view), ``renders`` and ``poses_refused``."""
    from avplug_nodes.core.grid_search import GridSearchPlanner
    from avplug_nodes.core.sphere import View
    from avplug_nodes.core.types import SuctionGrasp
    from sim_bridge.grasp_execution import tool_path_blocked

    lattice = np.array([v.p for v in GridSearchPlanner(world.sphere).grid_views()])
    P, C = candidate_views(world.sphere, lattice, world.target_centre_m(), params)
    axes = C - P
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    contacts, approaches, qualities = oracle.robust_grasps_world()
    psi_deg = float(oracle.dexnet.max_approach_angle_deg)
    fov_deg = half_diagonal_fov_deg(world.intrinsics)
    out = {'solvable': False, 'first_graspable_view': None, 'views': int(len(P)), 'grasps': int(len(contacts)),
           'grasps_offered': 0, 'grasps_path_free': 0, 'renders': 0, 'poses_refused': 0}
    rendered: set = set()
    for x, a, q in zip(contacts, approaches, qualities):
        views = offering_views(P, axes, x, a, psi_deg, fov_deg)
        if len(views) == 0:
            continue
        out['grasps_offered'] += 1
        by_standoff = views[np.argsort((x[None, :] - P[views]) @ a, kind='stable')]
        grasp = SuctionGrasp(x, a, float(q))
        free_views = [j for j in spread_picks(by_standoff, params.paths_per_grasp)
                      if tool_path_blocked(world.scene, grasp, View.from_arrays(P[j], C[j]).pose(), oracle.execution,
                                           oracle.surface) is None]
        if not free_views:
            continue
        out['grasps_path_free'] += 1
        for j in free_views[:params.renders_per_grasp]:
            if int(j) in rendered:
                continue
            rendered.add(int(j))
            view = View.from_arrays(P[j], C[j])
            if not world.move_to(view).ok:
                out['poses_refused'] += 1
                continue
            out['renders'] += 1
            if judge(world.render(view)):
                out.update(solvable=True, first_graspable_view={'position': list(view.position),
                                                                 'look_at': list(view.look_at)})
                return out
            if out['renders'] >= params.max_renders:
                return out
    return out


def probe_any_aim(probe: dict) -> dict:
    """``avplug-bench solvable --aims any``'s probe of one scene (a ``solvable.miss_probes`` dict): the scene rebuilt
    as the benchmark built it, then ``search``. A scene that did not settle, or a run not judged by the Dex-Net 3.0
    oracle, gets ``failure`` instead of ``solvable``."""
    from sim_bridge.bench.rollouts import judged_world
    from sim_bridge.grasp_oracle import SimGraspOracle

    t0 = time.perf_counter()
    out = dict(probe)
    if probe.get('oracle', 'dexnet3') != 'dexnet3':
        out['failure'] = (f"the any-aim search needs the dexnet3 oracle's grasps; this run was judged by "
                          f"{probe['oracle']!r}")
        return out
    with judged_world(probe) as (world, judge):
        if not world.scene.settled:
            out['failure'] = 'scene did not settle'
            return out
        params = AimSearchParams(**probe.get('aim_params', {}))
        out.update(search(world, SimGraspOracle(world, 'dexnet3'), judge, params))
    out['wall_s'] = time.perf_counter() - t0
    return out
