"""avplug-bag over DDS: record a publisher, a bag readable after SIGINT, play into a subscriber in order."""
import os
import signal

import pytest
from builtin_interfaces.msg import Time
from rclpy.duration import Duration
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Image
from std_msgs.msg import Header, String

from avplug_msgs_py.qos import LATCHED_QOS, RELIABLE_QOS, SENSOR_DATA_QOS
from avplug_nodes.tools.bag import BagWriter, bag_info, read_bag

pytestmark = pytest.mark.integration

STATUS = '/bagtest/status'
IMAGES = '/bagtest/image'
LATCHED = '/bagtest/latched'


def _image(i: int) -> Image:
    return Image(header=Header(stamp=Time(sec=7, nanosec=i), frame_id='cam'), height=1, width=4, encoding='mono8',
                 step=4, data=bytes([i % 256] * 4))


def test_bag_record_from_a_publisher_and_read_back(ros_node, node_processes, tmp_path):
    out = tmp_path / 'rec'
    n = 12
    rec = node_processes.start('avplug-bag', args=['record', '--out', str(out), '--topics', STATUS, LATCHED,
                                                   '--max-messages', str(n + 1)], name='recorder')
    pub = ros_node.node.create_publisher(String, STATUS, RELIABLE_QOS)
    latched = ros_node.node.create_publisher(String, LATCHED, LATCHED_QOS)
    latched.publish(String(data='latched-before-recorder'))  # transient local: the recorder still gets it
    assert rec.wait_for_log(f'recording {STATUS}', 30.0), rec.log_text()
    assert ros_node.spin_until(lambda: pub.get_subscription_count() > 0, 30.0)
    for i in range(n):
        pub.publish(String(data=f'msg {i}'))
    assert pub.wait_for_all_acked(Duration(seconds=30))
    assert ros_node.spin_until(lambda: not rec.alive(), 60.0), rec.log_text()  # stops itself after n + 1
    assert rec.proc.returncode == 0, rec.log_text()
    got = list(read_bag(out))
    status = [m.data for topic, m, _ in got if topic == STATUS]
    assert status == [f'msg {i}' for i in range(n)]  # every message, in order
    assert [m.data for topic, m, _ in got if topic == LATCHED] == ['latched-before-recorder']
    times = [t for _, _, t in got]
    assert times == sorted(times) and times[0] > 0  # receive times
    topics = {t.name: t for t in bag_info(out)['topics']}
    assert topics[STATUS].type_name == 'std_msgs/msg/String'
    assert any(q.durability.name == 'TRANSIENT_LOCAL' for q in topics[LATCHED].qos)  # offered QoS recorded


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_bag_is_readable_after_sigint_of_the_recorder(ros_node, node_processes, tmp_path, signum):
    out = tmp_path / 'stopped'
    rec = node_processes.start('avplug-bag', args=['record', '--out', str(out), '--topics', IMAGES],
                               name='recorder')
    pub = ros_node.node.create_publisher(Image, IMAGES, SENSOR_DATA_QOS)
    assert rec.wait_for_log(f'recording {IMAGES}', 30.0), rec.log_text()
    i = 0

    def publish_until_recorded() -> bool:
        nonlocal i
        pub.publish(_image(i))
        i += 1
        return f'first message on {IMAGES}' in rec.log_text()

    assert ros_node.spin_until(publish_until_recorded, 30.0, step_s=0.05), rec.log_text()
    os.kill(rec.pid, signum)
    assert ros_node.spin_until(lambda: not rec.alive(), 30.0), rec.log_text()
    assert rec.proc.returncode == 0, rec.log_text()
    assert 'bag closed' in rec.log_text()
    info = bag_info(out)
    assert info['message_count'] >= 1
    msgs = [m for _, m, _ in read_bag(out)]
    assert all(m.header.frame_id == 'cam' and m.header.stamp.sec == 7 for m in msgs)
    stamps = [m.header.stamp.nanosec for m in msgs]
    assert stamps == sorted(stamps)


@pytest.mark.parametrize('rate', ['2.0', '0'])
def test_bag_play_into_a_subscriber_in_order(ros_node, node_processes, tmp_path, rate):
    path = tmp_path / 'play'
    n = 8
    with BagWriter(path) as w:
        w.add_topic(STATUS, 'std_msgs/msg/String', [RELIABLE_QOS])
        w.add_topic(LATCHED, 'std_msgs/msg/String', [LATCHED_QOS])
        for i in range(n):  # 0.1 s apart in bag time: 0.4 s of playback at --rate 2
            w.write(STATUS, serialize_message(String(data=f'step {i}')), 1_000_000_000 + i * 100_000_000)
        w.write(LATCHED, serialize_message(String(data='final')), 1_000_000_000 + n * 100_000_000)
    received: list[str] = []
    ros_node.node.create_subscription(String, STATUS, lambda m: received.append(m.data), RELIABLE_QOS)
    player = node_processes.start('avplug-bag', args=['play', str(path), '--rate', rate, '--wait-for-subscribers',
                                                      '1', '--wait-timeout', '60', '--linger', '120'],
                                  name='player')
    assert ros_node.spin_until(lambda: len(received) >= n, 60.0), player.log_text()
    assert received == [f'step {i}' for i in range(n)]
    # a late subscriber still gets the latched topic: it is replayed transient local
    late: list[str] = []
    ros_node.node.create_subscription(String, LATCHED, lambda m: late.append(m.data), LATCHED_QOS)
    assert ros_node.spin_until(lambda: late == ['final'], 60.0), player.log_text()
    assert player.alive()
