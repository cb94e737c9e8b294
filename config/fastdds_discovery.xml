<?xml version="1.0" encoding="UTF-8" ?>
<!--
  adl_slew's Fast DDS participant profile: faster discovery, nothing else.

  adl-slew bringup (and everything built on it: demo, bench, faults, the tests) points
  FASTRTPS_DEFAULT_PROFILES_FILE at this file for the processes it starts, unless the
  environment already names a profile file (a lab's own) or selects another RMW.

  Why: with Fast DDS's defaults (5 initial announcements 100 ms apart, then one every 3 s),
  the bringup's monitor saw three of the five nodes of a starting rig only at the next
  periodic announcement: 4.1 s from the processes' start to a connected graph on this
  2-core machine, of which about 2.5 s was waiting. With 10 initial announcements and one
  every 0.5 s it took 1.7-2.0 s (measured with the bench's start-up figure; see the README).
  Both settings are local to each participant (what others rely on is the lease duration,
  left at its default), so a participant with this profile discovers and is discovered by
  participants with the defaults as before. The transports, and so ROS_AUTOMATIC_DISCOVERY_RANGE
  (loopback only here), are the RMW's as without this file.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="adl_slew_discovery" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>10</count>
              <period><sec>0</sec><nanosec>100000000</nanosec></period>
            </initialAnnouncements>
            <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
