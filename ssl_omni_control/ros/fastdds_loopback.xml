<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS profile the ssl_omni_control nodes start with for
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST when no profile file is set and ROS_STATIC_PEERS is
  empty: what LOCALHOST means (discovery and data on this host only, by unicast to the
  participants' well-known ports on 127.0.0.1), carried by UDPv4 on the loopback interface
  alone, with sends that never block, and no shared memory. The nodes then tell rmw_fastrtps
  ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT, since for LOCALHOST rmw_fastrtps_cpp of Jazzy
  replaces the profile's transports with its own shared-memory and UDPv4 ones.

  Why no shared memory: a push into a peer's shared-memory port takes that port's interprocess
  mutex with a fixed 1 s timeout (Fast DDS 2.14, compiled in), in the publishing thread. A
  peer SIGKILLed while one of its threads held the mutex leaves it locked: the controller's
  publish of wheel_current_commands then blocked in SharedMemManager::Port::try_push ->
  boost::interprocess::interprocess_mutex::lock for 1.0 s, then about 2 s more on the
  writer's own mutex (test/test_faults.py, in about 1 run in 4; stacks from py-spy dump
  native). On loopback alone UDP has no lost link to share a socket with (the reason
  fastdds_profile.xml keeps shared memory), and carries the 1 kHz streams as well.
  Other processes on LOCALHOST (ros2 topic echo, a planner) still talk to these nodes: they
  send to 127.0.0.1 as these do, over UDP, the one transport both sides have.

  maxInitialPeersRange: discovery tries the ports of participants 0..31 on 127.0.0.1, as
  rmw_fastrtps does for LOCALHOST (Fast DDS's default of 4 finds only the first four
  processes of a domain).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>ssl_omni_udp_loopback</transport_id>
        <type>UDPv4</type>
        <non_blocking_send>true</non_blocking_send>
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="ssl_omni_loopback" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>ssl_omni_udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <!-- A unicast locator and no multicast one: no SPDP multicast (as LOCALHOST). -->
          <metatrafficUnicastLocatorList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="ssl_omni_writer" is_default_profile="true">
      <qos>
        <data_sharing>
          <kind>OFF</kind>
        </data_sharing>
      </qos>
    </data_writer>
    <data_reader profile_name="ssl_omni_reader" is_default_profile="true">
      <qos>
        <data_sharing>
          <kind>OFF</kind>
        </data_sharing>
      </qos>
    </data_reader>
  </profiles>
</dds>
