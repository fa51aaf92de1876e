"""The hardware path with no robot: a socketcand hub on loopback, the robot
emulator in another process (a Drake plant behind CiA 402 drives, sending the
skin frames), and the same controller running through the hardware station in
real time.

    python3 diagrams/hardware.py [DURATION]
"""

import json
import sys

from drake_skin import load_scenario
from drake_skin.can_transport import start_hub_process
from drake_skin.emulator import start_emulator_process
from drake_skin.hardware import run_hardware


def main() -> None:
    duration = float(sys.argv[1]) if len(sys.argv) > 1 else 2.0
    scenario = load_scenario("hardware_push")
    hub = start_hub_process("127.0.0.1", int(scenario.hardware.drive_bus.kwargs["port"]))
    try:
        emulator = start_emulator_process(scenario)
        try:
            summary = run_hardware(scenario, duration, enable=True)
        finally:
            emulator.stop()
    finally:
        hub.stop()
    print(json.dumps(summary, indent=1, default=str))


if __name__ == "__main__":  # the emulator and hub are spawned processes
    main()
