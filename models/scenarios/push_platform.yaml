# Push on the platform: the hand presses the middle of the platform's +y side
# (segment 4) and keeps advancing; the differential-drive base gives way.
name: push_platform
description: "Push mode on the platform: a finger presses the front of the +y side and advances 10 cm; the base turns away, never slipping sideways."
duration: 2.8
hand:
  enabled: true
  park: [0.23, 0.45, 0.225]
  script:
    - {action: approach, segment: 3, lam: 0.5, alpha: 0.5, standoff: 0.02, duration: 0.3}
    - {action: press, depth: 0.002, duration: 0.2}
    - {action: advance, distance: 0.10, duration: 2.0}
    - {action: retract, distance: 0.15, duration: 0.5}

# What the run must show (drake_skin.expectations, docs/report.md): the outcomes
# tests/test_closed_loop.py asserts; the comments give the values measured with
# `drake-skin simulate push_platform` (drake 1.51.1).
checks:
  - {name: "the base turns away from the finger (clockwise)",
     metric: base.final_yaw_change_rad, at_most: -0.3}  # -0.67 rad
  - {name: "... in place", metric: base.peak_displacement_m, at_most: 0.005}  # 0.02 mm
  - {name: "a differential drive: no sideways slip", metric: base.peak_lateral_slip_mps,
     at_most: 0.001}  # 0.4 mm/s
  - {name: "the touched spot retreats from the finger while touched",
     metric: segment_motion.3.normal_travel_in_contact_m, at_most: -0.05}  # -6.4 cm
  - {name: "... at more than 2 cm/s on average",
     metric: segment_motion.3.mean_normal_velocity_in_contact_mps, at_most: -0.02}  # -4.8 cm/s
  - {name: "the held-back first touch stays under 45 N",
     metric: contact.peak_contact_force.value, at_most: 45.0}  # 38.6 N
  - {name: "the touch within the hand's ISO/TS 15066 limit",
     metric: contact.peak_contact_force.value, iso15066_region: hands_and_fingers}
  - {name: "no joint past a position limit", metric: joint_limits.position_violations, equals: 0}
  - {name: "no joint past a velocity limit", metric: joint_limits.velocity_violations, equals: 0}
  - {name: "no skin fault", metric: counters.skin_faults.total, equals: 0}
