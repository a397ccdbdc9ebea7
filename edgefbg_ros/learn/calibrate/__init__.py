"""Day calibration of a shipped model (``edgefbg calibrate``; docs/design.md §4).

``fit`` fits the corrections on a short recording of the new day and writes the adapted ONNX
file; ``corrections`` what a new day changes and the correction for each (BatchNorm
statistics, per-bin input gain and offset, a frame rotation, the head); ``onnx_graph`` runs a
model file's graph in torch and splices the corrections into it. It lives under
:mod:`edgefbg_ros.learn` because it runs torch (docs/design.md §7: only ``learn`` imports torch);
nothing else in ``learn`` imports it.
"""
