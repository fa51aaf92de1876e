# Joint limits: the arm starts with arm_joint1 at -2.80 rad, 0.10 rad from its
# lower limit (-2.9); the hand presses the upper arm's +y side (segment 24) and
# keeps advancing 10 cm, which drives arm_joint1 further negative.  The
# controller's braking bound stops q_d at q_min + arm_limit_margin; the base
# yaw takes the rest of the push.
name: joint_limits
description: "Joint limits: a sustained push drives arm_joint1 toward its lower limit; the controller stops it at the margin."
duration: 2.6
robot:
  arm_positions: [-2.8, 0.6, 0.0, 1.2, 0.0, 0.6, 0.0, 0.0]
hand:
  enabled: true
  park: [0.1, -0.42, 0.79]
  script:
    - {action: approach, segment: 24, lam: 0.5, alpha: 0.5, standoff: 0.02, duration: 0.3}
    - {action: press, depth: 0.002, duration: 0.2}
    - {action: advance, distance: 0.10, duration: 2.0}
    - {action: retract, distance: 0.15, duration: 0.4}

# What the run must show (drake_skin.expectations, docs/report.md): the outcomes
# tests/test_closed_loop.py asserts; the comments give the values measured with
# `drake-skin simulate joint_limits` (drake 1.51.1).
checks:
  - {name: "arm_joint1 stops at the controller's margin (-2.88 rad)",
     metric: joint_limits.joints.arm_joint1.q_min_seen, at_least: -2.883,
     at_most: -2.875}  # -2.8813 rad
  - {name: "no joint past a position limit", metric: joint_limits.position_violations, equals: 0}
  - {name: "no joint past a velocity limit", metric: joint_limits.velocity_violations, equals: 0}
  - {name: "the controller holds the push at the limit (position saturation)",
     metric: counters.controller.arm_position_saturated, at_least: 100}  # 1235 ticks
  - {name: "the held-back first touch stays under 40 N",
     metric: contact.peak_contact_force.value, at_most: 40.0}  # 35.3 N
  - {name: "the touch within the hand's ISO/TS 15066 limit",
     metric: contact.peak_contact_force.value, iso15066_region: hands_and_fingers}
  - {name: "no controller fault", metric: counters.controller.fault_ticks, equals: 0}
