"""The robot emulator: the Push scenario through the hardware station, and its watchdogs.

Three OS processes, as on a real robot: a socketcand hub on loopback, the
emulator (the simulated station behind 11 emulated CiA 402 drives and the skin
bus) and this one (the controller diagram closed through the hardware station
and the CiA 402 driver).  Everything runs in real time; the tolerances are
generous (real-time and process jitter make bit-exactness impossible) and the
numbers seen are in the docstrings.
"""

import math
import os
import time
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_skin.bus.transport import start_hub_process
from drake_skin.run.builder import build_diagram
from drake_skin.run.hardware import build_hardware_diagram
from drake_skin.scenario import load_scenario
from drake_skin.signals import ARM_SLICE, NUM_ROBOT_DOFS, ROBOT_JOINTS
from drake_skin.station.emulator import EmulatorConfig, start_emulator_process
from drake_skin.station.hardware import build_hardware_station

#: Sim seconds per wall second of the Push comparison, on both sides (controller and
#: emulator).  The emulated plant in contact reaches a real-time factor of about 0.4 on
#: this 2-core machine with the controller process beside it, and a plant that lags its
#: clock by seconds delays the skin's frames and pushes the comparison off (2.9 s of lag
#: gave arm_joint1 -14.8° against -7.8°).  So it runs in consistent slow motion by
#: default; DRAKE_SKIN_HIL_RATE=1 runs it in real time on a machine fast enough.
HIL_RATE = float(os.environ.get("DRAKE_SKIN_HIL_RATE", "0.3"))
PUSHED_SEGMENT = 24
RUN = 3.0  # sim seconds of the Push run (the hand advances from 0.5 s to 2.5 s)
ARM_JOINT1, BASE_YAW = 3, 2  # indices into the robot's q: the joints the push moves most


def _on_hub(scenario, hub):
    scenario.hardware.drive_bus = hub.config("drives")
    scenario.hardware.skin_bus = hub.config("skin")
    return scenario


def _simulated_push(scenario):
    """(times, q (K, 13), peak pressure of the pushed segment) of the simulated run."""
    built = build_diagram(scenario)
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    i = built.layout.index_of_id(PUSHED_SEGMENT)
    times, qs, peak = [], [], 0.0
    for t in np.arange(0.01, RUN + 1e-9, 0.01):
        simulator.AdvanceTo(t)
        times.append(t)
        qs.append(built.diagram.GetOutputPort("robot.state_measured").Eval(context)
                  [:NUM_ROBOT_DOFS].copy())
        peak = max(peak, float(built.diagram.GetOutputPort("skin.contacts").Eval(context)
                               .pressure[i]))
    return np.array(times), np.array(qs), peak


def _hardware_push(scenario):
    """The same run through the hardware station against the emulator process.

    The controller's simulator runs at the scenario's real-time rate, and never ahead
    of the emulated plant (soft lock-step: it advances to at most the emulator's sim
    time plus the offset at the start, plus one 10 ms chunk), so that a machine too
    busy for the plant to keep real time slows both sides alike.
    Returns (emulator result, controller-side peak pressure, hardware summary with the
    monitors' ``metrics``).
    """
    scenario.hardware.interface.enable_on_start = True  # enable once everything is clear
    with start_hub_process(max_seconds=300) as hub:
        _on_hub(scenario, hub)
        with start_emulator_process(scenario) as emulator, \
                build_hardware_diagram(scenario) as built:
            simulator = Simulator(built.diagram)
            simulator.set_target_realtime_rate(scenario.hardware.realtime_rate)
            context = simulator.get_mutable_context()
            contacts = built.diagram.GetOutputPort("skin.contacts")
            index = _segment_index(scenario)
            peak, offset, held = 0.0, None, 0.0
            deadline = time.monotonic() + 120.0  # bounded whatever happens
            while time.monotonic() < deadline:
                status = emulator.status()
                t = context.get_time()
                if status["started"] and offset is None:
                    offset = t - status["sim_time"]  # the plant started at this time
                if status["sim_time"] >= RUN:
                    break
                target = t + 0.01
                if offset is not None and target > status["sim_time"] + offset + 0.01:
                    time.sleep(0.002)  # the plant is behind: wait for it
                    held += 0.002
                    continue
                simulator.AdvanceTo(target)
                peak = max(peak, float(contacts.Eval(context).pressure[index]))
            summary = built.summary(context)
            summary["metrics"] = built.collect_metrics(context)
            summary["actual_realtime_rate"] = simulator.get_actual_realtime_rate()
            summary["held_s"] = held
            result = emulator.stop()
    return result, peak, summary


