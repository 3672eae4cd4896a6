<?xml version="1.0" encoding="UTF-8" ?>
<!--
  rbot's shipped Fast DDS profile: the launch files and rbot-bringup load it through FASTRTPS_DEFAULT_PROFILES_FILE
  unless you set FASTRTPS_DEFAULT_PROFILES_FILE, FASTDDS_DEFAULT_PROFILES_FILE, RMW_IMPLEMENTATION or
  FASTDDS_BUILTIN_TRANSPORTS yourself (rbot_msgs_py.dds_defaults). Why, and the figures: docs/dds.md.

  UDPv4 only, no shared memory: with Fast DDS 2.14 (Jazzy), a reader killed with SIGKILL can leave a writer's
  shared-memory segment unable to carry a large sample to any new reader (eProsima/Fast-DDS#5469, open), so a
  crashed and respawned icp_node could wait forever for its latched model. Over UDP the kernel owns the buffers
  and a dead reader holds none of them.

  4 MiB socket buffers: a 5 MB PointCloud2 is ~77 fragments of 64 KiB sent in one burst; the kernel's default
  receive buffer (212 KiB on most Linux hosts) overflows and the reliable protocol resends, which stalls every
  sample behind the cloud. Linux clamps the request to net.core.rmem_max / wmem_max: raise them to 4 MiB on a
  robot that moves full clouds (docs/dds.md).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>rbot_udp</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="rbot_shipped" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>rbot_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
