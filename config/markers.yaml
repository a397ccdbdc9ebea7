# Parameters of the markers node (edgefbg_ros.viewer.marker_geometry.MarkersConfig documents each).
# ros2 run edgefbg_ros markers --ros-args --params-file config/markers.yaml
/**:
  ros__parameters:
    frame_id: "fbg_base"      # frame of markers whose input has an empty frame_id (else copied)
    shape: true               # /fbg/shape: line strip + spheres (namespace shape)
    truth: true               # /mocap/markers: spheres of the visible markers (namespace truth)
    tip_uncertainty: true     # /fbg/tip covariance ellipsoid, where a model publishes it
    shape_color: [0.82, 0.29, 0.36, 1.0]        # r, g, b, a in [0, 1]
    truth_color: [0.63, 0.63, 0.64, 1.0]
    uncertainty_color: [0.14, 0.56, 1.0, 0.35]
    line_width: 0.004         # m
    sphere_size: 0.006        # m, spheres at the shape points
    truth_size: 0.008         # m, ground-truth spheres
    confidence: 0.9           # probability mass inside the uncertainty ellipsoid
    lifetime_s: 1.0           # markers vanish this long after their last update; 0 = never
    max_rate_hz: 30.0         # most arrays per second and layer; 0 = one per input message
    qos_depth: 10             # best-effort history depth of the subscriptions
