"""Pinocchio operational space controller with per-step stiffness and damping (and the differential-IK
baseline) for the Franka Panda, and its ROS 2 node."""
