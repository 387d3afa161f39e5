# A round-trip probe for bus diagnostics and benchmarks (blindswitch bench bus).

# Time the probe was sent, in nanoseconds (sender's clock).
uint64 stamp_ns
# Per-publisher sequence number, starting at 0.
uint32 seq
# Id of the publishing process.
string source
# Opaque padding that sets the message size.
uint8[] payload
