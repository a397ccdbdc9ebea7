# Parameters of the driver node (edgefbg_ros.nodes.driver.DriverConfig documents each).
# ros2 run edgefbg_ros driver --ros-args --params-file config/driver.yaml
/**:
  ros__parameters:
    backend: "sim"              # sim | replay | seabreeze
    frame_id: "fbg_base"
    # sim: the digital twin, live
    rate_hz: 100.0
    preset: "paper"             # ideal | paper | harsh
    seed: 0
    sensor: 0                   # which simulated fiber (edgefbg simulate --sensors)
    setup: 0                    # which setup (day) of that fiber
    publish_mocap: true         # ground truth on /mocap/markers (sim, or replayed mocap)
    # replay: a data set (.npz or a directory of them) or a bag directory
    source: ""
    replay_rate_hz: 0.0         # 0 = recorded timing
    loop: true
    restamp: true               # stamp with the send time, as a live driver
    # seabreeze: an Ocean Insight spectrometer (python-seabreeze)
    serial: ""                  # "" = first available
    integration_time_us: 10000
    correct_dark_counts: false
    correct_nonlinearity: false
    dark_file: ""               # .npy, 125 bins on the grid
    reconnect_min_s: 0.5
    reconnect_max_s: 10.0
    saturation_counts: 62000.0
    diagnostics_period: 1.0
    wait_for_subscribers: 0     # start once /fbg/spectra has this many subscribers
    autostart: true             # configure + activate at start; false = wait for `ros2 lifecycle set`
