<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>reel_annotator</name>
  <version>0.1.0</version>
  <description>
    Reel: an rqt_bag-style Qt (PySide6 + pyqtgraph) timeline for recorded episode bags, to
    scrub, play and give time ranges human rewards that go back to the learner.
  </description>

  <maintainer email="maintainers@users.noreply.idrrlon.example">Idrrlon maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- A generic timeline of bags: the bag model reads the recorder's run index and bag layout
       (idrrl_bags); topics, the annotation format and the arm's and mazes' descriptions are
       the contract (idrrl_interfaces); the error root is shared by all packages
       (idrrl_common). Neither the simulator nor the learner is needed to run it. -->
  <exec_depend>idrrl_common</exec_depend>
  <exec_depend>idrrl_interfaces</exec_depend>
  <exec_depend>idrrl_bags</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- One writer per annotation file (session.py): a second reel window opens read-only. -->
  <exec_depend>python3-filelock</exec_depend>
  <!-- PySide6, pyqtgraph, rosbags, mcap and mcap-ros2-support come from pip
       (requirements.txt at the repository root). -->

  <!-- The tests record real arm and maze episodes (arm_sim.sample_run, the learner's bag
       writers); the reel itself reads any bag and draws the arm and the mazes from
       idrrl_interfaces. -->
  <test_depend>arm_sim</test_depend>
  <test_depend>idrrl_learner</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
