"""SimWorld: moves on V, refusals, the counter's cabinet, initial-view rejection sampling, the fetch arm mode."""
import numpy as np
import pytest

from avplug_nodes.core.sphere import SCENE_SPHERES, View, look_at_pose
from sim_bridge.scene import SceneConfig
from sim_bridge.world import FLOATING_JOINT_NAMES, SimWorld


@pytest.fixture(scope='module')
def tabletop():
    w = SimWorld(SceneConfig('tabletop', 1, 0))
    yield w
    w.close()


def test_sim_world_interface(tabletop):
    w = tabletop
    assert w.sphere is SCENE_SPHERES['tabletop']
    assert w.intrinsics.width == 640 and w.intrinsics.height == 480
    assert len(w.object_names) == 10 and set(w.object_poses()) == set(w.object_names)
    assert w.target_mesh.is_watertight and abs(w.target_mesh.bounds[0, 2]) < 1e-9
    f = w.render()
    assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.uint8
    assert np.allclose(f.T_world_camera, w.current_view.pose())
    assert w.render().stamp_ns > f.stamp_ns  # every frame gets a new stamp


def test_sim_move_on_v_and_refusals(tabletop):
    w = tabletop
    v = View.from_arrays(w.sphere.position(35.0, -20.0), (0.05, 0.02, 0.0))
    r = w.move_to(v)
    assert r.ok and r.reason == '' and w.current_view == v
    names, q = w.joint_state()
    assert names == FLOATING_JOINT_NAMES and np.allclose(q, [*v.position, 0.05, 0.02])
    for bad, why in [(View.from_arrays(w.sphere.position(88.0, 0.0)), 'off V'),
                     (View.from_arrays(w.sphere.position(30.0, 120.0)), 'off V'),
                     (View.from_arrays(0.9 * w.sphere.position(30.0, 0.0)), 'off V'),
                     (View.from_arrays(w.sphere.position(30.0, 0.0), (0.3, 0.0, 0.0)), 'worksurface')]:
        r = w.move_to(bad)
        assert not r.ok and why in r.reason
        assert w.current_view == v  # a refused move does not move


def test_sim_counter_cabinet_blocks_a_top_down_view():
    c = SimWorld(SceneConfig('counter', 1, 0))
    t = SimWorld(SceneConfig('tabletop', 1, 0))
    try:
        top_down = View.from_pose(look_at_pose([0.0, 0.0, 0.6], [0.0, 0.0, 0.0]))
        free = t.render(top_down)
        blocked = c.render(top_down)
        assert np.isfinite(free.depth_m).mean() > 0.5  # the tabletop's worksurface is seen
        # under the cabinet nothing of the worksurface (0.4 - 0.6 m away) is seen: the cabinet body fills the view
        assert not np.any(np.isfinite(blocked.depth_m) & (blocked.depth_m > 0.3))
        assert not blocked.target_mask_gt.any()
        assert 'off V' in c.check_view(top_down)
        assert not c.move_to(top_down).ok
        # a counter view on V (theta 55..85) sees the worksurface under the cabinet
        side = View.from_arrays(c.sphere.position(60.0, 0.0))
        assert c.move_to(side).ok
        d = c.render(side).depth_m
        assert np.isfinite(d).mean() > 0.5
    finally:
        c.close()
        t.close()


def test_sim_sample_initial_view_rejects_graspable_views(tabletop):
    w = tabletop
    calls = []

    def visible_is_graspable(frame):
        calls.append(int(frame.target_mask_gt.sum()))
        return calls[-1] > 0

    v = w.sample_initial_view(visible_is_graspable, np.random.default_rng(5))
    assert w.check_view(v) == ''
    assert w.render(v).target_mask_gt.sum() == 0
    assert calls[-1] == 0
    v2 = w.sample_initial_view(visible_is_graspable, np.random.default_rng(5))
    assert v2 == v  # deterministic for a given generator state
    with pytest.raises(RuntimeError, match='no non-graspable'):
        w.sample_initial_view(lambda f: True, np.random.default_rng(0), max_tries=5)


def test_sim_sample_initial_view_next_frame_there_is_the_frame_it_judged():
    """With realistic (noisy) sensing, the frame the episode starts from at the sampled view is the very frame the
    sampler judged non-graspable (the depth-noise stream is rewound), not another noise draw that a grasp planner
    could answer differently."""
    w = SimWorld(SceneConfig('tabletop', 1, 3, sensing='realistic'))
    judged = []

    def never_graspable_after_three(frame):
        judged.append(frame)
        return len(judged) < 3

    v = w.sample_initial_view(never_graspable_after_three, np.random.default_rng(5))
    assert w.move_to(v).ok
    again = w.render(v)
    np.testing.assert_array_equal(again.depth_m, judged[-1].depth_m)
    np.testing.assert_array_equal(again.rgb, judged[-1].rgb)
    assert not np.array_equal(w.render(v).depth_m, again.depth_m, equal_nan=True)  # later frames: new noise


def test_sim_fetch_mode_reaches_and_refuses():
    w = SimWorld(SceneConfig('tabletop', 1, 0, arm_mode='fetch'))
    try:
        ok = w.move_to(View.from_arrays(w.sphere.position(30.0, 10.0)))
        assert ok.ok and ok.joint_positions is not None and len(ok.joint_positions) == 8
        names, q = w.joint_state()
        assert 'shoulder_pan_joint' in names and np.allclose(q, ok.joint_positions)
        far = w.move_to(View.from_arrays(w.sphere.position(85.0, 90.0), (0.0, -0.2, 0.0)))
        assert not far.ok and far.reason.startswith('unreachable')
    finally:
        w.close()
