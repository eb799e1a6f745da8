#!/usr/bin/env python3
"""Measure what the grasp planner's step 5 (workcell + occupancy map, issue 12) changes, in the simulator.

For seeded random views of the target (tabletop and counter, tier 1), the planarity planner plans on the frame
with four settings: the cloud only (as before issue 12), + the workcell, + the workcell and the map of that frame
with ``map_unknown`` 'near_occupied' (the default) and 'all'. Every grasp a setting finds is executed in the
simulator (the scene restored after each), so the table says how often a setting finds a grasp and how often the
grasp it found really extracts the target.

    .venv/bin/python scripts/measure_grasp_map_check.py --seeds 5 --views 8 [--resolution 0.01 0.03]
"""
from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import sys

import numpy as np

from avplug_nodes.tools.cli import one_line_error


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.error = one_line_error('measure_grasp_map_check.py')  # a bad argument: one line, exit 2
    ap.add_argument('--seeds', type=int, default=5)
    ap.add_argument('--views', type=int, default=8, help='random views per scene seed')
    ap.add_argument('--resolution', type=float, nargs='+', default=[0.01, 0.03])
    args = ap.parse_args(argv)
    if args.seeds < 1 or args.views < 1 or any(r <= 0 for r in args.resolution):
        print('measure_grasp_map_check: --seeds, --views and --resolution must be positive', file=sys.stderr)
        return 2

    from avplug_msgs_py.camera_model import depth_to_world_points
    from avplug_nodes.core.occupancy_map import MapParams, make_map
    from avplug_nodes.core.sphere import View
    from avplug_nodes.core.suction_grasp import SuctionGraspParams, SuctionGraspPlanner
    from sim_bridge.scene import SceneConfig
    from sim_bridge.world import SimWorld

    settings = {'cloud': dict(workcell='none', check_map=False), 'workcell': dict(check_map=False),
                'workcell+map(near_occupied)': dict(map_unknown='near_occupied'),
                'workcell+map(all)': dict(map_unknown='all')}
    found = collections.Counter()
    extracted = collections.Counter()
    views = collections.Counter()
    for scene in ('tabletop', 'counter'):
        planners = {name: SuctionGraspPlanner(SuctionGraspParams(**{'workcell': scene, **kw}))
                    for name, kw in settings.items()}
        for seed in range(args.seeds):
            world = SimWorld(SceneConfig(scene, 1, seed))
            try:
                rng = np.random.default_rng(1000 + seed)
                for _ in range(args.views):
                    s = world.sphere
                    view = View.from_arrays(s.position(rng.uniform(s.theta_min_deg, s.theta_max_deg),
                                                       rng.uniform(s.phi_min_deg, s.phi_max_deg)), (0.0, 0.0, 0.0))
                    if not world.move_to(view).ok:
                        continue
                    frame = world.render()
                    if not frame.target_mask_gt.any():
                        continue
                    points = depth_to_world_points(frame.depth_m, frame.intrinsics, frame.T_world_camera)
                    for res in args.resolution:
                        occ = make_map(dataclasses.replace(MapParams(), resolution_m=res))
                        occ.insert_scan(points, frame.T_world_camera[:3, 3])
                        views[(scene, res)] += 1
                        for name, planner in planners.items():
                            r = planner.plan(frame.depth_m, frame.target_mask_gt, frame.intrinsics,
                                             frame.T_world_camera, occupancy=occ)
                            if r.status != 'ok':
                                continue
                            found[(scene, res, name)] += 1
                            checkpoint = world.checkpoint()
                            outcome = world.execute_grasp(r.best)
                            world.restore(checkpoint)
                            extracted[(scene, res, name)] += int(outcome.success)
            finally:
                world.close()
    rows = []
    print('| scene | map resolution | setting | views | grasp found | found and extracted | extracted / found |')
    print('|---|---|---|---|---|---|---|')
    for (scene, res), n in sorted(views.items()):
        for name in settings:
            f, e = found[(scene, res, name)], extracted[(scene, res, name)]
            rows.append({'scene': scene, 'resolution_m': res, 'setting': name, 'views': n, 'found': f,
                         'extracted': e})
            print(f'| {scene} | {res * 100:.0f} cm | {name} | {n} | {f} | {e} | '
                  f'{"-" if f == 0 else f"{100.0 * e / f:.0f} %"} |')
    print(json.dumps(rows))
    return 0


if __name__ == '__main__':
    sys.exit(main())
