# The controller node's parameters: one-to-one the fields of
# regolith_osc_controller.config.ControllerConfig and of the node's own ControllerNodeConfig
# (regolith_osc_controller.nodes.parameters), at their defaults (tests/test_node_configs.py keeps the
# three equal).
# Task-space 6-vectors are [x, y, z, rx, ry, rz] in the base frame; 7-vectors are per joint.
# All parameters are read-only once the node runs.
#   ros2 run regolith_osc_controller controller --ros-args --params-file controller.yaml -p mode:=ik
controller:
  ros__parameters:
    # --- control law ----------------------------------------------------------------------------
    mode: adaptive                # ik (6-D action) | osc-part (12-D) | adaptive (18-D); commands must match
    physics_rate_hz: 250.0        # joint states answered per second, one torque each (the simulator's)
    decoupling: full              # full | partial (3x3 translation/rotation blocks)
    add_gravity: false            # the real Franka and the simulator (robot_compensates_gravity) add g(q)
    compensate_coriolis: true
    compensate_jdot_qd: true
    gravity: 1.625                # m/s^2, used when add_gravity
    nullspace_stiffness: 10.0
    nullspace_damping_ratio: 1.0
    nullspace_posture: [0.0, 0.0, 0.0, -1.5708, 0.0, 1.8675, 0.0]   # joint-range center
    singular_threshold: 0.01      # smallest eigenvalue of J M^-1 J^T below which the inverse is damped
    singular_damping: 0.01

    # --- tool: center point (flange frame) and payload --------------------------------------------
    tcp_offset: [0.0, 0.0, 0.1]   # the tool point of every tool (regolith_sim.panda.TOOL_POINT)
    payload_mass: 0.0
    payload_com: [0.0, 0.0, 0.0]
    payload_inertia: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # ixx iyy izz ixy ixz iyz about the COM

    # --- action map and command ranges -------------------------------------------------------------
    translation_scale: 0.1        # m per unit action
    rotation_scale: 0.1           # rad per unit action
    kp_min: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
    kp_max: [250.0, 250.0, 250.0, 250.0, 250.0, 250.0]
    zeta_min: [0.5, 0.5, 0.5, 0.5, 0.5, 0.5]
    zeta_max: [2.5, 2.5, 2.5, 2.5, 2.5, 2.5]
    osc_part_damping_ratio: 1.0
    gain_mapping: affine          # affine: [-1, 1] onto [kp_min, kp_max], [zeta_min, zeta_max] (untrained: Kp 130,
                                  # zeta 1.5) | clamped: SRB's clip(scale a, min, max) (untrained: Kp 10, zeta 0.5)
    stiffness_scale: 120.0        # clamped: Kp = clip(120 a, kp_min, kp_max) (SRB's Franka)
    damping_ratio_scale: 1.0      # clamped: zeta = clip(1.0 a, zeta_min, zeta_max)
    max_translation: 0.25         # m; larger displacements are rejected
    max_rotation: 0.5             # rad

    # --- holds and timeouts (sim time, s) ------------------------------------------------------------
    hold_stiffness: [100.0, 100.0, 100.0, 100.0, 100.0, 100.0]
    hold_damping_ratio: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    timeout_damping_ratio: [1.5, 1.5, 1.5, 1.5, 1.5, 1.5]
    command_timeout: 0.5
    command_future_tolerance: 0.1

    # --- ik mode -------------------------------------------------------------------------------------
    ik_singular_threshold: 0.05
    ik_damping: 0.05
    ik_max_joint_velocity: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
    ik_natural_frequency: 30.0    # rad/s of the joint-space loop
    ik_damping_ratio: 1.0

    # --- limits (datasheet) ----------------------------------------------------------------------------
    tau_max: [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]
    tau_rate_max: 1000.0
    max_tcp_velocity: 1.7         # m/s: the target is approached at most this fast (and as fast as the
    max_tcp_angular_velocity: 2.5 # rad/s   joints can follow), the datasheet's Cartesian limits
    max_tcp_acceleration: 13.0    # m/s^2: the task acceleration the law asks for, at most (datasheet)
    max_tcp_angular_acceleration: 25.0   # rad/s^2
    # joint velocity guard: the commanded acceleration keeps every joint below these speeds (rad/s,
    # 0.9 of the datasheet's), reaching them within the horizon (s) at most, and able to stop the
    # margin (rad) before a position limit braking at the datasheet's joint accelerations (rad/s^2)
    joint_velocity_limit: [1.9575, 1.9575, 1.9575, 1.9575, 2.349, 2.349, 2.349]
    joint_velocity_horizon: 0.02
    joint_braking_acceleration: [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
    joint_position_margin: 0.02

    # --- node ------------------------------------------------------------------------------------------
    joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6,
                  panda_joint7]
    base_frame: panda_link0

    # --- lockstep (the node's own: ControllerNodeConfig) ------------------------------------------------
    follow_tool_geometry: true    # the latched tool/geometry's payload (no /episode seen: a new tool, a new episode)
    command_lockstep: false       # true: a control tick's joint state waits for the command stamped with it
    command_rate_hz: 50.0         # the policy's rate: stamps that are multiples of 1/rate are control ticks
    command_wait_timeout: 2.0     # wall s a state waits for its command, then answered anyway (a miss)
    command_resend_period: 1.0    # wall s between repeats of a waiting state's ee_pose
