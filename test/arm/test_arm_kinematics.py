"""FetchArm: FK against the FACTS chain, IK accuracy and limits on the seed's views, refusal of unreachable poses."""
import numpy as np
import pytest

from avplug_nodes.core.sphere import SCENE_SPHERES, View
from sim_bridge.arm import (DEFAULT_BASE_POSE_WORLD, JOINT_LOWER, JOINT_NAMES, JOINT_UPPER, FetchArm, reachability,
                            rotation_log)


@pytest.fixture(scope='module')
def arm():
    return FetchArm()


def test_arm_joint_names_are_the_fetch_urdf_names(arm):
    assert arm.joint_names == ('torso_lift_joint', 'shoulder_pan_joint', 'shoulder_lift_joint', 'upperarm_roll_joint',
                               'elbow_flex_joint', 'forearm_roll_joint', 'wrist_flex_joint', 'wrist_roll_joint')
    assert len(JOINT_NAMES) == 8


def test_arm_straight_reach_matches_facts(arm):
    fk = arm.forward_kinematics(np.zeros(8))
    reach = np.linalg.norm(fk['gripper_link'][:3, 3] - fk['shoulder_lift_link'][:3, 3])
    assert reach == pytest.approx(0.97845, abs=1e-9)


def test_arm_shoulder_pan_height_spans_facts_range(arm):
    base_z = DEFAULT_BASE_POSE_WORLD[2, 3]
    low = arm.forward_kinematics(np.zeros(8))['shoulder_pan_link'][2, 3] - base_z
    q = np.zeros(8)
    q[0] = JOINT_UPPER[0]
    high = arm.forward_kinematics(q)['shoulder_pan_link'][2, 3] - base_z
    assert low == pytest.approx(0.37743 + 0.34858, abs=1e-9)
    assert high == pytest.approx(0.37743 + 0.34858 + 0.38615, abs=1e-9)  # 0.726 ... 1.112 m of FACTS.md


def test_arm_joint_axes_follow_facts(arm):
    """Shoulder lift is about y: +0.5 rad tilts the straight arm down by 0.5 rad in the base frame."""
    q = np.zeros(8)
    q[2] = 0.5
    fk = arm.forward_kinematics(q)
    T_base = np.linalg.inv(DEFAULT_BASE_POSE_WORLD)
    d = T_base[:3, :3] @ (fk['gripper_link'][:3, 3] - fk['shoulder_lift_link'][:3, 3])
    assert d[1] == pytest.approx(0.0, abs=1e-12)
    assert np.arctan2(-d[2], d[0]) == pytest.approx(0.5, abs=1e-12)
    # camera optical +z is the gripper's +x (the approach axis)
    assert np.allclose(fk['wrist_camera_optical_frame'][:3, 2], fk['gripper_link'][:3, 0])


