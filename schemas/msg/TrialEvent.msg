# A step in a trial's life, published by the supervisor (or in a demonstration's, by the
# teacher).

# The world was reset for the trial.
uint8 KIND_RESET=0
# The trial clock started.
uint8 KIND_STARTED=1
# The cap was seen open.
uint8 KIND_OPENED=2
# The hand came to rest.
uint8 KIND_AT_REST=3
# The trial ended with an outcome.
uint8 KIND_FINISHED=4
# The trial could not run; detail holds the reason.
uint8 KIND_ABORTED=5
# A question put to the operator; detail holds it.
uint8 KIND_ASKED=6
# The operator's answer; detail holds it.
uint8 KIND_ANSWERED=7

# No outcome yet.
uint8 OUTCOME_NONE=0
# Cap opened and the hand came to rest.
uint8 OUTCOME_COMPLETE=1
# Cap opened but the motion went on.
uint8 OUTCOME_PARTIAL=2
# Cap not opened within the trial limit.
uint8 OUTCOME_FAILURE=3
# The trial could not run.
uint8 OUTCOME_ABORTED=4

# Time of the event, in nanoseconds (trial time base of the rig).
uint64 stamp_ns
# Per-publisher sequence number, starting at 0.
uint32 seq
# Id of the publishing service, e.g. "sim0/supervisor".
string source
# Id of the trial the event belongs to.
string trial_id
# One of the KIND_* constants.
uint8 kind
# One of the OUTCOME_* constants.
uint8 outcome
# Free text: the reason of an abort, or other detail.
string detail
