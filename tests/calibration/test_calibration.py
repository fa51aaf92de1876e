"""Interactive skin calibration: points, fits, press detection, the session, sim and CLI.

Fast tests play the person on synthetic frames (a skin with known true quads,
tares and gains); the simulation tests let the virtual user press with the
simulated hand (plant contact -> simulated skin -> CAN frames -> session).
"""

import json
import math
from pathlib import Path

import can
import numpy as np
import pytest

from drake_skin.calibration.config import CalibrationConfig
from drake_skin.calibration.display import CalibrationDisplay, calibration_pose, display_model
from drake_skin.calibration.live import run_bus_calibration
from drake_skin.calibration.points import (
    characteristic_points,
    culprit_point,
    fit_k_press,
    fit_quad,
    localisation_errors,
    parse_segment_ids,
)
from drake_skin.calibration.press import PressDetector
from drake_skin.calibration.progress import progress_path
from drake_skin.calibration.session import CalibrationSession
from drake_skin.cli import main
from drake_skin.errors import CalibrationError, ConfigError
from drake_skin.skin.frames import SkinFrameCodec, Status
from drake_skin.skin.layout import load_skin_layout, validate_skin_layout
from drake_skin.skin.segments import bilinear, quad_is_valid
from drake_skin.station.sim_skin import distort_quads

LAYOUT = load_skin_layout()
CODEC = SkinFrameCodec(can_ids=[int(i) for i in LAYOUT.can_ids])
# Short waits; no prior (the synthetic person presses exactly the asked point).
FAST = dict(press_timeout=1.0, stable_timeout=1.0, stable_window=0.1, release_hold=0.05,
            tare_duration=0.3, tare_timeout=1.0, check_points=1, prior_spread=0.0)
DT = 0.005


# --------------------------------------------------------------------------- points and fits


def test_characteristic_points_corners_then_extra_points():
    flat = characteristic_points(LAYOUT, LAYOUT.index_of_id(3))  # 22 x 33 cm platform side
    assert [p.label for p in flat] == ["corner 1", "corner 2", "corner 3", "corner 4"]
    la = np.array([[p.lam, p.alpha] for p in flat])
    # 12 mm from the edges, in the corner map (0,0) (0,1) (1,1) (1,0).
    np.testing.assert_allclose(la, [[0.012 / 0.22, 0.012 / 0.33], [0.012 / 0.22, 1 - 0.012 / 0.33],
                                    [1 - 0.012 / 0.22, 1 - 0.012 / 0.33],
                                    [1 - 0.012 / 0.22, 0.012 / 0.33]], atol=1e-9)
    curved = characteristic_points(LAYOUT, LAYOUT.index_of_id(21))  # 90 degree arm sector
    assert len(curved) == 9 and curved[-1].label == "centre"
    assert (curved[-1].lam, curved[-1].alpha) == (0.5, 0.5)
    pad = characteristic_points(LAYOUT, LAYOUT.index_of_id(44))  # 26 x 65 mm: small
    assert len(pad) == 9 and pad[0].lam == pytest.approx(0.2)  # inset capped at 20 %
    assert len(characteristic_points(LAYOUT, 20, CalibrationConfig(extra_points="none"))) == 4
    assert len(characteristic_points(LAYOUT, 2, CalibrationConfig(extra_points="all"))) == 9


def test_fit_quad_interpolates_four_points_and_fits_more():
    rng = np.random.default_rng(1)
    true = distort_quads(LAYOUT.voltages[:1], 0.3, rng)[0]
    la = np.array([[p.lam, p.alpha] for p in characteristic_points(LAYOUT, 2)])
    quad, residual = fit_quad(la, bilinear(true, la[:, 0], la[:, 1]))
    np.testing.assert_allclose(quad, true, atol=1e-12)
    assert residual.max() < 1e-12
    la9 = np.array([[p.lam, p.alpha] for p in characteristic_points(LAYOUT, 20)])
    u = bilinear(true, la9[:, 0], la9[:, 1]) + 0.01 * rng.standard_normal((9, 2))
    quad, residual = fit_quad(la9, u)
    assert np.abs(quad - true).max() < 0.03 and 0.003 < residual.mean() < 0.02
    with pytest.raises(ValueError, match="do not determine"):
        fit_quad([[0.1, 0.1], [0.2, 0.2], [0.3, 0.3], [0.4, 0.4]], np.zeros((4, 2)))


