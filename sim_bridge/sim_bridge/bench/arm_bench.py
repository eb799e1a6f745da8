"""`avplug-bench ik`: FetchArm camera-pose IK time on the seed's view spheres (reachable and refused poses).

Runs ``FetchArm.solve_view`` over the theta/phi grid of a scene's V (views looking at the worksurface centre), cold
(no seed joints) and warm (seeded with the previous view's solution, as a moving arm is), and reports medians in ms.
Last stdout line: {"scene", "views", "reachable_fraction", "solve_ms_median_cold", "solve_ms_median_warm",
"refuse_ms_median", "max_position_error_m", "max_orientation_error_deg"}.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--scene', choices=['tabletop', 'counter', 'physical_counter'], default='tabletop')
    parser.add_argument('--theta-step-deg', type=float, default=5.0)
    parser.add_argument('--phi-step-deg', type=float, default=10.0)


def main(args) -> int:
    from avplug_nodes.core.sphere import SCENE_SPHERES, View
    from sim_bridge.arm import FetchArm

    if args.theta_step_deg <= 0 or args.phi_step_deg <= 0:
        print('avplug-bench ik: --theta-step-deg and --phi-step-deg must be > 0')
        return 2
    sphere = SCENE_SPHERES[args.scene]
    arm = FetchArm()
    thetas = np.arange(sphere.theta_min_deg, sphere.theta_max_deg + 1e-9, args.theta_step_deg)
    phis = np.arange(sphere.phi_min_deg, sphere.phi_max_deg + 1e-9, args.phi_step_deg)
    views = [View.from_arrays(sphere.position(t, p)) for t in thetas for p in phis]
    arm.solve_view(views[0])  # warm-up (imports, first allocations)
    cold_ok, refused, warm_ok, pos_err, rot_err = [], [], [], [], []
    seed = None
    for v in views:
        t0 = time.perf_counter()
        r = arm.solve_view(v)
        dt = 1e3 * (time.perf_counter() - t0)
        (cold_ok if r.ok else refused).append(dt)
        if r.ok:
            pos_err.append(r.position_error_m)
            rot_err.append(r.orientation_error_deg)
        t0 = time.perf_counter()
        rw = arm.solve_view(v, seed_joints=seed)
        if rw.ok:
            warm_ok.append(1e3 * (time.perf_counter() - t0))
            seed = rw.joint_positions
    med = lambda x: float(np.median(x)) if x else None  # noqa: E731
    out = {'scene': args.scene, 'views': len(views), 'reachable_fraction': len(cold_ok) / len(views),
           'solve_ms_median_cold': med(cold_ok), 'solve_ms_median_warm': med(warm_ok),
           'refuse_ms_median': med(refused), 'max_position_error_m': max(pos_err, default=None),
           'max_orientation_error_deg': max(rot_err, default=None)}
    print(f"{args.scene}: {len(views)} views, {100 * out['reachable_fraction']:.1f} % reachable; IK median "
          f"{out['solve_ms_median_cold']:.1f} ms cold, {out['solve_ms_median_warm']:.1f} ms warm, refusal "
          f"{out['refuse_ms_median'] or 0:.1f} ms")
    print(json.dumps(out))
    return 0
