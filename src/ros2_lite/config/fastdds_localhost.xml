<?xml version="1.0" encoding="UTF-8"?>
<!--
  Localhost-only discovery for up to 120 ROS 2 processes per domain on this host (Fast DDS 2.14).

  Like rmw_fastrtps's ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (no multicast, initial peer
  127.0.0.1), with two differences. UDPv4 on the loopback interface only, no shared memory:
  with Fast DDS 2.14 a process SIGKILLed while it uses a shared-memory port can leave the port
  locked, and a later participant on the domain then hangs in its recovery (eProsima/Fast-DDS
  issues 6484/6485); the line is built to survive SIGKILLed nodes. And that mode hard-codes
  maxInitialPeersRange = 32 (rmw_fastrtps_shared_cpp/src/participant.cpp), so a participant
  announces itself only to the ports of participant indices 0..31 and two processes with higher
  indices never discover each other. 120 covers every participant index whose ports lie inside
  one domain's block of 250 ports (7400 + 250 * domain + 11 + 2 * 119 < next block), so
  announcements never reach a neighbouring domain.

  Announcements every 0.5 s (below). Used with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT (the rmw then leaves discovery to this
  default profile) and FASTRTPS_DEFAULT_PROFILES_FILE=<this file>; see ros2_lite.api.ament.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>localhost_udp</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>120</maxInitialPeersRange>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="localhost_discovery" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>localhost_udp</transport_id>
        </userTransports>
        <builtin>
          <!-- Announce every 0.5 s, not every 3 s: a participant that was up before the others
               (a tool, an injector, a surviving node when one respawns) learns of a new one
               only at its next announcement; measured here, a tool saw the line's nodes up
               to 3.6 s after they matched each other, and within 1.7 s with 0.5 s. -->
          <discovery_config>
            <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
          </discovery_config>
          <!-- A unicast locator and no multicast one: no multicast discovery. -->
          <metatrafficUnicastLocatorList>
            <locator>
              <udpv4/>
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
    <!-- Reliable writers announce what they hold every 0.1 s, not every 3 s: a reader that
         lost samples (a node hung by SIGSTOP while messages kept coming, its socket buffer
         full) asks for them again at the next heartbeat, and until then every later sample
         of that writer waits behind the gap. Measured here: a supervisor stopped for one
         second heard its peers again 2.4 s after it continued. -->
    <data_writer profile_name="tank_line_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
