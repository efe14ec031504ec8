<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>idrrl_interfaces</name>
  <version>0.1.0</version>
  <description>
    The contract of the IDRRL graph, importable without rclpy: every topic, message type, QoS
    and frame of the arm, the QoS conversions (rclpy profile, rosbag2 metadata, playback), the
    readers of the few CDR fields the tools need, CDR written from a template and read by field
    layout, and the errors of recorded data.
  </description>

  <maintainer email="maintainers@users.noreply.idrrlon.example">Idrrlon maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>idrrl_common</exec_depend>
  <!-- arm_description (forward kinematics) and cdr_layout (fields of many messages at once). -->
  <exec_depend>python3-numpy</exec_depend>
  <!-- Imported lazily, by qos_profile and message_class only. -->
  <exec_depend>rclpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