def _segment_index(scenario) -> int:
    from drake_skin.scenario import load_layout

    return load_layout(scenario).index_of_id(PUSHED_SEGMENT)


@pytest.mark.slow
def test_push_through_the_emulator_matches_the_simulation():
    """Measured (2 cores, otherwise quiet, HIL_RATE 0.3): final arm_joint1 -7.81° in
    simulation vs -9.06° .. -9.10° through the hardware path, base yaw -10.42° vs -7.94° ..
    -8.14°, base x -0.034 m vs -0.041 .. -0.042 m, arm joints' RMS difference over the run
    0.43-0.45°, peak pressure 36.4 N vs 38.4-39.0 N; the emulator's largest lag behind
    its clock 0.03-0.43 s (the controller is held to it, see _hardware_push).  Asserted:
    4°, 3 cm, 3° RMS, a factor of 2 on the pressure."""
    scenario = load_scenario("hardware_push")
    t_sim, q_sim, peak_sim = _simulated_push(scenario)
    # The emulator follows the scenario's rate.  Its simulated skin sends keep-alives every
    # 0.1 s of *sim* time (0.2 s of wall time at half speed, more when it lags), and this
    # test is about the outcome, so the wall-clock watchdogs get room.
    scenario = load_scenario("hardware_push", overrides="""{hardware: {
        skin_watchdog: {segment_timeout: 1.0},
        interface: {feedback_timeout: 1.0}, cia402: {heartbeat_timeout: 1.0}}}""")
    scenario.hardware.realtime_rate = HIL_RATE
    result, peak_hw, summary = _hardware_push(scenario)
    print(f"hardware: {summary['mode']} {summary['reasons']}, overruns {summary['overruns']}"
          f"/{summary['ticks']}, max tick interval {summary['max_tick_interval_s']:.3f} s, "
          f"controller real-time rate {summary['actual_realtime_rate']:.2f}, held back "
          f"{summary['held_s']:.2f} s; emulator: "
          f"real-time factor {result.realtime_factor:.2f}, max lag {result.max_lag:.3f} s")
    assert summary["mode"] == "enabled", summary["reasons"]
    assert result.sim_time >= RUN - 0.01 and math.isfinite(result.start_wall)
    # The same outcome: the pushed link retreats, the pressure stays bounded.
    q_hw = np.array([np.interp(t_sim, result.time, result.q[:, j])
                     for j in range(NUM_ROBOT_DOFS)]).T
    for q in (q_sim, q_hw):
        assert q[-1, ARM_JOINT1] < -0.05 and q[-1, BASE_YAW] < -0.05
    assert 5.0 < peak_sim < 80.0 and 5.0 < peak_hw < 80.0
    # And trajectories that agree closely.
    final = np.degrees(q_hw[-1] - q_sim[-1])
    rms_arm = np.degrees(np.sqrt(np.mean((q_hw[:, ARM_SLICE] - q_sim[:, ARM_SLICE]) ** 2)))
    print(f"final arm_joint1 {np.degrees(q_sim[-1, ARM_JOINT1]):.2f}° sim vs "
          f"{np.degrees(q_hw[-1, ARM_JOINT1]):.2f}° hw; base yaw "
          f"{np.degrees(q_sim[-1, BASE_YAW]):.2f}° vs {np.degrees(q_hw[-1, BASE_YAW]):.2f}°; "
          f"base x {q_sim[-1, 0]:.3f} vs {q_hw[-1, 0]:.3f} m; arm RMS difference "
          f"{rms_arm:.2f}°; peak pressure {peak_sim:.1f} N vs {peak_hw:.1f} N")
    lag = f"(the emulator lagged its clock by up to {result.max_lag:.2f} s)"
    assert abs(final[ARM_JOINT1]) < 4.0 and abs(final[BASE_YAW]) < 4.0, lag
    assert abs(q_hw[-1, 0] - q_sim[-1, 0]) < 0.03  # base x [m]
    assert rms_arm < 3.0
    assert 0.5 < peak_hw / peak_sim < 2.0
    # The monitors of the hardware diagram on the measured data: they sample every 5 ms
    # tick, the loop above every 10 ms; the pushed link retreats along its normal.
    metrics = summary["metrics"]
    assert metrics["contact"]["peak_pressure"]["value"] >= peak_hw
    assert metrics["contact"]["peak_pressure"]["segment"] == PUSHED_SEGMENT
    assert "peak_contact_force" not in metrics["contact"]
    assert metrics["segment_motion"][str(PUSHED_SEGMENT)]["normal_displacement_m"] < -0.03


