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
