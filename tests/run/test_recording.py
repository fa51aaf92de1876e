"""The time series of a run (drake_skin.run.recording): sampling, files, plots.

Two short closed-loop runs (0.9 s of push, 0.55 s of a 35 ms tap), built once
per module, and a synthetic source for the interval envelopes of long runs.
"""

import json
import math
import re

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from drake_skin.run import recording
from drake_skin.run.recording import (
    add_time_series,
    collect_time_series,
    event_marks,
    interval_ticks,
    segment_label,
    time_series_figures,
    torque_note,
)
from drake_skin.run.simulation import run_scenario
from drake_skin.scenario import Scenario, load_layout, load_scenario
from drake_skin.signals import NUM_ROBOT_DOFS, Mode

PLOTS = ("pressures", "joint_positions", "joint_torques", "commands")

# A single 35 ms tap (the shortest the hand allows is 30 ms of ramps) on segment 24.
TAP = """
duration: 0.55
hand:
  script:
    - {action: approach, segment: 24, standoff: 0.02, duration: 0.3}
    - {action: tap, taps: [0.035], breaks: [], depth: 0.003, standoff: 0.005}
    - {action: hold, duration: 0.2}
"""


def _run(tmp_path_factory, name: str, overrides: str) -> tuple[dict, dict]:
    out = tmp_path_factory.mktemp(name)
    summary = run_scenario(load_scenario("push", overrides=overrides), out)
    with np.load(out / "timeseries.npz") as data:
        series = {k: data[k] for k in data.files}
    return {"out": out, **summary}, series


@pytest.fixture(scope="module")
def push(tmp_path_factory):
    return _run(tmp_path_factory, "push", "duration: 0.9")


@pytest.fixture(scope="module")
def tap(tmp_path_factory):
    return _run(tmp_path_factory, "tap", TAP)


@pytest.fixture(scope="module")
def layout():
    return load_layout(Scenario())


# --------------------------------------------------------------------------- closed loop


@pytest.mark.parametrize("run", ["push", "tap"])
def test_the_series_holds_every_tick_the_final_instant_and_the_summarys_peak(run, request):
    summary, series = request.getfixturevalue(run)
    t = series["time"]
    np.testing.assert_allclose(np.diff(t), 1e-3, atol=1e-9)  # every control tick
    assert t[0] == 0.0 and t[-1] == pytest.approx(summary["sim_duration_s"], abs=1e-12)
    final = [series[f"q.{j}"][-1] for j in summary["final_configuration"]]
    np.testing.assert_array_equal(final, list(summary["final_configuration"].values()))
    peak = summary["metrics"]["contact"]["peak_pressure"]
    p = series[f"pressure.{peak['segment']}"]
    assert p.max() == peak["value"] > 0
    assert t[np.argmax(p)] == pytest.approx(peak["time_s"], abs=1e-9)


def test_a_35_ms_tap_appears_and_its_note_says_it_was_held_back(tap, layout):
    summary, series = tap
    pressed = series["time"][series["pressure.24"] > 0]
    assert 0.0 < pressed[-1] - pressed[0] < 0.06, pressed  # one short press
    assert np.any(series["active.24"] > 0) and not np.any(series["motion.24"] > 0)
    assert set(series["mode.24"]) == {float(Mode.PUSH)}
    note = torque_note(series, layout)
    assert note == ("segment 24 (arm_link3) was touched, but no torque was commanded: its "
                    "presses were held back by the tactile alphabet (none outlasted the "
                    "pulse length)")


def test_every_plot_and_both_files_are_written_and_the_csv_matches_the_npz(push):
    summary, series = push
    out = summary["out"]
    for name in (*(f"{p}.png" for p in PLOTS), "timeseries.csv", "timeseries.npz"):
        assert (out / name).stat().st_size > 1000, name
        assert str(out / name) in json.loads((out / "summary.json").read_text())["files"]
    header = (out / "timeseries.csv").read_text().split("\n", 1)[0].split(",")
    assert header == list(series)
    table = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(table[:, header.index("pressure.24")], series["pressure.24"],
                               rtol=1e-8)


