<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>idrrl_learner</name>
  <version>0.1.0</version>
  <description>
    Iterative dimensionality-reduced reinforcement learning (IDRRL): a ROS-free core (tile coding,
    Q-learning, DRRL, IDRRL, reducers, benchmark domains, experiments) and a thin rclpy learner node.
  </description>

  <maintainer email="maintainers@users.noreply.idrrlon.example">Idrrlon maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>idrrl_common</exec_depend>
  <exec_depend>idrrl_interfaces</exec_depend>
  <exec_depend>idrrl_bags</exec_depend>
  <!-- The learner node learns on the arm: the topic contract, arm_spec and the action ->
       acceleration map come from arm_sim (which depends on idrrl_common only). -->
  <exec_depend>arm_sim</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- torch, rosbags, mcap and mcap-ros2-support have no rosdep keys: they come from pip
       (requirements.txt at the repository root). So do numba (the swimmer kernel;
       optional) and ray (ray[client], for
       the Ray backend of idrrl-experiment only; imported lazily, nothing else needs it),
       gymnasium (idrrl_learner.gymnasium_envs, imported only by who uses it) and
       stable-baselines3 (its tests and the SB3 baseline). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
