<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>aeroelastic_twin</name>
  <version>0.1.0</version>
  <description>Digital twin of a pitch-plunge aeroelastic wind-tunnel rig: simulator, flutter-margin estimator, Rerun logger, rosbag recording and model-discrepancy analysis.</description>
  <maintainer email="aeroelastic-twin@example.com">aeroelastic_twin maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_python</buildtool_depend>

  <!-- ROS client library and the message packages the nodes use -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <!-- launch/twin.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <!-- Python libraries with rosdep keys -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-numba</exec_depend>

  <!-- pip-only: rosbags mcap rerun-sdk pyarrow
       These have no rosdep keys; install them with pip at the versions pinned in
       requirements.txt (pip install -r requirements.txt, or -c constraints.txt):
       rosbags (bag reading), mcap (MCAP writer/reader), rerun-sdk (the Rerun logger and
       its `rerun` CLI; it brings pyarrow). Without them the recorder, the player, the
       bag commands and the Rerun logger cannot start. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
