<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tactile_iht</name>
  <version>0.1.0</version>
  <description>ROS-free core library: scene, PD law, skin model, binarizer, codecs, networks, bag I/O, metrics, mismatch analysis.</description>
  <maintainer email="tactile-iht@example.com">Tactile IHT maintainers</maintainer>
  <license>Apache-2.0</license>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
