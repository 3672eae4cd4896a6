<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for hosts that move full depth-camera clouds (~5 MB) next to 1 kHz small messages.
  Use it in every process of the pipeline (publishers and rbot-bag record):
      export FASTRTPS_DEFAULT_PROFILES_FILE=$(python -c "import rbot_bag as b; print(b.LARGE_DATA_PROFILE)")

  Why: Fast DDS's default shared-memory segment is 512 KiB per participant. A 4.9 MB PointCloud2 is sent as ~77
  fragments of 64 KiB, which wrap that segment ~10 times in one publish, so buffers the reader has not taken yet
  are recycled: fragments, and the small messages of the same participant queued behind them, are lost and
  resent by the reliable protocol much later (`benchmarks/bench_bags.py --default-transport` records with and
  without this profile). At 1 kHz with a KEEP_LAST 1000 writer, a delay over 1 s is a drop.
  A 64 MiB segment holds ~13 clouds; the deeper port queue holds their fragment descriptors.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>rbot_shm_large</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
      <port_queue_capacity>8192</port_queue_capacity>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>rbot_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="rbot_large_data" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>rbot_shm_large</transport_id>
        <transport_id>rbot_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
