<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vs_sim</name>
  <version>0.1.0</version>
  <description>pybullet stand-in for the robots: camera rendering, physics, /clock, ground truth</description>
  <maintainer email="dev@visual-servoing.invalid">Visual servoing team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>vs_runtime</exec_depend>
  <exec_depend>vs_common</exec_depend>
  <exec_depend>vs_control</exec_depend>
  <exec_depend>vs_perception</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-pybullet-pip</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