def _documented_columns() -> list[re.Pattern]:
    """The column names of recording's docstring as patterns: ``<a|b>`` one of
    those, any other ``<...>`` one name."""
    patterns = []
    for token in re.findall(r"``([^`]+)``", recording.__doc__):
        if "." not in token and token != "time":
            continue
        parts = re.split(r"(<[^>]+>)", token)
        patterns.append(re.compile("".join(
            f"({p[1:-1]})" if p.startswith("<") and "|" in p
            else r"[A-Za-z0-9_]+" if p.startswith("<") else re.escape(p) for p in parts)))
    return patterns


def test_every_column_is_documented_in_the_module_docstring(push):
    _, series = push
    patterns = _documented_columns()
    undocumented = [c for c in series if not any(p.fullmatch(c) for p in patterns)]
    assert not undocumented


def test_the_pressure_plot_names_each_touched_segments_link_and_the_peak(push, layout):
    summary, series = push
    fig = time_series_figures(series, layout=layout)["pressures"]
    legend = [t.get_text() for ax in fig.axes if ax.get_legend()
              for t in ax.get_legend().get_texts()]
    assert legend == [f"24 (arm_link3): peak {series['pressure.24'].max():.2f} N"]
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    peak = summary["metrics"]["contact"]["peak_pressure"]
    assert f"peak {peak['value']:.2f} N at {peak['time_s']:.3f} s" in texts


def test_the_commands_plot_marks_and_lists_the_events(push, layout):
    _, series = push
    mode_events = [{"time": 0.4, "kind": "mode", "segments": [24],
                    "detail": "OFF -> PUSH (alphabet:double_tap_short)"},
                   {"time": 0.4, "kind": "symbol", "segments": [24], "detail": "double_tap_short"}]
    autonomy = [{"time": 0.2, "kind": "motion_start", "segments": [], "detail": "explore_box"}]
    figures = time_series_figures(series, layout=layout, mode_events=mode_events,
                                  autonomy_events=autonomy)
    assert set(figures) == set(PLOTS)
    fig = figures["commands"]
    marked = sorted({line.get_xdata()[0] for ax in fig.axes for line in ax.lines
                     if line.get_gid() == "event"})
    assert marked == [0.2, 0.4]
    key = "\n".join(t.get_text() for ax in fig.axes for t in ax.texts)
    assert "autonomy motion_start: explore_box" in key
    assert "mode 24: OFF -> PUSH (alphabet:double_tap_short)" in key
    assert "symbol" not in key


# --------------------------------------------------------------------------- pure helpers


def test_event_marks_keep_mode_changes_and_every_autonomy_event_in_time_order():
    marks = event_marks(
        [{"time": 2.0, "kind": "rejected", "segments": [3], "detail": "no pattern"},
         {"time": 1.0, "kind": "phase", "segments": [], "detail": "0 explore"}],
        [{"time": 0.5, "kind": "explore_contact", "segments": [35], "detail": "probe 0"}])
    assert marks == [(0.5, "autonomy explore_contact 35: probe 0"), (1.0, "phase: 0 explore")]


def test_torque_note_names_every_reason_the_data_shows(layout):
    n = 6
    series = {"time": np.arange(n) * 1e-3, "tau.arm_joint1": np.zeros(n)}
    assert torque_note(series, layout) == ("No joint torque was commanded: no segment was "
                                           "touched.")
    series |= {"pressure.24": np.array([0, 2, 3, 0, 0, 0.0]),
               "active.24": np.array([0, 1, 1, 0, 0, 0.0]),
               "motion.24": np.zeros(n), "mode.24": np.zeros(n)}
    assert torque_note(series, layout) == (
        "segment 24 (arm_link3) was touched, but no torque was commanded: its presses were "
        "held back by the tactile alphabet (none outlasted the pulse length) and it was in "
        "mode OFF, which has no force law")
    series["motion.24"] = series["active.24"].copy()
    series["mode.24"] = np.full(n, float(Mode.OBSTACLE))
    assert torque_note(series, layout).endswith(": it was in mode OBSTACLE, which has no "
                                                "force law")
    series["mode.24"] = np.full(n, float(Mode.PULL))
    assert torque_note(series, layout).endswith(": its force law gave no wrench")
    series["tau.arm_joint1"][2] = 0.1
    assert torque_note(series, layout) is None