def test_fit_quad_with_a_prior_shrinks_towards_it_unless_it_is_far():
    la = [[0.2, 0.2], [0.2, 0.8], [0.8, 0.8], [0.8, 0.2]]
    true = LAYOUT.voltages[43]
    noisy = bilinear(true, *np.array(la).T) + [[0.2, 0], [0, 0], [0, 0], [0, 0]]
    plain, _ = fit_quad(la, noisy)
    shrunk, _ = fit_quad(la, noisy, prior=true, reading_sigma=0.1, prior_sigma=0.1)
    assert np.abs(shrunk - true).max() < 0.5 * np.abs(plain - true).max()
    far, _ = fit_quad(la, noisy, prior=true + 1.0, reading_sigma=0.1, prior_sigma=0.1)
    np.testing.assert_allclose(far, plain)  # a prior 1.4 V away contradicts the data


def test_fit_k_press_and_culprit_of_a_dart():
    assert fit_k_press([0.2, 0.4, 0.3], 0.01, [1.9, 3.9, 2.9]) == pytest.approx(10.0)
    assert fit_k_press([0.2, 0.4], 0.0, [np.nan, np.nan]) is None
    dart = np.array([[0.3, 0.3], [0.3, 4.7], [2.0, 2.0], [4.7, 0.3]])  # corner 3 pushed in
    assert not quad_is_valid(dart)
    la = [[0.1, 0.1], [0.1, 0.9], [0.9, 0.9], [0.9, 0.1]]
    assert culprit_point(dart, la) == 2


def test_parse_segment_ids():
    assert parse_segment_ids("3, 21,40-42", LAYOUT) == [3, 21, 40, 41, 42]
    assert parse_segment_ids(None, LAYOUT) == list(range(1, 46))
    with pytest.raises(ConfigError, match=r"--segments: no segment\(s\) \[99\]"):
        parse_segment_ids("3,99", LAYOUT)


# --------------------------------------------------------------------------- synthetic skin


class Person:
    """Presses the prompted point on a synthetic skin with known true calibration.

    ``mistakes[(segment, point, attempt)]`` is one of ``wrong_segment``,
    ``late``, ``two_segments``, ``wobble``, ``centre`` (presses the patch
    centre instead of the point).  Noise is seeded per attempt.
    """

    def __init__(self, session, *, mistakes=None, force=4.0, noise=0.001, seed=0):
        n = LAYOUT.num_segments
        rng = np.random.default_rng(seed)
        self.true_v = distort_quads(LAYOUT.voltages, 0.15, rng)
        self.true_k = LAYOUT.k_press * (1 + 0.1 * rng.standard_normal(n))
        self.true_tare = rng.uniform(0.0, 0.05, n)
        self.session, self.mistakes, self.force, self.noise = session, mistakes or {}, force, noise
        self.counter = np.zeros(n, int)
        self.last = np.full(n, -np.inf)
        self.press = None  # (segments, lam, alpha, start, kind, rng)
        self.pressed_before: set[int] = set()
        self.dead = set()

    def hear(self, events, t):
        for e in events:
            if e.kind == "prompt":
                p = e.prompt
                kind = self.mistakes.get((p.segment_id, p.point, p.attempt), "normal")
                segs, lam, alpha = [p.index], p.lam, p.alpha
                if kind == "wrong_segment":
                    segs, lam, alpha = [p.index + 1], 0.5, 0.5
                elif kind == "two_segments":
                    segs = [p.index, p.index + 1]
                elif kind == "centre":
                    lam = alpha = 0.5
                start = t + (1.3 if kind == "late" else 0.1)
                self.press = (segs, lam, alpha, start, kind,
                              np.random.default_rng([p.segment_id, p.point, p.attempt]))
            elif e.kind in ("recorded", "mistake", "check_recorded"):
                self.press = None

    def frames(self, t):
        n = LAYOUT.num_segments
        pressing = self.press is not None and t >= self.press[3]
        pressed = set(self.press[0]) if pressing else set()
        released, self.pressed_before = self.pressed_before - pressed, pressed
        send = [i for i in range(n) if i not in self.dead and (
            (i in pressed and t - self.last[i] >= 0.01 - 1e-9) or i in released
            or t - self.last[i] >= 0.1 - 1e-9)]
        if not send:
            return []
        idx = np.array(send)
        la = np.full((len(idx), 2), 0.5)
        up = self.true_tare[idx].copy()
        if pressing:
            segs, lam, alpha, start, kind, rng = self.press
            for j, i in enumerate(idx):
                if i in pressed:
                    wobble = 0.2 * np.sin(60 * t) if kind == "wobble" else 0.0
                    la[j] = (lam + wobble, alpha)
                    up[j] += self.force / self.true_k[i]
        u = bilinear(self.true_v[idx], la[:, 0], la[:, 1])
        u += self.noise * np.random.default_rng([int(t * 1e4)]).standard_normal(u.shape)
        u = np.clip(u, 0.0, 5.0)
        status = np.array([0 if i in pressed else int(Status.IDLE) for i in idx])
        self.last[idx] = t
        self.counter[idx] = (self.counter[idx] + 1) % 16
        return CODEC.encode_batch(LAYOUT.can_ids[idx], u[:, 0], u[:, 1], up, self.counter[idx],
                                  status, t)

    def gauge(self, t):
        return self.force if self.press is not None and t >= self.press[3] else None

    def run(self, t_max=60.0):
        t = 0.0
        self.hear(self.session.start(), t)
        while not self.session.done and t < t_max:
            t += DT
            self.hear(self.session.step(t, self.frames(t), force=self.gauge(t)), t)
        assert self.session.done, f"not done after {t_max} s"


