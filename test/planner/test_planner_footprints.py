"""Target footprints: stable poses x 8 rotations, projected convex hulls, weights, grid kernels."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import trimesh

from avplug_nodes.core.stable_poses import _static_drop_poses, collision_com
from avplug_nodes.core.stable_poses import stable_poses as drop_model_poses
from avplug_nodes.core.target_footprints import compute_footprints, footprint_kernel, stable_poses
from planner_fakes import bulb_mesh


def test_planner_footprints_cover_poses_times_eight_rotations_with_unit_total_weight():
    fps = compute_footprints(bulb_mesh(), num_rotations=8, max_poses=4)
    assert len(fps) % 8 == 0 and 8 <= len(fps) <= 32
    assert sum(f.weight for f in fps) == pytest.approx(1.0)
    rots = sorted({round(f.rotation_deg, 6) for f in fps})
    assert rots == pytest.approx([0, 45, 90, 135, 180, 225, 270, 315])
    for f in fps:
        ext = np.ptp(f.polygon_xy_m, axis=0)
        # the bulb is 60 mm wide and ~100 mm long: every footprint lies between those
        assert 0.055 <= ext.min() and ext.max() <= 0.11


def test_planner_footprint_of_a_box_rotates_about_its_reference_point():
    box = trimesh.creation.box(extents=(0.10, 0.04, 0.02))  # lies flat: the 10 x 4 cm face down is most probable
    fps = compute_footprints(box, num_rotations=8, max_poses=1)
    assert len(fps) == 8
    f0, f2 = fps[0], fps[2]  # 0 and 90 deg
    np.testing.assert_allclose(np.sort(np.ptp(f0.polygon_xy_m, axis=0)), [0.04, 0.10], atol=1e-9)
    np.testing.assert_allclose(np.ptp(f2.polygon_xy_m, axis=0), np.ptp(f0.polygon_xy_m, axis=0)[::-1], atol=1e-9)
    np.testing.assert_allclose(f0.polygon_xy_m.mean(axis=0), 0.0, atol=1e-9)  # centred on the com's projection


def test_planner_static_stable_pose_fallback_gives_a_probability_per_face():
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    T, p = _static_drop_poses(box.convex_hull, collision_com(box))
    assert len(T) == 6
    np.testing.assert_allclose(p, 1.0 / 6.0, atol=1e-6)
    for t in T:  # each puts one face flat (its normal straight down)
        z = np.asarray(box.vertices) @ t[:3, :3].T
        assert np.sum(np.isclose(z[:, 2], z[:, 2].min(), atol=1e-9)) == 4
    Ts, ps = stable_poses(bulb_mesh(), max_poses=8)
    assert 1 <= len(Ts) <= 8 and ps.sum() == pytest.approx(1.0)


def test_planner_poses_are_the_drop_model_poses_with_the_com_above_the_origin():
    mesh = bulb_mesh()
    drop = drop_model_poses(mesh)
    Ts, _ = stable_poses(mesh, max_poses=8)
    com = collision_com(mesh)
    hull = np.asarray(mesh.convex_hull.vertices)
    for T in Ts:  # every planner pose is one of the drop model's (a merged group's representative), unchanged
        assert np.min(np.abs(drop.transforms - T).reshape(len(drop.transforms), -1).max(axis=1)) < 1e-12
        np.testing.assert_allclose((T[:3, :3] @ com + T[:3, 3])[:2], 0.0, atol=1e-12)
        assert (hull @ T[:3, :3].T + T[:3, 3])[:, 2].min() == pytest.approx(0.0, abs=1e-12)


def test_planner_footprint_kernel_rasterizes_the_polygon_around_the_anchor():
    square = np.array([[-0.02, -0.02], [0.02, -0.02], [0.02, 0.02], [-0.02, 0.02]])
    k, (ax, ay) = footprint_kernel(square, 0.01)
    assert k[ay, ax] == 1
    assert k.sum() == 25  # cells -2..2 in both axes
    # dilating one known cell by the kernel marks the 5 x 5 positions whose footprint would overlap it
    known = np.zeros((11, 11), dtype=np.uint8)
    known[5, 5] = 1
    out = cv2.dilate(known, k, anchor=(ax, ay))
    assert out.sum() == 25 and out[3:8, 3:8].all()
    # an asymmetric footprint: the reflection (Minkowski sum with -F) is what cv2.dilate computes
    bar = np.array([[0.0, -0.001], [0.03, -0.001], [0.03, 0.001], [0.0, 0.001]])  # extends to +x only
    kb, anchor = footprint_kernel(bar, 0.01)
    out = cv2.dilate(known, kb, anchor=anchor)
    # the bar placed at x covers x .. x+3 cells: it overlaps cell 5 from positions 2..5
    assert out[5].nonzero()[0].tolist() == [2, 3, 4, 5]


def test_planner_stable_poses_are_cached_on_disk_and_a_bad_file_is_recomputed(tmp_path, monkeypatch):
    """The drop model's raw poses: computed once and written to ``$AVPLUG_CACHE_DIR/stable_poses``; a new process
    (memory cleared) loads them without computing, equal to the bit; a corrupt or foreign file is recomputed and
    rewritten."""
    from avplug_nodes.core import stable_poses as sp

    monkeypatch.setenv('AVPLUG_CACHE_DIR', str(tmp_path))
    sp._RAW_CACHE.clear()
    mesh = trimesh.creation.cylinder(radius=0.02, height=0.09, sections=17)  # a mesh no other test caches
    computed = sp.raw_drop_poses(mesh)
    files = list((tmp_path / 'stable_poses').glob('*.npz'))
    assert len(files) == 1 and not list((tmp_path / 'stable_poses').glob('*.tmp'))
    assert not computed[0].flags.writeable

    def no_compute(_mesh):
        raise AssertionError('computed although the cache file is valid')

    sp._RAW_CACHE.clear()
    monkeypatch.setattr(sp, '_compute_drop_model_poses', no_compute)
    loaded = sp.raw_drop_poses(mesh)
    assert all(np.array_equal(a, b) for a, b in zip(loaded, computed))
    np.testing.assert_array_equal(sp.stable_poses(mesh).transforms, drop_model_poses(mesh).transforms)
    monkeypatch.undo()
    monkeypatch.setenv('AVPLUG_CACHE_DIR', str(tmp_path))
    for bad in (b'not a zip file', None):
        if bad is None:  # a valid file of another mesh under this key
            other = dict(np.load(files[0]))
            other['key'] = np.array('another key')
            np.savez(files[0], **other)
        else:
            files[0].write_bytes(bad)
        sp._RAW_CACHE.clear()
        again = sp.raw_drop_poses(mesh)
        assert all(np.array_equal(a, b) for a, b in zip(again, computed))
        assert str(np.load(files[0])['key']) == sp._cache_key(mesh)  # rewritten
