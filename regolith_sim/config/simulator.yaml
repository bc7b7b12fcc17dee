# The simulator node's parameters: one-to-one the fields of regolith_sim.nodes.parameters.SimulatorConfig,
# at their defaults (tests/test_node_configs.py keeps the three equal; the graph's config/graph.yaml sets
# the main job's values). All are read-only once the node runs; the node's docstring says what they do.
#   ros2 run regolith_sim simulator --ros-args --params-file simulator.yaml -p mode:=free_running
simulator:
  ros__parameters:
    # --- stepping -------------------------------------------------------------------------------
    mode: lockstep                # lockstep (each step waits for its effort command) | free_running
    real_time_factor: 1.0         # free_running: sim s per wall s
    command_timeout: 2.0          # lockstep: wall s to wait for an effort command, then a safe hold
    hold_damping: 5.0             # Nm s/rad of the safe hold (at most half a joint's inertia a step)
    effort_timeout: 0.1           # free_running: sim s and wall s an effort command stays fresh
    physics_rate_hz: 250.0        # a multiple of the 50 Hz control rate
    robot_compensates_gravity: true   # as a real Franka: effort commands exclude g(q)
    joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6,
                  panda_joint7]
    frame_id: world               # of the cloud, wrench, terrain
    flange_frame: panda_link8     # of tool/geometry
    # --- episodes -------------------------------------------------------------------------------
    episodes: 0                   # 0: until stopped
    seed: 0                       # episode e gets episode_seed(seed, 0, e); < 0: a fresh one each
    tool: ""                      # "": drawn per episode; specialist, seed:<n> or a held-out tool's name
    terrain: ""                   # "": drawn from terrain_pool; flat or seed:<n>
    terrain_pool: [0, 1, 2, 3]
    flat_terrain: false
    randomize_material: true
    episode_duration: 15.0        # s of sim time
    particle_term_interval: 2.0   # s between reads of the particles (reward terms, dust)
    # --- particles ------------------------------------------------------------------------------
    particles: 3000
    substeps: 4                   # per physics step
    iterations: 4                 # solver iterations per substep
    device: cpu                   # Warp device: cpu, cuda, cuda:<n>; "": Warp's default
    # --- outputs --------------------------------------------------------------------------------
    pointcloud_rate: 50.0         # Hz of sim time (plus the clouds the metrics read)
    metrics_rate: 1.0             # Hz of sim time (plus each episode's end)
    # --- start-up (lockstep) --------------------------------------------------------------------
    wait_for_controller: 30.0     # wall s to wait for the graph before the first step
    wait_for_subscribers: 1       # joint_states readers to wait for (the launcher counts them)
    wait_for_recorder: false      # ... and for the recorder on every topic
    recorder_node: recorder
    wait_for_policy: false        # ... and for an osc_command writer
    episode_start_delay: 0.3      # wall s after an episode's latched messages are acknowledged
