<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tactile_iht</name>
  <version>0.1.0</version>
  <description>ROS-free core library: scene, PD law, skin model, binarizer, codecs, networks, bag I/O, metrics, mismatch analysis.</description>
  <maintainer email="tactile-iht@example.com">Tactile IHT maintainers</maintainer>
  <license>Apache-2.0</license>
  <!-- Runtime dependencies: rosdep keys (docs/foundation.md: rosdep install over ros2_ws/src), and
       pip: mcap rerun-sdk threadpoolctl mujoco-warp warp-lang
       (no rosdep key; pip install -r requirements.txt, which pins everything tested). -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-mujoco-pip</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-sklearn</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
