"""Reward terms and episode metrics by name (the simulator computes them, the trainer, recorder and
evaluation read them; regolith_msgs/RewardTerms and ExcavationMetrics carry them). The definitions
are regolith_sim.task's docstring."""

from __future__ import annotations

REWARD_TERMS = ("reward/approach", "reward/top_down", "reward/lift", "reward/stabilize", "penalty/dust",
                "penalty/action_rate", "penalty/torque", "penalty/joint_acc")

# The paper's three (Table 1) and their variants, by name (the msg, CSV and summary fields).
PAPER_METRICS = ("excavated_volume", "dust", "jerk_mean_squared")
METRIC_VARIANTS = ("excavated_volume_hard", "dust_paper")
# everything ExcavationTask.metrics reports of an episode (= regolith_msgs/ExcavationMetrics' fields)
METRIC_NAMES = ("particles_lifted", "particles_stabilized", "excavated_volume", "excavated_volume_hard", "dust",
                "dust_paper", "dust_fraction", "dust_ever", "jerk_mean_squared")
