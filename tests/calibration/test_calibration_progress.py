"""The calibration trusts the disk: progress files validated in full, missing outputs rewritten.

A progress file that is corrupt in any way is refused with one ConfigError line
naming the file, the item and the field, and is left as it is; a calibration
file or report that the progress says was written, but that is missing or
unreadable, is rewritten from the progress.  The sessions are played by the
synthetic person of ``test_calibration`` (fast); the command line by the
simulated calibration.
"""

import json
import math
import shutil
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_calibration import FAST, LAYOUT, Person, _session

from drake_skin.calibration.config import CalibrationConfig
from drake_skin.calibration.progress import START_OVER, _Progress, progress_path, report_path
from drake_skin.calibration.session import CalibrationSession
from drake_skin.cli import main
from drake_skin.errors import CalibrationError, ConfigError
from drake_skin.skin.layout import load_skin_layout, save_skin_layout

MISTAKES = {(3, 0, 0): "wrong_segment", (3, 1, 0): "late"}


def _open(directory, ids=(3,), **kwargs):
    return CalibrationSession(LAYOUT, list(ids), directory / "calib.yaml",
                              config=CalibrationConfig(**FAST), **kwargs)


def _complete(directory):
    """A finished calibration of segment 3 (two mistakes, one check point) in ``directory``.

    Returns the events; every ``written`` event came when the file was there.
    """
    events = []
    out = directory / "calib.yaml"

    def hear(event):
        events.append((event.kind, event.message, out.is_file()))

    session = _session(directory, [3], on_event=hear)
    Person(session, mistakes=MISTAKES).run()
    assert session.done and session.progress.complete
    assert [(k, there) for k, _, there in events if k == "written"] == [("written", True)]
    return events


def _interrupted(directory):
    """Segments 3 and 21, stopped after three recorded points (tare done)."""
    recorded = []

    def stop_after_three(event):
        if event.kind == "recorded":
            recorded.append(event)
            if len(recorded) == 3:
                raise KeyboardInterrupt

    session = _session(directory, [3, 21], on_event=stop_after_three)
    with pytest.raises(KeyboardInterrupt):
        Person(session).run()
    return progress_path(directory / "calib.yaml")


def _refused(directory, ids=(3,)):
    """Opening a session is refused; returns the message (the file is left as it was)."""
    file = progress_path(directory / "calib.yaml")
    text = file.read_bytes()
    with pytest.raises(ConfigError) as info:
        _open(directory, ids)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{file}: ")
    assert file.read_bytes() == text  # never used, never overwritten
    return message


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished calibration's directory, its progress text and calibration file."""
    directory = tmp_path_factory.mktemp("finished")
    _complete(directory)
    return (directory, progress_path(directory / "calib.yaml").read_text(),
            (directory / "calib.yaml").read_bytes())


def _copy(finished, tmp_path):
    directory, _, _ = finished
    for name in ("calib.yaml", "calib.yaml.progress.json"):
        shutil.copy(directory / name, tmp_path / name)
    return tmp_path / "calib.yaml"


# --------------------------------------------------------------------------- the disk is the truth


def test_a_moved_away_calibration_file_is_rewritten_from_the_progress(finished, tmp_path):
    out = _copy(finished, tmp_path)
    moved = tmp_path / "moved.yaml"
    out.rename(moved)
    events = []
    session = _open(tmp_path, on_event=lambda e: events.append((e.kind, e.message,
                                                                out.is_file())))
    assert session.done and session.resumed
    assert out.read_bytes() == moved.read_bytes() == finished[2]  # the very same file
    assert session.found == [f"{out}: missing, though calib.yaml.progress.json says it was "
                             "written; rewriting it from the progress file"]
    assert events == [("found", session.found[0], True), ("written", f"rewrote {out}", True)]
    again = []
    _open(tmp_path, on_event=again.append)  # now it is there: nothing to do
    assert again == [] and out.read_bytes() == finished[2]


def test_an_unreadable_calibration_file_is_rewritten(finished, tmp_path):
    out = _copy(finished, tmp_path)
    out.write_text("segments:\n\t- id: [\n")  # tab-indented, unterminated
    session = _open(tmp_path)
    assert out.read_bytes() == finished[2]
    (found,) = session.found
    assert found.startswith(f"{out}: unreadable ({out}: YAML syntax") and "rewriting" in found


def test_a_calibration_file_with_other_values_is_refused_not_overwritten(finished, tmp_path):
    out = _copy(finished, tmp_path)
    layout = load_skin_layout(out)
    i = LAYOUT.index_of_id(3)
    k_press = layout.k_press.copy()
    k_press[i] = 33.0
    save_skin_layout(replace(layout, k_press=k_press), out)
    edited = out.read_bytes()
    with pytest.raises(CalibrationError) as info:
        _open(tmp_path)
    assert str(info.value).startswith(f"{out}: segment 3: k_press: 33.0 is not the calibration "
                                      "recorded in calib.yaml.progress.json")
    assert "delete calib.yaml to have it rewritten" in str(info.value)
    assert out.read_bytes() == edited
    out.unlink()
    _open(tmp_path)  # as advised: deleted, it is rewritten
    assert out.read_bytes() == finished[2]


