"""Analytic synthetic scenes for the mapper tests: axis-aligned boxes on the plane z = 0, ray-cast exactly."""
from __future__ import annotations

import numpy as np

from avplug_nodes.core.occupancy_map import logit


def cast_scene(origin: np.ndarray, targets: np.ndarray, boxes: list[tuple[np.ndarray, np.ndarray]],
               plane: bool = True) -> np.ndarray:
    """First hit (world, m) of the rays origin -> each target point against the boxes (lo, hi) and the plane z = 0;
    rays that hit nothing give NaN."""
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(targets, dtype=np.float64) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t_best = np.full(len(d), np.inf)
    if plane:
        with np.errstate(divide='ignore', invalid='ignore'):
            t_plane = -o[2] / d[:, 2]
        t_best = np.where(t_plane > 0, t_plane, np.inf)
    for lo, hi in boxes:
        with np.errstate(divide='ignore', invalid='ignore'):
            t1 = (np.asarray(lo) - o) / d
            t2 = (np.asarray(hi) - o) / d
        t_in = np.nanmax(np.minimum(t1, t2), axis=1)
        t_out = np.nanmin(np.maximum(t1, t2), axis=1)
        ok = (t_in <= t_out) & (t_in > 0)
        t_best = np.where(ok & (t_in < t_best), t_in, t_best)
    pts = o + d * t_best[:, None]
    pts[~np.isfinite(t_best)] = np.nan
    return pts


def segment_hits_boxes(o: np.ndarray, e: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(V,) bool: does the segment o -> e overlap each voxel box [lo, hi] with a positive length? (slab test)"""
    d = e - o
    length = np.linalg.norm(d)
    d = d / length
    t_in = np.zeros(len(lo))
    t_out = np.full(len(lo), length)
    for a in range(3):
        if d[a] == 0.0:
            inside = (o[a] >= lo[:, a]) & (o[a] < hi[:, a])
            t_out = np.where(inside, t_out, -1.0)
            continue
        t1 = (lo[:, a] - o[a]) / d[a]
        t2 = (hi[:, a] - o[a]) / d[a]
        t_in = np.maximum(t_in, np.minimum(t1, t2))
        t_out = np.minimum(t_out, np.maximum(t1, t2))
    return t_out - t_in > 1e-12


def expected_log_odds(shape, corner, res, scans, max_range_m=10.0, prob_hit=0.7, prob_miss=0.4, clamp_min=0.12,
                      clamp_max=0.97) -> np.ndarray:
    """Reference map by brute force: per scan, endpoints discretized and deduplicated, every voxel box the segment
    origin -> endpoint-voxel centre overlaps is free except endpoint voxels (occupied wins); clamped log-odds,
    NaN = unknown. Independent of the DDA (slab tests on every voxel)."""
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing='ij'), axis=-1).reshape(-1, 3)
    lo = corner + idx * res
    hi = lo + res
    lo_g = np.full(len(idx), np.nan)
    for points, origin in scans:
        pts = points[np.isfinite(points).all(axis=1)]
        keys = np.unique(np.floor((pts - corner) / res).astype(np.int64), axis=0)
        hit = np.zeros(len(idx), bool)
        free = np.zeros(len(idx), bool)
        for k in keys:
            c = corner + (k + 0.5) * res
            assert np.linalg.norm(c - origin) <= max_range_m
            if ((k >= 0) & (k < shape)).all():
                hit[np.ravel_multi_index(tuple(k), shape)] = True
            seg = segment_hits_boxes(np.asarray(origin, float), c, lo, hi)
            seg &= ~(idx == k).all(axis=1)  # the endpoint voxel itself is never carved by its own ray
            free |= seg
        free &= ~hit
        upd = np.where(hit, logit(prob_hit), np.where(free, logit(prob_miss), 0.0))
        touched = hit | free
        base = np.where(np.isnan(lo_g), 0.0, lo_g)
        new = np.clip(base + upd, logit(clamp_min), logit(clamp_max))
        lo_g = np.where(touched, new, lo_g)
    return lo_g.reshape(shape)


def states_from_log_odds(lo: np.ndarray) -> np.ndarray:
    return np.where(np.isnan(lo), -1, np.where(lo >= 0.0, 1, 0)).astype(np.int8)


def target_lattice(half_extent_m: float, n: int) -> np.ndarray:
    """n x n aim points on the plane z = 0 (the 'pixels' of a synthetic camera)."""
    g = np.linspace(-half_extent_m, half_extent_m, n)
    X, Y = np.meshgrid(g, g)
    return np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
