# One frame of the uSkin tactile skin: 368 taxels x 3 axes (x, y, z) as raw 16-bit counts,
# published by the tactile driver at 100 Hz. Not every patch refreshes every frame:
# the whole skin is fully refreshed at about 10 Hz.
#
# Patch order (index in fresh[], taxels): 0-3 fingertips of index, middle, ring, thumb (30 each);
# 4-12 phalanx patches of index, middle, ring (3 per finger, base to tip, 16 each);
# 13-14 thumb phalanx patches (base, then distal, 16 each); 15-17 palm patches (24 each).
# raw[] holds the taxels in patch order, each as x, y, z. Thumb taxels are patches 3, 13, 14.

# Time the frame refers to, in nanoseconds.
uint64 stamp_ns
# Per-publisher sequence number, starting at 0.
uint32 seq
# Id of the publishing device, e.g. "sim0/tactile".
string source
# True where the patch was refreshed in this frame; false where its values are held over.
bool[18] fresh
# Raw counts, taxel-major, axes x, y, z (368 * 3 = 1104 values). No-contact baseline is about
# 32-33k on x and y and 37k on z; about 1200 counts per newton on z.
uint16[1104] raw
