# The tactile alphabet: the hand taps two short presses with a short break on the
# upper arm (segment 24 -> Push), then two with a long break on the forearm
# (segment 32 -> Pull).  Both start in Off, so the taps only switch modes.
name: alphabet
description: "Tactile alphabet: a short double tap sets Push on the upper arm, a long double tap sets Pull on the forearm."
duration: 4.5
modes:
  initial: {default: "OFF"}
hand:
  enabled: true
  park: [0.34, 0.4, 0.8]
  script:
    - {action: approach, segment: 24, standoff: 0.02, duration: 0.4}
    - {action: tap, taps: [0.12, 0.12], breaks: [0.15], depth: 0.003, standoff: 0.005}
    - {action: hold, duration: 1.0}
    - {action: approach, segment: 32, standoff: 0.02, duration: 0.4}
    - {action: tap, taps: [0.12, 0.12], breaks: [0.6], depth: 0.003, standoff: 0.005}
    - {action: hold, duration: 1.0}

# What the run must show (drake_skin.expectations, docs/report.md): the outcomes
# tests/test_scenario_alphabet.py asserts; the comments give the values measured
# with `drake-skin simulate alphabet` (drake 1.51.1).
checks:
  - {name: "the short double tap sets Push on segment 24, the long one Pull on 32",
     events: mode_events, in_order: ["symbol [24] double_tap_short", "mode [24] OFF -> PUSH",
                                     "symbol [32] double_tap_long",
                                     "mode [32] OFF -> PULL"]}  # 1.736 s, 4.025 s
  - {name: "taps are not motion: the arm stays", metric: summary.final_configuration.arm_joint1,
     at_least: -0.001, at_most: 0.001}  # 0.0000 rad
  - {name: "taps are not motion: the base stays", metric: summary.final_configuration.base_yaw,
     at_least: -0.001, at_most: 0.001}  # 0.0000 rad
  - {name: "the taps stay gentle", metric: contact.peak_contact_force.value,
     at_most: 40.0}  # 27.8 N
  - {name: "the taps within the hand's ISO/TS 15066 limit",
     metric: contact.peak_contact_force.value, iso15066_region: hands_and_fingers}
  - {name: "no joint past a position limit", metric: joint_limits.position_violations, equals: 0}