# -- watchdogs against the emulator ---------------------------------------------------------

@pytest.fixture(scope="module")
def robot():
    """(emulator, station, simulator): the hardware station alone against the emulator."""
    # Timeouts of 1 s: the emulator's skin keeps its keep-alive period in sim time, which
    # stretches when the emulator lags on a busy machine.
    scenario = load_scenario("hardware_push", overrides="""{hand: {enabled: false},
        hardware: {skin_watchdog: {segment_timeout: 1.0}, interface: {feedback_timeout: 1.0},
                   cia402: {heartbeat_timeout: 1.0}}}""")
    with start_hub_process(max_seconds=300) as hub:
        _on_hub(scenario, hub)
        with start_emulator_process(scenario, config=EmulatorConfig()) as emulator, \
                build_hardware_station(scenario) as station:
            simulator = Simulator(station)
            simulator.set_target_realtime_rate(1.0)
            context = simulator.get_mutable_context()
            for name in ("hardware.enable", "hardware.estop"):
                station.GetInputPort(name).FixValue(context, [0.0])
            station.GetInputPort("base.twist_command").FixValue(context, [0.0, 0.0])
            station.GetInputPort("gripper.position_command").FixValue(context, [0.06])
            simulator.AdvanceTo(0.1)
            yield emulator, station, simulator


def _advance(simulator, dt: float, until=None, step: float = 0.02) -> bool:
    context = simulator.get_context()
    end = context.get_time() + dt
    while context.get_time() < end - 1e-9:
        simulator.AdvanceTo(min(end, context.get_time() + step))
        if until is not None and until():
            return True
    return False


WATCHDOGS = {
    # cause: (inject, recover, expected reason)
    "skin frames stop": (lambda e: e.stop_skin(True), lambda e: e.stop_skin(False),
                         "skin stale"),
    "drive fault": (lambda e: e.inject_fault(4, 0x2310), lambda e: None,
                    "drive fault: node 4 (arm_joint4): drive fault: EMCY 0x2310"),
    "drive silent": (lambda e: e.mute_drive(7), lambda e: e.mute_drive(7, False),
                     ("drive fault: node 7 (arm_joint7): heartbeat missing",
                      "no joint feedback for")),
    "e-stop circuit": (lambda e: e.estop(True), lambda e: e.estop(False),
                       "drive fault: node 1 (arm_joint1): drive fault: EMCY 0x5400"),
}


