# The emulated rig's hand (the world's Allegro Hand v4 on emulated CAN, serial SIM00000): its
# zeros are in its "firmware", as on the v4 hands Wonik ships zeroed, so the file names the hand
# and holds no `zero` table (every offset 0, every direction +1). A real hand's file comes from
# Wonik's allegro_hand_parameters/zero_files (docs/real-rig.md).
hand_info:
  serial: 'SIM00000'
  which_hand: 'Right'
  version: 4.0
