<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile for weedseg_ros (rmw_fastrtps_cpp, the Jazzy default).
  With Fast DDS defaults, best-effort messages above ~512 KB (a VLP-16 cloud is 0.6-3 MB) are lost between
  processes on one machine (measured: 20 % at 640 KB, 45 % at 3.2 MB, at 20 Hz): the shared-memory segment is
  too small.  This profile keeps the same transports (shared memory + UDPv4) with a 32 MB segment.
  The weedseg_ros executables use it unless FASTRTPS_DEFAULT_PROFILES_FILE is already set; export it for the
  lidar driver too:  export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix weedseg_ros)/share/weedseg_ros/config/fastdds.xml
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_big</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
      <maxMessageSize>16777216</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="big_shm" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_big</transport_id>
        <transport_id>udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
