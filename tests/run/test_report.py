"""report.html of a real run, opened from disk in headless Chromium: what a reader sees.

A 0.7 s ``push`` run (the first touch of segment 24 at about 0.5 s, peak near
30 N) writes its summary and plots; the report of five checks on it (two of
them fail: a bound the touch exceeds, a metric the run lacks) is loaded from a
``file://`` URL and its DOM read with ``Runtime.evaluate``.
"""

import json

import pytest
from support.chromium import Chromium, requires_chromium

from drake_skin.expectations import Expectation, evaluate
from drake_skin.run.report import REPORT_NAME, write_report
from drake_skin.run.simulation import run_scenario
from drake_skin.scenario import load_scenario

TIMEOUT = 120.0  # a loaded 2-core machine starts Chromium slowly

#: Checks on the 0.7 s push run: passes, a bound it breaks, a metric it lacks.
CHECKS = [
    Expectation(name="the touch is on segment 24", metric="contact.peak_contact_force.segment",
                equals=24),
    Expectation(name="a <feather> touch & nothing more", metric="contact.peak_contact_force.value",
                at_most=1.0),
    Expectation(metric="contact.peak_contact_force.value", iso15066_region="hands_and_fingers"),
    Expectation(name="segment 99 moved", metric="segment_motion.99.displacement_m", at_most=0.1),
    Expectation(events="mode_events", none_of=["symbol"]),
]

#: What the page shows, read from its DOM once every image has decoded.
READ_PAGE = """
(async () => {
  await Promise.all([...document.images].map((i) => i.decode()));
  const text = (sel) => { const e = document.querySelector(sel); return e && e.innerText; };
  const link = document.querySelector("#recording");
  return {
    title: document.title, name: text("#name"), purpose: text("#purpose"),
    banner: text("#overall"),
    rows: [...document.querySelectorAll("#verdicts tbody tr")].map((r) => ({
      state: r.className, cells: [...r.cells].map((c) => c.innerText.trim()),
      colour: getComputedStyle(r.querySelector("td.result")).backgroundColor})),
    injected: document.querySelectorAll("feather, script").length,
    images: [...document.images].map((i) => ({alt: i.alt, width: i.naturalWidth,
                                              height: i.naturalHeight})),
    recording: link && link.href,
    iso: [...document.querySelectorAll("table.iso tbody tr")].map((r) => r.innerText),
    events: document.querySelectorAll("#events tbody tr").length,
    facts: text("#facts"),
    remote: [...document.querySelectorAll("[src], [href]")]
      .map((e) => e.getAttribute("src") || e.getAttribute("href"))
      .filter((u) => /^(https?:)?\\/\\//.test(u)),
  };
})()
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A 0.7 s push run's folder, its scenario and summary."""
    out = tmp_path_factory.mktemp("push")
    scenario = load_scenario("push", overrides="{duration: 0.7}")
    summary = run_scenario(scenario, out)
    return out, scenario, summary


def test_checks_on_the_run(run):
    _, _, summary = run
    assert [v.passed for v in evaluate(CHECKS, summary)] == [True, False, True, False, True]


