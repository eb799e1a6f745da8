"""QoS profiles of the AVPLUG graph (the one module of this package that imports ``rclpy``, for ``rclpy.qos``).

* ``SENSOR_DATA_QOS`` — what the nodes SUBSCRIBE to camera streams with (images, camera info, clouds, camera pose):
  best effort, keep last 5, volatile, the same as rclpy's ``qos_profile_sensor_data`` (issue 2: sensor-data QoS on the
  subscriber side). A late frame is worth less than the next one.
* ``CAMERA_PUBLISHER_QOS`` — what sim_bridge (a camera driver) PUBLISHES camera streams with: reliable, keep last 5,
  volatile. A reliable writer serves both kinds of reader: the nodes' best-effort ones and the reliable default of
  rviz2, ``ros2 topic echo`` or a user's ``create_subscription(..., 10)``, which a best-effort writer does not match at
  all (issue 13: a stock reliable reader got 0 % of the frames). Keep-last 5 bounds what a slow reader can hold up:
  the writer drops a reader's oldest samples instead of blocking. Camera messages are large (a 640x480 cloud is
  3.7 MB): with Fast DDS's default 512 KB shared-memory segment they went out as UDP fragments and best-effort
  readers lost whole frames on a loaded machine; ``avplug_msgs_py.FASTDDS_PROFILES_FILE`` (exported by the launcher
  and the tests) gives the publisher a segment that carries them through shared memory, to stock readers too
  (``scripts/measure_stock_delivery.py``, figures in README).
* ``LATCHED_QOS`` — maps, plans, chosen views, status: reliable, transient local, keep last 1, so a subscriber that
  joins late (RViz, a test) still gets the latest value.
* ``EVENT_LOG_QOS`` — the status streams (executive, planner): latched like ``LATCHED_QOS``, but the writer keeps its
  last 100 messages, so a subscriber that matched late still gets the episode's events from the start. A recorder
  subscribes to a topic only once it discovers its publisher, and the executive is the graph's last participant: on
  a loaded machine the recorder matched it after the first events, and with a depth-1 history the bag began
  mid-episode (a fresh-clone run's bag had no ``observed`` event). A depth-1 reader still gets just the latest.
* ``RELIABLE_QOS`` — everything else that must not be dropped: reliable, volatile, keep last 10.

TARGET_POINTS_TOPIC and TARGET_MASK_TOPIC are latched (``LATCHED_QOS`` on both sides): the detector publishes each
frame's points and mask once, and a restarted view_planner / grasp planner — or one whose reader matched a restarted
detector only after its first message — gets the current frame's from the detector's history.

A best-effort publisher does not match a reliable subscriber, and a volatile publisher does not match a transient
local one: publish and subscribe every topic with ``qos_for_topic`` (camera topics: ``SENSOR_DATA_QOS`` readers,
``CAMERA_PUBLISHER_QOS`` writers).
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from avplug_msgs_py import names

SENSOR_DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
EVENT_LOG_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
CAMERA_PUBLISHER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.VOLATILE)
# /clock: the profile rclpy's TimeSource subscribes with (best effort, depth 1); a reliable publisher would match too
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)
# tf2's profiles: /tf reliable volatile depth 100, /tf_static latched (the recorder writes these into bags)
TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
TF_STATIC_QOS = LATCHED_QOS

# The (subscriber-side) profile of every topic of names.py (looked up by name so a missing constant does not break
# the import). Camera topics are published with CAMERA_PUBLISHER_QOS (see the module docstring).
_TOPIC_PROFILES = {
    'COLOR_IMAGE_TOPIC': SENSOR_DATA_QOS,
    'DEPTH_IMAGE_TOPIC': SENSOR_DATA_QOS,
    'DEPTH_CAMERA_INFO_TOPIC': SENSOR_DATA_QOS,
    'POINTS_TOPIC': SENSOR_DATA_QOS,
    'CAMERA_POSE_TOPIC': SENSOR_DATA_QOS,
    'JOINT_STATES_TOPIC': SENSOR_DATA_QOS,
    'SIM_TARGET_MASK_TOPIC': SENSOR_DATA_QOS,
    'TARGET_MASK_TOPIC': LATCHED_QOS,  # each frame's mask once; a restarted / late grasp planner gets the current one
    'TARGET_POINTS_TOPIC': LATCHED_QOS,  # each frame's points once; a restarted planner gets the current ones
    'SUPPORT_PLANE_TOPIC': LATCHED_QOS,
    'OCCUPIED_VOXELS_TOPIC': LATCHED_QOS,
    'VOXEL_MAP_TOPIC': LATCHED_QOS,
    'GRASP_POSE_TOPIC': LATCHED_QOS,
    'GRASP_CANDIDATES_TOPIC': LATCHED_QOS,
    'CHOSEN_VIEW_TOPIC': LATCHED_QOS,
    'CANDIDATE_VIEWS_TOPIC': LATCHED_QOS,
    'CANDIDATE_GAINS_TOPIC': LATCHED_QOS,
    'PLAN_TIME_TOPIC': RELIABLE_QOS,
    'EXECUTIVE_STATUS_TOPIC': EVENT_LOG_QOS,
    'SIM_SCENE_MARKERS_TOPIC': LATCHED_QOS,
    'PLANNER_STATUS_TOPIC': EVENT_LOG_QOS,
    'SIM_GRASP_RESULT_TOPIC': LATCHED_QOS,
    'SIM_STATUS_TOPIC': LATCHED_QOS,
    'PROBE_CLOUD_TOPIC': SENSOR_DATA_QOS,  # the probe's default (--qos reliable overrides)
    'PROBE_ACK_TOPIC': LATCHED_QOS,
    'CLOCK_TOPIC': CLOCK_QOS,
    'TF_TOPIC': TF_QOS,
    'TF_STATIC_TOPIC': TF_STATIC_QOS,
}
TOPIC_QOS: dict[str, QoSProfile] = {getattr(names, k): v for k, v in _TOPIC_PROFILES.items() if hasattr(names, k)}


def qos_for_topic(topic: str) -> QoSProfile:
    """The documented profile of a topic of ``names``; KeyError (naming the topic) for a topic not listed."""
    try:
        return TOPIC_QOS[topic]
    except KeyError:
        raise KeyError(f'no QoS profile documented for topic {topic!r} (avplug_msgs_py.qos.TOPIC_QOS)') from None
