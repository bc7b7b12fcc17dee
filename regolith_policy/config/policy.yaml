# The policy node's parameters: one-to-one the fields of regolith_policy.nodes.parameters.PolicyNodeConfig,
# at their defaults (tests/test_node_configs.py keeps the three equal). All read-only once the node runs.
#   ros2 run regolith_policy policy --ros-args --params-file policy.yaml -p agent:=random
policy:
  ros__parameters:
    # --- the action map: the controller's parameters of the same names (regolith_contract.actions) ----
    translation_scale: 0.1        # m per unit action
    rotation_scale: 0.1           # rad per unit action
    kp_min: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
    kp_max: [250.0, 250.0, 250.0, 250.0, 250.0, 250.0]
    zeta_min: [0.5, 0.5, 0.5, 0.5, 0.5, 0.5]
    zeta_max: [2.5, 2.5, 2.5, 2.5, 2.5, 2.5]
    gain_mapping: affine          # affine | clamped (SRB's)
    stiffness_scale: 120.0        # clamped: Kp = clip(120 a, kp_min, kp_max)
    damping_ratio_scale: 1.0      # clamped: zeta = clip(1.0 a, zeta_min, zeta_max)

    # --- acting ------------------------------------------------------------------------------------------
    mode: adaptive                # ik (6-D action) | osc-part (12-D) | adaptive (18-D)
    control_rate_hz: 50.0         # acts on stamps that are multiples of 1/rate ...
    exact_ticks: true             # ... exactly (lockstep); false: the first joint state at or after each tick
    joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6,
                  panda_joint7]
    base_frame: panda_link0       # the controller's frame

    # --- the agent -------------------------------------------------------------------------------------------
    agent: scripted               # scripted | random | dreamer
    checkpoint: ""                # dreamer: policy.safetensors (or a training checkpoint)
    pile_center: [0.5, 0.0]       # scripted: where it digs (x, y, m)
    pile_top: -0.118              # scripted: the pile's top (z, m; the settled default pile's)
    seed: 0                       # random and dreamer
    cpu_low_precision: true       # dreamer on a CPU: int8 weights for the large layers (about 2x faster)
    cameras: [front, side]        # a visual agent's depth0, depth1 (camera_<name>/depth/image_raw)
    depth_range: [0.3, 1.5]       # m: the agent's uint8 depth encoding