def test_a_written_but_unfinished_calibration_rewrites_the_file_and_goes_on(tmp_path):
    def stop(event):
        if event.kind == "written":
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        Person(_session(tmp_path, [3], on_event=stop)).run()
    out = tmp_path / "calib.yaml"
    first = out.read_bytes()
    out.unlink()
    resumed = _open(tmp_path)
    assert not resumed.done and resumed.found and out.read_bytes() == first
    Person(resumed).run()
    assert resumed.progress.complete and list(resumed.progress.checks) == ["3:0"]
    assert out.read_bytes() == first


def test_an_unreadable_starting_calibration_is_taken_from_the_progress(tmp_path):
    """Before the file is written it is the starting calibration: the progress holds it."""
    from argparse import Namespace

    from drake_skin.cli.calibrate import _starting_calibration

    out = tmp_path / "calib.yaml"
    i7 = LAYOUT.index_of_id(7)
    k_press = LAYOUT.k_press.copy()
    k_press[i7] = 11.0
    start = replace(LAYOUT, k_press=k_press, source=str(out))
    save_skin_layout(start, out)
    recorded = []

    def stop(event):
        recorded.append(event.kind)
        if recorded.count("recorded") == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        Person(CalibrationSession(start, [3], out, config=CalibrationConfig(**FAST),
                                  on_event=stop)).run()
    out.write_text("segments: [")
    args = Namespace(out=out, restart=False)
    base, error = _starting_calibration(args, LAYOUT)  # the CLI falls back to the scenario's
    assert base is LAYOUT and str(error).startswith(f"{out}: YAML syntax")
    with pytest.raises(ConfigError, match="YAML syntax"):
        _starting_calibration(Namespace(out=out, restart=True), LAYOUT)  # nothing to go on
    resumed = _open(tmp_path)
    assert resumed.resumed and not resumed.found
    Person(resumed).run()
    written = load_skin_layout(out)
    assert written.k_press[i7] == 11.0  # segment 7 as in the starting calibration
    assert written.k_press[LAYOUT.index_of_id(3)] != LAYOUT.k_press[LAYOUT.index_of_id(3)]
    progress_path(out).unlink()
    out.write_text("segments: [")
    with pytest.raises(ConfigError, match="YAML syntax"):
        _starting_calibration(args, LAYOUT)  # no progress: the loader's error


# --------------------------------------------------------------------------- progress files refused


def test_complete_with_nothing_done_is_refused(tmp_path):
    data = json.loads(_open(tmp_path).progress.to_json())  # a fresh progress (not saved)
    data["complete"] = True
    file = progress_path(tmp_path / "calib.yaml")
    file.write_text(json.dumps(data))
    assert _refused(tmp_path) == f"{file}: complete: true, but there is no tare; {START_OVER}"
    data["written"] = True
    file.write_text(json.dumps(data))
    assert _refused(tmp_path).startswith(f"{file}: written: true, but there is no tare")


def test_complete_with_points_missing_is_refused(tmp_path):
    file = _interrupted(tmp_path)
    data = json.loads(file.read_text())
    data["complete"] = True
    file.write_text(json.dumps(data))
    assert _refused(tmp_path, (3, 21)).startswith(
        f"{file}: segment 3: complete: true, but only 3 of its 4 points are recorded")


@pytest.mark.parametrize("value, shown", [(math.nan, "NaN"), (math.inf, "Infinity"),
                                          (1e400, "Infinity")])
def test_a_non_finite_point_is_refused(tmp_path, value, shown):
    file = _interrupted(tmp_path)
    data = json.loads(file.read_text())
    data["points"]["3:1"]["u"][0] = value
    file.write_text(json.dumps(data).replace("Infinity", "1e400") if value == 1e400
                    else json.dumps(data))
    assert _refused(tmp_path, (3, 21)) == (f"{file}: segment 3, point 1: points.3:1.u[0]: must "
                                           f"be finite, got {shown}; {START_OVER}")


def test_a_point_out_of_the_adc_range_is_refused(tmp_path):
    file = _interrupted(tmp_path)
    data = json.loads(file.read_text())
    data["points"]["3:2"]["up"] = 7.5
    file.write_text(json.dumps(data))
    assert _refused(tmp_path, (3, 21)).startswith(
        f"{file}: segment 3, point 2: points.3:2.up: must be in [0, 5], got 7.5")


