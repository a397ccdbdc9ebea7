"""edgefbg_ros: edge-FBG fiber shape sensing on ROS 2 Jazzy.

ROS-free core: ``sim`` (digital twin), ``data`` (data sets, bags), ``learn`` (PyTorch; the only
subpackage that imports torch), ``runtime`` (ONNX inference), ``evaluate``, ``baselines``.
Thin ROS 2 nodes live in ``nodes``; the offline command line in ``cli``.
"""

__version__ = '0.1.0'
