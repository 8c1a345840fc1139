<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of the testbench's processes (scripts/env.sh exports it as
  FASTRTPS_DEFAULT_PROFILES_FILE unless one is set already); docs/running.md.

  Shared memory: each participant receives through one port, whose queue holds
  512 messages by default.  On a 10 kHz run the per-sample topics fill the
  recorder's port while its threads wait for a CPU, and a full port drops what
  arrives, the rare event records and valve commands too; their repairs then
  compete with the same flood.  16384 places hold 0.8 s of 20,000 messages/s.
  Heartbeats every 0.1 s (default 3 s): a reliable writer learns of a missing
  sample and of the acknowledgements that end a node's flush at exit in time.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>emv_shm</transport_id>
      <type>SHM</type>
      <port_queue_capacity>16384</port_queue_capacity>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>emv_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="emv_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>emv_shm</transport_id>
        <transport_id>emv_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
  <data_writer profile_name="emv_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
