# Push on the platform: the hand presses the middle of the platform's +y side
# (segment 4) and keeps advancing; the differential-drive base gives way.
name: push_platform
description: "Push mode on the platform: a finger presses the front of the +y side and advances 10 cm; the base turns away, never slipping sideways."
duration: 2.8
hand:
  enabled: true
  park: [0.23, 0.45, 0.225]
  script:
    - {action: approach, segment: 3, lam: 0.5, alpha: 0.5, standoff: 0.02, duration: 0.3}
    - {action: press, depth: 0.002, duration: 0.2}
    - {action: advance, distance: 0.10, duration: 2.0}
    - {action: retract, distance: 0.15, duration: 0.5}
