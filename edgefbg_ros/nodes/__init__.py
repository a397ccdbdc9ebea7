"""Thin ROS 2 nodes: messages, parameters, QoS and diagnostics around the ROS-free core.

Executables (docs/design.md §3): ``driver``, ``infer``, ``recorder``, ``player``; each module has a
``main(args=None)`` in the Jazzy demo pattern and runs both as ``ros2 run edgefbg_ros <name>``
and as a plain console script.
"""
