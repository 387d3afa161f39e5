# The scripted teacher's sub-task, published with every command it sends during a
# demonstration, so that segments and switching timings are known exactly.

# Closing the fingers on the bottle.
uint8 SUBTASK_GRASP=0
# Trying to open the cap: the thumb flick.
uint8 SUBTASK_OPEN=1
# Retracting the thumb and re-grasping after a failed try.
uint8 SUBTASK_RETRACT=2
# Sliding the bottle along its axis with the finger base joints.
uint8 SUBTASK_SLIDE=3
# The cap is open: the hand stops and holds.
uint8 SUBTASK_DONE=4

# Time of the policy tick the teacher's command is for, in nanoseconds.
uint64 stamp_ns
# Per-publisher sequence number, starting at 0.
uint32 seq
# Id of the publishing service, e.g. "sim0/teacher".
string source
# One of the SUBTASK_* constants.
uint8 subtask
# Opening tries so far, counting the one under way.
uint32 attempt
# Slide direction along the bottle axis: -1 toward -y, +1 toward +y, 0 when not sliding.
int8 direction
# True once the demonstration is over (the cap open and held, or the teacher gave up).
bool finished
