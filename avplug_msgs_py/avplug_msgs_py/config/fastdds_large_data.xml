<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS transports for the AVPLUG graph on one machine (set FASTRTPS_DEFAULT_PROFILES_FILE to this file; the
  launcher and the test suite do). Fast DDS's default shared-memory segment is 512 KB, so every 640x480 camera
  message (a 3.7 MB PointCloud2, 1.2 MB depth image) fell back to UDP fragments over loopback, where a best-effort
  reader that lost one fragment lost the frame (seen: the mapper received one cloud in 17 republications on a loaded
  machine). A 128 MB segment (tmpfs pages are only used when written) carries every AVPLUG message through shared
  memory; UDPv4 stays for discovery and for peers on other hosts.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>avplug_shm</transport_id>
      <type>SHM</type>
      <segment_size>134217728</segment_size>
      <maxMessageSize>67108864</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>avplug_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="avplug_default_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>avplug_shm</transport_id>
        <transport_id>avplug_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <!--
        A participant's periodic announcement (Fast DDS default: every 3 s). A process that joins a running graph
        found it at once only some of the time, otherwise at one of the graph's next announcements: with stock
        settings 10 joins took a median of 1.59 s, at most 2.54 s; every 0.5 s, a median of 0.27 s, at most 0.53 s
        (scripts/measure_discovery.py: 10 joins, profile project and stock; discovery range LOCALHOST). Each
        node start of a graph, a respawn or a test waits for it. Four idle nodes used 1.54 CPU-s in 20 s with it, 1.67 s
        without: no measurable cost. More initial announcements did not help (20 x 100 ms: 1.5-2.4 s). The lease
        (default 20 s) is unchanged.
      -->
      <builtin>
        <discovery_config>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>500000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <!--
    Every service's response writer (rmw_fastrtps loads the profile named "service" for it, ros2/rmw_fastrtps#704).
    Before a response goes out, rmw_fastrtps waits up to this writer's max_blocking_time for the client's response
    reader to be matched: a client may call as soon as it sees the server, while the server has not yet discovered
    the client's reader. Fast DDS's default of 100 ms lost an answer on a loaded machine ("failed to send response
    (timeout): client will not receive response"; the caller waited out its timeout). 5 s: ~50x that wait.
  -->
  <data_writer profile_name="service">
    <qos>
      <reliability>
        <max_blocking_time>
          <sec>5</sec>
        </max_blocking_time>
      </reliability>
    </qos>
  </data_writer>
</profiles>
