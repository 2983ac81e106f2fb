<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS profile the ssl_omni_control nodes start with when no profile file is set
  (FASTRTPS_DEFAULT_PROFILES_FILE and FASTDDS_DEFAULT_PROFILES_FILE unset) and discovery
  reaches past this host (ROS_AUTOMATIC_DISCOVERY_RANGE SUBNET, the default, or
  SYSTEM_DEFAULT): the built-in transports (shared memory and UDPv4), with UDP sends that
  never block. For LOCALHOST the nodes take fastdds_loopback.xml (UDP on 127.0.0.1 only).

  Why: Fast DDS publishes in the caller's thread, and its UDP sockets block when their send
  buffer is full. When a link loses carrier (a robot's Wi-Fi drops), Linux resolves the peer's
  address again and queues the datagrams meanwhile (unres_qlen_bytes, 212992 B by default, as
  large as a socket's send buffer); once the queue holds the buffer, every send blocks until
  the resolution fails, about 3 s later. A node publishing across the link then stalls: its
  control loop stops for 3 s (seen in test/test_two_hosts.py). With non-blocking sends a full
  buffer drops the datagram instead, and reliable topics resend it when the link is back.

  Why shared memory stays here: the processes of one robot must keep talking while its link
  to the base station is down. With UDP alone the controller's zeros stopped reaching a
  process on its own host 0.09 s into an outage (test/test_two_hosts.py, tried with a
  UDP-only profile): they go to each other's address on that link, most likely through the
  same socket as the datagrams queued for the lost peer, which fill its buffer. Shared memory
  carries them instead. Its cost: a peer SIGKILLed while it held its port's mutex can stall a
  publisher 1-3 s (seen with LOCALHOST, 6 stalls in 50 runs of test/test_faults.py; with this
  profile and SUBNET none in 18).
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
    <participant profile_name="ssl_omni_non_blocking" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>ssl_omni_shm</transport_id>
          <transport_id>ssl_omni_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
