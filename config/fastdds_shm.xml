<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Keep DDS on this machine: no builtin (UDPv4/UDPv6) transports, shared memory only.
  Applied through FASTRTPS_DEFAULT_PROFILES_FILE by the Makefile, the launchers and the tests.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>srrc_shm</transport_id>
        <type>SHM</type>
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
