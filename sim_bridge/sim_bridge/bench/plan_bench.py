"""`avplug-bench plan`: AVPLUG view planning time on maps from real sim scenes, with a per-stage breakdown.

Maps: for each scene seed, ``sim_bridge.world.SimWorld`` builds the scene (default tabletop, tier 3, the bulb as the
known target; ``--target`` another of ``sim_bridge.objects.TARGET_KINDS``), a random view on
V is rendered and inserted into the real ``OccupancyMap`` (1 cm by default): the "after 1 view" map; two more views,
each AVPLUG's own choice on the map so far, make the "after 3 views" map. On each map the planner (warmed up once:
numba compile / cache load) is timed ``--repeats`` times with the same rng seed, twice: with the target points of the
ground-truth mask as observed (partial case; the planner remembers the episode's points), and with none (the
fully-occluded case, Minkowski sums, the seed's 1 cm case). The headline median is over both. ``--synthetic`` (or a SimWorld that
cannot be imported) uses constructed maps instead and says so.

Also measured on the same maps: the seed's plain gain (``occlusion_aware_gain=False``) — its plan time, how often it
picks the same best view, and its gain on the same candidates vs the occlusion-aware default.

``--planner-param KEY=VALUE`` (repeatable, as for ``avplug-bench rollouts``) times the planner with those
``AvplugParams`` overrides AND, interleaved on the same maps, the default planner (``baseline``), so a switch such as
``graspability_gain=true`` is measured side by side in one run. ``first_plan_ms_median``: the first of the repeats on
each map (caches per frame, e.g. the graspability gain's registration, are cold there: what an episode's one plan
per frame pays).

Printed: one line per map and the per-stage medians; last stdout line, one JSON object:
``{"plan_ms_median": ..., "resolution_m": 0.01, "stages_ms": {...}, "source": "sim"|"synthetic", ...}``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

# 'target_views' and 'graspability' (step 8) are 0 where the planner skips them
STAGES = ('slice', 'candidates', 'outward_rays', 'gain', 'target_views', 'graspability', 'rank', 'total')


def _target_kinds() -> tuple:
    from sim_bridge.objects import TARGET_KINDS

    return tuple(TARGET_KINDS)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--scene', default='tabletop', choices=('tabletop', 'counter'))
    parser.add_argument('--tier', type=int, default=3, choices=(1, 2, 3))
    parser.add_argument('--target', default='a19_bulb', choices=_target_kinds(),
                        help="the scene's known target (default a19_bulb, the seed's); the planner gets its mesh")
    parser.add_argument('--seeds', type=int, default=3, help='number of scenes (seeds seed .. seed+N-1)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--repeats', type=int, default=10, help='timed plans per map')
    parser.add_argument('--resolution', type=float, default=0.01, help='map resolution (m)')
    parser.add_argument('--synthetic', action='store_true', help='constructed maps instead of sim scenes')
    parser.add_argument('--planner-param', action='append', default=[], metavar='KEY=VALUE',
                        help='AvplugParams override of the timed planner; the default planner is timed beside it')


def _check(args) -> None:
    if args.synthetic and args.target != 'a19_bulb':
        raise ValueError('--target needs sim scenes (the synthetic maps hold a bulb stand-in)')
    if args.seeds < 1 or args.repeats < 1:
        raise ValueError('--seeds and --repeats must be >= 1')
    if not (0.002 <= args.resolution <= 0.1):
        raise ValueError(f'--resolution must be within [0.002, 0.1] m, got {args.resolution}')
    from sim_bridge.bench.rollouts import parse_planner_params

    args.planner_overrides = parse_planner_params(args.planner_param)


def _sim_maps(args, planner_factory):
    """Yield (label, occ_map, target_points, current_view) from real sim scenes: after 1 and after 3 views."""
    from avplug_msgs_py.camera_model import depth_to_world_points
    from avplug_nodes.core.occupancy_map import OccupancyMap
    from avplug_nodes.core.sphere import View
    from avplug_nodes.core.target_detection import target_points_world
    from sim_bridge.world import SceneConfig, SimWorld

    for seed in range(args.seed, args.seed + args.seeds):
        world = SimWorld(SceneConfig(args.scene, args.tier, seed, target=args.target))
        try:
            sphere = world.sphere
            planner = planner_factory(sphere, world.target_mesh)
            rng = np.random.default_rng(seed)
            view = View.from_arrays(sphere.sample_positions(rng, 1)[0], (0.0, 0.0, 0.0))
            planner.reset(view)  # a new episode: forget the previous scene's target points
            occ = OccupancyMap(resolution_m=args.resolution)
            for n_views in (1, 2, 3):
                frame = world.render(view)
                occ.insert_scan(depth_to_world_points(frame.depth_m, frame.intrinsics, frame.T_world_camera),
                                frame.T_world_camera[:3, 3])
                mask = frame.target_mask_gt
                pts = (target_points_world(mask, frame.depth_m, frame.intrinsics, frame.T_world_camera)
                       if mask is not None and mask.any() else np.zeros((0, 3), dtype=np.float32))
                if n_views in (1, 3):
                    yield f'seed {seed} after {n_views} view{"s" if n_views > 1 else ""}', occ, pts, view, planner
                plan = planner.plan(occ, pts, view, np.random.default_rng(seed))
                if plan.status != 'ok':
                    break
                view = plan.best
        finally:
            world.close()


def _synthetic_maps(args, planner_factory):
    """Constructed maps: a seen worksurface with random box objects and unknown shadows behind them."""
    from avplug_nodes.core.occupancy_map import OccupancyMap
    from avplug_nodes.core.sphere import SCENE_SPHERES, View

    sphere = SCENE_SPHERES[args.scene]
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
    s.apply_translation([0, 0, 0.07])
    c = trimesh.creation.cylinder(radius=0.013, height=0.045)
    c.apply_translation([0, 0, 0.0225])
    planner = planner_factory(sphere, trimesh.util.concatenate([s, c]))
    planner.reset(View.from_arrays(sphere.position(45.0, 0.0)))
    res = args.resolution
    n = int(round(0.6 / res)) + 1
    nz = int(round(0.6 / res)) + 1
    centres = -0.3 + np.arange(n) * res
    zc = -0.03 + np.arange(nz) * res
    for seed in range(args.seed, args.seed + args.seeds):
        rng = np.random.default_rng(seed)
        for n_views in (1, 3):
            st = np.zeros((n, n, nz), dtype=np.int8)
            k0 = int(np.argmin(np.abs(zc)))
            st[:, :, k0] = 1
            st[:, :, :k0] = -1
            for _ in range(10):
                cx, cy = rng.uniform(-0.17, 0.17, 2)
                hx, hy = rng.uniform(0.02, 0.05, 2)
                h = rng.uniform(0.05, 0.3)
                ix = np.abs(centres - cx) <= hx
                iy = np.abs(centres - cy) <= hy
                iz = (zc >= 0) & (zc <= h)
                st[np.ix_(ix, iy, iz)] = 1
                # the shadow behind the object (from a camera at +x) stays unknown; more views shrink it
                sx = (centres > cx + hx) & (centres < cx + hx + h * (0.8 if n_views == 1 else 0.3))
                st[np.ix_(sx, iy, zc <= h)] = -1
            occ = OccupancyMap.from_states(st, (-0.3 - res / 2, -0.3 - res / 2, -0.03 - res / 2), res)
            view = View.from_arrays(sphere.sample_positions(rng, 1)[0])
            yield f'synthetic seed {seed} ({n_views} view{"s" if n_views > 1 else ""})', occ, np.zeros((0, 3)), \
                view, planner


def main(args) -> int:
    try:
        _check(args)
    except ValueError as exc:
        print(f'avplug-bench plan: {exc}', file=sys.stderr)
        return 2
    from avplug_nodes.core.view_planner import AvplugParams, AvplugPlanner

    planners: dict = {}

    def factory(sphere, mesh):
        key = sphere.name
        if key not in planners:
            over = args.planner_overrides
            planners[key] = (AvplugPlanner(sphere, mesh, AvplugParams(**over)),
                             AvplugPlanner(sphere, mesh, AvplugParams(occlusion_aware_gain=False,
                                                                      remember_target_points=False)),
                             AvplugPlanner(sphere, mesh, AvplugParams(remember_target_points=False, **over)),
                             AvplugPlanner(sphere, mesh, AvplugParams()) if over else None)
        return planners[key][0]

    source = 'synthetic' if args.synthetic else 'sim'
    maps = _synthetic_maps(args, factory) if args.synthetic else _sim_maps(args, factory)

    stage_samples = {s: [] for s in STAGES}
    plain_ms, same_best, gain_diff, gains_aware, gains_plain, full_ms = [], [], [], [], [], []
    cases: dict = {}
    first_ms, base_ms, base_first_ms = [], [], []
    print(f'# avplug-bench plan: {args.scene} tier {args.tier}, target {args.target}, {args.seeds} scenes, {args.repeats} plans per map, '
          f'resolution {args.resolution} m, source {source}; load average {os.getloadavg()[0]:.2f} '
          f'on {os.cpu_count()} cpus')
    warmed = False
    for label, occ, pts, view, planner in maps:
        _, plain, hidden, baseline = planners[planner.sphere.name]
        if not warmed:  # numba compile / cache load, not timed
            for pl in (plain,) + ((baseline,) if baseline is not None else ()):
                pl.reset(view)
                pl.plan(occ, pts, view, np.random.default_rng(0))
            warmed = True
        totals = []
        plan = None
        if baseline is not None:  # the same episode state as the timed planner: this scene's points so far
            if baseline.initial_view is not planner.initial_view:  # a new scene: a new episode for both
                baseline.reset(planner.initial_view)
            baseline._seen_target_points = planner._seen_target_points.copy()
        for i in range(args.repeats):
            for who, pl in (('timed', planner),) + ((('baseline', baseline),) if baseline is not None else ()):
                p_ = pl.plan(occ, pts, view, np.random.default_rng(0))
                if who == 'baseline':
                    base_ms.append(p_.timings_ms['total'])
                    if i == 0:
                        base_first_ms.append(p_.timings_ms['total'])
                    continue
                plan = p_
                for s in STAGES:
                    stage_samples[s].append(plan.timings_ms.get(s, 0.0))
                totals.append(plan.timings_ms['total'])
                if i == 0:
                    first_ms.append(plan.timings_ms['total'])
        # the same map with the target hidden: the fully-occluded case (Minkowski sums), the seed's 1 cm case
        hidden_totals = []
        for _ in range(args.repeats):
            hplan = hidden.plan(occ, np.zeros((0, 3)), view, np.random.default_rng(0))
            for s in STAGES:
                stage_samples[s].append(hplan.timings_ms.get(s, 0.0))
            hidden_totals.append(hplan.timings_ms['total'])
        full_ms.extend(hidden_totals)
        pts_plain = pts if len(pts) else planner._seen_target_points  # the case the default planner planned
        t0 = time.perf_counter()
        pplan = plain.plan(occ, pts_plain, view, np.random.default_rng(0))
        plain_ms.append(1e3 * (time.perf_counter() - t0))
        case = plan.info.get('case', '?') + ('+fallback' if plan.info.get('fallback') else '')
        cases[case] = cases.get(case, 0) + 1
        if plan.status == 'ok' and pplan.status == 'ok':
            same_best.append(bool(np.allclose(plan.best.p, pplan.best.p) and np.allclose(plan.best.c, pplan.best.c)))
            gains_aware.append(float(plan.gains[0]))
            gains_plain.append(float(pplan.gains[0]))
        P, C = plan.info['candidate_positions'], plan.info['candidate_look_at']
        if len(P):
            sl = occ.support_plane_slice()
            ga = planner.information_gain(occ, sl, P, C, occlusion_aware=True)
            gp = planner.information_gain(occ, sl, P, C, occlusion_aware=False)
            gain_diff.append(float(np.mean(gp - ga)))
        print(f'{label:28s} {case:16s} status {plan.status:9s} U={plan.info.get("num_locations", 0):3d} '
              f'clear={plan.info.get("num_clear_rays", 0):5d} views={plan.info.get("num_candidate_views", 0):4d} '
              f'best gain {plan.gains[0] if len(plan.gains) else 0.0:.3f}  plan ms median {np.median(totals):7.2f} '
              f'(hidden target: {hplan.status} U={hplan.info.get("num_locations", 0)} '
              f'{np.median(hidden_totals):.2f} ms)')
    if not stage_samples['total']:
        print('avplug-bench plan: no map was built', file=sys.stderr)
        return 1
    stages = {s: float(np.median(v)) for s, v in stage_samples.items()}
    print('per-stage medians (ms): ' + '  '.join(f'{s} {v:.2f}' for s, v in stages.items()))
    plain_summary = {
        'plan_ms_median': float(np.median(plain_ms)) if plain_ms else None,
        'same_best_view_fraction': float(np.mean(same_best)) if same_best else None,
        'best_gain_median_aware': float(np.median(gains_aware)) if gains_aware else None,
        'best_gain_median_plain': float(np.median(gains_plain)) if gains_plain else None,
        'mean_gain_excess_plain_minus_aware': float(np.mean(gain_diff)) if gain_diff else None,
    }
    print(f'plain gain (seed text) vs occlusion-aware: {plain_summary}')
    side = {}
    if base_ms:
        side = {'planner_params': {k: v for k, v in args.planner_overrides.items()},
                'baseline_plan_ms_median': float(np.median(base_ms)),
                'baseline_first_plan_ms_median': float(np.median(base_first_ms))}
        print(f"defaults beside it: plan ms median {side['baseline_plan_ms_median']:.2f}, first plan per map "
              f"{side['baseline_first_plan_ms_median']:.2f}")
    print(json.dumps({'plan_ms_median': stages['total'], 'first_plan_ms_median': float(np.median(first_ms)),
                      **side, 'resolution_m': args.resolution, 'stages_ms': stages,
                      'full_case_plan_ms_median': float(np.median(full_ms)), 'source': source, 'scene': args.scene, 'tier': args.tier,
                      'target': args.target, 'maps': len(plain_ms),
                      'plans': len(stage_samples['total']), 'cases': cases, 'plain_gain': plain_summary,
                      'load_average_1min': os.getloadavg()[0]}))
    return 0
