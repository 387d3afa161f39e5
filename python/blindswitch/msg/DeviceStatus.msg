# The health of a device driver (the hand on CAN, the skin through the XELA server), published
# when it changes and once a second.

# Running: data flows both ways.
uint8 STATE_OK=0
# Bringing the device up.
uint8 STATE_STARTING=1
# Commands stopped arriving: the hand holds where it is.
uint8 STATE_HOLDING=2
# The device stopped sending: the hand's torques are zero, the skin's data is stale.
uint8 STATE_STALE=3
# The device reports a fault, or its link failed; detail says which.
uint8 STATE_FAULT=4

# Time of the status, in nanoseconds.
uint64 stamp_ns
# Per-publisher sequence number, starting at 0.
uint32 seq
# Id of the publishing service, e.g. "real0/hand".
string source
# One of the STATE_* constants.
uint8 state
# What the driver knows about its device or the trouble: versions, serial, the error.
string detail
# Readings received from the device so far.
uint64 readings
# Frames or messages from the device that were malformed and dropped.
uint64 dropped
