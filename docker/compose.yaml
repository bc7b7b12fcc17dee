# The regolith graph (ros2_ws/src/regolith_bringup/config/graph.yaml), one service per node, each
# running the real `ros2 run <package> <executable> --ros-args -r __node:=<name> --params-file ...`
# with the node's section of params/graph.params.yaml (made from graph.yaml by make_params.py).
#
#   mkdir -p bags                                          # from the repository root, once
#   docker compose -f docker/compose.yaml up --build --abort-on-container-exit --exit-code-from simulator
#   docker compose -f docker/compose.yaml -f docker/compose.cpu.yaml up ...   # no NVIDIA runtime
#
# Relative paths below are relative to this file (docker/): ../bags is the repository's bags/.
# Start order recorder -> simulator -> depth_camera -> controller -> policy; compose stops in the
# reverse order, which is graph.yaml's stop_order (the recorder closes its bag last). See README.md.
name: regolith

x-node: &node
  image: ${REGOLITH_IMAGE:-regolith:jazzy}
  build:
    context: ..
    dockerfile: docker/Dockerfile
    args:
      TORCH_INDEX_URL: ${TORCH_INDEX_URL:-https://download.pytorch.org/whl/cpu}
      USER_UID: ${REGOLITH_UID:-1000}
      USER_GID: ${REGOLITH_GID:-1000}
  environment: &ros-env
    # One DDS domain for the whole graph (override: ROS_DOMAIN_ID=7 docker compose ...).
    ROS_DOMAIN_ID: ${ROS_DOMAIN_ID:-0}
    # Each node is its own host here, so discovery must cross hosts (SUBNET), but only on the `ros`
    # network, which is internal (below): no machine off it can reach the graph's DDS.
    ROS_AUTOMATIC_DISCOVERY_RANGE: SUBNET
    RMW_IMPLEMENTATION: rmw_fastrtps_cpp
    # Containers share no /dev/shm: UDPv4 only (fastdds/udp_only.xml).
    FASTRTPS_DEFAULT_PROFILES_FILE: /opt/regolith/fastdds/udp_only.xml
    PYTHONUNBUFFERED: "1"
  volumes:
    - ./params:/opt/regolith/params:ro
  networks:
    - ros
  # The nodes stop cleanly on SIGINT (as under the graph launcher); tini -g hands it to the node.
  stop_signal: SIGINT
  stop_grace_period: 20s

# GPU passed through where the NVIDIA container runtime is (compose.cpu.yaml takes it away).
x-gpu: &gpu
  deploy:
    resources:
      reservations:
        devices:
          - driver: nvidia
            count: all
            capabilities: [gpu]

services:
  recorder:
    <<: *node
    # What to record comes from the params file (graph.yaml: all_topics); the bag (MCAP,
    # rosbag2_<date>-<time> when `output` is "") goes to the working directory: the mounted ../bags.
    working_dir: /bags
    volumes:
      - ./params:/opt/regolith/params:ro
      - ../bags:/bags
    command:
      - ros2
      - run
      - regolith_bringup
      - recorder
      - --ros-args
      - -r
      - __node:=recorder
      - --params-file
      - /opt/regolith/params/graph.params.yaml

  simulator:
    <<: [*node, *gpu]
    environment:
      <<: *ros-env
      NVIDIA_DRIVER_CAPABILITIES: compute,utility
    depends_on:
      - recorder
    command:
      - ros2
      - run
      - regolith_sim
      - simulator
      - --ros-args
      - -r
      - __node:=simulator
      - --params-file
      - /opt/regolith/params/graph.params.yaml

  depth_camera:
    <<: *node
    depends_on:
      - simulator
    command:
      - ros2
      - run
      - regolith_sim
      - depth_camera
      - --ros-args
      - -r
      - __node:=depth_camera
      - --params-file
      - /opt/regolith/params/graph.params.yaml

  controller:
    <<: *node
    depends_on:
      - depth_camera
    command:
      - ros2
      - run
      - regolith_osc_controller
      - controller
      - --ros-args
      - -r
      - __node:=controller
      - --params-file
      - /opt/regolith/params/graph.params.yaml

  policy:
    <<: [*node, *gpu]
    environment:
      <<: *ros-env
      NVIDIA_DRIVER_CAPABILITIES: compute,utility
    depends_on:
      - controller
    command:
      - ros2
      - run
      - regolith_policy
      - policy
      - --ros-args
      - -r
      - __node:=policy
      - --params-file
      - /opt/regolith/params/graph.params.yaml

networks:
  ros:
    driver: bridge
    # no route off this network: nothing else can publish efforts to the arm or reset an episode
    # (and the graph needs nothing from outside)
    internal: true
