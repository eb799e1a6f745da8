"""arm_executive as a process against a scripted fake graph (sim, mapper, detector, planners) in the test's node."""
from __future__ import annotations

import json

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetPlan
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from avplug_msgs_py import grasp_msgs, names, plan_msgs, sim_msgs
from avplug_msgs_py.point_cloud2 import xyz_to_cloud
from avplug_msgs_py.pose import matrix_to_pose_stamped
from avplug_msgs_py.qos import LATCHED_QOS, RELIABLE_QOS, SENSOR_DATA_QOS, qos_for_topic
from avplug_msgs_py.stamps import ns_to_stamp
from avplug_msgs_py.status import json_to_string_msg
from avplug_nodes.core.sphere import SCENE_SPHERES, View, geodesic_distance
from avplug_nodes.core.types import GraspPlanResult, SuctionGrasp

pytestmark = pytest.mark.integration
SPHERE = SCENE_SPHERES['tabletop']


class FakeGraph:
    """Every service and topic the executive uses. grasp_ok_after: the number of moves after which grasps are ok;
    plans: per plan call, a list of views (empty -> the given empty status)."""

    def __init__(self, node, grasp_ok_after: int, plans: list, empty_status: str = 'zero_gain',
                 refuse_first_move: bool = False, offer_note_refused: bool = True):
        self.node = node
        self.refused_views: list[View] = []
        self.grasp_ok_after = grasp_ok_after
        self.plans = list(plans)
        self.empty_status = empty_status
        self.refuse_first_move = refuse_first_move
        self.moves = 0
        self.recaptures = 0
        self.calls: list[str] = []
        self.stamp_ns = 1_000_000_000
        self.view = View.from_arrays(SPHERE.position(40.0, 10.0))
        self.pose_pub = node.create_publisher(PoseStamped, names.CAMERA_POSE_TOPIC, SENSOR_DATA_QOS)
        self.support_pub = node.create_publisher(OccupancyGrid, names.SUPPORT_PLANE_TOPIC, LATCHED_QOS)
        self.points_pub = node.create_publisher(PointCloud2, names.TARGET_POINTS_TOPIC,
                                                qos_for_topic(names.TARGET_POINTS_TOPIC))
        # the mapper's resolution parameter (the executive is pointed at this node with mapper_node:=<its name>)
        self.resolution_m = 0.01
        self.resolution_sets: list[float] = []
        self.plan_tolerances: list[float] = []
        node.declare_parameter('resolution_m', self.resolution_m)
        node.add_post_set_parameters_callback(self.on_params)
        self.status_pub = node.create_publisher(String, names.PLANNER_STATUS_TOPIC, LATCHED_QOS)
        self.time_pub = node.create_publisher(Float64, names.PLAN_TIME_TOPIC, RELIABLE_QOS)
        self.grasp_result_pub = node.create_publisher(String, names.SIM_GRASP_RESULT_TOPIC, LATCHED_QOS)
        node.create_service(Trigger, names.PLAN_GRASP_SERVICE, self.on_plan_grasp)
        node.create_service(GetPlan, names.PLAN_VIEW_SERVICE, self.on_plan_view)
        node.create_service(Trigger, names.PLANNER_RESET_SERVICE, self.on_trigger('planner_reset'))
        node.create_service(Trigger, names.MAP_RESET_SERVICE, self.on_trigger('map_reset'))
        node.create_service(GetPlan, names.SIM_MOVE_CAMERA_SERVICE, self.on_move)
        node.create_service(GetPlan, names.SIM_EXECUTE_GRASP_SERVICE, self.on_execute)
        if offer_note_refused:
            node.create_service(GetPlan, names.PLANNER_NOTE_REFUSED_SERVICE, self.on_note_refused)
        self.timer = node.create_timer(0.2, self.publish_frame)  # idle-rate republication, same stamp

    def publish_frame(self) -> None:
        self.pose_pub.publish(matrix_to_pose_stamped(self.view.pose(), names.WORLD_FRAME, self.stamp_ns))

    def on_params(self, params) -> None:
        for p in params:
            if p.name == 'resolution_m':
                self.resolution_m = float(p.value)
                self.resolution_sets.append(self.resolution_m)
                self.publish_support()  # the rebuilt map, same stamp

    def publish_support(self) -> None:
        grid = OccupancyGrid()
        grid.header.stamp = ns_to_stamp(self.stamp_ns)
        grid.header.frame_id = names.WORLD_FRAME
        grid.info.resolution = self.resolution_m
        self.support_pub.publish(grid)

    def new_frame(self) -> None:
        self.stamp_ns += 1_000_000
        self.publish_frame()
        self.publish_support()
        self.points_pub.publish(xyz_to_cloud(np.array([[0.0, 0.0, 0.03]], dtype=np.float32), names.WORLD_FRAME,
                                             self.stamp_ns))

    def on_trigger(self, name):
        def cb(req, resp):
            self.calls.append(name)
            resp.success = True
            return resp
        return cb

    def on_plan_grasp(self, req, resp):
        self.calls.append('plan_grasp')
        ok = self.moves >= self.grasp_ok_after
        grasp = SuctionGrasp(np.array([0.0, 0.0, 0.03]), np.array([0.0, 0.0, -1.0]), 0.9 if ok else 0.2, True)
        result = GraspPlanResult('ok' if ok else 'no_grasp', best=grasp, rejections={} if ok else {'quality': 3},
                                 num_candidates=3)
        return grasp_msgs.grasp_result_to_trigger_response(result, self.stamp_ns, 5.0, response=resp)

    def on_plan_view(self, req, resp):
        self.calls.append('plan_view')
        self.plan_tolerances.append(float(req.tolerance))
        views = self.plans.pop(0) if self.plans else []
        resp.plan = plan_msgs.views_to_path(views, self.stamp_ns)
        status = 'ok' if views else self.empty_status
        self.time_pub.publish(Float64(data=7.0))
        self.status_pub.publish(json_to_string_msg(plan_msgs.plan_status(
            status, 'avplug', self.stamp_ns, gains=[0.5] * len(views), plan_ms=7.0)))
        return resp

    def on_note_refused(self, req, resp):
        self.refused_views.append(View.from_pose(plan_msgs.parse_refused_view_request(req)))
        self.calls.append('note_refused')
        return resp

    def on_move(self, req, resp):
        T = sim_msgs.decode_move_request(req)
        target = View.from_pose(T)
        if np.allclose(target.p, self.view.p):
            self.recaptures += 1
        elif self.refuse_first_move and self.moves == 0 and 'refused' not in self.calls:
            self.calls.append('refused')
            return sim_msgs.encode_move_response(False, reason='unreachable')
        else:
            self.moves += 1
        self.calls.append('move')
        start = self.view.pose()
        self.view = target
        self.new_frame()
        return sim_msgs.encode_move_response(True, self.stamp_ns, start, T)

    def on_execute(self, req, resp):
        self.calls.append('execute')
        self.grasp_result_pub.publish(sim_msgs.grasp_result_to_msg({
            'success': True, 'reason': 'lifted', 'displacements': {}, 'disturbed': [], 'stamp_ns': self.stamp_ns}))
        return sim_msgs.encode_trajectory_response([np.eye(4)], self.stamp_ns)


