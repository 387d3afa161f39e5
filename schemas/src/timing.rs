//! The rig's clock periods: every service, the dataset and the simulator count in these.
//!
//! State and tactile frames come at 100 Hz; the policy acts at 10 Hz, on the frames whose
//! stamp is a multiple of [`TICK_NS`]. A `HandCommand` is stamped with the tick it answers.

/// Time between policy ticks (10 Hz), in nanoseconds.
pub const TICK_NS: u64 = 100_000_000;
/// Time between `HandState` and `TactileFrame` messages (100 Hz), in nanoseconds.
pub const FRAME_NS: u64 = 10_000_000;

/// True if `stamp_ns` is a policy tick.
pub const fn is_tick(stamp_ns: u64) -> bool {
    stamp_ns % TICK_NS == 0
}
