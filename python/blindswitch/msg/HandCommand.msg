# Joint targets for the Allegro Hand, published by the policy (or teacher) at 10 Hz.
# Joint i of finger f is index 4*f + i.

# Follow target_rad (and add effort) with interpolation.
uint8 MODE_POSITION=0
# Hold the current position; target_rad and effort are ignored.
uint8 MODE_HOLD=1
# Remove all torque; target_rad and effort are ignored.
uint8 MODE_RELAX=2

# Time the command refers to, in nanoseconds (the policy tick it was computed for).
uint64 stamp_ns
# Per-publisher sequence number, starting at 0.
uint32 seq
# Id of the publishing service, e.g. "sim0/policy".
string source
# One of the MODE_* constants.
uint8 mode
# Joint position targets in radians; clamped to the joint limits by the driver.
float64[16] target_rad
# Feed-forward torque per joint in normalised units (as HandState.torque), added to the
# driver's PD output before the firmware's PWM clamp; all zeros for pure position control.
float64[16] effort
