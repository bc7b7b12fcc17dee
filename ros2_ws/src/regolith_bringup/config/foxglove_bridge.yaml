# The Foxglove bridge's parameters: one-to-one regolith_bringup.nodes.parameters.FoxgloveBridgeConfig's
# fields at their defaults (tests/test_foxglove_bridge.py keeps the three equal). "/**": any node name
# (foxglove_bridge by default).
#   ros2 run regolith_bringup foxglove_bridge --ros-args --params-file <this file>
# then open Foxglove on ws://127.0.0.1:8765 (Open connection > Foxglove WebSocket).
/**:
  ros__parameters:
    port: 8765                # WebSocket port; 0: any free port (the one bound is logged)
    address: "127.0.0.1"      # the interface to listen on; "0.0.0.0": every one (other hosts too)
    topics: []                # topics to serve; none: every topic (hidden ones aside)
    exclude_regex: ""         # ... but not those this regular expression finds
    tf_rate: 50.0             # Hz: the most the arm's frames are sent (/joint_states comes at 250 Hz)
    backlog: 256              # messages queued per client; a client slower than the graph loses its oldest
    polling_interval: 500     # ms between looks at the graph for new topics