def _session(tmp_path, ids, **kwargs):
    config = CalibrationConfig(**{**FAST, **kwargs.pop("config", {})})
    return CalibrationSession(LAYOUT, ids, tmp_path / "calib.yaml", config=config, **kwargs)


def test_session_calibrates_a_synthetic_skin_and_writes_a_valid_file(tmp_path):
    session = _session(tmp_path, [3, 21])
    person = Person(session)
    person.run()
    out = load_skin_layout(tmp_path / "calib.yaml")  # the loader validates it
    validate_skin_layout(out)
    for sid in (3, 21):
        i = LAYOUT.index_of_id(sid)
        assert np.abs(out.voltages[i] - person.true_v[i]).max() < 0.005  # 5 mV
        assert out.tare[i] == pytest.approx(person.true_tare[i], abs=0.001)
        assert out.k_press[i] == pytest.approx(person.true_k[i], rel=0.02)
    others = [i for i in range(45) if LAYOUT.ids[i] not in (3, 21)]  # keep the old calibration
    np.testing.assert_array_equal(out.voltages[others], LAYOUT.voltages[others])
    np.testing.assert_array_equal(out.k_press[others], LAYOUT.k_press[others])
    np.testing.assert_allclose(out.voltages, session.calibrated_layout().voltages, atol=1e-9)
    reports = {r.segment_id: r for r in session.reports()}
    assert reports[3].points == 4 and reports[21].points == 9
    assert reports[3].check_error_before_mm > 3.0 and reports[3].check_error_after_mm < 0.3
    progress = json.loads(progress_path(tmp_path / "calib.yaml").read_text())
    assert progress["complete"] and progress["written"] and not progress["mistakes"]


def test_mistakes_are_caught_and_the_point_asked_again(tmp_path):
    mistakes = {(3, 0, 0): "wrong_segment", (3, 1, 0): "late", (3, 2, 0): "two_segments",
                (3, 2, 1): "centre", (3, 3, 0): "wobble"}  # corner 3 at the centre: a dart
    session = _session(tmp_path, [3], config={"check_points": 0})
    prompts = []
    session.on_event = lambda e: prompts.append((e.prompt.point, e.prompt.attempt)) \
        if e.kind == "prompt" else None
    person = Person(session, mistakes=mistakes)
    person.run()
    outcomes = [(m["point"], m["attempt"], m["outcome"]) for m in session.progress.mistakes]
    assert outcomes == [(0, 0, "wrong_segment"), (1, 0, "timeout"), (2, 0, "multiple_segments"),
                        (3, 0, "unstable"), (2, 1, "invalid_quad")]
    # Every failed attempt was asked again; the dart's culprit (corner 3) last.
    assert prompts == [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1), (3, 0), (3, 1), (2, 2)]
    assert "segment 4 was pressed, not segment 3" in session.progress.mistakes[0]["detail"]
    i = LAYOUT.index_of_id(3)
    assert np.abs(load_skin_layout(tmp_path / "calib.yaml").voltages[i]
                  - person.true_v[i]).max() < 0.005