def test_arm_rotation_log_matches_angle_axis():
    rng = np.random.default_rng(3)
    axes = rng.normal(size=(200, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(0.0, np.pi, 200)
    angles[:3] = [0.0, 1e-9, np.pi - 1e-9]
    K = np.zeros((200, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axes[:, 2], axes[:, 1], -axes[:, 0]
    K -= np.transpose(K, (0, 2, 1))
    R = np.eye(3) + np.sin(angles)[:, None, None] * K + (1 - np.cos(angles))[:, None, None] * K @ K
    got = rotation_log(R)
    assert np.allclose(np.linalg.norm(got, axis=1), angles, atol=1e-7)
    far = angles > 1e-6
    assert np.allclose(got[far] / angles[far, None], axes[far], atol=1e-6)


@pytest.mark.parametrize('scene,theta_deg,phi_deg', [
    ('tabletop', 0.0, 0.0), ('tabletop', 30.0, 45.0), ('tabletop', 45.0, -60.0), ('tabletop', 20.0, 90.0),
    ('counter', 55.0, 30.0), ('counter', 70.0, -45.0),
    ('physical_counter', 45.0, 0.0), ('physical_counter', 60.0, 40.0),
])
def test_arm_ik_reaches_sample_views(arm, scene, theta_deg, phi_deg):
    sphere = SCENE_SPHERES[scene]
    view = View.from_arrays(sphere.position(theta_deg, phi_deg))
    res = arm.solve_view(view)
    assert res.ok, res.reason
    assert res.joint_positions.shape == (8,)
    assert arm.within_limits(res.joint_positions)
    assert np.all(res.joint_positions >= JOINT_LOWER) and np.all(res.joint_positions <= JOINT_UPPER)
    T = arm.camera_pose(res.joint_positions)
    target = view.pose()
    assert np.linalg.norm(T[:3, 3] - target[:3, 3]) < 1e-3
    assert np.degrees(np.linalg.norm(rotation_log(target[:3, :3] @ T[:3, :3].T))) < 0.5
    assert res.position_error_m < 1e-3 and res.orientation_error_deg < 0.5


def test_arm_ik_prefers_the_solution_near_the_seed(arm):
    sphere = SCENE_SPHERES['tabletop']
    first = arm.solve_view(View.from_arrays(sphere.position(30.0, 10.0)))
    second = arm.solve_view(View.from_arrays(sphere.position(32.0, 12.0)), seed_joints=first.joint_positions)
    assert first.ok and second.ok
    # a 2-degree move on V is a small joint motion, not a jump to another IK branch
    assert np.max(np.abs(second.joint_positions - first.joint_positions)) < 0.3


def test_arm_ik_is_deterministic(arm):
    view = View.from_arrays(SCENE_SPHERES['tabletop'].position(40.0, -30.0))
    a, b = arm.solve_view(view), FetchArm().solve_view(view)
    assert np.array_equal(a.joint_positions, b.joint_positions)


def test_arm_refuses_a_pose_two_metres_away(arm):
    T = View.from_arrays((-2.0, 0.0, 0.3)).pose()
    res = arm.solve_camera_pose(T)
    assert not res.ok
    assert 'unreachable' in res.reason and 'reach' in res.reason
    assert arm.within_limits(res.joint_positions)


def test_arm_refuses_a_pose_in_reach_but_outside_the_joint_space(arm):
    """Within the reach sphere, but the camera hangs right above the robot looking away from it (a low tabletop view
    at phi = 0): IK gives up with its residual in the reason instead of returning a wrong pose."""
    view = View.from_arrays(SCENE_SPHERES['tabletop'].position(80.0, 0.0))
    res = arm.solve_view(view)
    assert not res.ok
    assert 'no IK solution' in res.reason
    assert res.position_error_m > 1e-3 or res.orientation_error_deg > 0.5
    assert arm.within_limits(res.joint_positions)


def test_arm_rejects_malformed_poses(arm):
    assert 'invalid' in arm.solve_camera_pose(np.full((4, 4), np.nan)).reason
    bad = np.eye(4)
    bad[:3, :3] *= 2.0
    assert 'orthonormal' in arm.solve_camera_pose(bad).reason


def test_arm_reachability_of_the_seed_spheres(arm, capsys):
    """Coverage over a theta/phi grid of each scene's V, printed (run with -s to see the table)."""
    fractions = {}
    for name, sphere in SCENE_SPHERES.items():
        r = reachability(sphere, arm, theta_step_deg=10.0, phi_step_deg=15.0)
        fractions[name] = r['reachable_fraction']
        with capsys.disabled():
            print(f'\n{name}: {100 * r["reachable_fraction"]:.1f} % of {r["num_views"]} views reachable '
                  f'(rows theta {r["theta_deg"][0]:.0f}..{r["theta_deg"][-1]:.0f} deg, '
                  f'columns phi {r["phi_deg"][0]:.0f}..{r["phi_deg"][-1]:.0f} deg)')
            for th, row in zip(r['theta_deg'], r['reachable']):
                print(f'  {th:5.1f} ' + ''.join('#' if x else '.' for x in row))
    # the seed's physical Fetch counter is the arm's home ground; the simulated spheres are mostly reachable
    assert fractions['physical_counter'] > 0.85
    assert fractions['tabletop'] > 0.6
    assert fractions['counter'] > 0.4


def test_arm_jacobian_cross_product_is_numpys_bit_for_bit():
    """The IK's row-wise cross product (``arm._cross3``, numpy's own arithmetic without its axis handling) gives
    np.cross's bits, so solutions are those of the code that used np.cross."""
    from sim_bridge.arm import _cross3

    rng = np.random.default_rng(8)
    a, b = rng.normal(size=(500, 3)), rng.normal(size=(500, 3)) * 10.0 ** rng.integers(-6, 6, (500, 1))
    assert np.array_equal(_cross3(a, b), np.cross(a, b))
