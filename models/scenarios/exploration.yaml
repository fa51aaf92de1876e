# Exploration (paper 4.3): the robot seeks contact carefully and builds a model
# of its environment.  The forearm (arm_link5, held horizontal) probes a fixed
# box below and beside it: its top, then its left (+y) and right (-y) faces.
# Each probe is a free move to a start point, a slow guarded move that stops at
# the first EXPLORE contact of 1 N, a short trace along the face (an L, so the
# face gets a 2-D patch of points) with the pressure held near 1.5 N, and a
# 2 cm back-off.  Every contact point goes into the environment model (world
# frame), which triangulates it face by face; export it as PLY after the run.
name: exploration
description: "Exploration: the forearm probes a box (top, left, right faces) and builds a triangulated environment model."
duration: 9.2
robot:
  # The forearm horizontal at z = 0.85 m, the wrist bent up (the gripper
  # points forward-up, clear of the box).
  arm_positions: [0.0, 0.6, 0.0, 0.971, 0.0, -0.6, 0.0, 0.0]
obstacles:
  - name: box
    size: [0.40, 0.08, 0.78]
    position: [0.65, 0.0, 0.39]
    mass: 0.0
    color: [0.55, 0.45, 0.35, 1.0]
modes:
  phases:
    - name: explore
      start: 0.0
      modes: {default: EXPLORE, links: {platform: OBSTACLE, gripper_pads: "OFF"}}
      motion: explore_box
autonomy:
  joint_speed_max: 1.0
  motions:
    explore_box: !Explore
      link: arm_link5
      point: [0.0, 0.0, 0.1]      # on the forearm's axis, 10 cm from its joint
      free_speed: 0.25
      acceleration: 0.8
      search_speed: 0.04
      trace_speed: 0.05
      contact_force: 1.0
      trace_force: 1.5
      back_off: 0.02
      home: []
      probes:
        # Top face (z = 0.78, 1.2 cm below the forearm): straight down.
        - direction: [0.0, 0.0, -1.0]
          max_distance: 0.05
          trace: [[-0.025, 0.0, 0.0], [0.0, 0.02, 0.0]]
        # Left face (y = +0.04): beside the box, then toward it (-y).
        - via: [[0.0, 0.115, 0.0], [0.0, 0.115, -0.10]]
          direction: [0.0, -1.0, 0.0]
          max_distance: 0.07
          trace: [[-0.025, 0.0, 0.0], [0.0, 0.0, -0.02]]
        # Right face (y = -0.04): up, across, down, toward it (+y).
        - via: [[0.0, 0.115, 0.0], [0.0, -0.115, 0.0], [0.0, -0.115, -0.10]]
          direction: [0.0, 1.0, 0.0]
          max_distance: 0.07
          trace: [[-0.025, 0.0, 0.0], [0.0, 0.0, -0.02]]

# What the run must show (drake_skin.expectations, docs/report.md): the outcomes
# tests/controller/test_autonomy.py asserts; the comments give the values
# measured with `drake-skin simulate exploration` (drake 1.51.1).
checks:
  - {name: "three probes touch the box, then the exploration ends", events: autonomy_events,
     in_order: [motion_start, "explore_contact probe 0", "explore_contact probe 1",
                "explore_contact probe 2", explore_done, motion_done]}  # 0.2, 3.1, 7.4, 9.0 s
  - {name: "the contacts build a surface model", metric: summary.environment_model.vertices,
     at_least: 20}  # 33
  - {name: "... with a patch per face (top, left, right)",
     metric: summary.environment_model.patches, at_least: 3}  # 3
  - {name: "... triangulated", metric: summary.environment_model.triangles,
     at_least: 3}  # 26
  - {name: "the probing force stays bounded", metric: contact.peak_contact_force.value,
     at_most: 20.0}  # 16.1 N
  - {name: "the contact within the ISO/TS 15066 limit (hands and fingers)",
     metric: contact.peak_contact_force.value, iso15066_region: hands_and_fingers}
  - {name: "no joint past a position limit", metric: joint_limits.position_violations, equals: 0}
  - {name: "no joint past a velocity limit", metric: joint_limits.velocity_violations, equals: 0}