def test_interrupted_session_saves_progress_and_never_overwrites_a_good_file(tmp_path):
    out = tmp_path / "calib.yaml"
    out.write_text(Path(LAYOUT.source).read_text())  # a good calibration
    before = out.read_bytes()
    recorded = []

    def stop_after_three(event):
        if event.kind == "recorded":
            recorded.append(event.prompt.point)
            if len(recorded) == 3:
                raise KeyboardInterrupt

    session = _session(tmp_path, [3, 21], on_event=stop_after_three)
    with pytest.raises(KeyboardInterrupt):
        Person(session).run()
    assert out.read_bytes() == before  # the partial calibration wrote nothing
    progress = json.loads(progress_path(out).read_text())
    assert sorted(progress["points"]) == ["3:0", "3:1", "3:2"] and progress["tare"]
    with pytest.raises(CalibrationError, match=r"unfinished calibration of segments \[3, 21\]"):
        _session(tmp_path, [3])
    resumed = _session(tmp_path, [3, 21])
    first = resumed.start()
    assert [e.prompt.label for e in first if e.kind == "prompt"] == ["corner 4"]  # no tare again
    Person(resumed).run()
    assert out.read_bytes() != before and load_skin_layout(out).num_segments == 45
    again = _session(tmp_path, [3, 21])
    assert again.done  # a complete calibration only reports
    assert not _session(tmp_path, [3, 21], restart=True).done


def test_tare_restarts_when_touched_and_a_silent_segment_is_an_error(tmp_path):
    session = _session(tmp_path, [3])
    person = Person(session)
    session.start()
    kinds = {}
    for k in range(1, 200):
        t = k * DT
        person.press = ([2], 0.5, 0.5, 0.0, "normal", None) if 0.2 <= t < 0.25 else None
        for e in session.step(t, person.frames(t)):
            kinds.setdefault(e.kind, t)
    assert kinds["tare_restarted"] == pytest.approx(0.2)
    assert kinds["tare_done"] >= 0.24 + FAST["tare_duration"]  # counted from the release
    (tmp_path / "dead").mkdir()
    session = _session(tmp_path / "dead", [3, 5])
    person = Person(session)
    person.dead = {LAYOUT.index_of_id(5)}
    session.start()
    with pytest.raises(CalibrationError, match=r"segment 5: tare: sent fewer than 3 idle"):
        for k in range(1, 400):
            session.step(k * DT, person.frames(k * DT))


def test_detector_pressure_uses_the_previous_gain_and_the_new_tare():
    detector = PressDetector(LAYOUT, CalibrationConfig(**FAST))
    detector.tare[2] = 0.1
    frames = CODEC.encode_batch([LAYOUT.can_ids[2], LAYOUT.can_ids[3]], 2.0, 2.0, [0.2, 0.5],
                                0, 0, 0.0)
    detector.ingest(0.0, frames)
    assert detector.pressure()[[2, 3]] == pytest.approx([20 * 0.1, 20 * 0.5], abs=0.03)
    assert detector.pressed(0.0).nonzero()[0].tolist() == [2, 3]
    assert not detector.pressed(0.06).any()  # older than fresh_age: not current any more
    assert detector.poll(0.0) is None


# --------------------------------------------------------------------------- live bus


