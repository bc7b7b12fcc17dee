# Training DreamerV3 through the node graph: the default graph (graph.yaml) with the trainer node in
# the policy's place and the simulator running episodes until the trainer is done.
# Start it with:  ros2 run regolith_bringup graph [this file] --set trainer.logdir=runs/excavation \
#                     [--set trainer.steps=N --set trainer.preset=12M ...]
# Checkpoints, scalars.csv, curve.png and the policy node's policy.safetensors go to trainer.logdir;
# the policy node acts with the result:  --set policy.agent=dreamer --set policy.checkpoint=<logdir>/policy.safetensors
extends: graph.yaml

graph:
  required: [trainer]            # the graph stops when the trainer has run its steps
  stop_order: [foxglove_bridge, trainer, controller, depth_camera, simulator, recorder]
  state_listeners: [controller, trainer, depth_camera, recorder]
  command_sources: [trainer]

nodes:
  simulator:
    parameters:
      episodes: 0                # until shut down
      seed: -1                   # a fresh terrain material and pose draw every episode
      tool: ""                   # a tool drawn from the training distribution every episode
      command_timeout: 3600.0    # the graph waits while the agent trains (a burst of updates can take
                                 # minutes on a CPU); lockstep must not give up on it
      wait_for_controller: 300.0

  controller:
    parameters:
      command_wait_timeout: 3600.0

  policy:
    enabled: false

  depth_camera:
    enabled: false               # the proprioceptive agent; enable it for the visual one

  trainer:
    package: regolith_policy
    executable: trainer
    parameters:
      logdir: ""                 # required: where checkpoints, logs and the curve go
      steps: 750000              # environment steps (50 per second of sim time); the paper trains ~1M
      preset: paper_proprio      # the paper's 86M proprioceptive agent; "debug" runs on a CPU
      mode: adaptive
      seed: -1                   # -1: the simulator's own per-episode seeds
      checkpoint_every: 5000
      timeout: 120.0
