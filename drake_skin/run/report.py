"""One self-contained HTML report of a run: what it was for, and whether it did it.

``write_report(out_dir, scenario, summary, verdicts)`` writes
``out_dir/report.html``: the scenario's name and purpose, the verdict of each
declared check (:mod:`drake_skin.expectations`), the peak contact forces
against the ISO/TS 15066 limit of the body region the touch represents
(:mod:`drake_skin.iso15066`), every PNG plot of ``out_dir`` (embedded), the
event logs, the run's facts, and relative links to the other outputs
(``meshcat.html`` first).  The file needs no network: its CSS is inline and
its images are ``data:`` URIs.  Every string from the run is escaped.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Mapping, Sequence
from pathlib import Path

from drake_skin.expectations import EVENT_LOGS, Verdict, contact_regions, format_number
from drake_skin.iso15066 import BODY_REGIONS, REGIONS, SOURCE
from drake_skin.scenario import Scenario

#: The report's file name in a run's output folder.
REPORT_NAME = "report.html"
#: The Meshcat recording the report links to, when the run wrote one.
RECORDING_NAME = "meshcat.html"

_CSS = """
body { font: 15px/1.45 system-ui, sans-serif; color: #1d1d1f; margin: 2em auto;
       max-width: 72em; padding: 0 1.5em; }
