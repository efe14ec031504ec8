<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>idrrl_common</name>
  <version>0.1.0</version>
  <description>
    What the IDRRL packages share: the root of their exceptions, atomic file writes, the
    Gymnasium-style domain protocol and the node spin helper. Lets arm_sim and idrrl_learner
    depend on it instead of on each other.
  </description>

  <maintainer email="maintainers@users.noreply.idrrlon.example">Idrrlon maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
