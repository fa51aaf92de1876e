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
