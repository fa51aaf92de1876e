# Two contacts on one link (the platform): the hand pushes the front face left
# of centre (segment 2, +x side) and keeps advancing; the platform backs off
# until its rear face right of centre (segment 7, -x side) meets a fixed post.
# The two Push forces are opposite (-x at y = +0.12, +x at y = -0.12): a couple
# about the vertical through the platform centre, so the platform's wrench
# carries a moment M_z = 0.12 (p_2 + p_7) and the base turns with it (counter-
# clockwise), which moves both contact points away from their pushers.
name: two_contacts
description: "Two contacts on the platform: a finger on the front face, a fixed post behind the rear face; the couple turns the base."
duration: 2.4
obstacles:
  - {name: post, size: [0.04, 0.06, 0.10], position: [-0.385, -0.122, 0.225], color: [0.5, 0.5, 0.5, 1.0]}
hand:
  enabled: true
  park: [0.6, 0.122, 0.225]
  script:
    - {action: approach, segment: 2, lam: 0.5, alpha: 0.5, standoff: 0.02, duration: 0.3}
    - {action: press, depth: 0.002, duration: 0.2}
    - {action: advance, distance: 0.04, duration: 1.5}
    - {action: retract, distance: 0.12, duration: 0.3}
controller:
  # A gentler base than the defaults (k_v 0.05 m/s per N, k_omega 0.2 rad/s per
  # N m): at 0.05 m/s per N the platform backs into the post at up to 0.1 m/s
  # and bounces off it (180 N measured); with a small k_v and a larger k_omega the
  # couple's turn dominates and both contacts stay below about 12 N.
  base_k_v: 0.005
  base_k_omega: 0.5
modes:
  # No hold-back for Push here: the post's press starts while the hand's press
  # on the same link is being followed, and would otherwise wait 250 ms while
  # the base keeps backing into the post.
  immediate_modes: [PUSH, OBSTACLE, EXPLORE]

# What the run must show (drake_skin.expectations, docs/report.md): the outcomes
# tests/test_closed_loop.py asserts; the comments give the values measured with
# `drake-skin simulate two_contacts` (drake 1.51.1).
checks:
  - {name: "the platform meets the post with its rear face (segment 7)",
     metric: contact.segments.7.contact_time_s, at_least: 0.3}  # 0.64 s
  - {name: "the couple turns the base counter-clockwise",
     metric: base.final_yaw_change_rad, at_least: 0.15}  # 0.26 rad
  - {name: "a differential drive: no sideways slip", metric: base.peak_lateral_slip_mps,
     at_most: 0.001}  # 0.4 mm/s
  - {name: "the finger's contact stays gentle (segment 2)",
     metric: contact.segments.2.peak_contact_force, at_most: 20.0}  # 11.2 N
  - {name: "the post's contact stays gentle (segment 7)",
     metric: contact.segments.7.peak_contact_force, at_most: 20.0}  # 10.3 N
  - {name: "the finger's touch within the hand's ISO/TS 15066 limit",
     metric: contact.segments.2.peak_contact_force, iso15066_region: hands_and_fingers}
  - {name: "no joint past a position limit", metric: joint_limits.position_violations, equals: 0}
  - {name: "no joint past a velocity limit", metric: joint_limits.velocity_violations, equals: 0}
  - {name: "no skin fault", metric: counters.skin_faults.total, equals: 0}
