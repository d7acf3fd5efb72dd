<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS defaults for the AAN graph on one host (rmw_fastrtps reads this file through
     FASTRTPS_DEFAULT_PROFILES_FILE; ./rehab session and the tests set it, a deployment may too).
     The ROS QoS of every endpoint still comes from the code; only timing changes here:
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
  </data_writer>
</profiles>
