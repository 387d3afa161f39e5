# State of the 16-joint Allegro Hand, published by the hand driver at 100 Hz.
# Joint i of finger f is index 4*f + i; fingers 0 index, 1 middle, 2 ring, 3 thumb;
# joints run from the base to the tip.

# Time the reading refers to, in nanoseconds (sim time in simulation, Unix time on the real rig).
uint64 stamp_ns
# Per-publisher sequence number, starting at 0.
uint32 seq
# Id of the publishing device or service, e.g. "sim0/hand".
string source
# Joint positions in radians.
float64[16] position_rad
# Joint velocities in radians per second (filtered position difference).
float64[16] velocity_rad_s
# Applied joint torques in normalised firmware units (PWM = torque * 1200).
float64[16] torque
