# What the attention-LSTM policy computed at one 10 Hz tick.

# Time of the tick, in nanoseconds.
uint64 stamp_ns
# Per-publisher sequence number, starting at 0.
uint32 seq
# Id of the publishing service, e.g. "sim0/policy".
string source
# Id of the model file that is running.
string model_id
# Predicted model input 0.2 s ahead, normalised to [0.1, 0.9] (52 values with attention, 42 without).
float32[] predicted
# Attention weights on the modalities whole tactile, thumb tactile, joints, torques
# (all 1 for variants without attention).
float32[4] attention
# LSTM hidden state after this tick (100 values for the default model).
float32[] hidden
