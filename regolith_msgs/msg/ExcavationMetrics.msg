# Episode metrics of the paper's Table 1, published by the simulator (definitions: regolith_sim.task).

std_msgs/Header header
uint32 episode_id
float64 episode_time            # s since the episode's reset

uint32 particle_count
uint32 particles_lifted         # inside the reward band above the pile (z_ref + 0.15 .. 0.85 m)
uint32 particles_stabilized     # inside the band and slower than 0.01 m/s
float64 excavated_volume        # L (SRB): within 0.4 m of z_ref + 0.5 m, each weighted 1 - tanh(|v| / 0.1), x d^3
float64 excavated_volume_hard   # L (variant): the stabilized particles x 4/3 pi r^3

float64 dust                    # SRB: fraction faster than 0.01 m/s on the 2 s particle cache, summed over control steps
float64 dust_paper              # the paper's text: fraction faster than 0.02 m/s at each control step, summed
float64 dust_fraction           # fraction faster than 0.02 m/s now
float64 dust_ever               # fraction that has been faster than 0.02 m/s at any control step (saturates)
float64 jerk_mean_squared       # time average of the mean squared joint jerk so far (rad^2/s^6)
bool episode_done               # true on the message that closes an episode (its final metrics)
