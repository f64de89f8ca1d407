<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile for the processes quad_rl starts: short initial announcements so peers
     match in well under a second (docs/design.md §6). The discovery range itself is set by
     ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="quad_rl_fast_discovery" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <initialAnnouncements>
            <count>20</count>
            <period><sec>0</sec><nanosec>50000000</nanosec></period>
          </initialAnnouncements>
          <leaseAnnouncement><sec>0</sec><nanosec>200000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
