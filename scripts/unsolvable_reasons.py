#!/usr/bin/env python3
"""Why no lattice pose solves the scenes `avplug-bench solvable` called unsolvable (runs judged by the Dex-Net 3.0
oracle).

Reads DIR/solvable.json, rebuilds each unsolvable scene as the benchmark built it (``rollouts.judged_world``), and
walks the poses the probe walked: every GridSearch lattice position in raster order, looking at the worksurface
centre and then through the target's true centre, the poses the run's arm can take. At each pose it follows the
oracle's funnel (``grasp_oracle.SimGraspOracle``) and records the first test every grasp fails:

* ``target_hidden``: no precomputed grasp's contact is visible in the rendered depth;
* ``none_within_psi``: some are visible, none has its approach within psi = 15 deg of the optical axis;
* ``none_robust``: some are visible and aligned, none has q >= 0.75 (seal and wrench resistance, current gravity);
* ``all_blocked``: some grasps are available, and the tool's path of each of the best ``--checks`` is blocked;
* ``free``: one is not (the scene would be solvable: the probe said otherwise, so this should stay 0).

For the blocked grasps it says what blocks them: ``approach: X`` (the straight approach from the camera to the
contact meets X) or, when the approach is free, ``lift: X`` (the 0.3 m lift does), X an object kind or a fixed body
(``cabinet``, ``counter``, ``back_wall``). One JSON line per scene, then one summing them up.

Usage: .venv/bin/python scripts/unsolvable_reasons.py docs/bench_targets_100_seed0/mug_gain_on [--checks 8]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
from collections import Counter
from pathlib import Path

from avplug_nodes.tools.cli import int_at_least, one_line_error

STAGES = ('target_hidden', 'none_within_psi', 'none_robust', 'all_blocked', 'free')


def body_kind(name: str) -> str:
    """An object's kind from its scene name ('flashlight_1' -> 'flashlight'); a fixed body's name as it is."""
    return re.sub(r'_\d+$', '', name)


def blocker(reason: str) -> str:
    """'approach touches flashlight_1' -> 'approach: flashlight'; any other text as it is."""
    m = re.fullmatch(r'(approach|lift) touches (.+)', reason)
    return f'{m.group(1)}: {body_kind(m.group(2))}' if m else reason


def pose_funnel(oracle, frame, checks: int) -> tuple[str, Counter]:
    """(stage, blockers) at one rendered view: the funnel's first failing test (``STAGES``) and, for ``all_blocked``,
    what blocks each of the best ``checks`` available grasps (approach first; the lift only if the approach is
    free)."""
    from sim_bridge.grasp_execution import tool_path_blocked

    match = oracle.match(frame)
    blockers: Counter = Counter()
    if not match.visible.any():
        return 'target_hidden', blockers
    if not (match.visible & match.aligned).any():
        return 'none_within_psi', blockers
    if not match.graspable:
        return 'none_robust', blockers
    scene, surface = oracle.world.scene, oracle.surface
    approach_only = dataclasses.replace(oracle.execution, lift_m=0.0)
    for g in match.suction_grasps()[:checks]:
        why = tool_path_blocked(scene, g, frame.T_world_camera, oracle.execution, surface)
        if why is None:
            return 'free', Counter()
        if why.startswith('lift'):
            # the whole path's first block is a lift's: an approach blocked farther along the scene's bodies counts
            # first (an 'approach' answer already is the approach-only check's: no body before it touched either)
            why = tool_path_blocked(scene, g, frame.T_world_camera, approach_only, surface) or why
        blockers[blocker(why)] += 1
    return 'all_blocked', blockers


def scene_reasons(probe: dict, checks: int) -> dict:
    """The funnel over every pose the solvable probe walked in ``probe``'s scene (module docstring)."""
    from avplug_nodes.core.grid_search import GridSearchPlanner
    from sim_bridge.bench.rollouts import judged_world, position_poses
    from sim_bridge.grasp_oracle import SimGraspOracle

    if probe.get('oracle', 'dexnet3') != 'dexnet3':
        raise ValueError(f"the funnel is the Dex-Net 3.0 oracle's; this run was judged by {probe['oracle']!r}")
    stages: Counter = Counter()
    blockers: Counter = Counter()
    refused = 0
    with judged_world(probe) as (world, _judge):
        oracle = SimGraspOracle(world, 'dexnet3')
        centre_m = world.target_centre_m()
        for v in GridSearchPlanner(world.sphere).grid_views()[::int(probe.get('stride', 1))]:
            for pose in position_poses(v, centre_m, world.sphere):
                if not world.move_to(pose).ok:
                    refused += 1
                    continue
                stage, why = pose_funnel(oracle, world.render(pose), checks)
                stages[stage] += 1
                blockers.update(why)
    return {'target': probe.get('target'), 'scene': probe['scene'], 'tier': int(probe['tier']),
            'index': int(probe['index']), 'poses': int(sum(stages.values())), 'poses_refused': refused,
            'stages': {s: stages[s] for s in STAGES}, 'blockers': dict(blockers.most_common())}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.error = one_line_error('unsolvable_reasons.py')
    parser.add_argument('results', type=Path, help='a folder holding solvable.json')
    parser.add_argument('--checks', type=int_at_least(1), default=8,
                        help='available grasps per pose whose tool path is explained, best first (default 8)')
    parser.add_argument('--limit', type=int_at_least(1), default=None, help='explain only the first N scenes')
    args = parser.parse_args(argv)
    path = args.results / 'solvable.json'
    if not path.is_file():
        parser.error(f'{path} does not exist (run `avplug-bench solvable {args.results}` first)')
    probes = [p for p in json.loads(path.read_text())['probes'] if p.get('solvable') is False]
    if any(p.get('oracle', 'dexnet3') != 'dexnet3' for p in probes):
        parser.error('this run was not judged by the dexnet3 oracle: the funnel is its tests')
    total_stages: Counter = Counter()
    total_blockers: Counter = Counter()
    scenes_with_available = 0
    scenes_lift_only = 0  # scenes whose every explained grasp has a free approach and a blocked lift
    for probe in probes[:args.limit]:
        row = scene_reasons(probe, args.checks)
        total_stages.update(row['stages'])
        total_blockers.update(row['blockers'])
        if row['stages']['all_blocked'] or row['stages']['free']:
            scenes_with_available += 1
            if row['blockers'] and all(k.startswith('lift: ') for k in row['blockers']):
                scenes_lift_only += 1
        print(json.dumps(row), flush=True)
    print(json.dumps({'scenes': len(probes[:args.limit]), 'scenes_with_an_available_grasp': scenes_with_available,
                      'scenes_blocked_only_in_the_lift': scenes_lift_only,
                      'stages': {s: total_stages[s] for s in STAGES},
                      'blockers': dict(total_blockers.most_common())}))
    return 0


if __name__ == '__main__':
    from avplug_nodes import shutdown

    shutdown.install()  # Ctrl-C / SIGTERM: exit 0 at once, the lines printed so far kept (flushed)
    sys.exit(main())
