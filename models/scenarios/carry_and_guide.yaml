# Touch in the null space of a task: the gripper holds a box level (the box is
# carried between the fingers, welded to the palm) while a finger pushes the
# elbow 10 cm.  The arm's two redundant
# degrees of freedom take the push: the elbow swings away, the gripper stays
# (task.*, drake_skin.controller.task_hold; tests/test_scenario_carry_and_guide.py).
# The start pose is one where the gripper's Jacobian has full rank and a push on
# the elbow (segment 28) lies mostly in its null space.
name: carry_and_guide
description: "Touch in the null space: the gripper holds a box level while a finger pushes the elbow 10 cm; the elbow swings away, the gripper stays."
duration: 3.5
robot:
  arm_positions: [-0.48, -0.28, -0.04, 1.91, 1.1, -0.76, -0.92, 0.0]
obstacles:
  - {name: carried_box, attached_to: gripper_palm, mass: 0.3, size: [0.04, 0.05, 0.06],
     position: [0.0, 0.0, 0.09], color: [0.8, 0.55, 0.25, 1.0]}
task:
  enabled: true
  frame: gripper_palm
hand:
  enabled: true
  park: [0.27, 0.34, 0.90]
  script:
    - {action: approach, segment: 28, lam: 0.5, alpha: 0.5, standoff: 0.02, duration: 0.4}
    - {action: press, depth: 0.002, duration: 0.2}
    - {action: advance, distance: 0.10, duration: 2.0}
    - {action: hold, duration: 0.3}
    - {action: retract, distance: 0.15, duration: 0.5}

# What the run must show (drake_skin.expectations, docs/report.md); the comments
# give the values measured with `drake-skin simulate carry_and_guide` (drake 1.51.1).
checks:
  - {name: "the elbow swings away from the finger (at least 3 cm)",
     metric: segment_motion.28.normal_displacement_m, at_most: -0.03}  # -10.6 cm
  - {name: "the elbow moves while touched",
     metric: segment_motion.28.normal_travel_in_contact_m, at_most: -0.03}  # -10.1 cm
  - {name: "the gripper stays within 5 mm of its pose", metric: task.max_drift_m,
     at_most: 0.005}  # 3.5 mm
  - {name: "the gripper turns less than 2 degrees", metric: task.max_drift_angle_rad,
     at_most: 0.0349}  # 0.0083 rad (0.48 deg)
  - {name: "the base stays", metric: base.peak_displacement_m, at_most: 0.001}  # 0.0 m
  - {name: "the touch within the hand's ISO/TS 15066 limit",
     metric: contact.peak_contact_force.value, iso15066_region: hands_and_fingers}  # 40.9 N
  - {name: "the finger stays on segment 28", metric: contact.peak_contact_force.segment,
     equals: 28}
  - {name: "no joint past a position limit", metric: joint_limits.position_violations, equals: 0}
  - {name: "no joint past a velocity limit", metric: joint_limits.velocity_violations, equals: 0}
  - {name: "no controller fault", metric: counters.controller.fault_ticks, equals: 0}