def test_segment_label_names_the_link(layout):
    assert segment_label(layout, 24) == "24 (arm_link3)"


def test_interval_ticks_keep_short_runs_whole_and_fit_long_ones_in_the_budget():
    assert interval_ticks(3.0, 1e-3) == 1
    assert interval_ticks(9.999, 1e-3) == 1
    assert interval_ticks(30.0, 1e-3) == 10
    for duration in (10.0, 11.0, 47.3, 300.0, 3600.0):
        m = interval_ticks(duration, 1e-3)
        ticks = math.floor(duration / 1e-3 + 1e-9) + 1
        assert m > 2 and 2 * (math.ceil(ticks / m) + 1) + 1 <= recording.MAX_ROWS, duration
        assert str(m).strip("0") in ("1", "2", "5")


# --------------------------------------------------------------------------- envelopes


class _Signals(LeafSystem):
    """A 13-vector of time: [a 35 ms pulse with a one-tick spike of 5, its negative,
    t, a 7 Hz sine, 0 ...] (sampled on 1 ms ticks)."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorOutputPort("signals", NUM_ROBOT_DOFS, self._calc)

    @staticmethod
    def value(t: float) -> np.ndarray:
        k = round(t * 1000)
        pulse = 5.0 if k == 217 else 1.0 if 200 <= k < 235 else 0.0
        out = np.zeros(NUM_ROBOT_DOFS)
        out[:4] = pulse, -pulse, t, math.sin(2 * math.pi * 7 * t)
        return out

    def _calc(self, context, output: BasicVector) -> None:
        output.SetFromVector(self.value(context.get_time()))


def _envelope(layout, *, duration: float, max_rows: int) -> tuple[dict, int]:
    builder = DiagramBuilder()
    source = builder.AddSystem(_Signals())
    logs = add_time_series(builder, layout=layout, period=1e-3, duration=duration,
                           max_rows=max_rows, joint_torques=source.get_output_port())
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(duration)
    return collect_time_series(logs, simulator.get_context()), logs.recorder.ticks


@pytest.mark.parametrize("duration", [1.0, 1.0137])
def test_reduced_intervals_keep_every_peak_and_end_on_the_final_instant(layout, duration):
    series, ticks = _envelope(layout, duration=duration, max_rows=60)
    assert ticks == 50
    t = series["time"]
    pulse, negative, ramp, sine = (series[f"tau.{j}"] for j in (
        "base_x", "base_y", "base_yaw", "arm_joint1"))
    assert np.all(np.diff(t) > 0)
    assert t[-1] == duration and ramp[-1] == duration  # the final instant
    assert pulse.max() == 5.0 and negative.min() == -5.0  # the one-tick spike
    assert abs(t[np.argmax(pulse)] - 0.217) < 0.05  # within one interval
    assert len(t) == 2 * math.ceil(duration / 0.05) + 1  # two rows an interval, the end
    # A monotonic column's rows are its samples at the rows' times (first and last tick).
    np.testing.assert_allclose(ramp, t, rtol=0, atol=1e-12)
    ticks_before_end = np.arange(math.ceil(duration * 1000)) / 1000
    truth = [_Signals.value(s)[3] for s in (*ticks_before_end, duration)]
    assert sine.max() == pytest.approx(max(truth), abs=1e-12)
    assert sine.min() == pytest.approx(min(truth), abs=1e-12)


def test_one_tick_intervals_are_the_samples(layout):
    series, ticks = _envelope(layout, duration=0.3, max_rows=10_000)
    assert ticks == 1
    expected = np.array([_Signals.value(t) for t in series["time"]])
    np.testing.assert_allclose(series["time"], np.arange(301) / 1000, atol=1e-12)
    np.testing.assert_array_equal(series["tau.base_x"], expected[:, 0])
    np.testing.assert_array_equal(series["tau.arm_joint1"], expected[:, 3])
