#!/usr/bin/env python3
"""Where on the GridSearch lattice a target is graspable, and how often GridSearch's raster reaches it within H.

For the first ``--scenes`` rollout scenes of each tier (the benchmark's own scene seeds, ``rollouts.rollout_seed``),
renders every lattice view (each looking at the worksurface centre, as GridSearch's do) and asks the episode's own
first-frame judge (the Dex-Net 3.0 oracle by default). Prints one JSON line per scene: the lattice size, the
graspable views, the polar angles theta (deg from the zenith, 5-degree rows) that hold a graspable view, the
fraction of lattice start views from which GridSearch's raster order (``GridSearchPlanner.raster_order``) meets a
graspable view within H views after the start, and the world's up axis in the target's frame (its resting face).

Usage: .venv/bin/python scripts/gridsearch_lattice_bands.py --target cracker_box --scene tabletop --scenes 3
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from avplug_nodes.tools.cli import int_at_least, one_line_error


def starts_reaching(grid, graspable: np.ndarray, max_steps: int) -> np.ndarray:
    """Per lattice start view (``grid``: a ``GridSearchPlanner``; ``graspable``: bool per grid view, in
    ``grid_views()`` order): whether GridSearch's raster from there meets a graspable view among the start and the
    ``max_steps`` views after it (H: the start counts as visited, then one view per step)."""
    g = np.asarray(graspable, dtype=bool)
    return np.array([g[grid.raster_order(s)[:max_steps + 1]].any() for s in range(len(g))])


def main(argv=None) -> int:
    from sim_bridge.objects import TARGET_KINDS

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.error = one_line_error('gridsearch_lattice_bands.py')
    parser.add_argument('--target', choices=TARGET_KINDS, default='cracker_box')
    parser.add_argument('--scene', choices=('tabletop', 'counter'), default='tabletop')
    parser.add_argument('--tiers', type=int, nargs='+', choices=(1, 2, 3), default=[1, 2, 3])
    parser.add_argument('--scenes', type=int_at_least(1), default=3, help='scenes per tier (rollout indices 0..)')
    parser.add_argument('--seed', type=int, default=0, help="the benchmark's base seed (default 0)")
    parser.add_argument('--oracle', choices=('dexnet3', 'planarity'), default='dexnet3')
    parser.add_argument('--max-steps', type=int_at_least(1), default=212, help='H (default 212, the seed)')
    args = parser.parse_args(argv)

    from avplug_nodes.core.grid_search import GridSearchPlanner
    from sim_bridge.bench.rollouts import judged_world, rollout_seed

    for tier in args.tiers:
        for index in range(args.scenes):
            probe = {'scene': args.scene, 'tier': tier, 'seed': rollout_seed(args.seed, args.scene, tier, index),
                     'target': args.target, 'oracle': args.oracle}
            with judged_world(probe) as (world, judge):  # the benchmark's own difficulty-probe judge
                grid = GridSearchPlanner(world.sphere)
                angles = np.asarray(grid.grid_angles_deg())
                graspable = np.array([judge(world.render(v)) for v in grid.grid_views()])
                reached = starts_reaching(grid, graspable, args.max_steps)
                T = world.scene.object_pose(world.scene.target)
                print(json.dumps({
                    'scene': args.scene, 'tier': tier, 'index': index, 'target': args.target,
                    'views': int(len(graspable)), 'graspable': int(graspable.sum()),
                    'theta_deg_with_grasp': sorted({int(round(t)) for t in angles[graspable, 0]}),
                    'starts_reaching_a_grasp_within_h': round(float(reached.mean()), 3),
                    'world_up_in_target_frame': np.round(T[:3, :3].T @ np.array([0.0, 0.0, 1.0]), 2).tolist()}),
                    flush=True)
    return 0


if __name__ == '__main__':
    from avplug_nodes import shutdown

    shutdown.install()  # Ctrl-C / SIGTERM: exit 0 at once, the lines printed so far kept (flushed)
    sys.exit(main())
