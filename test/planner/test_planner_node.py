"""The view_planner node answers GetPlan from another process (avplug and gridsearch), waits for the inputs of the
requested stamp, answers the recovery case with an empty path, resets, and drops malformed maps with one warning."""
from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from nav_msgs.srv import GetPlan
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from avplug_nodes.core.types import views_from_pairs
from avplug_msgs_py import names, plan_msgs, voxel_grid
from avplug_msgs_py.point_cloud2 import xyz_to_cloud
from avplug_msgs_py.qos import LATCHED_QOS, qos_for_topic
from avplug_msgs_py.status import string_msg_to_json
from avplug_nodes.core.sphere import SCENE_SPHERES, View
from planner_fakes import GridBuilder, bulb_mesh

pytestmark = pytest.mark.integration

DISCOVERY_S = 30.0  # generous: 8 engineers share 2 cores
ANSWER_S = 60.0  # includes the numba compile of the map's ray caster in the node (seconds when the cache is cold)


class _Client:
    def __init__(self, ros):
        self.ros = ros
        n = ros.node
        self.map_pub = n.create_publisher(voxel_grid.MESSAGE_TYPE, names.VOXEL_MAP_TOPIC,
                                          qos_for_topic(names.VOXEL_MAP_TOPIC))
        self.points_pub = n.create_publisher(PointCloud2, names.TARGET_POINTS_TOPIC,
                                             qos_for_topic(names.TARGET_POINTS_TOPIC))
        self.plan_cli = n.create_client(GetPlan, names.PLAN_VIEW_SERVICE)
        self.reset_cli = n.create_client(Trigger, names.PLANNER_RESET_SERVICE)
        self.status: list[dict] = []
        self.chosen: list[PoseStamped] = []
        n.create_subscription(String, names.PLANNER_STATUS_TOPIC,
                              lambda m: self.status.append(string_msg_to_json(m)), LATCHED_QOS)
        n.create_subscription(PoseStamped, names.CHOSEN_VIEW_TOPIC, self.chosen.append,
                              qos_for_topic(names.CHOSEN_VIEW_TOPIC))
        self.points_msg = None
        # target points travel best effort: republish until the planner has planned on them
        n.create_timer(0.2, self._republish)

    def _republish(self):
        if self.points_msg is not None:
            self.points_pub.publish(self.points_msg)

    def send_inputs(self, states_builder: GridBuilder, points: np.ndarray, stamp_ns: int):
        g = states_builder
        self.map_pub.publish(voxel_grid.voxel_grid_to_cloud(g.states, g.corner, g.res, stamp_ns))
        self.points_msg = xyz_to_cloud(np.asarray(points, dtype=np.float32).reshape(-1, 3), names.WORLD_FRAME,
                                       stamp_ns)
        self._republish()

    def wait_for_planner(self, inputs: bool = True):
        ok = self.ros.spin_until(lambda: self.plan_cli.service_is_ready() and (not inputs or (
            self.map_pub.get_subscription_count() > 0 and self.points_pub.get_subscription_count() > 0)),
            DISCOVERY_S)
        assert ok, 'view_planner did not come up (service / subscriptions not discovered)'

    def plan(self, view: View, stamp_ns: int):
        n_status = len(self.status)
        resp = self.ros.call_service(self.plan_cli, plan_msgs.make_plan_request(view, stamp_ns), ANSWER_S)
        assert self.ros.spin_until(lambda: len(self.status) > n_status, DISCOVERY_S), 'no planner status'
        return resp, self.status[-1]


def _mesh_file(tmp_path):
    path = tmp_path / 'bulb.stl'
    bulb_mesh().export(str(path))
    return str(path)


