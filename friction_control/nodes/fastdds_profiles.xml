<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profiles of the friction_control nodes (used unless FASTRTPS_DEFAULT_PROFILES_FILE
  or RMW_FASTRTPS_USE_QOS_FROM_XML is set; see friction_control/nodes/qos.py).

  rmw_fastrtps's own choice for every endpoint is the PREALLOCATED_WITH_REALLOC history memory
  policy: each history slot grows to the largest sample it ever held and keeps it. With the
  package's KEEP_LAST 1000 a flood of 8 MB messages on one subscription grew a node by 184 MB
  in 12 s and would have gone on to 8 GB. DYNAMIC allocates each sample's payload as it comes
  and frees it once taken. With RMW_FASTRTPS_USE_QOS_FROM_XML the publication mode comes
  from here too: SYNCHRONOUS, rmw_fastrtps's own default since Humble (ros2/rmw_fastrtps#571;
  ASYNCHRONOUS here cut the lockstep rate to about half, measured), and data sharing stays
  off, as rmw_fastrtps sets it. ROS QoS (reliability, history, depth, durability) still come
  from the code.

  The readers' resource limits are unlimited, so that a reader's ROS depth is its bound: Fast
  DDS's default (5000 samples) capped the recording readers' KEEP_LAST 100000
  (friction_control/nodes/qos.py, RECORDING_DEPTH) at about 6000 samples, measured, and a
  recorder that fell further behind a lockstep loop lost messages.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="friction_control_writer" is_default_profile="true">
    <qos>
      <publishMode>
        <kind>SYNCHRONOUS</kind>
      </publishMode>
      <data_sharing>
        <kind>OFF</kind>
      </data_sharing>
    </qos>
    <historyMemoryPolicy>DYNAMIC</historyMemoryPolicy>
  </data_writer>
  <data_reader profile_name="friction_control_reader" is_default_profile="true">
    <topic>
      <resourceLimitsQos>
        <max_samples>0</max_samples>
        <max_instances>0</max_instances>
        <max_samples_per_instance>0</max_samples_per_instance>
      </resourceLimitsQos>
    </topic>
    <qos>
      <data_sharing>
        <kind>OFF</kind>
      </data_sharing>
    </qos>
    <historyMemoryPolicy>DYNAMIC</historyMemoryPolicy>
  </data_reader>
</profiles>
