<?xml version="1.0" encoding="UTF-8" ?>
<!-- aeroelastic_twin's Fast DDS participant defaults (nodes/ros_common.dds_defaults loads it
     when neither FASTRTPS_DEFAULT_PROFILES_FILE nor FASTDDS_DEFAULT_PROFILES_FILE is set).
     Why: a reliable publisher waits for the acknowledgements of every matched reader, and
     a reader whose process died stays matched until its participant's lease expires (Fast
     DDS default 20 s). A Rerun logger killed mid-session stalled the simulator for about
     15 s wall, and 11,076 samples were dropped (max_catchup_s); with a 3 s lease, announced
     every 0.5 s, none (test_nodes_session.py). A process stopped for less than 3 s (SIGSTOP,
     a swap storm) stays matched. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="aeroelastic_twin_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseDuration><sec>3</sec><nanosec>0</nanosec></leaseDuration>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
