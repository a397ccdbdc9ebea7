<?xml version="1.0"?>
<!--
  Bring-up of one fiber (docs/design.md §3): driver + infer + markers (fbg/markers for RViz and
  Foxglove), and optionally the viewer and the recorder, in one namespace, with a static
  transform from the robot's frame to the fiber's base.

    ros2 launch edgefbg_ros edgefbg.launch.xml
    ros2 launch edgefbg_ros edgefbg.launch.xml namespace:=left frame_id:=left_base \
        parent_frame:=tool0 x:=0.02 yaw:=1.5708 backend:=seabreeze viewer:=true
    ros2 launch edgefbg_ros edgefbg.launch.xml driver:=false   # no driver, e.g. beside a player

  Every argument is listed by `ros2 launch edgefbg_ros edgefbg.launch.xml -s`. The parameter files
  default to the package's config/; a `-p`-style argument given here overrides the file.
  test/package/test_launch.py checks every executable, file and argument this file names.
-->
<launch>
  <arg name="namespace" default="" description="namespace of every node and topic ('' = the root: /fbg/...)"/>
  <arg name="frame_id" default="fbg_base" description="frame of the fiber's base: spectra, shapes and markers"/>
  <arg name="parent_frame" default="world" description="robot frame the fiber's base is fixed to"/>
  <arg name="x" default="0.0" description="base position in parent_frame, m"/>
  <arg name="y" default="0.0" description="base position in parent_frame, m"/>
  <arg name="z" default="0.0" description="base position in parent_frame, m"/>
  <arg name="roll" default="0.0" description="base orientation in parent_frame, rad"/>
  <arg name="pitch" default="0.0" description="base orientation in parent_frame, rad"/>
  <arg name="yaw" default="0.0" description="base orientation in parent_frame, rad"/>
  <arg name="backend" default="sim" description="driver backend: sim | replay | seabreeze"/>
  <arg name="model_path" default="" description="ONNX model for infer ('' = the shipped model)"/>
  <arg name="driver_params" default="$(find-pkg-share edgefbg_ros)/config/driver.yaml" description="driver parameter file"/>
  <arg name="infer_params" default="$(find-pkg-share edgefbg_ros)/config/infer.yaml" description="infer parameter file"/>
  <arg name="viewer_params" default="$(find-pkg-share edgefbg_ros)/config/viewer.yaml" description="viewer parameter file"/>
  <arg name="recorder_params" default="$(find-pkg-share edgefbg_ros)/config/recorder.yaml" description="recorder parameter file"/>
  <arg name="markers_params" default="$(find-pkg-share edgefbg_ros)/config/markers.yaml" description="markers parameter file"/>
  <arg name="autostart" default="true" description="driver and infer configure and activate themselves (false: they wait for `ros2 lifecycle set`)"/>
  <arg name="driver" default="true" description="start the driver (false: spectra come from elsewhere, e.g. a player)"/>
  <arg name="markers" default="true" description="publish fbg/markers (MarkerArray: shape, mocap truth, tip uncertainty) for RViz and Foxglove; nothing while no one subscribes"/>
  <arg name="viewer" default="false" description="start the live viewer page"/>
  <arg name="recorder" default="false" description="record every topic to a rosbag2 MCAP bag"/>
  <arg name="recorder_output" default="" description="bag directory for the recorder ('' = a dated name in the working directory)"/>

  <node pkg="edgefbg_ros" exec="driver" name="driver" namespace="$(var namespace)" if="$(var driver)">
    <param from="$(var driver_params)"/>
    <param name="backend" value="$(var backend)"/>
    <param name="frame_id" value="$(var frame_id)"/>
    <param name="autostart" value="$(var autostart)"/>
  </node>

  <node pkg="edgefbg_ros" exec="infer" name="infer" namespace="$(var namespace)">
    <param from="$(var infer_params)"/>
    <param name="model_path" value="$(var model_path)"/>
    <param name="frame_id" value="$(var frame_id)"/>
    <param name="autostart" value="$(var autostart)"/>
  </node>

  <node pkg="edgefbg_ros" exec="markers" name="markers" namespace="$(var namespace)" if="$(var markers)">
    <param from="$(var markers_params)"/>
    <param name="frame_id" value="$(var frame_id)"/>
  </node>

  <node pkg="edgefbg_ros" exec="viewer" name="viewer" namespace="$(var namespace)" if="$(var viewer)">
    <param from="$(var viewer_params)"/>
  </node>

  <node pkg="edgefbg_ros" exec="recorder" name="recorder" namespace="$(var namespace)" if="$(var recorder)">
    <param from="$(var recorder_params)"/>
    <param name="output" value="$(var recorder_output)"/>
  </node>

  <node pkg="tf2_ros" exec="static_transform_publisher" name="fbg_base_transform" namespace="$(var namespace)"
        args="--x $(var x) --y $(var y) --z $(var z) --roll $(var roll) --pitch $(var pitch) --yaw $(var yaw) --frame-id $(var parent_frame) --child-frame-id $(var frame_id)"/>
</launch>
