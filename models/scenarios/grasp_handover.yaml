# Grasp and hand-over (paper 4.2), one run through the whole dialogue:
#
#   1. the hand taps the inner gripper pads left-right-left-right within one
#      second (the alphabet's "grasp" pattern): the gripper closes on a bar
#      standing between the open fingers on a narrow fixed pedestal;
#   2. once the grasp has settled, the robot says "ready to hand over" by
#      wriggling the bar left-right-left-right in one second (arm_joint7,
#      the wrist's roll about the vertical gripper axis, ±0.08 rad at 2 Hz);
#   3. the user (the hand) takes the bar and wriggles it the same way: it
#      pushes the bar's free end sideways, alternately from the left and the
#      right, so the pads' loads alternate (4 alternations within 1 s);
#   4. the robot opens the gripper.
#
# The bar sits on the lower part of the pads; the taps land on the upper part,
# above it (the hand comes in between the fingers from the front).
name: grasp_handover
description: "Grasp and hand-over: taps close the gripper on a bar, the robot wriggles it, the user wriggles back, the gripper opens."
duration: 6.0
robot:
  # The gripper points straight down (pitch 0.6 + 1.2 + 1.3416 = pi) at x = 0.726 m.
  arm_positions: [0.0, 0.6, 0.0, 1.2, 0.0, 1.3416, 0.0, 0.0]
  gripper_opening: 0.09
controller:
  gripper_initial_gap: 0.09
  # The wrist roll needs about 38 rad/s^2 and 1.2 rad/s for the wriggle.
  arm_a_max: [4.0, 4.0, 4.0, 4.0, 4.0, 4.0, 40.0, 4.0]
  arm_v_max: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 2.0, 1.0]
obstacles:
  # A narrow pedestal (it fits between the closed fingers) ...
  - name: pedestal
    size: [0.06, 0.02, 0.40]
    position: [0.7264, 0.0, 0.20]
    mass: 0.0
    color: [0.4, 0.4, 0.45, 1.0]
  # ... and the bar on it, between the open pads (gap 9 cm, bar 3 cm wide).
  - name: bar
    size: [0.10, 0.03, 0.03]
    position: [0.7264, 0.0, 0.415]
    mass: 0.1
    color: [0.2, 0.5, 0.8, 1.0]
