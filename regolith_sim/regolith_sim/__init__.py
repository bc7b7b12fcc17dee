"""The particle-terrain simulator: a MuJoCo Franka Panda with procedural tools digging granular regolith
simulated with NVIDIA Warp, its depth-camera renderer, and their ROS 2 nodes."""
