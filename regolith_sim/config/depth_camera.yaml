# The depth_camera node's parameters: one-to-one regolith_sim.nodes.parameters.DepthCameraConfig's fields
# at their defaults (nested mappings are its nested fields; tests/test_node_configs.py keeps the three
# equal), which are regolith_sim.render.RendererConfig's and default_cameras()'.
#   ros2 run regolith_sim depth_camera --ros-args --params-file <this file>
depth_camera:
  ros__parameters:
    cameras: [front, side]          # one camera_<name>/depth/{image_raw,camera_info} pair each
    width: 128                      # pixels, shared by all cameras
    height: 128
    rate: 50.0                      # Hz of sim time: a frame per joint state crossing k / rate; 0: every state
    cloud_wait: 0.0                 # wall s a frame may wait for its cloud (lockstep: config/graph.yaml)
    resend_period: 1.0              # wall s without a joint state before the newest frame goes again; 0: never
    joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6,
                  panda_joint7]
    world_frame: world              # frame of regolith/points and terrain
    flange_frame: panda_link8       # frame of tool/geometry
    particle_radius: 0.004          # m
    draw_arm: true
    pedestal: true                  # the box under the base, ground to z = 0
    pedestal_height: 0.15
    pedestal_half_width: 0.12
    device: ""                      # Warp device ("cpu", "cuda:0"); empty: Warp's default
    noise:
      depth_coefficient: 0.0        # 1/m: sigma = k z^2 (a RealSense D4xx is about 0.002-0.005)
      dropout: 0.0                  # probability of NaN per pixel with a return
      seed: 0
    # Per camera (REP 103 optical frame camera_<name>_optical_frame: z forward, x right, y down).
    # fx, fy, cx, cy: 0 derives them from fov_deg (horizontal) and the image centre.
    front:
      position: [1.05, 0.0, 0.6]
      look_at: [0.5, 0.0, 0.05]
      up: [0.0, 0.0, 1.0]
      fov_deg: 60.0
      near: 0.05                    # m of z-depth; closer reads -inf
      far: 3.0                      # m of z-depth; farther reads +inf
      fx: 0.0
      fy: 0.0
      cx: 0.0
      cy: 0.0
    side:
      position: [0.5, -0.8, 0.45]
      look_at: [0.53, 0.0, 0.12]
      up: [0.0, 0.0, 1.0]
      fov_deg: 60.0
      near: 0.05
      far: 3.0
      fx: 0.0
      fy: 0.0
      cx: 0.0
      cy: 0.0
