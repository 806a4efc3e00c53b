<?xml version="1.0" encoding="UTF-8"?>
<!-- Loopback-only Fast DDS transports for the project's graphs (iht_bringup/graph.py dds_env):
     UDPv4 restricted to 127.0.0.1 and shared memory, no built-in transports, so the graph's DDS
     sockets listen on the loopback interface only. Loaded through FASTRTPS_DEFAULT_PROFILES_FILE
     (Fast DDS 2.x) / FASTDDS_DEFAULT_PROFILES_FILE (3.x). Switch it off (sim_graph
     --no-loopback-dds, launch argument loopback_dds:=false) for a graph spread over machines. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>iht_loopback_udp</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>iht_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="iht_loopback_only" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>iht_loopback_udp</transport_id>
          <transport_id>iht_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
