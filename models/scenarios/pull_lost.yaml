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