@pytest.mark.parametrize("path, value, field, message", [
    (("points", "3:0"), "abc", "points.3:0", 'must be an object, got a string "abc"'),
    (("points", "3:0", "u"), "1.2, 3.4", "points.3:0.u", "must be a list, got a string"),
    (("complete",), [], "complete", "must be true or false, got a list []"),
    (("written",), "yes", "written", 'must be true or false, got a string "yes"'),
    (("tare", "3"), "0.01", "tare.3", 'must be a number, got a string "0.01"'),
    (("points", "3:0", "force"), True, "points.3:0.force", "must be a number, got true"),
    (("attempts", "3:0"), 1.5, "attempts.3:0", "must be an integer, got 1.5"),
    (("segments",), "3, 21", "segments", 'must be a list, got a string "3, 21"'),
    (("mistakes",), {}, "mistakes", "must be a list, got an object {}"),
    (("plan", "21"), None, "plan.21", "must be a list, got null"),
    (("before", "7", "k_press"), -1.0, "before.7.k_press", "must be > 0, got -1.0"),
])
def test_wrong_types_are_one_line_errors_naming_file_and_field(tmp_path, path, value, field,
                                                               message):
    file = _interrupted(tmp_path)
    data = json.loads(file.read_text())
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    file.write_text(json.dumps(data))
    refused = _refused(tmp_path, (3, 21))
    assert f": {field}: {message}" in refused and refused.endswith(START_OVER)


