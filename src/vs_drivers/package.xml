<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vs_drivers</name>
  <version>0.1.0</version>
  <description>Pioneer ARCOS + VISCA, NXC-100 point-to-point queue, dSPACE-style torque link; sim and hardware backends</description>
  <maintainer email="dev@visual-servoing.invalid">Visual servoing team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>vs_runtime</exec_depend>
  <exec_depend>vs_common</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>vs_control</exec_depend>
  <exec_depend>vs_perception</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
