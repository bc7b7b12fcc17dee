# The recorder node's parameters: one-to-one regolith_bringup.nodes.parameters.RecorderConfig's fields
# at their defaults (tests/test_node_configs.py keeps the three equal), each the counterpart of the
# `ros2 bag record` option of the same name; an option given on the command line wins. "/**": any node
# name (rosbag2_recorder by default, `recorder` in a graph).
#   ros2 run regolith_bringup recorder --ros-args --params-file <this file>
/**:
  ros__parameters:
    output: ""                      # bag folder (must not exist); "": rosbag2_<date-time> in the working directory
    topics: []                      # topics to record; none (and no regex): every topic
    all_topics: false               # every topic (hidden ones aside)
    all: false                      # the same (ros2 bag record -a)
    regex: ""                       # record the topics this regular expression finds
    exclude_regex: ""               # ... but not those it finds
    exclude_topics: []              # ... nor these
    include_hidden_topics: false    # topics of the ROS implementation (a name part starting with _)
    no_discovery: false             # only the topics there at start-up
    polling_interval: 100           # ms between looks at the graph for new topics
    storage_preset_profile: "none"  # none (chunked), fastwrite (no chunks), zstd_fast, zstd_small
    flush_interval: 1.0             # s: the chunk in progress written out at least this often
    custom_data: []                 # key=value strings, into metadata.yaml's custom_data
