"""DreamerV3 in PyTorch, the excavation environment API, the scripted scooping baseline and the policy/trainer
ROS 2 node."""
