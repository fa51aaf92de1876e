# Obstacle Detection (paper 4.3): the arm swings left by itself (arm_joint1,
# +0.5 rad at 0.2 rad/s, about 0.1 m/s at the forearm) with every segment in
# OBSTACLE mode.  A fixed pillar stands in the way of the forearm's left skin
# (segment 36): the contact is in the direction of motion, so the motion stops
# at once; it lasts longer than a tap (0.25 s), so it is a collision: the arm
# retraces its path by 5 cm, the collision point goes into the environment
# model, and the phase pauses.
name: obstacle
description: "Obstacle Detection: the arm swings into a pillar, stops at the first touch, reverses 5 cm and pauses."
duration: 2.0
obstacles:
  # Its face toward the robot is tangent to segment 36 at arm_joint1 = 0.15 rad.
  - name: pillar
    size: [0.10, 0.10, 0.90]
    position: [0.6399, 0.1833, 0.45]
    rpy_deg: [0.0, 0.0, 8.594]
    mass: 0.0
    color: [0.5, 0.5, 0.55, 1.0]
modes:
  phases:
    - name: swing_left
      start: 0.0
      modes: {default: OBSTACLE, links: {gripper_pads: "OFF"}}
      motion: swing_left
autonomy:
  motions:
    swing_left: !JointMove {target: [0.5, 0, 0, 0, 0, 0, 0, 0], relative: true, speed: 0.2}
  obstacle:
    reverse_distance: 0.05

# What the run must show (drake_skin.expectations, docs/report.md): the outcomes
# tests/controller/test_autonomy.py and tests/test_examples.py assert; the
# comments give the values measured with `drake-skin simulate obstacle` (drake 1.51.1).
checks:
  - {name: "stop at the touch, hold, reverse, pause", events: autonomy_events,
     in_order: [motion_start, "obstacle_stop [36]", "collision [36] reversing", reversed,
                paused]}  # 0.853, 1.104, 1.586 s
  - {name: "the forearm meets the pillar at about 0.85 s",
     metric: contact.segments.36.first_contact_s, at_least: 0.78, at_most: 0.9}  # 0.851 s
  - {name: "the swing stops at the pillar (arm_joint1 = 0.15 rad)",
     metric: joint_limits.joints.arm_joint1.q_max_seen, at_most: 0.16}  # 0.1553 rad
  - {name: "it reverses about 5 cm", metric: summary.final_configuration.arm_joint1,
     at_least: 0.04, at_most: 0.08}  # 0.060 rad (0.096 rad back)
  - {name: "the contact force stays bounded", metric: contact.peak_contact_force.value,
     at_most: 45.0}  # 29.6 N
  - {name: "the contact within the ISO/TS 15066 limit (hands and fingers)",
     metric: contact.peak_contact_force.value, iso15066_region: hands_and_fingers}
  - {name: "the collision is in the environment model",
     metric: summary.environment_model.vertices, equals: 1}
  - {name: "no joint past a position limit", metric: joint_limits.position_violations, equals: 0}
  - {name: "no joint past a velocity limit", metric: joint_limits.velocity_violations, equals: 0}
