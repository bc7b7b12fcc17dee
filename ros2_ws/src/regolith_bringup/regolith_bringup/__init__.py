"""Brings the regolith excavation graph up from one YAML configuration on pip or native ROS 2 installs, and
records every run to MCAP."""
