"""`avplug-bench map`: occupancy-map insertion (dense numba backend vs OctoMap) and batched ray casting at 1 cm.

Renders ``--frames`` 640x480 frames per scene from ``--scenes`` seeded sim scenes (``SimWorld(SceneConfig(scene,
tier, seed)).render(view)``, views uniform on the scene's V, look-at uniform on the worksurface), deprojects them to
world points (NaN dropped) and inserts the same frames, in the same order, into both backends (one map per scene,
reset between scenes), timing each ``insert_scan``. Then casts ``--rays`` rays (half outward from support-plane points
towards V, half inward from V towards the worksurface — the planner's two ray families) through each scene's final
dense map, ``--repeats`` times. Prints per-backend medians / quartiles, the backends' voxel agreement, memory and
voxel counts (the default workspace and the bare 0.4 x 0.4 m worksurface); the last stdout line is
``{"insert_ms_median": ..., "octomap_insert_ms_median": ..., "raycast_100k_ms_median": ..., "resolution_m": 0.01, ...}``
(``raycast_100k_ms_median`` is scaled to 100,000 rays when ``--rays`` differs); ``*_cpu_ms_median`` are the
process CPU times (all threads) of the same calls, a load-independent cost figure on a shared machine.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from avplug_nodes.tools.cli import int_at_least, positive_float


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--scene', choices=('tabletop', 'counter', 'physical_counter'), default='tabletop')
    parser.add_argument('--tier', type=int, choices=(1, 2, 3), default=3)
    parser.add_argument('--seed', type=int, default=0, help='first scene seed (default 0)')
    parser.add_argument('--scenes', type=int_at_least(1), default=3, help='scenes, seeds seed.. (default 3)')
    parser.add_argument('--frames', type=int_at_least(1), default=5, help='frames per scene (default 5)')
    parser.add_argument('--resolution-m', type=positive_float, default=0.01, help='voxel edge (default 0.01)')
    parser.add_argument('--rays', type=int_at_least(1), default=100_000, help='rays per ray-cast batch (100000)')
    parser.add_argument('--repeats', type=int_at_least(1), default=5, help='ray-cast batches per scene (default 5)')
    parser.add_argument('--no-octomap', action='store_true', help='skip the OctoMap backend')


def _render_frames(args) -> tuple[list[list[tuple[np.ndarray, np.ndarray]]], object]:
    """(per scene a list of (points_world (N,3) float32, origin (3,)) of 640x480 frames, the scene's ViewSphere)."""
    from avplug_msgs_py.camera_model import depth_to_world_points
    from avplug_nodes.core.sphere import View
    from sim_bridge.world import SceneConfig, SimWorld

    scenes = []
    for k in range(args.scenes):
        seed = args.seed + k
        world = SimWorld(SceneConfig(scene=args.scene, tier=args.tier, seed=seed))
        try:
            rng = np.random.default_rng(seed)
            h = world.sphere.worksurface_half_extent_m
            positions = world.sphere.sample_positions(rng, args.frames)
            looks = np.column_stack([rng.uniform(-h, h, (args.frames, 2)), np.zeros(args.frames)])
            frames = []
            for p, c in zip(positions, looks):
                f = world.render(View.from_arrays(p, c))
                frames.append((depth_to_world_points(f.depth_m, f.intrinsics, f.T_world_camera),
                               f.T_world_camera[:3, 3].copy()))
            scenes.append(frames)
            sphere = world.sphere
        finally:
            world.close()
    return scenes, sphere


def _planner_rays(rng: np.random.Generator, n: int, sphere) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Half outward rays (support plane -> V), half inward (V -> worksurface): origins, unit directions, lengths."""
    h = sphere.worksurface_half_extent_m
    n_out = n // 2
    n_in = n - n_out
    o_out = np.column_stack([rng.uniform(-h, h, (n_out, 2)), np.zeros(n_out)])
    d_out = rng.normal(size=(n_out, 3))
    d_out[:, 2] = np.abs(d_out[:, 2])
    d_out /= np.linalg.norm(d_out, axis=1, keepdims=True)
    l_out = np.full(n_out, sphere.radius_m + 0.3)
    o_in = sphere.sample_positions(rng, n_in)
    tgt = np.column_stack([rng.uniform(-h, h, (n_in, 2)), np.zeros(n_in)])
    d_in = tgt - o_in
    l_in = np.linalg.norm(d_in, axis=1)
    d_in /= l_in[:, None]
    return np.vstack([o_out, o_in]), np.vstack([d_out, d_in]), np.concatenate([l_out, l_in])


def _quartiles(values) -> tuple[float, float, float]:
    q1, med, q3 = np.percentile(np.asarray(values, dtype=float), [25, 50, 75])
    return float(q1), float(med), float(q3)


def main(args: argparse.Namespace) -> int:
    import numba

    from avplug_nodes.core.occupancy_map import OccupancyMap

    res = float(args.resolution_m)
    t0 = time.perf_counter()
    scenes, sphere = _render_frames(args)
    render_s = time.perf_counter() - t0
    n_points = [len(p) for frames in scenes for p, _ in frames]

    dense = OccupancyMap(resolution_m=res)
    # warm-up: numba kernels load from the on-disk cache (or compile) once, untimed
    t = time.perf_counter()
    dense.insert_scan(*scenes[0][0])
    dense.raycast(np.zeros((2, 3)), np.array([[0, 0, 1.0], [0, 1.0, 0]]), 1.0)
    warmup_s = time.perf_counter() - t

    octo = None
    if not args.no_octomap:
        from avplug_nodes.core.octomap_map import OctomapOccupancyMap
        octo = OctomapOccupancyMap(resolution_m=res)

    insert_ms, octo_ms, ray_ms, agreement, octo_mem, octo_nodes = [], [], [], [], [], []
    # CPU time of this process (all threads): what the work costs, independent of how busy a shared machine is
    insert_cpu_ms, ray_cpu_ms = [], []
    rng = np.random.default_rng(args.seed)
    for frames in scenes:
        dense.reset()
        if octo is not None:
            octo.reset()
        for pts, origin in frames:
            t, c = time.perf_counter(), time.process_time()
            dense.insert_scan(pts, origin)
            insert_ms.append((time.perf_counter() - t) * 1e3)
            insert_cpu_ms.append((time.process_time() - c) * 1e3)
            if octo is not None:
                t = time.perf_counter()
                octo.insert_scan(pts, origin)
                octo_ms.append((time.perf_counter() - t) * 1e3)
        if octo is not None:
            agreement.append(float((dense.to_states() == octo.to_states()).mean()))
            octo_mem.append(octo.memory_bytes)
            octo_nodes.append(octo.voxel_count)
        origins, dirs, lengths = _planner_rays(rng, args.rays, sphere)
        dense.raycast(origins, dirs, lengths)  # state grid refresh outside the timing
        for _ in range(args.repeats):
            t, c = time.perf_counter(), time.process_time()
            r = dense.raycast(origins, dirs, lengths)
            ray_ms.append((time.perf_counter() - t) * 1e3)
            ray_cpu_ms.append((time.process_time() - c) * 1e3)
        hit_fraction = float(r.hit.mean())
    counts = dense.counts()
    worksurface = OccupancyMap(bounds_min_m=(-0.2, -0.2, -0.03), bounds_max_m=(0.2, 0.2, 0.6), resolution_m=res)

    load = os.getloadavg()[0] if hasattr(os, 'getloadavg') else float('nan')
    q = _quartiles(insert_ms)
    rq = _quartiles(ray_ms)
    scale = 100_000 / args.rays
    print(f'frames: {len(n_points)} x 640x480 from {args.scenes} {args.scene} tier-{args.tier} scenes '
          f'(seeds {args.seed}..{args.seed + args.scenes - 1}), {np.median(n_points):.0f} valid points median; '
          f'render {render_s:.1f} s; numba warm-up {warmup_s * 1e3:.0f} ms; {numba.get_num_threads()} numba threads; '
          f'load average {load:.2f} on {os.cpu_count()} CPUs')
    print(f'dense insert at {res * 100:g} cm: median {q[1]:.2f} ms (IQR {q[0]:.2f}-{q[2]:.2f})')
    if octo is not None:
        oq = _quartiles(octo_ms)
        print(f'octomap insertPointCloud(discretize=True): median {oq[1]:.2f} ms (IQR {oq[0]:.2f}-{oq[2]:.2f}); '
              f'backends agree on {100 * min(agreement):.3f} % of workspace voxels (worst scene)')
        print(f'octomap memory {np.median(octo_mem) / 1e6:.2f} MB, {int(np.median(octo_nodes))} tree nodes '
              f'(median over scenes, after {args.frames} frames)')
    print(f'raycast {args.rays} rays: median {rq[1]:.2f} ms (IQR {rq[0]:.2f}-{rq[2]:.2f}), hit fraction '
          f'{hit_fraction:.3f}')
    print(f'process CPU time (all threads): insert median {np.median(insert_cpu_ms):.2f} ms, raycast median '
          f'{np.median(ray_cpu_ms):.2f} ms')
    print(f'dense map {dense.shape} = {dense.voxel_count} voxels, {dense.memory_bytes / 1e6:.2f} MB '
          f'(workspace {np.round(dense.bounds_min_m, 3).tolist()}..{np.round(dense.bounds_max_m, 3).tolist()} m); '
          f'0.4 x 0.4 m worksurface to 0.6 m: {worksurface.shape} = {worksurface.voxel_count} voxels, '
          f'{worksurface.memory_bytes / 1e6:.2f} MB; last scene states {counts}')
    out = {'insert_ms_median': round(q[1], 3),
           'octomap_insert_ms_median': round(_quartiles(octo_ms)[1], 3) if octo is not None else None,
           'raycast_100k_ms_median': round(rq[1] * scale, 3), 'resolution_m': res,
           'insert_ms_q1': round(q[0], 3), 'insert_ms_q3': round(q[2], 3),
           'raycast_ms_q1': round(rq[0] * scale, 3), 'raycast_ms_q3': round(rq[2] * scale, 3),
           'insert_cpu_ms_median': round(float(np.median(insert_cpu_ms)), 3),
           'raycast_100k_cpu_ms_median': round(float(np.median(ray_cpu_ms)) * scale, 3),
           'backend_agreement_min': round(min(agreement), 5) if agreement else None,
           'frames': len(n_points), 'points_per_frame_median': int(np.median(n_points)),
           'voxel_count': dense.voxel_count, 'memory_bytes': dense.memory_bytes,
           'worksurface_voxel_count': worksurface.voxel_count, 'worksurface_memory_bytes': worksurface.memory_bytes,
           'octomap_memory_bytes_median': int(np.median(octo_mem)) if octo_mem else None,
           'numba_threads': numba.get_num_threads(), 'load_avg_1min': round(float(load), 2),
           'scene': args.scene, 'tier': args.tier, 'seed': args.seed}
    print(json.dumps(out))
    sys.stdout.flush()
    return 0