def test_live_bus_calibration_on_a_virtual_bus(tmp_path):
    """The session on a python-can bus; the person sends through a second bus handle."""
    config = CalibrationConfig(**FAST)
    session = CalibrationSession(LAYOUT, [44], tmp_path / "calib.yaml", config=config)
    person = Person(session)
    clock = {"t": 0.0}

    def tick(_, t):
        clock["t"] += DT
        for msg in person.frames(clock["t"]):
            sender.send(msg)

    session.on_event = lambda e: person.hear([e], clock["t"])
    with can.Bus(interface="virtual", channel="calibration_test") as sender, \
            can.Bus(interface="virtual", channel="calibration_test") as receiver:
        run_bus_calibration(session, receiver, clock=lambda: clock["t"], poll_timeout=0.0,
                            force_gauge=lambda: person.gauge(clock["t"]), on_tick=tick)
    i = LAYOUT.index_of_id(44)
    out = load_skin_layout(tmp_path / "calib.yaml")
    assert np.abs(out.voltages[i] - person.true_v[i]).max() < 0.005
    assert out.k_press[i] == pytest.approx(person.true_k[i], rel=0.02)


# --------------------------------------------------------------------------- simulation


@pytest.fixture(scope="module")
def sim():
    from drake_skin.calibration.sim import build_calibration_sim
    from drake_skin.scenario import load_scenario

    scenario = calibration_pose(load_scenario(overrides="""{random_seed: 3,
        sim_skin: {quad_distortion: 0.15, k_press_spread: 0.1, tare_spread: 0.02}}"""))
    return build_calibration_sim(scenario)


def _sim_session(sim, out, ids, **kwargs):
    from drake_skin.calibration.sim import sim_calibration_config

    config = sim_calibration_config()
    config.check_points = kwargs.pop("check_points", 0)
    config.prior_spread = kwargs.pop("prior_spread", config.prior_spread)
    return CalibrationSession(sim.layout, ids, out, config=config, **kwargs)


@pytest.mark.slow
def test_simulated_calibration_round_trip(sim, tmp_path):
    """Flat platform side, two curved arm sectors, a gripper pad: presses through the
    simulated hand, plant contact and CAN frames; then 100 random presses each."""
    from drake_skin.calibration.sim import (
        ForcedMistake,
        VirtualUserConfig,
        run_simulated_calibration,
        truth_errors,
    )

    ids = [3, 21, 44]
    user = VirtualUserConfig(seed=1, wrong_segment_probability=0.03, late_probability=0.03,
                             forced_mistakes=[ForcedMistake(21, 2, 0, "wrong_segment"),
                                              ForcedMistake(44, 0, 0, "late")])
    session = _sim_session(sim, tmp_path / "calib.yaml", ids, check_points=1)
    stats = run_simulated_calibration(session, sim, user)
    mistakes = {(m["segment"], m["point"], m["attempt"]): m["outcome"]
                for m in session.progress.mistakes}
    assert mistakes[(21, 2, 0)] == "wrong_segment" and mistakes[(44, 0, 0)] == "timeout"
    assert "21:2" in session.progress.points and "44:0" in session.progress.points
    out = load_skin_layout(tmp_path / "calib.yaml")
    truth = truth_errors(session, sim)
    before = np.mean([truth[s]["before_mean_mm"] for s in ids])
    after = np.mean([truth[s]["after_mean_mm"] for s in ids])
    print(f"random presses: {before:.2f} mm nominal -> {after:.2f} mm calibrated; {truth}; "
          f"{stats['episodes']} presses, {stats['sim_time_s']:.1f} s sim, "
          f"{stats['wall_time_s']:.1f} s wall")
    assert before > 3.0 and after < 2.0  # measured: 3.41 -> 1.76 mm
    assert all(truth[s]["after_mean_mm"] < 3.0 for s in ids)
    for sid in (3, 21):  # the distorted ones; the pad was 0.6 mm off, the pressing 2 mm
        assert truth[sid]["after_mean_mm"] < 0.5 * truth[sid]["before_mean_mm"]
    for sid in ids:
        i = LAYOUT.index_of_id(sid)
        assert out.k_press[i] == pytest.approx(sim.skin.true_k_press[i], rel=0.03)
        assert out.tare[i] == pytest.approx(sim.skin.true_tare[i], abs=0.002)
    gauge, true_force = np.array(stats["gauge_vs_truth"]).T
    ratio = gauge / true_force
    k_error = [out.k_press[i] / sim.skin.true_k_press[i] - 1 for i in map(LAYOUT.index_of_id, ids)]
    print(f"gauge / true force {ratio.min():.4f} .. {ratio.max():.4f} (mean {ratio.mean():.4f}); "
          f"k_press errors {np.round(k_error, 4).tolist()}")
    assert np.abs(ratio - 1).max() < 0.05  # the hand's spring is the force gauge
    reports = session.reports()
    assert np.mean([r.check_error_after_mm for r in reports]) < \
        np.mean([r.check_error_before_mm for r in reports])


