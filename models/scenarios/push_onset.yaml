# Push that knows time: the same finger and the same 10 cm advance as `push`, but
# Push passes at once (no hold-back for the alphabet) and its force grows over the
# touch's first 0.55 s as (t / 0.55)^2 (force_laws.onset_*, docs/errata.md).  A
# lean is answered before the pressure builds up; a knock of 150 ms moves the arm
# about 1.5 mm, so a double tap on a Push segment still reads as a symbol
# (tests/test_scenario_push_onset.py).
name: push_onset
description: "Push with an onset: a finger leans on the upper arm and advances 10 cm; the arm answers at once, a brief knock would move it only a little."
duration: 3.0
modes:
  immediate_modes: [OBSTACLE, EXPLORE, PUSH]
force_laws:
  onset_time: 0.55
  onset_gain: 0.0
  onset_power: 2.0
hand:
  enabled: true
  park: [0.34, 0.4, 0.8]
  script:
    - {action: approach, segment: 24, lam: 0.5, alpha: 0.5, standoff: 0.02, duration: 0.3}
    - {action: press, depth: 0.002, duration: 0.2}
    - {action: advance, distance: 0.10, duration: 2.0}
    - {action: hold, duration: 0.5}
    - {action: retract, distance: 0.15, duration: 0.5}

# What the run must show (drake_skin.expectations, docs/report.md); the comments
# give the values measured with `drake-skin simulate push_onset` (drake 1.51.1).
checks:
  - {name: "the finger first touches segment 24 at about 0.485 s",
     metric: contact.segments.24.first_contact_s, at_least: 0.465, at_most: 0.505}  # 0.484 s
  - {name: "the first touch peaks under 15 N (held back, as in push: 34.7 N)",
     metric: contact.peak_contact_force.value, at_most: 15.0}  # 14.2 N at 0.605 s
  - {name: "the touched spot retreats along its normal",
     metric: segment_motion.24.normal_displacement_m, at_most: -0.05}  # -10.5 cm
  - {name: "the touched point moves away from the finger while touched",
     metric: segment_motion.24.normal_travel_in_contact_m, at_most: -0.03}  # -10.0 cm
  - {name: "... as fast as the finger advances (5 cm/s)",
     metric: segment_motion.24.mean_normal_velocity_in_contact_mps, at_most: -0.04}  # -5.0 cm/s
  - {name: "the contact lasts while the finger advances",
     metric: segment_motion.24.contact_time_s, at_least: 0.8}  # 2.02 s
  - {name: "the arm gives way: arm_joint1 turns from the finger",
     metric: summary.final_configuration.arm_joint1, at_most: -0.03}  # -0.057 rad
  - {name: "the touch within the hand's ISO/TS 15066 limit",
     metric: contact.peak_contact_force.value, iso15066_region: hands_and_fingers}
  - {name: "the finger stays on segment 24", metric: contact.peak_contact_force.segment,
     equals: 24}
  - {name: "the base moves little", metric: base.peak_displacement_m, at_most: 0.08}  # 0.1 cm
  - {name: "the base turns little", metric: base.peak_yaw_change_rad, at_most: 0.35}  # 0.28 rad
  - {name: "no joint past a position limit", metric: joint_limits.position_violations, equals: 0}
  - {name: "no joint past a velocity limit", metric: joint_limits.velocity_violations, equals: 0}
  - {name: "no skin fault", metric: counters.skin_faults.total, equals: 0}
  - {name: "no controller fault", metric: counters.controller.fault_ticks, equals: 0}
  - {name: "a sustained push is never a symbol", events: mode_events, none_of: [symbol]}
