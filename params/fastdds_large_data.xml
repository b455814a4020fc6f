<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS transport profile for the robot's large, fast streams (README.md, "Recording").
  Use it in every process on the robot (drivers, enavi-recorder, enavi-sync-node):
      export FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/enavi/params/fastdds_large_data.xml
  Fast DDS's default shared-memory segment is 512 KB per participant: 1280x1024 rgb8 images
  (3.9 MB) do not fit and go over UDP fragments, and only ~20 EventPackets of 25 KB fit, so a
  subscriber that is a few ms late loses best-effort packets. A 128 MB segment holds ~1 s of
  the streams.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>enavi_shm</transport_id>
      <type>SHM</type>
      <segment_size>134217728</segment_size>
      <maxMessageSize>16777216</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>enavi_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="enavi_large_data" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>enavi_shm</transport_id>
        <transport_id>enavi_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