@pytest.mark.slow
def test_interrupted_simulated_calibration_resumes_to_the_same_file(sim, tmp_path):
    from drake_skin.calibration.sim import (
        ForcedMistake,
        VirtualUserConfig,
        run_simulated_calibration,
    )

    user = VirtualUserConfig(seed=2, forced_mistakes=[ForcedMistake(3, 1, 0, "wrong_segment"),
                                                      ForcedMistake(3, 2, 0, "late")])
    whole = tmp_path / "whole" / "calib.yaml"
    whole.parent.mkdir()
    run_simulated_calibration(_sim_session(sim, whole, [3]), sim, user)

    def stop(event):  # interrupted right after the wrong-segment press
        if event.kind == "mistake":
            raise KeyboardInterrupt

    parts = tmp_path / "parts" / "calib.yaml"
    parts.parent.mkdir()
    with pytest.raises(KeyboardInterrupt):
        run_simulated_calibration(_sim_session(sim, parts, [3], on_event=stop), sim, user)
    assert not parts.exists()
    resumed = _sim_session(sim, parts, [3])
    run_simulated_calibration(resumed, sim, user)
    assert parts.read_bytes() == whole.read_bytes()
    assert [m["outcome"] for m in resumed.progress.mistakes] == ["wrong_segment", "timeout"]


def test_meshcat_highlights_the_point(tmp_path):
    from drake_skin.scenario import load_scenario
    from drake_skin.visualization.meshcat_server import start_meshcat

    meshcat = start_meshcat()
    scenario = calibration_pose(load_scenario())
    display = CalibrationDisplay(meshcat, LAYOUT, display_model(scenario, meshcat, LAYOUT))
    session = CalibrationSession(LAYOUT, [21], tmp_path / "c.yaml",
                                 config=CalibrationConfig(**FAST), on_event=display)
    session.progress.tare = {"21": 0.0}
    session.start()
    assert meshcat.HasPath("/drake/calibration/target")
    assert meshcat.HasPath("/drake/calibration/outline")
    assert meshcat.HasPath("/drake/illustration/robot")  # the robot model
    p, _ = display.spot_of(21, session.prompt.lam, session.prompt.alpha)
    assert np.linalg.norm(p) > 0.3  # on the arm, not at the origin


def test_localisation_errors_of_true_and_nominal_quads():
    i = LAYOUT.index_of_id(3)
    true = distort_quads(LAYOUT.voltages[i:i + 1], 0.15, np.random.default_rng(0))[0]
    la = np.random.default_rng(1).random((100, 2))
    args = (LAYOUT.corners[i], LAYOUT.normals[i], LAYOUT.bulge[i], true)
    assert localisation_errors(*args, true, la).max() < 1e-9
    assert localisation_errors(*args, LAYOUT.voltages[i], la).mean() > 2e-3


