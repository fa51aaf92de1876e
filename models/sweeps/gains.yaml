# Which gains keep the push of models/scenarios/push.yaml within its checks: every
# pair of the Push force law's gain and the arm's gain, two seeds each.
name: gains
description: "Push segment 24 with every pair of force_laws.g_push and controller.arm_gain."
scenario: push
seed: 15066
variants: 2              # seeds per pair: 3 x 3 x 2 = 18 variants
grid:
  force_laws.g_push: [0.5, 1.0, 2.0]
  controller.arm_gain.0: [0.1, 0.2, 0.4]   # one gain for all 8 arm joints [rad/s per N m]