hand:
  enabled: true
  stiffness: 8000.0
  damping: 60.0
  park: [0.90, 0.032, 0.448]
  script:
    # 1. The grasp pattern: left-right-left-right on the pads' upper part, 80 ms of
    #    contact each; a jump of 0.09 s makes a break of 0.09 + 2 x 0.015 (TAP_RAMP)
    #    = 0.12 s, so first press to last release takes 0.68 s.  A depth, not a
    #    force: a pad yields on its finger drive, and 4 N asked gives under 1 N
    #    and a tap that bounces.  1 mm: the pushed fingers stay under their
    #    0.1 m/s velocity limit (0.092 m/s; 2 mm pushes them to 0.153 m/s).
    - {action: tap, segment: 44, lam: 0.5, alpha: 0.15, standoff: 0.005, depth: 0.001, duration: 0.27, taps: [0.08]}
    - {action: tap, segment: 45, lam: 0.5, alpha: 0.15, standoff: 0.005, depth: 0.001, duration: 0.09, taps: [0.08]}
    - {action: tap, segment: 44, lam: 0.5, alpha: 0.15, standoff: 0.005, depth: 0.001, duration: 0.09, taps: [0.08]}
    - {action: tap, segment: 45, lam: 0.5, alpha: 0.15, standoff: 0.005, depth: 0.001, duration: 0.09, taps: [0.08]}
    # Out through the front, then wait beside the bar's free end.
    - {action: move, position: [0.90, -0.032, 0.448], duration: 0.3}
    - {action: move, position: [0.81, -0.035, 0.415], duration: 0.3}
    - {action: hold, duration: 2.9}
    # 3. The user's wriggle: push the bar's end toward +y, go round it, push toward -y, ...
    - {action: move, position: [0.757, -0.035, 0.415], duration: 0.05}
    - {action: move, position: [0.757, -0.0175, 0.415], duration: 0.03}
    - {action: hold, duration: 0.08}
    - {action: move, position: [0.757, -0.035, 0.415], duration: 0.03}
    - {action: move, position: [0.805, -0.035, 0.415], duration: 0.03}
    - {action: move, position: [0.805, 0.035, 0.415], duration: 0.07}
    - {action: move, position: [0.757, 0.035, 0.415], duration: 0.03}
    - {action: move, position: [0.757, 0.0175, 0.415], duration: 0.03}
    - {action: hold, duration: 0.08}
    - {action: move, position: [0.757, 0.035, 0.415], duration: 0.03}
    - {action: move, position: [0.805, 0.035, 0.415], duration: 0.03}
    - {action: move, position: [0.805, -0.035, 0.415], duration: 0.07}
    - {action: move, position: [0.757, -0.035, 0.415], duration: 0.03}
    - {action: move, position: [0.757, -0.0175, 0.415], duration: 0.03}
    - {action: hold, duration: 0.08}
    - {action: move, position: [0.757, -0.035, 0.415], duration: 0.03}
    - {action: move, position: [0.805, -0.035, 0.415], duration: 0.03}
    - {action: move, position: [0.805, 0.035, 0.415], duration: 0.07}
    - {action: move, position: [0.757, 0.035, 0.415], duration: 0.03}
    - {action: move, position: [0.757, 0.0175, 0.415], duration: 0.03}
    - {action: hold, duration: 0.08}
    - {action: move, position: [0.757, 0.035, 0.415], duration: 0.03}
    # Away.
    - {action: move, position: [0.85, 0.06, 0.50], duration: 0.3}
autonomy:
  handover:
    enabled: true
    settle: 0.2
    ready_delay: 0.1
    quiet: 0.2
    wriggle: {joint: arm_joint7, amplitude: 0.08, frequency: 2.0, cycles: 2.0}

# What the run must show (drake_skin.expectations, docs/report.md): the outcomes
# tests/controller/test_grasp_handover.py and tests/test_examples.py assert; the
# comments give the values measured with `drake-skin simulate grasp_handover`
# (drake 1.51.1).
checks:
  - {name: "the taps on the pads close the gripper", events: mode_events,
     in_order: ["symbol [44, 45] grasp", "behaviour [44, 45] gripper_close"]}  # 1.879 s
  - {name: "grasp, wriggle, listen, the user's wriggle, open, release",
     events: handover_events, in_order: [grasped, ready_wriggle, listening, user_wriggle,
                                         gripper_open, released]}  # 3.05 ... 5.70 s
  - {name: "the robot wriggles the wrist to +0.08 rad",
     metric: joint_limits.joints.arm_joint7.q_max_seen, at_least: 0.07,
     at_most: 0.09}  # 0.0801 rad
  - {name: "... and to -0.08 rad", metric: joint_limits.joints.arm_joint7.q_min_seen,
     at_least: -0.09, at_most: -0.07}  # -0.0801 rad
  - {name: "the gripper opens again (left finger)",
     metric: summary.final_configuration.finger_left_joint, at_least: 0.025}  # 30 mm
  - {name: "the gripper opens again (right finger)",
     metric: summary.final_configuration.finger_right_joint, at_least: 0.025}  # 30 mm
  - {name: "the pad forces stay bounded", metric: contact.peak_contact_force.value,
     at_most: 50.0}  # 28.1 N
  - {name: "the touch within the hand's ISO/TS 15066 limit",
     metric: contact.peak_contact_force.value, iso15066_region: hands_and_fingers}
  - {name: "no joint past a position limit", metric: joint_limits.position_violations, equals: 0}
  - {name: "no joint past a velocity limit", metric: joint_limits.velocity_violations, equals: 0}
