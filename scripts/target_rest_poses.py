#!/usr/bin/env python3
"""How the target rests in the scenes `avplug-bench solvable` called unsolvable, beside the scenes it did not.

Reads DIR/solvable.json (an `avplug-bench solvable` output), rebuilds each of its unsolvable scenes and, beside
them, the first ``--contrast`` other rollout scenes of each configuration that holds one (the benchmark's own scene
seeds, ``rollouts.rollout_seed``), and prints one JSON line per scene: ``unsolvable``, the target's settled position
(world, metres; the world origin is the worksurface centre), the world's up axis in the target's frame (which face it
rests on), and for the counter whether it lies under the wall cabinet (``core.workcell``). The last line sums them
up per group: how many lie under the cabinet, and how many rest with their own z axis horizontal (e.g. a mug or a
bottle on its side).

Usage: .venv/bin/python scripts/target_rest_poses.py docs/bench_targets_100_seed0/mug_gain_on [--contrast 12]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from avplug_nodes.tools.cli import int_at_least, one_line_error

SIDEWAYS_COS = 0.5  # |world up . target z| below this: the target's own z axis lies within 30 deg of horizontal


def under_cabinet(position_m: np.ndarray, scene: str) -> bool:
    """The point's xy lies inside the footprint of the workcell's wall cabinet (counter scenes only)."""
    from avplug_nodes.core.workcell import workcell_boxes

    for box in workcell_boxes(scene):
        if box.name == 'cabinet':
            lo = np.asarray(box.centre_m) - 0.5 * np.asarray(box.size_m)
            hi = np.asarray(box.centre_m) + 0.5 * np.asarray(box.size_m)
            return bool(np.all(position_m[:2] >= lo[:2]) and np.all(position_m[:2] <= hi[:2]))
    return False


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.error = one_line_error('target_rest_poses.py')
    parser.add_argument('results', type=Path, help='a folder holding solvable.json')
    parser.add_argument('--contrast', type=int_at_least(0), default=12,
                        help='solvable scenes per configuration to list beside (rollout indices 0.., default 12)')
    args = parser.parse_args(argv)
    path = args.results / 'solvable.json'
    if not path.is_file():
        parser.error(f'{path} does not exist (run `avplug-bench solvable {args.results}` first)')

    from sim_bridge.bench.report_table import load_results
    from sim_bridge.bench.rollouts import rollout_seed
    from sim_bridge.world import SceneConfig, SimWorld

    data = json.loads(path.read_text())
    base_seed = int(load_results(args.results)['summary']['seed'])  # the run's --seed, whose scenes these are
    groups = {unsolvable: {'scenes': 0, 'under_cabinet': 0, 'sideways': 0} for unsolvable in (True, False)}
    for cfg in data['configs']:
        bad = set(int(i) for i in cfg.get('unsolvable_indices') or [])
        if not bad:  # the contrast is within the configurations that hold an unsolvable scene
            continue
        others = [i for i in range(cfg['rollouts']) if i not in bad][:args.contrast]
        for index in sorted(bad) + others:
            world = SimWorld(SceneConfig(cfg['scene'], int(cfg['tier']),
                                         rollout_seed(base_seed, cfg['scene'], int(cfg['tier']), index),
                                         target=cfg['target']))
            try:
                T = world.scene.object_pose(world.scene.target)
            finally:
                world.close()
            up_in_target = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])
            row = {'target': cfg['target'], 'scene': cfg['scene'], 'tier': int(cfg['tier']), 'index': index,
                   'unsolvable': index in bad, 'position_m': np.round(T[:3, 3], 3).tolist(),
                   'world_up_in_target_frame': np.round(up_in_target, 2).tolist(),
                   'under_cabinet': under_cabinet(T[:3, 3], cfg['scene'])}
            g = groups[index in bad]
            g['scenes'] += 1
            g['under_cabinet'] += int(row['under_cabinet'])
            g['sideways'] += int(abs(up_in_target[2]) < SIDEWAYS_COS)
            print(json.dumps(row), flush=True)
    print(json.dumps({'unsolvable': groups[True], 'solvable_contrast': groups[False]}))
    return 0


if __name__ == '__main__':
    from avplug_nodes import shutdown

    shutdown.install()  # Ctrl-C / SIGTERM: exit 0 at once, the lines printed so far kept (flushed)
    sys.exit(main())
