"""avplug_msgs_py.sim_msgs: the sim commands in standard types round-trip."""
import numpy as np
import pytest
from std_msgs.msg import String

from avplug_msgs_py import sim_msgs
from avplug_msgs_py.errors import MessageDecodeError
from avplug_nodes.core.sphere import SCENE_SPHERES, View


def test_sim_msgs_move_round_trip():
    v = View.from_arrays(SCENE_SPHERES['tabletop'].position(40.0, 20.0), (0.05, -0.02, 0.0))
    req = sim_msgs.encode_move_request(v.pose())
    T = sim_msgs.decode_move_request(req)
    assert np.allclose(T, v.pose(), atol=1e-9)
    back = View.from_pose(T)
    assert np.allclose(back.p, v.p) and np.allclose(back.c, v.c, atol=1e-9)
    ok = sim_msgs.encode_move_response(True, 1_234_567_890_123, v.pose(), v.pose())
    assert sim_msgs.decode_move_response(ok) == (True, 1_234_567_890_123, '')
    no = sim_msgs.encode_move_response(False, reason='off V: theta 89 deg')
    assert sim_msgs.decode_move_response(no) == (False, None, 'off V: theta 89 deg')
    req.goal.header.frame_id = 'map'
    with pytest.raises(MessageDecodeError):
        sim_msgs.decode_move_request(req)


@pytest.mark.parametrize('approach', [(0.0, 0.0, -1.0), (-1.0, 0.0, 0.0), (0.3, -0.4, -0.8)])
def test_sim_msgs_grasp_pose_round_trip(approach):
    class G:
        contact_world = np.array([0.01, -0.03, 0.07])
        approach_world = np.array(approach)

    msg = sim_msgs.encode_grasp_pose(G)
    c, a = sim_msgs.decode_grasp_pose(msg)
    assert np.allclose(c, G.contact_world)
    assert np.allclose(a, G.approach_world / np.linalg.norm(G.approach_world), atol=1e-9)
    with pytest.raises(ValueError):
        sim_msgs.approach_frame(c, np.zeros(3))


def test_sim_msgs_trajectory_and_result():
    Ts = [np.eye(4), np.eye(4)]
    resp = sim_msgs.encode_trajectory_response(Ts, 5)
    assert len(resp.plan.poses) == 2 and resp.plan.header.frame_id == 'world'
    empty = sim_msgs.encode_trajectory_response([], reason='malformed')
    assert empty.plan.header.frame_id == 'refused: malformed'
    d = {'success': True, 'reason': 'ok', 'target_lift_m': 0.3, 'displacements': {'a': {'moved_m': 0.0,
                                                                                        'tilt_deg': 0.0}},
         'disturbed': []}
    assert sim_msgs.msg_to_grasp_result(sim_msgs.grasp_result_to_msg(d)) == d
    with pytest.raises(MessageDecodeError):
        sim_msgs.msg_to_grasp_result(String(data='{"success": true}'))


def _reference_scene_markers(bodies, stamp_ns):
    """The MarkerArray the CDR writer stands for, built from message objects (as the node once did)."""
    from geometry_msgs.msg import Point
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker, MarkerArray

    from avplug_msgs_py.stamps import ns_to_stamp

    arr = MarkerArray()
    arr.markers.append(Marker(action=Marker.DELETEALL))
    for i, (name, tri, color) in enumerate(bodies):
        m = Marker(ns=sim_msgs.SCENE_MARKER_NS, id=i, type=Marker.TRIANGLE_LIST, action=Marker.ADD, text=name)
        m.header.frame_id = 'world'
        m.header.stamp = ns_to_stamp(stamp_ns)
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = 1.0
        m.color = ColorRGBA(r=color[0] / 255.0, g=color[1] / 255.0, b=color[2] / 255.0, a=1.0)
        m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in tri]
        arr.markers.append(m)
    return arr


@pytest.mark.parametrize('stamp_ns', [0, 1_797_619_117_194_551_428])
def test_sim_msgs_scene_markers_cdr_is_what_rclpy_serializes(stamp_ns):
    """The numpy CDR writer lays out rclpy's own bytes for the same MarkerArray (odd name lengths move the alignment
    of every later field): same length, equal wherever Fast-CDR writes data (its padding bytes are left
    uninitialized; ours are zero), and it reads back as that MarkerArray."""
    from rclpy.serialization import deserialize_message, serialize_message
    from visualization_msgs.msg import MarkerArray

    rng = np.random.default_rng(3)
    bodies = [('table', rng.normal(size=(36, 3)), (200, 180, 150)), ('a', rng.normal(size=(3, 3)), (255, 0, 0)),
              ('empty', np.zeros((0, 3)), (1, 2, 3)), ('spiral_bulb_4', rng.normal(size=(9, 3)), (0, 0, 255))]
    raw = sim_msgs.scene_markers_cdr(bodies, stamp_ns)
    reference = _reference_scene_markers(bodies, stamp_ns)
    ref_raw = serialize_message(reference)
    assert len(raw) == len(ref_raw)
    assert all(a == b or a == 0 for a, b in zip(raw, ref_raw))
    back = deserialize_message(raw, MarkerArray)
    assert back == deserialize_message(ref_raw, MarkerArray)  # colours as float32 on both sides
    assert [m.text for m in back.markers] == ['', 'table', 'a', 'empty', 'spiral_bulb_4']
    got = np.array([[p.x, p.y, p.z] for p in back.markers[1].points])
    assert np.array_equal(got, bodies[0][1])


def test_sim_msgs_scene_markers_cdr_refuses_vertices_that_are_not_triangles():
    with pytest.raises(ValueError, match='bad: triangle vertices must be'):
        sim_msgs.scene_markers_cdr([('bad', np.zeros((4, 3)), (0, 0, 0))], 0)
