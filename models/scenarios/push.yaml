# Push: the hand presses a mid-arm segment from the side and keeps advancing 10 cm.
# The link must retreat along the touch; the pressure stays bounded.
name: push
description: "Push mode: a finger presses the upper arm from the side and advances 10 cm; the arm evades."
duration: 3.0
hand:
  enabled: true
  park: [0.34, 0.4, 0.8]
  script:
    - {action: approach, segment: 24, lam: 0.5, alpha: 0.5, standoff: 0.02, duration: 0.3}
    - {action: press, depth: 0.002, duration: 0.2}
    - {action: advance, distance: 0.10, duration: 2.0}
    - {action: hold, duration: 0.5}
    - {action: retract, distance: 0.15, duration: 0.5}

# What the run must show (drake_skin.expectations, docs/report.md): the outcomes
# tests/test_closed_loop.py asserts; the comments give the values measured with
# `drake-skin simulate push` (drake 1.51.1).
checks:
  - {name: "the finger first touches segment 24 at about 0.485 s",
     metric: contact.segments.24.first_contact_s, at_least: 0.465, at_most: 0.505}  # 0.484 s
  - {name: "the touched spot retreats along its normal",
     metric: segment_motion.24.normal_displacement_m, at_most: -0.05}  # -9.3 cm
  - {name: "the touched point moves away from the finger while touched",
     metric: segment_motion.24.normal_travel_in_contact_m, at_most: -0.03}  # -8.1 cm
  - {name: "... at more than 1 cm/s on average",
     metric: segment_motion.24.mean_normal_velocity_in_contact_mps, at_most: -0.01}  # -4.6 cm/s
  - {name: "the contact lasts while the finger advances",
     metric: segment_motion.24.contact_time_s, at_least: 0.8}  # 1.76 s
  - {name: "the arm gives way: arm_joint1 turns from the finger",
     metric: summary.final_configuration.arm_joint1, at_most: -0.05}  # -0.116 rad
  - {name: "the held-back first touch stays under 40 N",
     metric: contact.peak_contact_force.value, at_most: 40.0}  # 34.7 N
  - {name: "the touch within the hand's ISO/TS 15066 limit",
     metric: contact.peak_contact_force.value, iso15066_region: hands_and_fingers}
  - {name: "the finger stays on segment 24", metric: contact.peak_contact_force.segment,
     equals: 24}
  - {name: "the base moves little", metric: base.peak_displacement_m, at_most: 0.08}  # 2.3 cm
  - {name: "the base turns little", metric: base.peak_yaw_change_rad, at_most: 0.25}  # 0.22 rad
  - {name: "no joint past a position limit", metric: joint_limits.position_violations, equals: 0}
  - {name: "no joint past a velocity limit", metric: joint_limits.velocity_violations, equals: 0}
  - {name: "no skin fault", metric: counters.skin_faults.total, equals: 0}
  - {name: "no controller fault", metric: counters.controller.fault_ticks, equals: 0}
  - {name: "a sustained push is never a symbol", events: mode_events, none_of: [symbol]}
