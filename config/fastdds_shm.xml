<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Keep DDS on this machine: no builtin (UDPv4/UDPv6) transports, shared memory only.
  Applied through FASTRTPS_DEFAULT_PROFILES_FILE by the Makefile, the launchers and the tests.

  Sized for a best-effort recorder (srrc_ros/nodes/recorder.py): a participant's port holds
  16384 messages and its segment 8 MiB, over 1 s of the suite's messages at 1 kHz, so a recorder
  stopped for half a second still loses nothing (the defaults, 512 and 512 KiB, held 70 ms;
  test/test_recording_backpressure.py).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>srrc_shm</transport_id>
        <type>SHM</type>
        <segment_size>8388608</segment_size>
        <port_queue_capacity>16384</port_queue_capacity>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="srrc_shm_only" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>srrc_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
