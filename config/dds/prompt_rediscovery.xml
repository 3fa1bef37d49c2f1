<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS (rmw_fastrtps_cpp) profile for the processes that consume gra_node's outputs (RViz, a planner, a
  bench): they announce themselves every 0.25 s instead of every 3 s, so that a gra_node that restarts is matched
  within ~0.3 s. Without it, a restarted participant on rmw_fastrtps is matched by a long-running one only at that
  one's next announcement in some restarts (measured: 5 of 12 restarts of a plain rclpy publisher, 0.8-2.8 s late),
  and latched outputs arrive only once matched. Use it with
      export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix gra_ros)/share/gra_ros/config/dds/prompt_rediscovery.xml
  in the consumer's shell. It changes only the announcement period (the lease stays Fast DDS's 20 s); transports
  and the discovery range stay what rmw_fastrtps and ROS_AUTOMATIC_DISCOVERY_RANGE make them.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="gra_prompt_rediscovery" is_default_profile="true">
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
