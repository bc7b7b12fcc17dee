"""The numpy-only contract at the bottom of the project: what the simulator, the controller and the
policy must agree on, in one place and importable anywhere (no ROS, MuJoCo, Warp, Pinocchio, torch).

- `panda`: the Franka Panda's names, limits, tool point and default posture;
- `observation`: the 23-float proprioceptive observation and the depth images' uint8 encoding;
- `actions`: the action modes and layouts, the action scales and the action-to-gain mapping;
- `rewards`: reward term and metric names;
- `rotations`: quaternions, rotation vectors and the 6D rotation representation.
"""
