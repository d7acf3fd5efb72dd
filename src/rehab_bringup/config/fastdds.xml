<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of the AAN graph (rmw_fastrtps reads this file through
     FASTRTPS_DEFAULT_PROFILES_FILE; ./rehab env, ./rehab session and the tests set it, a deployment
     should too). The ROS QoS of every endpoint still comes from the code. Here:
     - the graph's partition, "rehab": every reader and writer of a process started with this file is
       in it, so it matches only processes started with it too. A ROS 2 process without it (the
       default partition) on the same domain is still seen by the graph API, but it neither hears the
       graph nor is heard by it. ros_discovery_info (rmw's map of endpoints to node names) stays in the
       default partition, so that such a stranger is named. Isolation, not authentication: anyone who
       loads this file joins (README: trust on the graph);
     - heartbeats every 50 ms instead of 3 s, so a writer learns within ~50 ms that its last
       messages were acknowledged (nodes linger at the end until they are);
     - participants announce themselves every 0.5 s instead of 3 s, so a graph assembles quickly. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="rehab_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseDuration><sec>10</sec></leaseDuration>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
          <initialAnnouncements><count>10</count><period><sec>0</sec><nanosec>100000000</nanosec></period></initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="rehab_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
    </times>
    <propertiesPolicy>
      <properties><property><name>partitions</name><value>rehab</value></property></properties>
    </propertiesPolicy>
  </data_writer>
  <data_reader profile_name="rehab_reader" is_default_profile="true">
    <propertiesPolicy>
      <properties><property><name>partitions</name><value>rehab</value></property></properties>
    </propertiesPolicy>
  </data_reader>
  <!-- by topic name: these two replace the defaults above (no partition) -->
  <data_writer profile_name="ros_discovery_info">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
  <data_reader profile_name="ros_discovery_info"/>
</profiles>
