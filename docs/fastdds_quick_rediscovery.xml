<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile that shortens rediscovery after a node restarts: participants
  announce themselves every 0.5 s instead of 3 s (leaseAnnouncement), and a silent peer is
  dropped after 2 s instead of 20 s (leaseDuration). Measured on this project's loop: plant
  restart to tracking, median 2.2 s -> 1.6 s. Cost: more discovery traffic, and a peer that
  stalls for 2 s is dropped and rediscovered. Use it with
    export FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/fastdds_quick_rediscovery.xml
  before starting every node. See the README's "Reliability" section. A profile file of your
  own replaces the one the nodes ship (ssl_omni_control/ros/fastdds_profile.xml), so this one keeps
  its non-blocking UDP sends too. Its transports (shared memory and UDP) are the ones the
  nodes take for SUBNET; under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST rmw_fastrtps replaces
  them with its own (shared memory included) and keeps the discovery settings below. For one
  host without shared memory, copy these settings into a copy of
  ssl_omni_control/ros/fastdds_loopback.xml and use that with SYSTEM_DEFAULT.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>ssl_omni_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>ssl_omni_udp</transport_id>
        <type>UDPv4</type>
        <non_blocking_send>true</non_blocking_send>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="quick_rediscovery" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>ssl_omni_shm</transport_id>
          <transport_id>ssl_omni_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>2</sec><nanosec>0</nanosec></leaseDuration>
            <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
