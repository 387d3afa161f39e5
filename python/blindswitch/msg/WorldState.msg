# Simulation ground truth, published by world-sim for the supervisor and the teacher only.
# The policy never subscribes to it.

# Sim time, in nanoseconds.
uint64 stamp_ns
# Per-publisher sequence number, starting at 0.
uint32 seq
# Id of the publishing service, e.g. "sim0/world".
string source
# Catalog name of the bottle in the hand.
string object
# Position of the bottle along its axis relative to the openable window's centre, in metres.
float64 slide_offset_m
# Roll of the bottle about its axis, in radians.
float64 roll_rad
# Hinge angle of the flip-top lid, in radians (0 = closed).
float64 lid_angle_rad
# True once the lid has passed its detent; it stays true until the next reset.
bool opened
# Lockstep ticks of this episode (since the last reset) that the world stepped past without
# their command, on a deadline; 0 on a rig that runs in wall time. A lockstep trial that needed
# one did not repeat itself exactly.
uint32 deadline_misses
# Running digest (64-bit FNV-1a) of the episode's tick stream since the last reset: every
# command the world took (stamp, mode, targets) and every state it published (stamp, joints,
# velocities, torques, bottle and lid). Two runs of a lockstep trial that repeated themselves
# carry the same digest at the same stamp.
uint64 digest
