# Parameters of the inference node (edgefbg_ros.nodes.infer.InferConfig documents each).
# ros2 run edgefbg_ros infer --ros-args --params-file config/infer.yaml
/**:
  ros__parameters:
    model_path: ""            # "" = the shipped models/edgefbg_siamese.onnx; live: a new file is checked, then swapped in
    providers: "cpu"          # e.g. "tensorrt,cuda,cpu"; unavailable ones are skipped
    intra_op_threads: 1       # onnxruntime threads; 0 = one per core
    frame_id: "fbg_base"      # PoseArray, Path and every pose in it
    overload_policy: "batch"  # batch: all pending frames in one call; latest: newest only
    max_batch: 64
    max_pending: 64
    inline: true              # a lone frame runs on the executor thread (no hand-over)
    latency_budget_ms: 50.0   # shape within this of its stamp, else the frame is dropped; 0 = off
    late_shapes: "drop"       # a shape ready after its budget anyway: drop (counted) or publish
    latency_headroom_ms: 5.0  # end of the budget kept for delivery: shapes leave within budget - this
    warmup: true
    negative_floor: -1000.0   # counts; lower = broken dark correction
    saturation_counts: 62000.0
    max_saturated_bins: 0
    min_peak_counts: 2000.0   # a spectrum peaking below this has no light; 0 = off
    smoothing_ms: 0.0         # causal low-pass on the shapes (lag ~ this); 0 = raw per frame
    smoothing_reset_ms: 100.0 # a gap longer than this restarts the filter from the new shape
    noise_warn_ratio: 1.5     # WARN when the spectra's noise s.d. exceeds this x the model's training's; 0 = off
    shape_check: true         # refuse shapes the fiber cannot take (spacing, curvature, coils, self-intersection)
    max_curvature: 0.0        # 1/m; 0 = the model file's edgefbg.shape_limits (else the default)
    input_score_warn: 0.0     # input score above this = unlike training; 0 = the file's 99.9th percentile
    input_score_warn_fraction: 0.5  # WARN while more than this fraction of the window scores above it; 1 = off
    tip_sigma_warn_m: 0.02    # a model with points_sigma: WARN while over half the window's tip sigmas exceed this (m)
    diagnostics_period: 1.0
    log_throttle_s: 2.0
    autostart: true           # configure + activate at start; false = wait for `ros2 lifecycle set`
    # /fbg/spectra is taken best effort, depth 5 (sensor data, docs/design.md §3). At ~1 kHz on a
    # busy machine a scheduling stall longer than 5 frames loses frames in DDS before the
    # node sees them (benchmarks/bench_pipeline.py --depth); a deeper reader queue costs no
    # latency in normal operation, because pending frames are drained and batched:
    # qos_overrides:
    #   /fbg/spectra:
    #     subscription: {reliability: best_effort, depth: 50}
