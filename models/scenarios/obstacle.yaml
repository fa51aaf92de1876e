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