@requires_chromium
def test_report_opens_in_chromium_and_shows_the_verdicts(run, tmp_path):
    out, scenario, summary = run
    (out / "meshcat.html").write_text("<!DOCTYPE html><title>recording</title>")
    report = write_report(out, scenario, summary, evaluate(CHECKS, summary))
    assert report == out / REPORT_NAME
    with Chromium(tmp_path / "profile", tmp_path / "chromium.log") as browser:
        session = browser.open(report.as_uri(), TIMEOUT, width=1200, height=900)
        page = browser.evaluate(session, READ_PAGE, TIMEOUT)

    assert page["name"] == "push" and "push" in page["title"]
    assert page["purpose"] == scenario.description
    assert page["banner"] == "FAIL: 2 of 5 checks failed"
    rows = page["rows"]
    assert [r["state"] for r in rows] == ["pass", "fail", "pass", "fail", "pass"]
    # Each row says its result in words, not only in colour.
    assert [r["cells"][3].splitlines()[0] for r in rows] == [
        "✓ pass", "✗ FAIL", "✓ pass", "✗ FAIL", "✓ pass"]
    assert rows[0]["colour"] == rows[2]["colour"] != rows[1]["colour"] == rows[3]["colour"]
    # The names come through as text (escaped: no element made of them).
    touch, gentle, iso, missing, events = (r["cells"] for r in rows)
    assert gentle[0] == "a <feather> touch & nothing more" and page["injected"] == 0
    peak = summary["metrics"]["contact"]["peak_contact_force"]["value"]
    assert gentle[1] == f"{peak:.4g}" and gentle[2] == "≤ 1"
    assert f"contact.peak_contact_force.value = {peak:.4g}, not ≤ 1" in gentle[3]
    assert touch[1:3] == ["24", "= 24"]
    assert iso[2] == "≤ 140 N (ISO/TS 15066 quasi-static, hands and fingers)"
    assert missing[1] == "missing"
    assert "no '99' in metrics.segment_motion (it has: 24)" in missing[3]
    assert events[0] == "mode_events none of: symbol"
    # The plots: every PNG of the run's folder, decoded.
    pngs = sorted(p.stem for p in out.glob("*.png"))
    assert len(pngs) >= 3
    assert sorted(i["alt"] for i in page["images"]) == pngs
    assert all(i["width"] > 100 and i["height"] > 100 for i in page["images"]), page["images"]
    # The peak force of the touched segment against the hand's quasi-static limit.
    assert any(row.startswith("24\tarm_link3") and f"{round(100 * peak / 140)}%" in row
               for row in page["iso"]), page["iso"]
    assert page["events"] == len(summary["mode_events"]) + len(summary["autonomy_events"])
    assert "Random seed\t0" in page["facts"] and "Simulated duration\t0.7 s" in page["facts"]
    # The recording beside it, by a relative link; nothing from the network.
    assert page["recording"] == (out / "meshcat.html").as_uri()
    assert page["remote"] == []


def test_without_a_recording_there_is_no_link_and_the_summary_file_loads_the_same(run,
                                                                                  tmp_path):
    out, scenario, summary = run
    reread = json.loads((out / "summary.json").read_text())
    reread["description"] = "a <b>bold</b> purpose"
    reread["autonomy_events"] = [{"time": 0.1, "kind": "note", "segments": [],
                                  "detail": "<img src=x onerror=alert(1)>"}]
    report = write_report(tmp_path, scenario, reread, evaluate(CHECKS, reread))
    page = report.read_text()
    assert 'id="recording"' not in page and "meshcat.html" not in page
    assert "No plots in this run" in page and "<img" not in page
    assert page.count('class="fail"') == 2 and page.count('class="pass"') == 3
    assert "a &lt;feather&gt; touch &amp; nothing more" in page
    assert "a &lt;b&gt;bold&lt;/b&gt; purpose" in page
    assert "&lt;img src=x onerror=alert(1)&gt;" in page


def test_a_report_without_checks_says_so(run, tmp_path):
    out, scenario, summary = run
    page = write_report(tmp_path, scenario, summary, []).read_text()
    assert "No checks declared" in page and 'id="verdicts"' not in page


def test_a_hardware_summary_compares_the_mapped_pressure_with_the_limit(run, tmp_path):
    # A hardware run's contact metrics have no true force (drake_skin.run.monitors.contact).
    out, scenario, summary = run
    hardware = json.loads((out / "summary.json").read_text())
    contact = hardware["metrics"]["contact"]
    del contact["peak_contact_force"]
    for segment in contact["segments"].values():
        del segment["peak_contact_force"]
    page = write_report(tmp_path, scenario, hardware, []).read_text()
    assert "Peak mapped pressure (the skin&#x27;s force estimate)" in page
    assert "a hardware run has no true contact force" in page
    pressure = contact["segments"]["24"]["peak_pressure"]
    assert f"{pressure:.4g} N" in page and f"{round(100 * pressure / 140)}%" in page
