# Pull, contact lost: as `pull`, but the hand retracts at 10 cm/s, faster than
# the arm can follow (g_pull (p_ref - p_min) * 0.063 m/s per N = 4.7 cm/s, and
# less during the base's acceleration): the pressure falls below p_min, the Pull
# latch goes silent and the robot stops, and stays stopped.
name: pull_lost
description: "Pull mode, contact lost: the finger retracts faster than the arm can follow; the robot stops."
duration: 2.0
modes:
  initial: {default: PUSH, links: {gripper_pads: "OFF"}, segments: {"24": PULL}}
force_laws: {g_pull: 0.5, p_ref: 2.0, p_min: 0.5}
hand:
  enabled: true
  park: [0.34, 0.4, 0.8]
  script:
    - {action: approach, segment: 24, lam: 0.5, alpha: 0.5, standoff: 0.02, duration: 0.3}
    - {action: press, force: 2.0, duration: 0.2}
    - {action: hold, duration: 0.4}
    - {action: retract, distance: 0.08, duration: 0.8}

# What the run must show (drake_skin.expectations, docs/report.md): the outcomes
# tests/test_closed_loop.py asserts; the comments give the values measured with
# `drake-skin simulate pull_lost` (drake 1.51.1).
checks:
  - {name: "the contact is lost as the fast retraction starts (0.9 s)",
     metric: contact.segments.24.last_contact_s, at_least: 0.85, at_most: 0.95}  # 0.903 s
  - {name: "the robot stops: the arm stands still at the end",
     metric: summary.final_velocities.arm_joint1, at_least: -0.002, at_most: 0.002}  # 0
  - {name: "the robot stops: the base stands still at the end",
     metric: summary.final_velocities.base_yaw, at_least: -0.002, at_most: 0.002}  # 0
  - {name: "nothing moved much: the base", metric: base.peak_displacement_m,
     at_most: 0.01}  # 0.02 mm
  - {name: "nothing moved much: the base's heading", metric: base.peak_yaw_change_rad,
     at_most: 0.01}  # 0.0004 rad
  - {name: "nothing moved much: arm_joint1",
     metric: joint_limits.joints.arm_joint1.q_max_seen, at_most: 0.01}  # 0.0001 rad
  - {name: "the touch within the hand's ISO/TS 15066 limit",
     metric: contact.peak_contact_force.value, iso15066_region: hands_and_fingers}  # 4.9 N
  - {name: "no joint past a position limit", metric: joint_limits.position_violations, equals: 0}
  - {name: "no joint past a velocity limit", metric: joint_limits.velocity_violations, equals: 0}
