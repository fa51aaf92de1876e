# Push on the hardware path: the Push scenario with the control loop at 5 ms (the
# hardware interface runs at 10 ms), so that the controller keeps up in real time on a
# small PC, and a hardware section for the CiA 402 drives and the skin on a socketcand
# hub on loopback, i.e. for the robot emulator:
#   drake-skin emulate hardware_push                          # terminal 1: hub + robot
#   drake-skin hardware hardware_push --enable --out out/hw  # terminal 2: the controller
# The same file simulates as it is (drake-skin simulate hardware_push --out out/sim);
# both runs end the same way (tests/station/test_emulator.py compares them) and write
# the same files, judged by the same checks below (docs/hardware.md).
name: hardware_push
description: "Push through the hardware station: CiA 402 drives and the skin bus (emulated robot); 5 ms control loop."
duration: 3.0
controller: {period: 0.005}
modes: {period: 0.005}
mapper: {period: 0.005}
sim_skin: {period: 0.005}
self_collision: {query_period: 0.005}
autonomy: {period: 0.005}
hand:
  enabled: true
  park: [0.34, 0.4, 0.8]
  script:
    - {action: approach, segment: 24, lam: 0.5, alpha: 0.5, standoff: 0.02, duration: 0.3}
    - {action: press, depth: 0.002, duration: 0.2}
    - {action: advance, distance: 0.10, duration: 2.0}
    - {action: hold, duration: 0.5}
    - {action: retract, distance: 0.15, duration: 0.5}
hardware:
  driver: cia402
  drive_bus: {interface: socketcand, channel: drives, bitrate: null,
              kwargs: {host: 127.0.0.1, port: 29536}}
  skin_bus: {interface: socketcand, channel: skin, bitrate: null,
             kwargs: {host: 127.0.0.1, port: 29536}}
  # Timeouts for a loaded 2-core machine (stalls of 0.1-0.4 s were seen); a robot PC
  # with a real-time kernel can use the defaults (0.25 s).
  interface: {period: 0.01, feedback_timeout: 0.5, enable_timeout: 2.0, enable_on_start: false}
  cia402: {heartbeat_period: 0.05, heartbeat_timeout: 0.5, feedback_period: 0.01}
  skin_watchdog: {segment_timeout: 0.5, max_stale_segments: 0}
  realtime_rate: 1.0

# What the run must show (drake_skin.expectations, docs/report.md), in simulation and
# on hardware alike: the Push outcomes of tests/test_closed_loop.py through the hardware
# station, from metrics both runs measure.  No true contact force: a hardware run has
# none (docs/hardware.md), so the force checks read the mapped pressure, the skin's
# estimate of the force in N.  The comments give the values measured with
# `drake-skin simulate hardware_push` (sim), and with `drake-skin hardware
# hardware_push --enable` against `drake-skin emulate hardware_push` (hw), both at
# hardware.realtime_rate 0.2 so that the emulator kept up on a loaded 2-core machine
# (drake 1.51.1; docs/hardware.md has the runs).  The hardware clock starts before the
# enable (the emulated robot starts its scenario then), so its touch comes later by
# the time it took to enable: 0.055 s of its clock at rate 0.2, 0.145 s at rate 0.4.
checks:
  - {name: "the finger first touches segment 24 at 0.485 s (on hardware later by the enable)",
     metric: contact.segments.24.first_contact_s, at_least: 0.465, at_most: 0.8}  # sim 0.485 s, hw 0.54-0.63 s
  - {name: "the touched spot retreats along its normal",
     metric: segment_motion.24.normal_displacement_m, at_most: -0.05}  # sim -8.2 cm, hw -7.0..-7.9 cm
  - {name: "the touched point moves away from the finger while touched",
     metric: segment_motion.24.normal_travel_in_contact_m, at_most: -0.025}  # sim -4.3 cm, hw -3.4..-3.8 cm
  - {name: "the arm gives way: arm_joint1 turns from the finger",
     metric: summary.final_configuration.arm_joint1, at_most: -0.05}  # sim -0.136 rad, hw -0.15..-0.17 rad
  - {name: "the held-back first touch stays under 45 N (mapped pressure: the skin's force estimate)",
     metric: contact.peak_pressure.value, at_most: 45.0}  # sim 36.4 N, hw 29.5-37.4 N (5 ms loop)
  - {name: "the touch the skin measures (mapped pressure, N) within the hand's ISO/TS 15066 limit",
     metric: contact.peak_pressure.value, iso15066_region: hands_and_fingers}  # 140 N
  - {name: "the base moves little", metric: base.peak_displacement_m, at_most: 0.08}  # sim 3.4 cm, hw 2.5-4.2 cm
  - {name: "no joint past a position limit", metric: joint_limits.position_violations, equals: 0}
  - {name: "no joint past a velocity limit", metric: joint_limits.velocity_violations, equals: 0}
  - {name: "no skin fault", metric: counters.skin_faults.total, equals: 0}
  - {name: "no controller fault", metric: counters.controller.fault_ticks, equals: 0}
