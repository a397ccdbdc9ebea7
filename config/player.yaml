# Parameters of the player node (edgefbg_ros.data.bag.play.PlayerConfig documents each).
# ros2 run edgefbg_ros player --ros-args --params-file config/player.yaml -p bag:=BAG
/**:
  ros__parameters:
    bag: ""                   # bag directory or bare .mcap (required); a damaged one
                              # plays its complete chunks
    rate: 1.0                 # playback speed factor
    loop: false
    start_offset: 0.0         # seconds of the bag to skip (latched topics still sent)
    topics: [""]              # topics to play; [""] or [] = all
    remap: [""]               # e.g. ["/fbg/spectra:=/replay/spectra"]
    clock: 0.0                # Hz of /clock (rosgraph_msgs/Clock); 0 = off
    wait_for_subscribers: 0   # wait until every publisher has this many subscribers
    wait_for_topics: [""]     # per topic, e.g. ["/fbg/spectra:=2"] (inference node + recorder)
    wait_for_matched: false   # count only readers whose /diagnostics say they matched the player
    wait_timeout: 30.0
    delay: 0.0                # s after the subscribers are there before playing
    qos_depth: 100            # history of volatile publishers
