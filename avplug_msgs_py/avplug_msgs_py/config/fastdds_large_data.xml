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
    </rtps>
  </participant>
</profiles>