def test_planner_node_avplug_answers_from_another_process(ros_node, node_processes, tmp_path):
    proc = node_processes.start('view_planner', ros_args=[
        '-p', 'policy:=avplug', '-p', 'scene:=tabletop', '-p', f'target_mesh_path:={_mesh_file(tmp_path)}',
        '-p', 'wait_timeout_s:=3.0', '-p', 'seed:=3',
        # the grasp planner's sensor settings (as the launchers give both nodes): the gain judges with them
        '-p', 'depth_noise_base_m:=0.0012', '-p', 'depth_noise_quad_m_per_m2:=0.0019', '-p', 'sensor_near_m:=0.35'])
    client = _Client(ros_node)
    client.wait_for_planner()
    assert proc.wait_for_log('depth noise 1.2 mm + 1.9 mm/m^2', DISCOVERY_S)
    sphere = SCENE_SPHERES['tabletop']
    current = View.from_arrays(sphere.position(40.0, -30.0))

    # 1. an unknown worksurface: a ranked, non-empty plan of views on V looking at the worksurface
    client.send_inputs(GridBuilder(), np.zeros((0, 3)), 1_000)
    resp, status = client.plan(current, 1_000)
    views = views_from_pairs(plan_msgs.path_to_view_pairs(resp.plan))
    assert len(views) > 0 and status['status'] == 'ok'
    assert resp.plan.header.frame_id == names.WORLD_FRAME
    assert resp.plan.header.stamp.nanosec == 1_000
    assert status['stamp_ns'] == 1_000 and len(status['gains']) == len(views)
    assert all(0.0 < g <= 1.0 for g in status['gains'])
    for v in views:
        assert sphere.contains(v.p[None, :])[0]
        assert np.linalg.norm(v.p) == pytest.approx(sphere.radius_m, abs=1e-6)
        assert sphere.on_worksurface(v.c[None, :])[0]
    assert ros_node.spin_until(lambda: len(client.chosen) > 0, DISCOVERY_S)
    chosen = View.from_pose(plan_msgs.path_to_poses(plan_msgs.views_to_path([views[0]], 0))[0])
    np.testing.assert_allclose(chosen.p, views[0].p, atol=1e-6)

    # 1b. the arm refused the best view (the executive's note_refused): the next plan does not offer it again
    refused_cli = ros_node.node.create_client(GetPlan, names.PLANNER_NOTE_REFUSED_SERVICE)
    resp = ros_node.call_service(refused_cli, plan_msgs.make_refused_view_request(views[0]), ANSWER_S,
                                 wait_for_service_s=DISCOVERY_S)
    assert resp.plan.header.frame_id == names.WORLD_FRAME and len(resp.plan.poses) == 0
    assert proc.wait_for_log('refused view noted', DISCOVERY_S)
    resp, status = client.plan(current, 1_000)
    again = views_from_pairs(plan_msgs.path_to_view_pairs(resp.plan))
    assert status['status'] == 'ok' and len(again) > 0
    from avplug_nodes.core.sphere import REFUSED_VIEW_ANGLE_DEG, VisitedViews

    near_refused = VisitedViews(REFUSED_VIEW_ANGLE_DEG)
    near_refused.add(views[0])
    assert not near_refused.mask(np.array([v.p for v in again]), np.array([v.c for v in again])).any()
    bad_refusal = plan_msgs.make_refused_view_request(views[0])
    bad_refusal.goal.header.frame_id = 'map'
    resp = ros_node.call_service(refused_cli, bad_refusal, ANSWER_S)
    assert resp.plan.header.frame_id.startswith('refused:')
    assert proc.wait_for_log('dropped a malformed view', DISCOVERY_S)

    # 2. a malformed map: one warning, dropped, the node keeps answering
    bad = PointCloud2()
    bad.header.frame_id = names.WORLD_FRAME
    client.map_pub.publish(bad)
    assert proc.wait_for_log('dropped a malformed map', DISCOVERY_S)

    # 3. everything known: the recovery answer is an empty path with status zero_gain
    client.send_inputs(GridBuilder(fill=0).plane(1), np.zeros((0, 3)), 2_000)
    resp, status = client.plan(current, 2_000)
    assert len(resp.plan.poses) == 0 and status['status'] == 'zero_gain'
    assert proc.log_text().count('dropped a malformed map') == 1

    # 4. a stamp whose inputs never come: an empty path after the bounded wait, and the reason
    resp, status = client.plan(current, 10_000)
    assert len(resp.plan.poses) == 0 and status['status'] == 'timeout'
    assert '10000' in status['reason']
    assert proc.alive()


def test_planner_node_gridsearch_raster_and_reset(ros_node, node_processes):
    node_processes.start('view_planner', ros_args=['-p', 'policy:=gridsearch', '-p', 'scene:=counter'])
    client = _Client(ros_node)
    client.wait_for_planner(inputs=False)
    sphere = SCENE_SPHERES['counter']
    start = View.from_arrays(sphere.position(70.0, 80.0))
    seq = []
    for _ in range(3):
        resp, status = client.plan(start if not seq else seq[-1], 0)
        assert status['status'] == 'ok' and len(resp.plan.poses) == 1
        seq.append(views_from_pairs(plan_msgs.path_to_view_pairs(resp.plan))[0])
    ang = [tuple(np.round(v.angles_deg(), 6)) for v in seq]
    assert ang == [(70.0, 85.0), (70.0, 90.0), (65.0, 90.0)]
    assert all(np.allclose(v.c, 0.0) for v in seq)
    reset = ros_node.call_service(client.reset_cli, Trigger.Request(), ANSWER_S)
    assert reset.success
    resp, _ = client.plan(start, 0)
    again = views_from_pairs(plan_msgs.path_to_view_pairs(resp.plan))[0]
    np.testing.assert_allclose(again.p, seq[0].p, atol=1e-6)


def test_planner_node_bad_parameter_exits_nonzero_with_one_line_reason(node_processes):
    proc = node_processes.start('view_planner', ros_args=['-p', 'policy:=bogus'])
    proc.proc.wait(timeout=ANSWER_S)
    assert proc.proc.returncode == 2
    lines = [ln for ln in proc.log_text().splitlines() if ln.strip()]
    assert lines == ["view_planner: parameter policy: expected one of avplug, gridsearch, random, nbv, got 'bogus'"]