h1 { margin-bottom: 0.1em; } h2 { margin-top: 1.8em; border-bottom: 1px solid #ccc; }
.purpose { font-size: 1.1em; color: #444; margin-top: 0; }
table { border-collapse: collapse; margin: 0.6em 0; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: left; vertical-align: top; }
th { background: #f2f2f4; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.pass td.result { background: #e3f4e6; color: #0b5d1e; font-weight: 600; }
tr.fail td.result { background: #fde4e1; color: #9b1c12; font-weight: 600; }
tr.fail td { border-color: #e9a39b; }
.reason { color: #9b1c12; font-size: 0.92em; margin-top: 0.2em; }
.banner { display: inline-block; padding: 0.4em 0.9em; border-radius: 0.3em; font-weight: 600; }
.banner.pass { background: #e3f4e6; color: #0b5d1e; border: 1px solid #7cc48a; }
.banner.fail { background: #fde4e1; color: #9b1c12; border: 1px solid #e9a39b; }
.banner.none { background: #f2f2f4; color: #444; border: 1px solid #ccc; }
.bar { background: #eee; width: 10em; height: 0.8em; display: inline-block;
       vertical-align: middle; }
.bar span { display: block; height: 100%; background: #5b8def; }
.bar span.over { background: #d93025; }
figure { display: inline-block; margin: 0.5em 1em 0.5em 0; }
figure img { max-width: 34em; border: 1px solid #ddd; }
figcaption { color: #555; font-size: 0.9em; }
.note { color: #555; font-size: 0.92em; max-width: 60em; }
"""


def _e(value) -> str:
    return html.escape(str(value), quote=True)


def _number(value, unit: str = "") -> str:
    """A summary value as plain text (escape it where it enters the page)."""
    if isinstance(value, bool) or value is None:
        return "—" if value is None else str(value)
    if isinstance(value, int | float):
        return format_number(value) + (f" {unit}" if unit else "")
    return str(value)  # "inf" as JSON writes it


def _banner(verdicts: Sequence[Verdict]) -> str:
    if not verdicts:
        return '<p id="overall" class="banner none">No checks declared</p>'
    failed = sum(not v.passed for v in verdicts)
    if failed:
        return (f'<p id="overall" class="banner fail">FAIL: {failed} of {len(verdicts)} '
                f'checks failed</p>')
    return f'<p id="overall" class="banner pass">PASS: all {len(verdicts)} checks passed</p>'


def _verdict_table(verdicts: Sequence[Verdict]) -> str:
    if not verdicts:
        return "<p>The scenario declares no checks (<code>checks:</code> in its YAML).</p>"
    rows = []
    for v in verdicts:
        state = "pass" if v.passed else "fail"
        result = "✓ pass" if v.passed else "✗ FAIL"
        reason = f'<div class="reason">{_e(v.reason)}</div>' if v.reason else ""
        rows.append(f'<tr class="{state}" data-passed="{str(v.passed).lower()}">'
                    f'<td class="check">{_e(v.name)}</td><td class="measured">{_e(v.measured)}'
                    f'</td><td class="bound">{_e(v.bound)}</td>'
                    f'<td class="result">{result}{reason}</td></tr>')
    return ('<table id="verdicts"><thead><tr><th>Check</th><th>Measured</th><th>Bound</th>'
            '<th>Result</th></tr></thead><tbody>' + "".join(rows) + "</tbody></table>")


def _share(force, limit: float) -> str:
    if not isinstance(force, int | float) or isinstance(force, bool):
        return "<td>—</td><td>—</td>"
    share = force / limit
    width = min(share, 1.0) * 100
    over = " over" if share > 1 else ""
    within = "yes" if share <= 1 else "NO: over the limit"
    return (f'<td class="num"><span class="bar"><span class="{over.strip()}" '
            f'style="width:{width:.1f}%"></span></span> {share:.0%}</td><td>{within}</td>')


def _iso_section(scenario: Scenario, summary: Mapping) -> str:
    contact = summary.get("metrics", {}).get("contact", {})
    segments = contact.get("segments", {})
    # A simulation knows the true contact force; a hardware run only the skin's
    # own estimate, the mapped pressure (drake_skin.run.monitors.contact).
    measure = "peak_contact_force" if "peak_contact_force" in contact else "peak_pressure"
    heading = ("Peak contact force" if measure == "peak_contact_force"
               else "Peak mapped pressure (the skin's force estimate)")
    peak = contact.get(measure, {})
    parts = []
    for key in contact_regions(scenario.checks):
        region = REGIONS[key]
        limit = region.quasi_static_n
        transient = ("; transient contact "
                     + (f"{format_number(region.transient_n)} N" if region.transient_n
                        else "not allowed"))
        rows = [f'<tr><td>{_e(seg)}</td><td>{_e(info.get("link", ""))}</td>'
                f'<td class="num">{_e(_number(info.get(measure), "N"))}</td>'
                f'{_share(info.get(measure), limit)}</tr>'
                for seg, info in segments.items()]
        rows.append(f'<tr><th colspan="2">Run peak (segment {_e(_number(peak.get("segment")))}, '
                    f't = {_e(_number(peak.get("time_s"), "s"))})</th>'
                    f'<td class="num">{_e(_number(peak.get("value"), "N"))}</td>'
                    f'{_share(peak.get("value"), limit)}</tr>')
        parts.append(
            f'<p>The touch represents a person\'s <strong>{_e(region.title.lower())}</strong>: '
            f'quasi-static limit {format_number(limit)} N{transient}.</p>'
            f'<table class="iso" data-region="{_e(key)}"><thead><tr><th>Segment</th>'
            f'<th>Link</th><th>{_e(heading)}</th><th>Share of the quasi-static limit</th>'
            f'<th>Within</th></tr></thead><tbody>{"".join(rows)}</tbody></table>')
    reference = "".join(
        f'<tr><td>{_e(r.title)}</td><td><code>{_e(r.key)}</code></td>'
        f'<td class="num">{format_number(r.quasi_static_n)} N</td>'
        f'<td class="num">{format_number(r.transient_n) + " N" if r.transient_n else "—"}</td></tr>'
        for r in BODY_REGIONS)
    return (
        "".join(parts)
        + ('<p class="note">The peak is the simulated true contact force per skin segment. '
           if measure == "peak_contact_force" else
           '<p class="note">The peak is the mapped pressure per skin segment, the force the '
           "skin measured (a hardware run has no true contact force). ")
        + "The standard's limits bound the force on a person; whether a real robot keeps to "
          "them depends on the whole robot (mass, speed, padding, drives and brakes) and its "
          "task, and is validated by measurement: this comparison is a plausibility check, "
          "not a certification (docs/safety.md, docs/report.md).</p>"
        + f"<details><summary>The body-region limits ({_e(SOURCE)})</summary>"
          '<table id="iso15066-limits"><thead><tr><th>Body region</th><th>Scenario key</th>'
          "<th>Quasi-static</th><th>Transient</th></tr></thead><tbody>"
        + reference + "</tbody></table></details>")


def _plots(out_dir: Path) -> str:
    figures = []
    for png in sorted(out_dir.glob("*.png")):
        data = base64.b64encode(png.read_bytes()).decode("ascii")
        figures.append(f'<figure><img alt="{_e(png.stem)}" src="data:image/png;base64,{data}">'
                       f"<figcaption>{_e(png.name)}</figcaption></figure>")
    return "".join(figures) or "<p>No plots in this run's folder.</p>"


def _events(summary: Mapping) -> str:
    rows = []
    for log in EVENT_LOGS:
        for event in summary.get(log) or []:
            rows.append((float(event.get("time", 0.0)), log.removesuffix("_events"), event))
    if not rows:
        return "<p>No events.</p>"
    rows.sort(key=lambda r: r[0])  # stable: a log's own order within one instant
    body = "".join(
        f'<tr><td class="num">{format_number(t)}</td><td>{_e(log)}</td>'
        f'<td>{_e(e.get("kind", ""))}</td>'
        f'<td>{_e(", ".join(map(str, e.get("segments") or [])))}</td>'
        f'<td>{_e(e.get("detail", ""))}</td></tr>' for t, log, e in rows)
    return ('<table id="events"><thead><tr><th>Time [s]</th><th>Log</th><th>Kind</th>'
            '<th>Segments</th><th>Detail</th></tr></thead><tbody>' + body + "</tbody></table>")


def _facts(summary: Mapping) -> str:
    facts = [("Simulated duration", _number(summary.get("sim_duration_s"), "s")),
             ("Wall time (after the warm-up)", _number(summary.get("wall_time_s"), "s")),
             ("Real-time factor", _number(summary.get("real_time_factor"))),
             ("Start-up (build, initialize, compile)", _number(summary.get("startup_s"), "s")),
             ("Random seed", _number(summary.get("random_seed")))]
    if "replayed_log" in summary:
        facts.append(("Replayed CAN log", summary["replayed_log"]))
    rows = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in facts)
    return f'<table id="facts"><tbody>{rows}</tbody></table>'


def _links(out_dir: Path) -> str:
    items = []
    if (out_dir / RECORDING_NAME).exists():
        items.append(f'<li><a id="recording" href="{_e(RECORDING_NAME)}">The 3-D recording '
                     f"({_e(RECORDING_NAME)})</a></li>")
    for path in sorted(out_dir.iterdir()):
        if path.is_file() and path.name not in (REPORT_NAME, RECORDING_NAME) \
                and path.suffix != ".png":
            items.append(f'<li><a href="{_e(path.name)}">{_e(path.name)}</a></li>')
    return f'<ul id="files">{"".join(items)}</ul>' if items else "<p>No other files.</p>"


def write_report(out_dir: str | Path, scenario: Scenario, summary: Mapping,
                 verdicts: Sequence[Verdict]) -> Path:
    """Write ``out_dir/report.html`` for a run of ``scenario`` (its ``summary``
    and the ``verdicts`` of its checks); return its path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = summary.get("scenario", scenario.name)
    purpose = summary.get("description", scenario.description)
    page = (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f'<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{_e(name)}: drake_skin run report</title><style>{_CSS}</style></head><body>"
        f'<header><h1 id="name">{_e(name)}</h1><p class="purpose" id="purpose">{_e(purpose)}</p>'
        f"{_banner(verdicts)}</header>"
        f'<section id="checks"><h2>Checks</h2>{_verdict_table(verdicts)}</section>'
        f'<section id="contact"><h2>Contact forces against ISO/TS 15066</h2>'
        f"{_iso_section(scenario, summary)}</section>"
        f'<section id="plots"><h2>Plots</h2>{_plots(out)}</section>'
        f'<section id="event-log"><h2>Events</h2>{_events(summary)}</section>'
        f'<section id="run"><h2>Run</h2>{_facts(summary)}</section>'
        f'<section id="outputs"><h2>Outputs</h2>{_links(out)}</section>'
        "</body></html>\n")
    path = out / REPORT_NAME
    path.write_text(page, encoding="utf-8")
    return path


__all__ = ["RECORDING_NAME", "REPORT_NAME", "write_report"]
