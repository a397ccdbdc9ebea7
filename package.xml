<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>edgefbg_ros</name>
  <version>0.1.0</version>
  <description>Edge-FBG fiber shape sensing for ROS 2 Jazzy: spectrometer driver, real-time ONNX
    shape inference, MCAP record/replay, and the offline pipeline (digital twin, Siamese CNN
    training, Hyperband search, evaluation, export).</description>
  <maintainer email="edgefbg@example.org">edgefbg_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- What the nodes import (test/package/test_package_xml.py keeps this in step with the
       code). The offline pipeline (edgefbg train, tune, ...) is not a runtime dependency:
       its packages are test_depend below and the pip extras `offline` / `train`. -->
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- driver and infer are managed (lifecycle) nodes with ~/reset (std_srvs Trigger) -->
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <!-- the markers node: MarkerArray of the shape for RViz and Foxglove -->
  <exec_depend>visualization_msgs</exec_depend>
  <!-- launch/edgefbg.launch.xml: `ros2 launch` and the static transform to fbg_base -->
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>launch_xml</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- the driver's default backend `sim` (the digital twin) -->
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- the viewer's web server -->
  <exec_depend>python3-aiohttp</exec_depend>
  <!-- infer; a pip key: rosdep's pip installer stops at PEP 668 on Ubuntu 24.04
       (ros-infrastructure/rosdep#978): skip it with `rosdep install ... skip-keys
       python3-onnxruntime-pip` and pip-install onnxruntime in the venv (README, Install). -->
  <exec_depend>python3-onnxruntime-pip</exec_depend>
  <!-- No rosdep key exists for mcap and rosbags (the bag nodes, the viewer's CDR decoding, the
       driver's replay backend), nor for the optional seabreeze (the seabreeze backend) and
       foxglove-sdk (the viewer's Foxglove bridge): pip, README "Install beside a system ROS". -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-matplotlib</test_depend>
  <test_depend>python3-sklearn</test_depend>
  <test_depend>python3-tqdm</test_depend>
  <test_depend>python3-sqlalchemy</test_depend>
  <!-- The tests also need torch, optuna, onnx and mcap-ros2-support, which have no rosdep key
       (pip extras `train` and `dev`); chromium and a PostgreSQL server are optional (skips). -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