def run_executive(node_processes, ros_node, tmp_path, graph: FakeGraph, *params: str):
    result_path = tmp_path / 'result.json'
    ros_args = ['-p', f'result_path:={result_path}', '-p', 'startup_timeout_s:=60.0', '-p', 'service_wait_s:=20.0',
                '-p', f'mapper_node:={graph.node.get_name()}', *params]
    proc = node_processes.start('arm_executive', ros_args=ros_args, name='arm_executive')
    assert ros_node.spin_until(lambda: not proc.alive(), 120.0), proc.log_text()
    return proc, json.loads(result_path.read_text())


def test_graph_executive_fake_two_steps_then_grasp_executed(node_processes, ros_node, tmp_path):
    a, b = View.from_arrays(SPHERE.position(60.0, 40.0)), View.from_arrays(SPHERE.position(30.0, -30.0))
    graph = FakeGraph(ros_node.node, grasp_ok_after=2, plans=[[a], [b]])
    start_view = graph.view
    proc, r = run_executive(node_processes, ros_node, tmp_path, graph)
    assert proc.proc.returncode == 0, proc.log_text()
    assert r['success'] is True and r['steps'] == 2 and r['failure'] is None
    assert r['plan_ms'] == [7.0, 7.0]
    expected = (geodesic_distance(start_view.p, a.p, SPHERE.radius_m)
                + geodesic_distance(a.p, b.p, SPHERE.radius_m))
    assert r['distance_m'] == pytest.approx(float(expected), abs=1e-6)
    assert r['grasp_outcome']['success'] is True and r['grasp_outcome']['reason'] == 'lifted'
    assert graph.recaptures == 1  # the fresh frame at start
    assert graph.calls[:3] == ['planner_reset', 'map_reset', 'move']
    assert graph.calls.count('execute') == 1
    assert (r['scene'], r['policy']) == ('tabletop', 'avplug')
    # seed §4: the target is visible in the first frame -> 3 cm, set once, and every plan request asks for it
    assert graph.resolution_sets == [pytest.approx(0.03)] and r['resolution_m'] == pytest.approx(0.03)
    assert graph.plan_tolerances == [pytest.approx(0.03)] * 2


