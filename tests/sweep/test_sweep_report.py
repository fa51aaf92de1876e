"""The sweep's report: the envelope per segment, histograms, the worst variants."""

import html
import json
import re
import shutil

import pytest

from drake_skin.cli import main
from drake_skin.iso15066 import REGIONS
from drake_skin.sweep.report import envelope, write_sweep_report
from drake_skin.sweep.runner import RESULTS_NAME, columns
from drake_skin.sweep.spec import load_spec, rerun_command, variant


def _row(spec, index, **values):
    row = dict.fromkeys(columns(spec), "")
    v = variant(spec, index)
    row.update({"variant": str(index), "seed": str(v.seed), "status": "ok",
                "wall_time_s": "2.5", "overhead_s": "1.5"})
    row.update({p: json.dumps(x) for p, x in v.values.items()})
    row.update(values)
    return row


def _synthetic(spec):
    limit = REGIONS["hands_and_fingers"].quasi_static_n
    return [
        _row(spec, 0, peak_contact_force="30.0", peak_force_segment="24", checks_failed="0",
             segment_peak_forces="23=2.0 24=30.0", peak_pressure="29.0"),
        _row(spec, 1, peak_contact_force=repr(limit + 10), peak_force_segment="24",
             segment_peak_forces=f"24={limit + 10!r}", checks_failed="1",
             failed_checks="the touch within the hand's ISO/TS 15066 limit"),
        _row(spec, 2, peak_contact_force="12.5", peak_force_segment="31",
             segment_peak_forces="31=12.5", checks_failed="0"),
        _row(spec, 3, status="failed", overhead_s="",
             error="spec.yaml: variant 3: hand.script[0].lam: must be <= 1 & not <script>"),
    ]


def test_the_envelope_is_the_worst_force_per_segment_over_finished_variants():
    spec = load_spec("gains")
    rows = _synthetic(spec)
    rows[3]["segment_peak_forces"] = "24=999.0"  # a failed row never counts
    worst = envelope(rows)
    assert worst == {23: (2.0, 0), 24: (150.0, 1), 31: (12.5, 2)}


def test_the_report_is_self_contained_and_shows_envelope_worst_and_failures(tmp_path):
    spec = load_spec("gains")
    rows = _synthetic(spec)
    path = write_sweep_report(spec, tmp_path, rows)
    page = path.read_text()
    assert path == tmp_path / "report.html"
    # Self-contained: every image inline, nothing fetched.
    assert not re.search(r'(src|href)="(?!data:|#)', page)
    assert page.count('src="data:image/png;base64,') >= 3  # envelope + histograms
    assert 'id="overall" class="banner fail">1 segment(s) over' in page
    table = page[page.index('id="envelope-table"'):]
    table = table[:table.index("</table>")]
    assert [int(s) for s in re.findall(r"<tr><td>(\d+)</td>", table)] == [23, 24, 31]
    assert "NO: over the limit" in table  # segment 24's 150 N
    # The worst variants, highest force first, each with its command.
    worst = page[page.index('id="worst"'):]
    worst = worst[:worst.index("</table>")]
    assert [int(k) for k in re.findall(r'data-variant="(\d+)"', worst)] == [1, 0, 2]
    for k in (1, 0, 2):
        assert html.escape(rerun_command(spec, variant(spec, k)), quote=True) in worst
    # Failures with their escaped error; the failed checks counted.
    assert "must be &lt;= 1 &amp; not &lt;script&gt;" in page and "<script>" not in page
    checks = page[page.index('id="failed-checks"'):]
    assert re.search(r"15066 limit</td><td class=\"num\">1</td>", checks)
    assert "4 of 18 finished: 3 ok, 1 failed" in page


def test_a_report_before_any_contact_says_so(tmp_path):
    spec = load_spec("gains")
    page = write_sweep_report(spec, tmp_path, []).read_text()
    assert 'class="banner none">No contact yet' in page
    assert "No finished variant yet." in page


def test_sweep_list_names_every_bundled_spec(capsys):
    from drake_skin.sweep.spec import bundled_sweeps

    assert main(["sweep", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == list(bundled_sweeps())
    assert re.match(r"gains\s+18 variants\s+Push", lines[0])


def test_a_bad_spec_on_the_command_line_is_one_line(tmp_path, capsys):
    spec = tmp_path / "bad.yaml"
    spec.write_text("scenario: push\nvary: {force_laws.g_pushh: [1.0]}\n")
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {spec}: vary.force_laws.g_pushh: no such scenario field: "
                   "force_laws has no field 'g_pushh'"]


@pytest.mark.slow
def test_the_command_resumes_a_finished_sweep_and_writes_its_report(local_sweep, tmp_path,
                                                                    capsys):
    spec, result = local_sweep
    out = tmp_path / "again"
    shutil.copytree(result.out_dir, out)
    assert main(["sweep", spec.source, "--out", str(out), "--no-progress"]) == 0
    captured = capsys.readouterr()
    counts = json.loads(captured.out)
    assert counts == {"sweep": "tiny", "variants": 4, "finished": 4, "ran": 0, "skipped": 4,
                      "failed": 2}
    assert "resumed: 4 variants were done already" in captured.err
    page = (out / "report.html").read_text()
    worst = max((r for r in result.rows if r["status"] == "ok"),
                key=lambda r: float(r["peak_contact_force"]))
    assert html.escape(rerun_command(spec, variant(spec, int(worst["variant"]))),
                       quote=True) in page
    assert (out / RESULTS_NAME).read_text() == (result.out_dir / RESULTS_NAME).read_text()
    table = page[page.index('id="envelope-table"'):]
    assert re.search(r"<tr><td>24</td><td>arm_link3</td>", table)
