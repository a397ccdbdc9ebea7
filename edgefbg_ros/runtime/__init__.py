"""ROS-free runtime: the ONNX shape model, frame checks, pose math, latency statistics.

Needs only numpy and onnxruntime, so the same code serves the inference node, the benchmark
and offline evaluation (docs/design.md §4, §7).
"""

from edgefbg_ros.runtime.frames import FrameCheck, FrameLimits, RejectReason, check_frame
from edgefbg_ros.runtime.model import ModelContractError, ShapeModel
from edgefbg_ros.runtime.poses import tangent_quaternions

__all__ = [
    'FrameCheck', 'FrameLimits', 'ModelContractError', 'RejectReason', 'ShapeModel',
    'check_frame', 'tangent_quaternions',
]