@pytest.mark.parametrize("cause", list(WATCHDOGS))
def test_watchdog_stops_the_emulated_robot(robot, cause):
    """Measured (2 cores, load 5-7 from other jobs): the master commands every drive to
    zero 0.02-0.1 s after a drive fault, 0.01-0.03 s after the e-stop circuit opens,
    0.4-1.04 s after the skin falls silent (segment timeout 1 s, less the time since the
    last keep-alive) and 0.5-1.0 s after a drive goes silent (heartbeat timeout 1 s).
    Asserted: timeout + 0.5 s."""
    emulator, station, simulator = robot
    inject, recover, reason = WATCHDOGS[cause]
    context = simulator.get_mutable_context()
    status = station.GetOutputPort("hardware.status")
    # Move arm_joint1 to 0.15 rad from where it is: 0.75 rad/s at first (gain 5 /s).
    q = station.GetOutputPort("robot.state_measured").Eval(context)[:NUM_ROBOT_DOFS]
    target = np.concatenate([q[ARM_SLICE], np.zeros(8)])
    target[0] += 0.15 if q[ARM_JOINT1] < 0.1 else -0.15
    station.GetInputPort("arm.desired_state").FixValue(context, target)
    station.GetInputPort("hardware.enable").FixValue(context, [0.0])
    _advance(simulator, 0.05)
    station.GetInputPort("hardware.enable").FixValue(context, [1.0])
    assert _advance(simulator, 3.0, until=lambda: status.Eval(context).mode == "enabled"), \
        status.Eval(context)
    _advance(simulator, 0.1)
    assert abs(emulator.status()["commanded"][1]) > 0, "arm_joint1 is not commanded to move"
    t_inject = time.monotonic()
    inject(emulator)
    assert _advance(simulator, 3.0, until=lambda: status.Eval(context).mode == "tripped"), \
        status.Eval(context)
    _advance(simulator, 0.3)
    hw = status.Eval(context)
    reasons = (reason,) if isinstance(reason, str) else reason
    assert any(r.startswith(reasons) for r in hw.reasons), hw.reasons
    trace = emulator.result()
    after = trace.trace_wall >= t_inject
    moving = np.flatnonzero(after & (trace.trace_command != 0))
    assert not trace.trace_command[-1], "a drive is still commanded to move"
    stop = (trace.trace_wall[moving[-1] + 1] if len(moving) else t_inject) - t_inject
    bound = {"skin frames stop": 1.0, "drive silent": 1.0}.get(cause, 0.0) + 0.5
    print(f"{cause}: all drive targets zero {stop:.3f} s after the injection "
          f"(bound {bound} s); interface overruns {hw.overruns}/{hw.ticks}")
    assert stop < bound
    # Recover for the next test: the cause goes, enable is released (the trip latches).
    recover(emulator)
    station.GetInputPort("hardware.enable").FixValue(context, [0.0])
    _advance(simulator, 0.6)
    _reset_drive_faults(station.driver)


def _reset_drive_faults(driver) -> None:
    """Gives each faulted drive a fault reset it can see.

    Work-around: Cia402Drive sends its fault-reset controlword (bit 7) in one RPDO,
    and the HardwareInterface's enable tick writes the next controlword right after
    it (enable(), then write_velocity() in the same tick), so a drive that reads its
    controlword once per cycle (the emulator's, every 5 ms) never sees the reset and
    the enable times out.  Here the reset goes out alone and is held for a few cycles.
    """
    driver.enable()  # arms one reset per drive and sends it (bit 7 rising)
    time.sleep(0.05)
    driver.disable()
    time.sleep(0.05)


# -- the command line ---------------------------------------------------------------------------

#: What ``drake-skin hardware --out`` writes: the files of ``drake-skin simulate`` (no
#: Meshcat recording).
RUN_FILES = {"scenario.yaml", "summary.json", "timeseries.csv", "timeseries.npz",
             "pressures.png", "joint_positions.png", "joint_torques.png", "commands.png",
             "report.html"}


