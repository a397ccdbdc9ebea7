# Parameters of the viewer node (edgefbg_ros.viewer.viewer_config.ViewerConfig documents each).
# ros2 run edgefbg_ros viewer --ros-args --params-file config/viewer.yaml
/**:
  ros__parameters:
    host: "127.0.0.1"          # loopback only; "0.0.0.0" serves every interface (only when asked)
    port: 8765                 # 0 = any free port (the URL is printed)
    send_hz: 50.0              # page updates per second; a slow tab gets the newest only
    spectra_hz: 10.0           # spectra triplets decoded and pushed per second
    stale_s: 1.0               # a data topic silent this long shows "no data"
    diagnostics_stale_s: 3.0   # /diagnostics comes once a second per node
    rate_window_s: 2.0         # seconds the rates in/out are counted over
    error_window: 1000         # shape/mocap pairs in the live median tip error
    trail_s: 2.0               # seconds of tip trail in 3-D
    qos_depth: 50              # best-effort history depth of the subscriptions
    nice: 10                   # CPU niceness of the viewer: the pipeline gets the CPU first
    foxglove_port: 0           # > 0: the topics for the Foxglove app on ws://host:PORT ([foxglove] extra)
