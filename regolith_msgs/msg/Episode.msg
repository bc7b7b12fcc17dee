# The episode that starts now, published by the simulator at each episode's start (latched:
# reliable, transient local, depth 1) before the episode's first state, so that a node learns of a
# new episode from this message instead of inferring it from a new tool geometry or time going back.

# stamp: the episode's first state (a control tick, sim time); frame_id empty.
std_msgs/Header header

uint32 episode_id   # 1, 2, ... within one simulator run
int64 seed          # the seed of every random draw of the episode
string tool         # the mounted tool's name (its geometry: /tool/geometry)
string terrain      # 'flat' or 'seed:<n>'
