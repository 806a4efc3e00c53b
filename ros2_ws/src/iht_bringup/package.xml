<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>iht_bringup</name>
  <version>0.1.0</version>
  <description>Launch files, parameter sets, the sim-graph supervisor, recorder and viewer for the in-hand translation graph.</description>
  <maintainer email="tactile-iht@example.com">Tactile IHT maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tactile_iht</exec_depend>
  <exec_depend>iht_ros</exec_depend>
  <exec_depend>sim_bridge</exec_depend>
  <exec_depend>translation_policy</exec_depend>
  <exec_depend>reskin_driver</exec_depend>
  <exec_depend>allegro_driver</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
