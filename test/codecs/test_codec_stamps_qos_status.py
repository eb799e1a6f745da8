"""Stamps, QoS profiles and the JSON-in-String status codec."""
from __future__ import annotations

import json

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy, qos_profile_sensor_data
from std_msgs.msg import String

from avplug_msgs_py import names
from avplug_msgs_py.errors import MessageDecodeError
from avplug_msgs_py.qos import EVENT_LOG_QOS, LATCHED_QOS, RELIABLE_QOS, SENSOR_DATA_QOS, TOPIC_QOS, qos_for_topic
from avplug_msgs_py.stamps import ns_to_stamp, stamp_to_ns, to_stamp
from avplug_msgs_py.status import json_to_string_msg, string_msg_to_json


@pytest.mark.parametrize('ns', [0, 1, 999_999_999, 1_000_000_000, 1_700_000_000_123_456_789, -1, -1_500_000_000,
                                (2 ** 31 - 1) * 10 ** 9 + 999_999_999])
def test_codec_stamp_roundtrip_exact(ns):
    t = ns_to_stamp(ns)
    assert 0 <= t.nanosec < 10 ** 9
    assert stamp_to_ns(t) == ns


def test_codec_stamp_fields():
    assert ns_to_stamp(3_000_000_007) == Time(sec=3, nanosec=7)
    assert stamp_to_ns(Time(sec=12, nanosec=5)) == 12_000_000_005
    t = Time(sec=1, nanosec=2)
    assert to_stamp(t) is t and to_stamp(np.int64(5)) == Time(sec=0, nanosec=5)


def test_codec_stamp_out_of_range():
    with pytest.raises(ValueError, match='int32'):
        ns_to_stamp(2 ** 31 * 10 ** 9)
    with pytest.raises(TypeError):
        ns_to_stamp(1.5)


def test_codec_stamp_malformed_nanosec():
    t = Time(sec=1, nanosec=0)
    t.nanosec = 1_000_000_000
    with pytest.raises(MessageDecodeError, match=r'stamp\.nanosec: expected 0 <= nanosec < 1000000000'):
        stamp_to_ns(t)


def test_codec_qos_profiles():
    assert SENSOR_DATA_QOS == qos_profile_sensor_data
    assert (SENSOR_DATA_QOS.reliability, SENSOR_DATA_QOS.durability, SENSOR_DATA_QOS.history,
            SENSOR_DATA_QOS.depth) == (ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE,
                                       HistoryPolicy.KEEP_LAST, 5)
    assert (LATCHED_QOS.reliability, LATCHED_QOS.durability, LATCHED_QOS.depth) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, 1)
    assert (RELIABLE_QOS.reliability, RELIABLE_QOS.durability, RELIABLE_QOS.depth) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE, 10)
    # camera writers are reliable: a stock reliable reader (rviz2, ros2 topic echo) matches them, as best-effort
    # readers do; volatile keep-last 5 so a slow reader never holds the camera up
    from avplug_msgs_py.qos import CAMERA_PUBLISHER_QOS, CLOCK_QOS

    assert (CAMERA_PUBLISHER_QOS.reliability, CAMERA_PUBLISHER_QOS.durability, CAMERA_PUBLISHER_QOS.history,
            CAMERA_PUBLISHER_QOS.depth) == (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE,
                                            HistoryPolicy.KEEP_LAST, 5)
    assert (CLOCK_QOS.reliability, CLOCK_QOS.depth) == (ReliabilityPolicy.BEST_EFFORT, 1)  # rclpy's TimeSource


def test_codec_qos_per_topic():
    assert qos_for_topic(names.DEPTH_IMAGE_TOPIC) is SENSOR_DATA_QOS
    assert qos_for_topic(names.POINTS_TOPIC) is SENSOR_DATA_QOS
    assert qos_for_topic(names.SUPPORT_PLANE_TOPIC) is LATCHED_QOS
    # the status streams keep an episode's events for a late recorder; latched, so a depth-1 latched reader matches
    for topic in (names.EXECUTIVE_STATUS_TOPIC, names.PLANNER_STATUS_TOPIC):
        q = qos_for_topic(topic)
        assert q is EVENT_LOG_QOS
        assert (q.reliability, q.durability, q.depth) == (LATCHED_QOS.reliability, LATCHED_QOS.durability, 100)
    assert all(t.startswith('/') for t in TOPIC_QOS)
    with pytest.raises(KeyError, match='/not/a/topic'):
        qos_for_topic('/not/a/topic')


def test_codec_status_roundtrip_numpy_and_nan():
    obj = {'step': np.int64(3), 'distance_m': np.float32(0.25), 'views': np.arange(3), 'plan_ms': float('nan'),
           'nested': {'ok': True, 'inf': np.inf, 'names': ('a', 'b')}, 'none': None}
    msg = json_to_string_msg(obj)
    assert isinstance(msg, String)
    json.loads(msg.data)  # strict, valid JSON
    assert string_msg_to_json(msg) == {'step': 3, 'distance_m': 0.25, 'views': [0, 1, 2], 'plan_ms': None,
                                       'nested': {'ok': True, 'inf': None, 'names': ['a', 'b']}, 'none': None}


def test_codec_status_encode_rejects_non_dict():
    with pytest.raises(TypeError, match='dict'):
        json_to_string_msg([1, 2])
    with pytest.raises(TypeError):
        json_to_string_msg({'x': object()})


@pytest.mark.parametrize('text,pattern', [('', 'invalid JSON'), ('{"a": ', 'invalid JSON'), ('[1, 2]', 'JSON list'),
                                          ('"s"', 'JSON str'), ('3', 'JSON int'), ('NaN', 'JSON float')])
def test_codec_status_malformed(text, pattern):
    with pytest.raises(MessageDecodeError, match=rf'String\.data: expected .*{pattern}'):
        string_msg_to_json(String(data=text))
