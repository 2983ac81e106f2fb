<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS profile the ssl_omni_control nodes start with when no profile file is set
  (FASTRTPS_DEFAULT_PROFILES_FILE and FASTDDS_DEFAULT_PROFILES_FILE unset): the built-in
  transports (shared memory and UDPv4), with UDP sends that never block.

  Why: Fast DDS publishes in the caller's thread, and its UDP sockets block when their send
  buffer is full. When a link loses carrier (a robot's Wi-Fi drops), Linux resolves the peer's
  address again and queues the datagrams meanwhile (unres_qlen_bytes, 212992 B by default, as
  large as a socket's send buffer); once the queue holds the buffer, every send blocks until
  the resolution fails, about 3 s later. A node publishing across the link then stalls: its
  control loop stops for 3 s (seen in test/test_two_hosts.py). With non-blocking sends a full
  buffer drops the datagram instead, and reliable topics resend it when the link is back.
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