def test_inconsistent_fields_are_refused(tmp_path):
    file = _interrupted(tmp_path)
    good = json.loads(file.read_text())

    def refused_with(change):
        data = json.loads(json.dumps(good))
        change(data)
        file.write_text(json.dumps(data))
        return _refused(tmp_path, (3, 21))

    assert "segment 3, point 0: attempts.3:0: 0 attempts, but 0 mistakes and a recorded " \
        "press" in refused_with(lambda d: d["attempts"].pop("3:0"))
    assert "segment 3, point 7: points: point 7 does not exist (segment 3 has 4)" in \
        refused_with(lambda d: d["points"].update({"3:7": d["points"]["3:0"]}))
    assert "points: segment 5 is not among the calibrated segments [3, 21]" in \
        refused_with(lambda d: d["points"].update({"5:0": d["points"]["3:0"]}))
    assert ": tare.21: missing;" in refused_with(lambda d: d["tare"].pop("21"))
    assert ": before: lacks segment 45 in the layout" in \
        refused_with(lambda d: d["before"].pop("45"))
    assert ": comment: unknown field;" in refused_with(lambda d: d.update(comment="hi"))
    assert "segment 3, point 0: points.3:0.force: missing;" in \
        refused_with(lambda d: d["points"]["3:0"].pop("force"))
    text = json.dumps(good)
    file.write_text(text.replace('"complete": false', '"complete": false, "complete": true'))
    assert "duplicate key 'complete'" in _refused(tmp_path, (3, 21))
    file.write_text(text[:len(text) // 2])
    assert "not valid JSON" in _refused(tmp_path, (3, 21))


def test_an_older_format_is_refused_and_restart_starts_over(tmp_path):
    file = _interrupted(tmp_path)
    data = json.loads(file.read_text())
    data["format"] = "drake_skin calibration progress 1"
    file.write_text(json.dumps(data))
    assert "(written by an older drake-skin)" in _refused(tmp_path, (3, 21))
    session = _open(tmp_path, (3, 21), restart=True)
    assert not session.resumed and session.progress.tare is None
    assert session.found == [f"{file}: discarded (restart); starting afresh"]
    assert json.loads(file.read_text())["format"].endswith("1")  # untouched until it saves
    file.unlink()  # or delete it: the same
    assert not _open(tmp_path, (3, 21)).resumed


def test_cli_refuses_a_bad_press_force_in_one_line(tmp_path, capsys):
    for bad in ("-2", "nan", "0"):
        assert main(["calibrate", "--out", str(tmp_path / "c.yaml"), "--press-force", bad]) == 1
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: --press-force: must be a finite force > 0 N") and \
            "\n" not in err


# --------------------------------------------------------------------------- any corruption


def _json_type(value):
    return "number" if isinstance(value, int | float) and not isinstance(value, bool) \
        else type(value).__name__


#: Values of other JSON types swapped in (None only where null is not a legal value).
SWAPS = ("text", [], {}, True, None, 7)
NULLABLE = ("force", "spot")


@st.composite
def corruptions(draw, tree):
    """1-3 corruptions of the JSON ``tree`` (a copy): deletions, type swaps, NaNs, and
    the same number as the other JSON number type (int <-> float)."""
    tree = json.loads(json.dumps(tree))
    for _ in range(draw(st.integers(1, 3))):
        parent, key = None, None
        node = tree
        while isinstance(node, dict | list) and len(node) and (
                parent is None or draw(st.integers(0, 3)) > 0):
            parent, key = node, draw(st.sampled_from(sorted(node) if isinstance(node, dict)
                                                     else range(len(node))))
            node = node[key]
        if parent is None:
            continue
        op = draw(st.sampled_from(["delete", "swap", "nan", "renumber"]))
        if op == "delete":
            del parent[key]
        elif op == "swap":
            choices = [v for v in SWAPS if _json_type(v) != _json_type(node)
                       and not (v is None and key in NULLABLE)]
            parent[key] = draw(st.sampled_from(choices))
        elif op == "nan":
            parent[key] = math.nan
        elif _json_type(node) == "number":
            parent[key] = float(node) if isinstance(node, int) else \
                (int(node) if float(node).is_integer() else node)
    return tree


@settings(max_examples=200)
@given(data=st.data())
def test_any_corruption_of_a_progress_file_loads_the_same_or_is_refused(finished, data):
    """Never another exception, never a different calibration, never an overwritten file."""
    directory, text, out_bytes = finished
    original = _Progress.from_data(json.loads(text), "good")
    file = progress_path(directory / "calib.yaml")
    corrupt = json.dumps(data.draw(corruptions(json.loads(text))), indent=1)
    file.write_text(corrupt)
    try:
        try:
            session = _open(directory)
        except ConfigError as exc:
            message = str(exc)
            assert "\n" not in message and message.startswith(f"{file}: ")
            assert file.read_text() == corrupt
        else:
            assert session.progress == original and session.done and not session.found
        assert (directory / "calib.yaml").read_bytes() == out_bytes
    finally:
        file.write_text(text)


@settings(max_examples=100)
@given(cut=st.integers(0, 100_000))
def test_a_truncated_progress_file_loads_the_same_or_is_refused(finished, cut):
    directory, text, _ = finished
    file = progress_path(directory / "calib.yaml")
    cut = cut % len(text)
    file.write_text(text[:cut])
    try:
        try:
            session = _open(directory)
        except ConfigError as exc:
            assert "\n" not in str(exc) and str(exc).startswith(f"{file}: ")
            assert file.read_text() == text[:cut]
        else:
            assert text[:cut].rstrip() == text.rstrip() and session.done
    finally:
        file.write_text(text)


def test_the_valid_file_loads_to_the_same_data(finished):
    directory, text, _ = finished
    progress = _Progress.load(progress_path(directory / "calib.yaml"))
    assert progress.to_json() == text
    # (The person's scripted wrong segment at point 0, attempt 0 also hits the check point.)
    assert [(m["kind"], m["point"], m["outcome"]) for m in progress.mistakes] == [
        ("calibrate", 0, "wrong_segment"), ("calibrate", 1, "timeout"),
        ("check", 0, "wrong_segment")]
    assert progress.complete and list(progress.checks) == ["3:0"]
    assert progress.attempts == {"3:0": 2, "3:1": 2, "3:2": 1, "3:3": 1, "check 3:0": 2}
    assert sorted(progress.before, key=int) == [str(i) for i in LAYOUT.ids]
    assert np.isfinite(progress.fits["3"]["voltages"]).all()


# --------------------------------------------------------------------------- the command


@pytest.mark.slow
def test_cli_rewrites_missing_outputs_and_refuses_a_corrupt_progress(tmp_path, capsys):
    out = tmp_path / "layout.yaml"
    argv = ["calibrate", "--sim", "--segments", "3", "--out", str(out), "--config",
            "{check_points: 0}", "--user", "{wrong_segment_probability: 0, late_probability: 0}"]
    assert main(argv) == 0
    first, report = out.read_bytes(), report_path(out)
    assert f"wrote {out} and {report}" in capsys.readouterr().err
    out.rename(tmp_path / "moved.yaml")
    report.unlink()
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert out.read_bytes() == first and report.is_file()
    assert f"{out}: missing, though layout.yaml.progress.json says it was written" in err
    assert f"rewrote {out}" in err and f"{report}: missing; rewrote it" in err
    assert "\nwrote " not in err
    (seg,) = json.loads(report.read_text())["segments"]
    assert seg["segment_id"] == 3
    out.write_text("not: [a, layout")
    report.write_text("{")
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert out.read_bytes() == first and f"{out}: unreadable (" in err
    assert f"{report}: unreadable (JSONDecodeError); rewrote it" in err
    progress = progress_path(out)
    data = json.loads(progress.read_text())
    data["complete"] = []
    progress.write_text(json.dumps(data))
    corrupt = progress.read_bytes()
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert err == (f"error: {progress}: complete: must be true or false, got a list []; "
                   f"{START_OVER}")
    assert progress.read_bytes() == corrupt and out.read_bytes() == first
    assert main([*argv, "--restart"]) == 0
    assert "discarded (restart)" in capsys.readouterr().err
    assert _Progress.load(progress).complete
