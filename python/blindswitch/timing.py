"""The rig's clock periods, as ``schemas/src/timing.rs`` has them: state and tactile frames at
100 Hz, the policy at 10 Hz on the frames whose stamp is a multiple of ``TICK_NS``."""

#: Time between policy ticks (10 Hz), nanoseconds.
TICK_NS = 100_000_000
#: Time between ``HandState`` and ``TactileFrame`` messages (100 Hz), nanoseconds.
FRAME_NS = 10_000_000


def is_tick(stamp_ns: int) -> bool:
    """True if ``stamp_ns`` is a policy tick."""
    return stamp_ns % TICK_NS == 0
