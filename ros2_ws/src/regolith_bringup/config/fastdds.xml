<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS defaults for the regolith graph (rmw_fastrtps_cpp, the pip wheels' middleware).
  env.sh and the graph launcher point FASTRTPS_DEFAULT_PROFILES_FILE here unless it is set already.

  Why: a participant that misses part of another's discovery at start-up learns of it only at the
  next periodic announcement, every 3 s by default. In about 1 of 3 graph starts on a 2-core machine
  the policy's ee_pose reader was matched that late, so the lockstep graph stood still for 3.2 s at
  the episode's first step (the controller's ee_pose resends at 1 s and 2 s were lost too). With
  announcements every 0.25 s none of 8 starts stalled. The lease (how long a silent participant is
  kept) stays at its default of 20 s.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="regolith_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>250000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
