# Push on the hardware path: the Push scenario with the control loop at 5 ms (the
# hardware interface runs at 10 ms), so that the controller keeps up in real time on a
# small PC, and a hardware section for the CiA 402 drives and the skin on a socketcand
# hub on loopback, i.e. for the robot emulator:
#   drake-skin emulate hardware_push          # terminal 1: hub + emulated robot
#   drake-skin hardware hardware_push --enable  # terminal 2: the controller, real time
# The same file simulates as it is (drake-skin simulate hardware_push); both runs end
# the same way (tests/test_emulator.py compares them).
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
