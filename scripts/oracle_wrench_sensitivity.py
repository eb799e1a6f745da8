#!/usr/bin/env python3
"""Does the oracle's elastic limit kappa decide how graspable a target is? The wrench test's sensitivity to kappa.

docs/MEASUREMENTS.md's Table 4.1 section named one untested candidate for why our GridSearch needs fewer steps than
the seed's: with our kappa (``OracleParams.elastic_limit_n`` = V / 2 pi, the paper's 0.005 having no readable
unit) the robust wrench-resistance test passes almost every grasp that seals. This script varies kappa alone
(every other constant, the contacts and the perturbation samples as precomputed: the precomputation's random draws
do not depend on it) and prints, per target and kappa, one JSON line:

* ``robust_of_sealing``: the fraction of the target's sealing grasps with q >= 0.75 in its rest pose in the first
  scene of ``--scene``/``--tier`` (the pose the benchmark's simulator settles it in);
* ``tangent_torque_limit_n_m``: pi r kappa, the largest tangent torque the ring resists (r the cup radius);
* with ``--lattice-scenes N``: ``lattice_graspable_fraction``, the difficulty probe's figure (every ``--stride``-th
  GridSearch lattice view of the first N rollout scenes of that configuration, the oracle as an episode's first
  grasp plan; ``rollouts.probe_lattice``) with that kappa.

Usage: .venv/bin/python scripts/oracle_wrench_sensitivity.py [--targets a19_bulb,mug] [--kappa 39.8,1,0.3]
       [--scene tabletop --tier 1 --lattice-scenes 3 --stride 5]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys

import numpy as np

from avplug_nodes.tools.cli import int_at_least, one_line_error

DEFAULT_KAPPAS_N = (250.0 / (2.0 * math.pi), 10.0, 3.0, 1.0, 0.5, 0.3, 0.1)


def positive_floats(text: str) -> tuple[float, ...]:
    """'39.8,1,0.3' -> (39.8, 1.0, 0.3); every value finite and > 0."""
    try:
        values = tuple(float(v) for v in text.split(','))
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected comma-separated numbers, got {text!r}') from None
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise argparse.ArgumentTypeError(f'every value must be a positive number, got {text!r}')
    return values


def robust_of_sealing(grasps, T_world_object: np.ndarray, params) -> float:
    """Fraction of the sealing grasps whose robust quality for the target's current gravity clears the threshold."""
    from sim_bridge.dexnet_oracle import current_quality

    q, _gravity, _requalified = current_quality(grasps, T_world_object, params)
    sealing = grasps.seal_ok
    return float(np.mean(q[sealing] >= params.quality_threshold)) if sealing.any() else 0.0


def lattice_fraction(target: str, scene: str, tier: int, seed: int, scenes: int, stride: int, params) -> float:
    """Mean over the first ``scenes`` rollout scenes of the fraction of lattice views (every ``stride``-th) from which
    the Dex-Net 3.0 oracle with ``params`` finds a grasp (ideal sensing, the true scene)."""
    from avplug_nodes.core.grid_search import GridSearchPlanner
    from sim_bridge.bench.rollouts import rollout_seed
    from sim_bridge.grasp_oracle import SimGraspOracle
    from sim_bridge.world import SceneConfig, SimWorld

    fractions = []
    for index in range(scenes):
        world = SimWorld(SceneConfig(scene, tier, rollout_seed(seed, scene, tier, index), target=target))
        try:
            if not world.scene.settled:
                continue
            oracle = SimGraspOracle(world, 'dexnet3', dexnet=params)
            views = GridSearchPlanner(world.sphere).grid_views()[::stride]
            fractions.append(float(np.mean([oracle.is_graspable(world.render(v)) for v in views])))
        finally:
            world.close()
    return float(np.mean(fractions)) if fractions else float('nan')


def main(argv=None) -> int:
    from sim_bridge.bench.rollouts import SCENES, TARGETS, TIERS, rollout_seed

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.error = one_line_error('oracle_wrench_sensitivity.py')
    parser.add_argument('--targets', default=','.join(TARGETS), help='comma-separated built-in targets')
    parser.add_argument('--kappa', type=positive_floats, default=DEFAULT_KAPPAS_N,
                        help='comma-separated elastic limits in N/rad (default: ours, then 10 ... 0.1)')
    parser.add_argument('--scene', default='tabletop', choices=SCENES)
    parser.add_argument('--tier', type=int, default=1, choices=TIERS)
    parser.add_argument('--seed', type=int, default=0, help="the benchmark's --seed whose scenes are used")
    parser.add_argument('--lattice-scenes', type=int_at_least(0), default=0,
                        help='also probe the lattice of the first N rollout scenes per kappa (default 0: no)')
    parser.add_argument('--stride', type=int_at_least(1), default=5, help='every N-th lattice view (default 5)')
    args = parser.parse_args(argv)
    targets = [t for t in args.targets.split(',') if t]
    unknown = [t for t in targets if t not in TARGETS]
    if unknown or not targets:
        parser.error(f'unknown target(s) {", ".join(unknown) or "(none)"}; choose from {", ".join(TARGETS)}')

    from avplug_nodes.core.stable_poses import collision_com
    from sim_bridge.dexnet_oracle import OracleParams, oracle_grasps
    from sim_bridge.world import SceneConfig, SimWorld

    for target in targets:
        world = SimWorld(SceneConfig(args.scene, args.tier, rollout_seed(args.seed, args.scene, args.tier, 0),
                                     target=target))
        try:
            t = world.scene.target
            mesh, mass_kg, T_obj = t.mesh, t.mass_kg, world.scene.object_pose(t)
        finally:
            world.close()
        for kappa in args.kappa:
            params = dataclasses.replace(OracleParams(), elastic_limit_n=float(kappa))
            grasps = oracle_grasps(mesh, mass_kg, collision_com(mesh), params)
            row = {'target': target, 'mass_kg': round(float(mass_kg), 4), 'kappa_n_per_rad': float(kappa),
                   'tangent_torque_limit_n_m': math.pi * params.cup_radius_m * float(kappa),
                   'sealing_fraction': float(np.mean(grasps.seal_ok)),
                   'robust_of_sealing': robust_of_sealing(grasps, T_obj, params)}
            if args.lattice_scenes:
                row['lattice_graspable_fraction'] = lattice_fraction(target, args.scene, args.tier, args.seed,
                                                                     args.lattice_scenes, args.stride, params)
                row['lattice'] = f'{args.scene} tier {args.tier}, {args.lattice_scenes} scenes, stride {args.stride}'
            print(json.dumps(row), flush=True)
    return 0


if __name__ == '__main__':
    from avplug_nodes import shutdown

    shutdown.install()  # Ctrl-C / SIGTERM: exit 0 at once, the lines printed so far kept (flushed)
    sys.exit(main())
