# Push: the hand presses a mid-arm segment from the side and keeps advancing 10 cm.
# The link must retreat along the touch; the pressure stays bounded.
name: push
description: "Push mode: a finger presses the upper arm from the side and advances 10 cm; the arm evades."
duration: 3.0
hand:
  enabled: true
  park: [0.34, 0.4, 0.8]
  script:
    - {action: approach, segment: 24, lam: 0.5, alpha: 0.5, standoff: 0.02, duration: 0.3}
    - {action: press, depth: 0.002, duration: 0.2}
    - {action: advance, distance: 0.10, duration: 2.0}
    - {action: hold, duration: 0.5}
    - {action: retract, distance: 0.15, duration: 0.5}
