"""OctomapOccupancyMap (octomap-python) runs the same interface and agrees with the dense backend."""
from __future__ import annotations

import numpy as np
import pytest

from avplug_nodes.core.occupancy_map import OccupancyMap
from avplug_nodes.core.octomap_map import OctomapOccupancyMap
from mapper_scenes import cast_scene, target_lattice


def random_boxes(rng: np.random.Generator, n: int):
    boxes = []
    for _ in range(n):
        c = rng.uniform(-0.15, 0.15, size=2)
        half = rng.uniform(0.02, 0.06, size=2)
        h = rng.uniform(0.03, 0.15)
        boxes.append((np.array([c[0] - half[0], c[1] - half[1], 0.0]), np.array([c[0] + half[0], c[1] + half[1], h])))
    return boxes


def camera_origins():
    return [np.array([0.02, -0.01, 0.55]), np.array([0.35, 0.1, 0.4]), np.array([-0.2, -0.3, 0.45])]


def test_backends_agree_on_99_percent_of_workspace_voxels():
    rng = np.random.default_rng(11)
    boxes = random_boxes(rng, 5)
    dense, octo = OccupancyMap(), OctomapOccupancyMap()
    for o in camera_origins():
        pts = cast_scene(o, target_lattice(0.35, 200), boxes)
        pts += rng.normal(scale=0.001, size=pts.shape)  # depth noise: voxels from both sides of a face
        pts = pts.astype(np.float32)
        dense.insert_scan(pts, o)
        octo.insert_scan(pts, o)
    a, b = dense.to_states(), octo.to_states()
    assert a.shape == b.shape == dense.shape
    agree = float((a == b).mean())
    assert agree >= 0.99, f'backends agree on {agree:.4%} of voxels'
    # both maps learned something of every state
    for s in (-1, 0, 1):
        assert (a == s).sum() > 100 and (b == s).sum() > 100
    sa, sb = dense.support_plane_slice(), octo.support_plane_slice()
    assert (sa.states == sb.states).mean() >= 0.99
    np.testing.assert_allclose(sa.origin_xy, sb.origin_xy)


def test_octomap_interface_and_semantics():
    m = OctomapOccupancyMap(bounds_min_m=(-0.11, -0.11, -0.03), bounds_max_m=(0.11, 0.11, 0.25), resolution_m=0.02)
    assert m.shape == (11, 11, 14) and m.resolution_m == 0.02
    m.insert_scan(np.zeros((0, 3)), [0, 0, 0.3])
    m.insert_scan(np.array([[np.nan, 0, 0]]), [0, 0, 0.3])
    assert m.counts()['unknown'] == int(np.prod(m.shape))
    box = (np.array([-0.04, -0.04, 0.0]), np.array([0.04, 0.04, 0.08]))
    o = np.array([0.0123, -0.0071, 0.4537])
    m.insert_scan(cast_scene(o, target_lattice(0.16, 61), [box]), o)
    st = m.states(np.array([[0.0, 0.0, 0.08], [0.0, 0.0, 0.04], [0.0, 0.0, 0.2], [0.0, 0.0, 0.0], [1.0, 0, 0]]))
    assert st.tolist() == [1, -1, 0, -1, -1]
    r = m.raycast(np.array([[0.0, 0.0, 0.2]]), np.array([[0.0, 0.0, -1.0]]), 1.0)
    assert r.hit[0] and r.hit_distance_m[0] == pytest.approx(0.11, abs=1e-9)
    assert m.voxel_count > 0 and m.memory_bytes > 0
    assert set(np.unique(m.support_plane_slice().states).tolist()) <= {-1, 1}
    m.reset()
    assert (m.to_states() == -1).all()
