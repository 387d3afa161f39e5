# Tactile features from the two autoencoders, published by the encoder for every TactileFrame.

# Time of the TactileFrame the features were computed from, in nanoseconds.
uint64 stamp_ns
# Per-publisher sequence number, starting at 0.
uint32 seq
# Id of the publishing service, e.g. "sim0/encoder".
string source
# seq of the TactileFrame these features were computed from.
uint32 frame_seq
# Whole-hand features (1104 -> 10 autoencoder).
float32[10] whole
# Thumb-only features (186 -> 10 autoencoder).
float32[10] thumb
# Id of the encoder model that produced them.
string encoder_model
