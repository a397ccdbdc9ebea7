# Parameters of the recorder node (edgefbg_ros.data.bag.record.RecorderConfig documents each).
# ros2 run edgefbg_ros recorder --ros-args --params-file config/recorder.yaml -p output:=BAG
/**:
  ros__parameters:
    output: ""                # "" = edgefbg_YYYY_MM_DD-HH_MM_SS in the working directory;
                              # the parent directory must exist (a missing one is refused)
    topics: ["/fbg/spectra", "/fbg/wavelengths", "/fbg/shape", "/fbg/path",
             "/mocap/markers", "/diagnostics", "/fbg/tip"]
    regex: ""                 # also record topics matching this, e.g. "/fbg/.*"
    compression: "zstd"       # MCAP chunk compression: zstd, lz4, none
    max_bag_size: 0           # bytes per .mcap before a new file; 0 = no split
    max_bag_duration: 0.0     # seconds per .mcap before a new file; 0 = no split
    rescan_period: 0.5        # seconds between scans for new topics
    flush_period: 0.25        # seconds between chunk flushes (bounds the loss on kill -9)
    diagnostics_period: 1.0
    min_free_mb: 64.0         # stop cleanly, bag closed, below this much free disk (and
                              # refuse to start below it)
    qos_depth: 1000           # reader history per subscription
    session: -1               # ids written to the bag's metadata (custom_data), so that
    setup: -1                 # `edgefbg dataset build` fills its columns; -1 = unknown
    sensor: -1                # (session: numbered by dataset build; setup/sensor: 0)
