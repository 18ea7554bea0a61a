<?xml version="1.0" encoding="UTF-8"?>
<!--
  Discovery across hosts (Fast DDS 2.14): UDPv4 on every interface, no shared memory.

  Used by tank_launch.deployment for the ranges subnet and server (discovery server), with
  ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET: the rmw leaves the participant's discovery as Fast DDS
  has it (multicast announcements on 239.255.0.1, port 7400 + 250 * domain), adds
  ROS_STATIC_PEERS as unicast initial peers, and Fast DDS turns every participant into a
  client of the server named in ROS_DISCOVERY_SERVER.

  maxInitialPeersRange 120, as in fastdds_localhost.xml: a static peer (ROS_STATIC_PEERS) is
  announced to on the ports of participant indices 0..119 of that host, not Fast DDS's
  default 0..3, so a host with more than four ROS processes is found without multicast too;
  120 keeps the announcements inside the domain's block of 250 ports.

  No shared-memory transport: two "hosts" in network namespaces of one machine share /dev/shm,
  and Fast DDS would carry their data through it, so cutting the link between them would not
  cut the data (the partition test needs the link to be the only path); and a process
  SIGKILLed while it uses a shared-memory port can leave the port locked (see
  fastdds_localhost.xml). Between processes on one host the data then goes over UDP on the
  host's interfaces, about as fast for the line's small messages.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udp_only</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>120</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="udp_discovery" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>udp_only</transport_id>
        </userTransports>
      </rtps>
    </participant>
    <!-- Reliable writers' heartbeat every 0.1 s, not 3 s, as in fastdds_localhost.xml: a
         reader that lost samples (a hung node, a healed partition) gets them again within
         0.1 s instead of waiting up to 3 s with every later sample behind the gap. -->
    <data_writer profile_name="tank_line_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