def test_graph_executive_fake_malformed_messages_are_dropped_and_the_episode_still_succeeds(node_processes, ros_node,
                                                                                          tmp_path):
    """Malformed pose, target points, planner status and grasp result arrive between the valid ones: each gives a
    warning and is dropped, and the executive still serves the episode correctly."""
    a = View.from_arrays(SPHERE.position(60.0, 40.0))
    graph = FakeGraph(ros_node.node, grasp_ok_after=1, plans=[[a]])
    node = ros_node.node
    bad_pose = PoseStamped()  # a zero quaternion
    bad_pose.header.frame_id = names.WORLD_FRAME
    bad_points = PointCloud2()  # no x/y/z fields
    bad_points.header.frame_id = names.WORLD_FRAME
    bad_status = node.create_publisher(String, names.PLANNER_STATUS_TOPIC, LATCHED_QOS)
    bad_result = node.create_publisher(String, names.SIM_GRASP_RESULT_TOPIC, LATCHED_QOS)

    def inject() -> None:
        graph.pose_pub.publish(bad_pose)
        graph.points_pub.publish(bad_points)
        bad_status.publish(String(data='not json {'))
        bad_result.publish(String(data='[1, 2'))

    node.create_timer(0.1, inject)
    proc, r = run_executive(node_processes, ros_node, tmp_path, graph)
    assert proc.proc.returncode == 0, proc.log_text()
    assert r['success'] is True and r['steps'] == 1 and r['grasp_outcome']['reason'] == 'lifted'
    log = proc.log_text()
    for topic in (names.CAMERA_POSE_TOPIC, names.TARGET_POINTS_TOPIC, names.PLANNER_STATUS_TOPIC):
        assert f'{topic}: dropped malformed' in log, topic
    assert 'Traceback' not in log


def test_graph_executive_fake_fixed_resolution_rule_leaves_the_mapper_alone(node_processes, ros_node, tmp_path):
    a = View.from_arrays(SPHERE.position(60.0, 40.0))
    graph = FakeGraph(ros_node.node, grasp_ok_after=1, plans=[[a]])
    proc, r = run_executive(node_processes, ros_node, tmp_path, graph, '-p', 'execute_grasp:=false',
                            '-p', 'resolution_rule:=fixed')
    assert proc.proc.returncode == 0, proc.log_text()
    assert r['grasp_found'] is True and r['success'] is None  # execution off: extraction not measured
    assert r['resolution_rule'] == 'fixed' and r['resolution_m'] is None
    assert graph.resolution_sets == [] and graph.plan_tolerances == [0.0]


def test_graph_executive_fake_zero_gain_twice_fails_no_view_left(node_processes, ros_node, tmp_path):
    graph = FakeGraph(ros_node.node, grasp_ok_after=5, plans=[[], []])
    proc, r = run_executive(node_processes, ros_node, tmp_path, graph, '-p', 'execute_grasp:=false')
    assert proc.proc.returncode == 1, proc.log_text()
    assert r['success'] is False and r['failure'].startswith('no view left') and r['recoveries'] == 1
    assert graph.calls.count('map_reset') == 2  # at start, and the recovery


@pytest.mark.parametrize('offer_note_refused', [True, False], ids=['planner-told', 'planner-without-service'])
def test_graph_executive_fake_refused_move_then_next_view(node_processes, ros_node, tmp_path, offer_note_refused):
    """A refused move: the executive tells the planner (PLANNER_NOTE_REFUSED_SERVICE) and moves to the next
    ranked view; a planner without that service is reported once and the episode goes on."""
    a, b = View.from_arrays(SPHERE.position(60.0, 40.0)), View.from_arrays(SPHERE.position(30.0, -30.0))
    graph = FakeGraph(ros_node.node, grasp_ok_after=1, plans=[[a, b]], refuse_first_move=True,
                      offer_note_refused=offer_note_refused)
    proc, r = run_executive(node_processes, ros_node, tmp_path, graph, '-p', 'execute_grasp:=false')
    assert proc.proc.returncode == 0, proc.log_text()
    assert r['grasp_found'] is True and r['success'] is None and r['steps'] == 1 and r['refusals'] == 1
    assert r['views'][-1]['position'] == pytest.approx(list(b.position))
    if offer_note_refused:
        assert len(graph.refused_views) == 1
        assert graph.refused_views[0].position == pytest.approx(list(a.position), abs=1e-9)
        assert graph.calls.index('note_refused') == graph.calls.index('refused') + 1
    else:
        assert proc.log_text().count('refused views are not reported to it') == 1


def test_graph_executive_missing_graph_fails_to_start_with_the_reason(node_processes, tmp_path):
    result_path = tmp_path / 'result.json'
    proc = node_processes.start('arm_executive', name='arm_executive', ros_args=[
        '-p', f'result_path:={result_path}', '-p', 'startup_timeout_s:=2.0'])
    proc.proc.wait(timeout=60)
    assert proc.proc.returncode == 2, proc.log_text()
    r = json.loads(result_path.read_text())
    assert r['success'] is False and r['failure'].startswith('start failed: TimeoutError: graph not up within 2 s')
    assert names.PLAN_VIEW_SERVICE in r['failure']
