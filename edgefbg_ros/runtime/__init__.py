"""ROS-free runtime: the ONNX shape model, frame checks, pose math, latency statistics.

Needs only numpy and onnxruntime, so the same code serves the inference node, the benchmark
and offline evaluation (docs/design.md §4, §7). Import the submodules (``runtime.onnx_model``,
``runtime.frames``, ...): the package itself imports nothing, so the data layer can use the
frame rules of ``runtime.frames`` without loading onnxruntime.
"""
