<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS (rmw_fastrtps_cpp, ROS 2 Jazzy's default) settings for camera images, applied by
  vs_runtime to every rclpy process of the project unless the user names a profile of their own
  (FASTRTPS_DEFAULT_PROFILES_FILE or FASTDDS_DEFAULT_PROFILES_FILE). Why each one (measured, bench/README.md):
  - shared memory: the default 0.5 MiB segment is smaller than one 640x480 rgb8 frame (~900 KiB), so
    images between processes of one host fell back to fragmented UDP. 16 MiB holds a few stereo pairs.
  - UDP (between hosts, and between Fast DDS and Cyclone DDS processes, which share no memory): a
    ~900 KiB burst overflows the OS default ~208 KiB socket buffer. 4 MiB is asked for; the kernel
    grants at most net.core.rmem_max / wmem_max (README: "Large images").
  - a lost fragment is repaired when the writer's heartbeat asks for NACKs: Fast DDS's default period is
    3 s, which stalls a lockstep graph for seconds; 10 ms, as our Cyclone configuration has it.
  Discovery, ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE are untouched: rmw_fastrtps applies them.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>vs_shm</transport_id>
        <type>SHM</type>
        <segment_size>16777216</segment_size>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>vs_udp</transport_id>
        <type>UDPv4</type>
        <sendBufferSize>4194304</sendBufferSize>
        <receiveBufferSize>4194304</receiveBufferSize>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="vs_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>vs_shm</transport_id>
          <transport_id>vs_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <data_writer profile_name="vs_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>10000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
