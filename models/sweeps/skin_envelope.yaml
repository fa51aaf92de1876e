# The skin's envelope: the push of models/scenarios/push.yaml on every arm segment
# (11-42, arm_link1..6), at random spots of each patch, pressed to a random depth
# and pushed 10 cm at 5 or 10 cm/s.  The report colours each segment by the worst
# peak contact force against the ISO/TS 15066 limit for a person's hand.
# The simulated hand always presses along the spot's normal (sim_hand's approach
# and press), so the spot, the depth and the speed are what varies.
name: skin_envelope
description: "Push every arm segment at random spots, depths and speeds: the worst peak contact force per segment."
scenario: push
seed: 2026
variants: 4              # per segment: 32 segments x 4 = 128 variants
set:
  # push.yaml's checks are about segment 24; these hold for a push anywhere.
  checks:
    - {name: "the touch within the hand's ISO/TS 15066 limit",
       metric: contact.peak_contact_force.value, iso15066_region: hands_and_fingers}
    - {name: "no joint past a position limit", metric: joint_limits.position_violations,
       equals: 0}
    - {name: "no joint past a velocity limit", metric: joint_limits.velocity_violations,
       equals: 0}
    - {name: "no skin fault", metric: counters.skin_faults.total, equals: 0}
    - {name: "no controller fault", metric: counters.controller.fault_ticks, equals: 0}
grid:
  # push.yaml's script: 0 approach, 1 press, 2 advance, 3 hold, 4 retract.
  hand.script.0.segment: [11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26,
                          27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42]
vary:
  hand.script.0.lam: {uniform: [0.15, 0.85]}
  hand.script.0.alpha: {uniform: [0.15, 0.85]}
  hand.script.1.depth: {uniform: [0.001, 0.004]}
  hand.script.2.duration: [1.0, 2.0]      # 10 cm in 1 s or 2 s
