<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>idrrl_bringup</name>
  <version>0.1.0</version>
  <description>
    The graph level of IDRRL: idrrl-bringup (the simulator, the learner and the recorder as one
    run, with one parameters file), its parameters files and launch file, idrrl-train (training
    through the graph), idrrl-offline and idrrl-graph-check (checks of a graph run against its
    bags and against the same run in process). Depends on the nodes' packages, never the
    other way round.
  </description>

  <maintainer email="maintainers@users.noreply.idrrlon.example">Idrrlon maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>idrrl_common</exec_depend>
  <!-- The nodes it starts (resolved through the ament index) and whose parameters, bags and
       run directories it reads. -->
  <exec_depend>arm_sim</exec_depend>
  <exec_depend>idrrl_learner</exec_depend>
  <!-- idrrl-offline reads the recorder's bags through the bag code and the topic contract. -->
  <exec_depend>idrrl_bags</exec_depend>
  <exec_depend>idrrl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- The launch file (apt installs only) needs launch and launch_ros, which the PyPI wheels
       do not have; idrrl-bringup does not. The reel annotator is only named in the end
       summary (resolved if installed). rosbags (idrrl-offline reads the bags) comes from pip
       (requirements.txt). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
