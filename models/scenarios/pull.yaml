# Pull: segment 24 (upper arm, +y side) is in PULL mode; the hand touches it,
# rests there (at about 1.5 N, held back 250 ms as a young press), then
# retracts slowly (1 cm/s): the arm follows and keeps the contact near p_ref.
#
# g_pull is 0.5 here, not the default 1.0: the normal mobility at segment 24 is
# about 0.063 m/s per N (mostly the base yaw: k_lateral and k_omega), so with the
# 2.6 kN/m finger-skin spring the pressure loop runs at ~160 1/s at g = 1 and
# oscillates against the skin's 10 ms frame interval and the base's
# acceleration limit.  At g = 0.5 it settles; the follow limit
# g (p_ref - p_min) * 0.063 = 4.7 cm/s is well above the 1 cm/s retraction,
# which rests at p = p_ref - v / (g * 0.063) = 1.7 N.
name: pull
description: "Pull mode: a finger touches the upper arm and slowly retracts 1.5 cm; the arm follows, keeping the contact near p_ref."
duration: 2.6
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
    - {action: retract, distance: 0.015, duration: 1.5}
    - {action: retract, distance: 0.10, duration: 0.3}

# What the run must show (drake_skin.expectations, docs/report.md): the outcomes
# tests/test_closed_loop.py and tests/test_examples.py assert; the comments give
# the values measured with `drake-skin simulate pull` (drake 1.51.1).
checks:
  - {name: "the contact holds through the slow retraction (to 2.4 s)",
     metric: contact.segments.24.last_contact_s, at_least: 2.3}  # 2.401 s
  - {name: "the touched spot follows the finger out by most of its 1.5 cm",
     metric: segment_motion.24.normal_travel_in_contact_m, at_least: 0.012}  # 1.5 cm
  - {name: "the base turns to follow", metric: base.final_yaw_change_rad,
     at_least: 0.02}  # 0.040 rad
  - {name: "the pressure stays gentle", metric: contact.peak_pressure.value,
     at_least: 0.5, at_most: 10.0}  # 3.0 N
  - {name: "the touch within the hand's ISO/TS 15066 limit",
     metric: contact.peak_contact_force.value, iso15066_region: hands_and_fingers}  # 4.9 N
  - {name: "no joint past a position limit", metric: joint_limits.position_violations, equals: 0}
  - {name: "no joint past a velocity limit", metric: joint_limits.velocity_violations, equals: 0}
  - {name: "no skin fault", metric: counters.skin_faults.total, equals: 0}
