# The default graph: one 15 s excavation episode on the CPU, lockstep, recorded.
# Start it with:  ros2 run regolith_bringup graph [this file] [--set node.param=value ...]
graph:
  use_sim_time: true
  required: [simulator]          # the graph stops when the simulator has run its episodes
  stop_order: [foxglove_bridge, policy, controller, depth_camera, simulator, recorder]
  state_listeners: [controller, policy, depth_camera, recorder]   # the simulator waits for them
  command_sources: [policy]      # ... and for an osc_command writer of one of these
  foxglove: false                # true (or --set graph.foxglove=true): watch the graph live in Foxglove,
                                 # ws://127.0.0.1:8765 (the foxglove_bridge node below; README)

nodes:
  simulator:
    package: regolith_sim
    executable: simulator
    parameters:
      mode: lockstep
      command_timeout: 10.0      # wall s to wait for an effort command: generous, so that a loaded
                                 # machine only slows a lockstep run down and never changes it
      episodes: 1
      seed: 0
      tool: specialist           # the specialist agent's static tool; "" = a tool drawn from the training
                                 # distribution per episode; e.g. "flat_shovel", "seed:7"
      terrain: seed:0
      particles: 3000
      substeps: 4
      iterations: 2              # 4 in the physical validation; at 4 x 2 the CPU episode takes 1.5 min
                                 # (2 x 4, as steep piles as 4 x 4: 2 min; README's table)
      device: cpu
      pointcloud_rate: 10.0
      metrics_rate: 1.0
      episode_duration: 15.0

  controller:
    package: regolith_osc_controller
    executable: controller
    parameters:
      mode: adaptive
      follow_tool_geometry: true
      command_lockstep: true
      command_rate_hz: 50.0
      command_wait_timeout: 10.0

  policy:
    package: regolith_policy
    executable: policy
    parameters:
      agent: scripted
      mode: adaptive
      pile_center: [0.5, 0.0]
      pile_top: -0.118             # the settled default pile's top (z_ref of terrain seed:0)

  depth_camera:
    package: regolith_sim
    executable: depth_camera
    enabled: true
    parameters:
      rate: 5.0
      cloud_wait: 10.0             # wall s a frame may wait for its cloud (the newest not newer than its
                                   # state), so that a lockstep run's frames never depend on which of
                                   # the two came first; generous, as command_timeout

  recorder:
    package: regolith_bringup
    executable: recorder
    parameters:
      output: ""                 # "" = rosbag2_<date-time> in the working directory, like ros2 bag record
      use_sim_time: false        # log times from the middleware's wall clock, as rosbag2 does by default
                                 # (with sim time it would drop everything before its first /clock)
      all_topics: true

  foxglove_bridge:               # on with graph.foxglove; no state listener: the lockstep never waits for it
    package: regolith_bringup
    executable: foxglove_bridge
    enabled: false               # graph.foxglove decides
    parameters:
      port: 8765
      address: 127.0.0.1         # this machine only; 0.0.0.0 serves other hosts too
