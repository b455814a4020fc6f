<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS transports for full-resolution camera frames between processes on one machine.
  Fast DDS's default shared-memory segment (512 KiB) cannot hold a 1280x1024 frame (1.3 MB
  bayer, 3.9 MB rgb8), so such frames go over UDP in fragments and best-effort subscribers lose
  about half of them under load (measured here: 150 of 300 at 30 Hz). A 32 MiB segment carries
  them whole (300 of 300). Use it for the camera driver and enavi-sync-node:
    export FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/enavi/params/fastdds_large_frames.xml
  UDP stays available for other machines (teleop laptop, rviz).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large_frames</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="enavi_large_frames" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_large_frames</transport_id>
        <transport_id>udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
