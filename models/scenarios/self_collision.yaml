# Self-collision: the hand pushes the upper arm down toward the platform.
#
# The arm starts leaning forward (arm_joint2 = 1.4 rad) over the platform's front
# edge.  The fingertip presses the top of the upper arm (segment 25, on arm_link3)
# and then follows the arc that this spot describes as arm_joint2 folds from 1.5
# to 1.8 rad, 3 mm inside the skin; each `move` waypoint below is the fingertip
# centre for that angle (computed from the robot model at the start pose).  In
# Push mode the arm evades the finger: it folds arm_joint2, and arm_link3 comes
# down onto the platform's top front edge (they touch near arm_joint2 = 1.83 rad).
#
# With self-collision avoidance (the default) the repulsive wrenches slow the
# fold below 4 cm and the guard stops it at d_min = 2 cm while the hand keeps
# pushing; without it (`self_collision: {enabled: false}`) the arm follows the
# hand to about 7 mm.  The platform's own drive is switched off (zero base gains)
# so the world-fixed hand path stays on the arm; the hand then lets go.
name: self_collision
description: "The hand pushes the upper arm toward the platform; self-collision avoidance stops it 2 cm short."
duration: 3.0
robot:
  arm_positions: [0.0, 1.4, 0.0, 1.2, 0.0, 0.6, 0.0, 0.0]
controller:
  base_k_v: 0.0
  base_k_omega: 0.0
  base_k_lateral: 0.0
hand:
  enabled: true
  park: [0.3, 0.0, 1.1]
  script:
    - {action: approach, segment: 25, lam: 0.5, alpha: 0.5, standoff: 0.02, duration: 0.3}
    - {action: press, depth: 0.003, duration: 0.4}
    - {action: move, position: [0.473, 0.0, 0.611], duration: 0.4}  # arm_joint2 = 1.5
    - {action: move, position: [0.480, 0.0, 0.578], duration: 0.4}  # arm_joint2 = 1.6
    - {action: move, position: [0.485, 0.0, 0.545], duration: 0.4}  # arm_joint2 = 1.7
    - {action: move, position: [0.485, 0.0, 0.512], duration: 0.4}  # arm_joint2 = 1.8
    - {action: move, position: [0.3, 0.0, 1.1], duration: 0.5}      # let go

# What the run must show (drake_skin.expectations, docs/report.md): the outcomes
# tests/controller/test_self_collision.py asserts; the comments give the values
# measured with `drake-skin simulate self_collision` (drake 1.51.1).  Without
# self-collision avoidance ({self_collision: {enabled: false}}) arm_joint2 folds
# to 1.810 rad and stays there: the first two checks fail.
checks:
  - {name: "avoidance stops the fold short of the platform",
     metric: joint_limits.joints.arm_joint2.q_max_seen, at_most: 1.77}  # 1.744 rad
  - {name: "the hand lets go: the arm rests clear of the platform",
     metric: summary.final_configuration.arm_joint2, at_least: 1.5, at_most: 1.76}  # 1.680 rad
  - {name: "the hand pushes the arm down (Push mode evades)",
     metric: segment_motion.25.normal_travel_in_contact_m, at_most: -0.05}  # -8.7 cm
  - {name: "the push saturates the skin, the force stays bounded",
     metric: contact.peak_contact_force.value, at_most: 60.0}  # 52.9 N
  - {name: "the touch within the hand's ISO/TS 15066 limit",
     metric: contact.peak_contact_force.value, iso15066_region: hands_and_fingers}
  - {name: "the guard keeps the links d_min (2 cm) apart",
     metric: self_collision.min_distance_m, at_least: 0.0199}  # 20.7 mm
  - {name: "no joint past a position limit", metric: joint_limits.position_violations, equals: 0}
  - {name: "no joint past a velocity limit", metric: joint_limits.velocity_violations, equals: 0}
  - {name: "no controller fault", metric: counters.controller.fault_ticks, equals: 0}
