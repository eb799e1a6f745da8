"""BagWriter / read_bag: bit-exact round trip of every message type the graph uses, stored definitions, info."""
import re

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseArray, PoseStamped
from nav_msgs.msg import OccupancyGrid, Path
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2, PointField
from std_msgs.msg import Float64, Header, String
from visualization_msgs.msg import Marker, MarkerArray

from avplug_msgs_py import names
from avplug_msgs_py.pose import matrix_to_pose_stamped
from avplug_msgs_py.qos import LATCHED_QOS, SENSOR_DATA_QOS
from avplug_nodes.tools import bag as bagmod
from avplug_nodes.tools.bag import BagWriter, bag_info, read_bag, read_bag_raw, type_name_of, typestore


def _header(i: int) -> Header:
    return Header(stamp=Time(sec=100 + i, nanosec=123456789), frame_id=names.CAMERA_OPTICAL_FRAME)


def _sample_messages(rng: np.random.Generator) -> dict:
    """One message of every type on the AVPLUG graph, with random payloads (stamps distinct per topic)."""
    rgb = rng.integers(0, 256, size=(6, 8, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 1.2, size=(6, 8)).astype(np.float32)
    depth[0, 0] = np.nan
    cloud_pts = rng.normal(size=(5, 3)).astype(np.float32)
    pose = Pose()
    pose.position.x, pose.orientation.w = 0.3, 1.0
    marker = Marker(header=_header(9), ns='avplug_gains', id=3, type=Marker.ARROW)
    grid = OccupancyGrid(header=_header(7))
    grid.info.width, grid.info.height, grid.info.resolution = 4, 3, 0.01
    grid.data = rng.choice([-1, 0, 100], size=12).astype(np.int8).tolist()
    return {
        names.COLOR_IMAGE_TOPIC: Image(header=_header(0), height=6, width=8, encoding='rgb8', step=24,
                                       data=rgb.tobytes()),
        names.DEPTH_IMAGE_TOPIC: Image(header=_header(1), height=6, width=8, encoding='32FC1', step=32,
                                       data=depth.tobytes()),
        names.DEPTH_CAMERA_INFO_TOPIC: CameraInfo(header=_header(2), height=6, width=8,
                                                  k=[500.0, 0, 4, 0, 500.0, 3, 0, 0, 1]),
        names.POINTS_TOPIC: PointCloud2(header=_header(3), height=1, width=5, point_step=12, row_step=60,
                                        is_dense=True, fields=[PointField(name=n, offset=4 * i, datatype=7, count=1)
                                                               for i, n in enumerate('xyz')],
                                        data=cloud_pts.tobytes()),
        names.CAMERA_POSE_TOPIC: PoseStamped(header=_header(4), pose=pose),
        names.JOINT_STATES_TOPIC: JointState(header=_header(5), name=['torso_lift_joint', 'shoulder_pan_joint'],
                                             position=[0.1, -0.5], velocity=[0.0, 0.0], effort=[0.0, 0.0]),
        names.TARGET_MASK_TOPIC: Image(header=_header(6), height=6, width=8, encoding='mono8', step=8,
                                       data=(rgb[..., 0] > 128).astype(np.uint8).tobytes()),
        names.SUPPORT_PLANE_TOPIC: grid,
        names.CANDIDATE_VIEWS_TOPIC: PoseArray(header=_header(8), poses=[pose, pose]),
        names.CANDIDATE_GAINS_TOPIC: MarkerArray(markers=[marker]),
        names.CHOSEN_VIEW_TOPIC: PoseStamped(header=_header(10), pose=pose),
        names.PLAN_TIME_TOPIC: Float64(data=38.25),
        names.EXECUTIVE_STATUS_TOPIC: String(data='{"state":"observe","steps":1}'),
        '/avplug/some/path': Path(header=_header(11), poses=[PoseStamped(header=_header(12), pose=pose)]),
    }


def test_bag_round_trip_is_bit_exact_for_every_type(tmp_path):
    msgs = _sample_messages(np.random.default_rng(0))
    path = tmp_path / 'episode'
    expected = []
    with BagWriter(path) as w:
        for i, (topic, msg) in enumerate(msgs.items()):
            qos = [LATCHED_QOS] if topic in (names.SUPPORT_PLANE_TOPIC, names.CHOSEN_VIEW_TOPIC) else [SENSOR_DATA_QOS]
            w.add_topic(topic, type_name_of(msg), qos)
            for k in range(2):  # two messages per topic, interleaved in time
                t_ns = 1_000_000_000 + 1000 * (2 * i + k * 100)
                data = serialize_message(msg)
                w.write(topic, data, t_ns)
                expected.append((t_ns, topic, data))
    assert (path / 'metadata.yaml').is_file() and list(path.glob('*.mcap'))
    expected.sort()
    raw = list(read_bag_raw(path))
    assert [(t, topic, data) for topic, _, data, t in raw] == expected  # bit-exact bytes, bag-time order
    ts = typestore()
    for topic, type_name, data, _ in raw:
        assert type_name == type_name_of(msgs[topic])
        # the stored definitions decode the payload (what ros2 bag / Foxglove do with the bag)
        ts.deserialize_cdr(data, type_name)
    for topic, type_name, data, _ in raw:
        if hasattr(msgs[topic], 'header'):  # the cheap stamp peek agrees with the decoded header
            h = msgs[topic].header.stamp
            assert bagmod.header_stamp_ns(data) == h.sec * 1_000_000_000 + h.nanosec
    decoded = list(read_bag(path, topics=[names.COLOR_IMAGE_TOPIC, names.EXECUTIVE_STATUS_TOPIC]))
    assert [topic for topic, _, _ in decoded] == [names.COLOR_IMAGE_TOPIC, names.EXECUTIVE_STATUS_TOPIC] * 2
    assert decoded[0][1] == msgs[names.COLOR_IMAGE_TOPIC]
    assert decoded[0][1].header.stamp == Time(sec=100, nanosec=123456789)  # header stamps preserved
    assert decoded[-1][1].data == '{"state":"observe","steps":1}'


def test_bag_metadata_names_types_hashes_and_qos(tmp_path):
    path = tmp_path / 'b'
    with BagWriter(path) as w:
        w.write_message(names.SUPPORT_PLANE_TOPIC, OccupancyGrid(), 5, [LATCHED_QOS])
        w.write_message(names.COLOR_IMAGE_TOPIC, Image(), 7, [SENSOR_DATA_QOS])
    text = (path / 'metadata.yaml').read_text()
    assert 'version: 9' in text and 'storage_identifier: mcap' in text
    assert 'type: nav_msgs/msg/OccupancyGrid' in text and 'type: sensor_msgs/msg/Image' in text
    assert typestore().hash_rihs01('sensor_msgs/msg/Image') in text
    info = bag_info(path)
    by_name = {t.name: t for t in info['topics']}
    latched = bagmod.bag_qos_to_rclpy(by_name[names.SUPPORT_PLANE_TOPIC].qos)
    sensor = bagmod.bag_qos_to_rclpy(by_name[names.COLOR_IMAGE_TOPIC].qos)
    assert latched.durability == LATCHED_QOS.durability and latched.reliability == LATCHED_QOS.reliability
    assert sensor.reliability == SENSOR_DATA_QOS.reliability and sensor.depth == SENSOR_DATA_QOS.depth


def test_bag_info_cli_output(tmp_path, capsys):
    path = tmp_path / 'b'
    with BagWriter(path) as w:
        for k in range(3):
            w.write_message(names.EXECUTIVE_STATUS_TOPIC, String(data='{}'), 1_000_000_000 + k * 250_000_000)
        w.write_message(names.CHOSEN_VIEW_TOPIC, PoseStamped(), 1_100_000_000)
    assert bagmod.main(['info', str(path)]) == 0
    out = capsys.readouterr().out
    assert 'Storage id:        mcap' in out
    assert 'Duration:          0.500000000s' in out
    assert 'Messages:          4' in out
    assert re.search(rf'Topic: {names.EXECUTIVE_STATUS_TOPIC} +\| Type: std_msgs/msg/String \| Count: 3', out)
    assert 'Type: geometry_msgs/msg/PoseStamped | Count: 1' in out


def test_bag_cli_rejects_bad_arguments(tmp_path, capsys):
    assert bagmod.main(['info', str(tmp_path / 'missing')]) == 2
    assert 'cannot read' in capsys.readouterr().err
    path = tmp_path / 'b'
    with BagWriter(path) as w:
        w.write_message('/x', String(data='a'), 1)
    assert bagmod.main(['play', str(path), '--rate', '-1']) == 2
    assert bagmod.main(['play', str(path), '--topics', '/nope']) == 2
    assert bagmod.main(['record', '--out', str(path)]) == 2  # exists: never overwrite
    with pytest.raises(SystemExit) as exc:
        bagmod.main(['record'])
    assert exc.value.code == 2
    with pytest.raises(SystemExit):
        bagmod.main(['record', '--out', str(tmp_path / 'c'), '--duration', '-3'])
    assert 'must be > 0' in capsys.readouterr().err


def test_bag_writer_refuses_a_duplicate_or_unknown_topic(tmp_path):
    with BagWriter(tmp_path / 'b') as w:
        w.add_topic('/a', 'std_msgs/msg/String')
        with pytest.raises(ValueError, match='already declared'):
            w.add_topic('/a', 'std_msgs/msg/String')
        with pytest.raises(ValueError, match='not a standard'):
            w.add_topic('/b', 'my_pkg/msg/Custom')


def test_bag_default_topics_cover_the_graph():
    topics = bagmod.default_record_topics()
    for t in (names.COLOR_IMAGE_TOPIC, names.DEPTH_IMAGE_TOPIC, names.CAMERA_POSE_TOPIC, names.JOINT_STATES_TOPIC,
              names.SUPPORT_PLANE_TOPIC, names.CHOSEN_VIEW_TOPIC, names.CANDIDATE_VIEWS_TOPIC,
              names.GRASP_POSE_TOPIC, names.EXECUTIVE_STATUS_TOPIC):
        assert t in topics


def test_bag_passes_the_official_mcap_reader_strictly(tmp_path):
    """Issue 13: real CRCs on the chunks, the data section and the summary, and rosbag2's ``topic_type_hash`` per
    channel; the official reader with ``validate_crcs`` reads every message back unchanged."""
    from mcap.reader import make_reader
    from mcap.records import DataEnd, Footer
    from mcap.stream_reader import StreamReader

    msgs = _sample_messages(np.random.default_rng(5))
    path = tmp_path / 'bag'
    written = {}
    with BagWriter(path) as w:
        for i, (topic, msg) in enumerate(msgs.items()):
            w.add_topic(topic, type_name_of(msg), [SENSOR_DATA_QOS])
            written[topic] = (serialize_message(msg), 1_000 + i)  # the bytes, as they were stored
            w.write(topic, *written[topic])
    (mcap_file,) = path.glob('*.mcap')
    ts = typestore()
    with open(mcap_file, 'rb') as f:
        reader = make_reader(f, validate_crcs=True)
        got = {ch.topic: (bytes(m.data), m.log_time) for _s, ch, m in reader.iter_messages()}
        channels = reader.get_summary().channels.values()
    assert got == written
    for ch in channels:
        assert ch.metadata['topic_type_hash'] == ts.hash_rihs01(type_name_of(msgs[ch.topic]))
        assert ch.metadata['topic_type_hash'].startswith('RIHS01_') and 'offered_qos_profiles' in ch.metadata
    with open(mcap_file, 'rb') as f:
        records = list(StreamReader(f, validate_crcs=True).records)  # the data section CRC is checked too
    data_end = next(r for r in records if isinstance(r, DataEnd))
    assert data_end.data_section_crc != 0 and next(r for r in records if isinstance(r, Footer)).summary_crc != 0
    # and rosbags (and therefore avplug-bag play / replay) still reads it
    assert [t for t, _m, _t in read_bag(path)] == list(msgs)


def test_bag_tf_messages_without_tf2_wheels():
    """/tf payloads: TFMessage CDR from the rosbags Jazzy typestore, decodable as tf2_msgs/msg/TFMessage."""
    T = np.eye(4)
    T[:3, 3] = (0.1, -0.2, 0.55)
    pose = matrix_to_pose_stamped(T, names.WORLD_FRAME, Time(sec=3, nanosec=25))
    stamp_ns, cdr = bagmod.camera_tf_cdr(pose)
    assert stamp_ns == 3_000_000_025
    msg = typestore().deserialize_cdr(cdr, bagmod.TF_MESSAGE_TYPE)
    (tf,) = msg.transforms
    assert (tf.header.frame_id, tf.child_frame_id) == (names.WORLD_FRAME, names.CAMERA_OPTICAL_FRAME)
    assert (tf.header.stamp.sec, tf.header.stamp.nanosec) == (3, 25)
    assert (tf.transform.translation.x, tf.transform.translation.y, tf.transform.translation.z) == (0.1, -0.2, 0.55)
    assert tf.transform.rotation.w == pytest.approx(1.0)
    assert bagmod.parse_static_transform('world worksurface 0 0 0 0 0 0 1') == (
        'world', 'worksurface', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    for bad, needle in (('world a 0 0 0', '9 fields'), ('world a 0 0 x 0 0 0 1', 'numbers'),
                        ('world a 0 0 0 0 0 0 3', 'unit length')):
        with pytest.raises(ValueError, match=needle):
            bagmod.parse_static_transform(bad)
    # the recorder writes the TF topics itself: never subscribed to by default
    assert not set(bagmod.TF_TOPICS) & set(bagmod.default_record_topics())
    assert names.CLOCK_TOPIC in bagmod.default_record_topics()