def test_cli_emulate_and_hardware(tmp_path, capsys):
    """``drake-skin emulate`` in its own process, ``drake-skin hardware --enable --out``
    here: the files of a simulation, the monitors on the measured data, the checks."""
    import json
    import select
    import signal
    import subprocess
    import sys

    from drake_skin.cli import main

    with start_hub_process(max_seconds=120) as hub:
        address = f"127.0.0.1:{hub.port}"
        emulate = subprocess.Popen(
            [sys.executable, "-m", "drake_skin", "emulate", "hardware_push", "--hub", address,
             "--set", "{hand: {enabled: false}}", "--duration", "60"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            seen, deadline = "", time.monotonic() + 120.0  # a cold kernel cache, under load
            while "emulating" not in seen and time.monotonic() < deadline:
                if select.select([emulate.stderr], [], [], 1.0)[0]:
                    line = emulate.stderr.readline()
                    if not line:
                        break  # the process ended
                    seen += line
            assert "emulating 'hardware_push'" in seen, seen
            generous = ("{hardware: {skin_watchdog: {segment_timeout: 2.0}, interface: "
                        "{feedback_timeout: 2.0}, cia402: {heartbeat_timeout: 2.0}}}")
            capsys.readouterr()
            # The emulated hand stays away, so the Push checks fail: --no-checks, exit 0.
            code = main(["hardware", "hardware_push", "--hub", address, "--set", generous,
                         "--enable", "--duration", "1.0", "--out", str(tmp_path),
                         "--no-checks"])
            out, err = capsys.readouterr()
            summary = json.loads((tmp_path / "summary.json").read_text())
            assert code == 0 and summary["mode"] == "enabled", summary["reasons"]
            assert summary["skin"]["ok"] and summary["skin_bus"]["frames"] > 45
            assert summary["ticks"] >= 90 and summary["overruns"] <= summary["ticks"]
        finally:
            emulate.send_signal(signal.SIGINT)  # Ctrl-C: the emulator reports and exits
            emulate_out, emulate_err = emulate.communicate(timeout=90)  # may still compile
    assert emulate.returncode == 130, emulate_err[-2000:]
    report = json.loads(emulate_out.strip().splitlines()[-1])
    assert report["scenario"] == "hardware_push" and report["frames_sent"] > 45
    # The files of a simulated run, listed in the summary.
    assert {f.name for f in tmp_path.iterdir()} == RUN_FILES
    assert {Path(f).name for f in summary["files"]} == RUN_FILES - {"summary.json"}
    # The station's health under "hardware", its verdict at the top level too.
    assert summary["hardware"]["mode"] == "enabled" and summary["hardware"]["ticks"] >= 90
    assert summary["sim_duration_s"] == 1.0 and summary["wall_time_s"] > 0
    assert set(summary["final_configuration"]) == set(summary["final_velocities"]) \
        == set(ROBOT_JOINTS)
    # The monitors on the measured data: every 5 ms control tick of t in [0, 1) s, the
    # touch from the mapper (no true force), the segment the hand script pushes.
    metrics = summary["metrics"]
    assert metrics["joint_limits"]["samples"] == 200
    assert metrics["joint_limits"]["position_violations"] == 0
    assert {"segment", "time_s", "value"} == set(metrics["contact"]["peak_pressure"])
    assert "peak_contact_force" not in metrics["contact"]
    assert set(metrics["segment_motion"]) == {"24"}
    assert metrics["segment_motion"]["24"]["contact_time_s"] == 0.0  # the hand stays away
    assert metrics["counters"]["controller"]["fault_ticks"] == 0
    # The scenario's checks judged: the Push outcomes fail without the hand.
    checks = {c["name"]: c for c in summary["checks"]}
    assert len(checks) == len(load_scenario("hardware_push").checks)
    assert checks["no joint past a position limit"]["passed"]
    assert not checks["the touched point moves away from the finger while touched"]["passed"]
    assert summary["checks_failed"] == sum(not c["passed"] for c in summary["checks"]) > 0
    # One JSON line on stdout (the run's figures and the verdict); the checks on stderr.
    line = json.loads(out.strip().splitlines()[-1])
    assert line["scenario"] == "hardware_push" and line["mode"] == "enabled"
    assert line["checks_failed"] == summary["checks_failed"]
    assert f"checks: {summary['checks_failed']} of {len(checks)} failed" in err
    page = (tmp_path / "report.html").read_text()
    assert '<h1 id="name">hardware_push</h1>' in page
    assert f"FAIL: {summary['checks_failed']} of {len(checks)} checks failed" in page
