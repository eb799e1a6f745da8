"""`avplug-bench render`: wall time of one 640x480 RGB + depth + ground-truth mask frame (``SimWorld.render``).

Builds one seeded scene, renders ``--warmup`` frames (numba compile / caches), then ``--frames`` frames from views
sampled uniformly on the scene's V (look-at uniform on the worksurface) and reports the median and quartiles. The
last stdout line is ``{"frame_ms_median": ..., "width": 640, "height": 480, ...}``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from avplug_nodes.tools.cli import int_at_least


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--scene', choices=('tabletop', 'counter', 'physical_counter'), default='tabletop')
    parser.add_argument('--tier', type=int, choices=(1, 2, 3), default=3)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--frames', type=int_at_least(1), default=100, help='timed frames (default 100)')
    parser.add_argument('--warmup', type=int, default=3, help='untimed frames first (default 3)')


def main(args: argparse.Namespace) -> int:
    from avplug_nodes.core.sphere import View
    from sim_bridge.world import SceneConfig, SimWorld

    t0 = time.perf_counter()
    world = SimWorld(SceneConfig(scene=args.scene, tier=args.tier, seed=args.seed))
    build_s = time.perf_counter() - t0
    try:
        rng = np.random.default_rng(args.seed)
        h = world.sphere.worksurface_half_extent_m
        n = max(args.warmup, 0) + args.frames
        positions = world.sphere.sample_positions(rng, n)
        looks = np.column_stack([rng.uniform(-h, h, (n, 2)), np.zeros(n)])
        views = [View.from_arrays(p, c) for p, c in zip(positions, looks)]
        times_ms = []
        valid = []
        for i, v in enumerate(views):
            t = time.perf_counter()
            frame = world.render(v)
            dt = (time.perf_counter() - t) * 1e3
            if i >= args.warmup:
                times_ms.append(dt)
                valid.append(float(np.isfinite(frame.depth_m).mean()))
    finally:
        world.close()
    q1, med, q3 = np.percentile(times_ms, [25, 50, 75])
    load = os.getloadavg()[0] if hasattr(os, 'getloadavg') else float('nan')
    print(f'render {world.intrinsics.width}x{world.intrinsics.height} RGB+depth+mask, {args.scene} tier {args.tier} '
          f'seed {args.seed}: median {med:.1f} ms (IQR {q1:.1f}-{q3:.1f}) over {len(times_ms)} frames; '
          f'scene build+settle {build_s * 1e3:.0f} ms; load average {load:.2f}')
    print(json.dumps({'frame_ms_median': round(float(med), 3), 'width': world.intrinsics.width,
                      'height': world.intrinsics.height, 'frame_ms_q1': round(float(q1), 3),
                      'frame_ms_q3': round(float(q3), 3), 'frames': len(times_ms), 'scene': args.scene,
                      'tier': args.tier, 'seed': args.seed, 'valid_fraction_mean': round(float(np.mean(valid)), 4),
                      'build_ms': round(build_s * 1e3, 1), 'load_avg_1min': round(float(load), 2)}))
    sys.stdout.flush()
    return 0
