# Parameters of the recorder (node ellipsoid_recorder):
#   ros2 run ellipsoid_ros recorder --ros-args --params-file config/recorder.yaml -p output:=runs/my_run
# Writes a rosbag2 folder (metadata.yaml + <folder>_0.mcap) that ros2 bag, Foxglove and rosbags read.
# SIGINT or SIGTERM closes the file; after a crash, `ellipsoid reindex <folder>` recovers it.
ellipsoid_recorder:
  ros__parameters:
    output: ""                     # recording folder; empty: runs/<UTC timestamp> (relative to the cwd)
    topics:                        # relative names resolve in the node's namespace
      - obstacles
      - target
      - container/setpoint
      - container/plan
      - container/markers
      - formation/goals
      - formation/poses
      - diagnostics
    all_topics: false              # true: every topic that appears (ros2 bag record -a)
    chunk_size: 65536              # bytes per MCAP chunk; a crash loses at most the chunk in progress
    flush_period: 0.5              # seconds after which a chunk in progress is written out anyway
    discovery_period: 0.2          # seconds between polls for topics that appeared
    queue_depth: 1000              # subscription history depth (keeps up with bursts)
    diagnostics_rate: 1.0          # diagnostics (messages, rate, bytes on disk, refused topics), Hz