@pytest.mark.slow
def test_cli_calibrate_sim_then_reports_and_errors(tmp_path, capsys):
    out = tmp_path / "calib.yaml"
    argv = ["calibrate", "--sim", "--segments", "3", "--out", str(out),
            "--config", "{check_points: 1}", "--user", "{wrong_segment_probability: 0}"]
    assert main(argv) == 0
    report = json.loads((tmp_path / "calib.yaml.report.json").read_text())
    (seg,) = report["segments"]
    assert seg["segment_id"] == 3 and seg["check_error_after_mm"] < seg["check_error_before_mm"]
    assert seg["extra"]["random_presses"]["after_mean_mm"] < 2.0
    load_skin_layout(out)
    # A short summary on stdout, the files written on stderr; every event in the log.
    printed = capsys.readouterr()
    summary = printed.out.splitlines()
    assert summary[0].startswith("calibrated 1 segment in ") and len(summary) <= 4, printed.out
    assert any(line.startswith("random presses against the simulated truth: ")
               for line in summary)
    assert "press segment 3" not in printed.err and "http" not in printed.err
    log = (tmp_path / "calib.yaml.log").read_text()
    assert f"wrote {out} and {tmp_path / 'calib.yaml.report.json'} (every event: " \
           f"{tmp_path / 'calib.yaml.log'})" in printed.err
    assert "[1/4] press segment 3 at its corner 1" in log and "segment 3 calibrated" in log
    assert main([*argv, "--verbose"]) == 0  # again: the whole table on stdout
    table = capsys.readouterr().out.splitlines()
    assert table[0].startswith("segment  link") and table[1].split()[0] == "3"
    assert main(argv) == 0  # again: already complete, only the report
    assert "already complete" in capsys.readouterr().err
    assert main(["calibrate", "--sim", "--segments", "99", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --segments: no segment(s) [99]") and "\n" not in err


def test_resume_after_the_file_is_written_reports_against_the_old_calibration(tmp_path):
    def stop(event):
        if event.kind == "written":
            raise KeyboardInterrupt

    session = _session(tmp_path, [3], on_event=stop)
    with pytest.raises(KeyboardInterrupt):
        Person(session).run()
    written = load_skin_layout(tmp_path / "calib.yaml")  # the CLI then starts from it
    resumed = CalibrationSession(written, [3], tmp_path / "calib.yaml",
                                 config=CalibrationConfig(**FAST))
    Person(resumed).run()
    (report,) = resumed.reports()
    assert report.k_press_before == LAYOUT.k_press[2] and report.corner_shift_v > 0.05
    assert report.check_error_before_mm > 3.0 > 0.3 > report.check_error_after_mm


@pytest.mark.parametrize("text, message", [
    ("{stable_window: -0.1}", "--config: stable_window: must be a finite number > 0, got -0.1"),
    ("{min_pressure: .nan}", "--config: min_pressure: must be a number, got nan"),
    ("{corner_inset: -0.01}", "--config: corner_inset: must be a finite number >= 0"),
    ("{max_attempts: 0}", "--config: max_attempts: must be a whole number >= 1, got 0"),
    ("{max_inset: 0.5}", "--config: max_inset: must be in [0, 0.5), got 0.5"),
    ("{tare_timeout: 1.0}", "--config: tare_timeout: must be >= tare_duration (2.0), got 1.0"),
])
def test_a_loaded_calibration_config_runs_the_declared_rules(text, message):
    from pydrake.common.yaml import yaml_load_typed

    config = yaml_load_typed(schema=CalibrationConfig, data=text, defaults=CalibrationConfig())
    with pytest.raises(ConfigError) as error:
        config.validate("--config")
    assert str(error.value) == message or message in str(error.value)


def test_the_calibrate_command_refuses_a_bad_config_in_one_line(tmp_path, capsys):
    argv = ["calibrate", "--sim", "--segments", "3", "--out", str(tmp_path / "layout.yaml"),
            "--config", "{press_timeout: -1}"]
    assert main(argv) != 0
    err = capsys.readouterr().err.strip()
    assert err == "error: --config: press_timeout: must be a finite number > 0, got -1.0"
    assert not (tmp_path / "layout.yaml").exists()


def test_the_virtual_user_runs_the_declared_rules():
    from drake_skin.calibration.sim import ForcedMistake, VirtualUserConfig

    VirtualUserConfig().validate()
    for config, message in [
        (VirtualUserConfig(force=-4.0), "virtual user: force: must be a finite number > 0"),
        (VirtualUserConfig(wrong_segment_probability=math.nan),
         "virtual user: wrong_segment_probability: must be a number, got nan"),
        (VirtualUserConfig(reaction_time=[-0.1, 0.1]),
         "virtual user: reaction_time[0]: must be a finite number >= 0, got -0.1"),
        (VirtualUserConfig(forced_mistakes=[ForcedMistake(attempt=-1)]),
         "virtual user: forced_mistakes[0].attempt: must be a whole number >= 0, got -1"),
        (VirtualUserConfig(forced_mistakes=[ForcedMistake(kind="sneeze")]),
         "virtual user: forced_mistakes[0].kind: must be one of"),
    ]:
        with pytest.raises(ConfigError) as error:
            config.validate()
        assert message in str(error.value)
