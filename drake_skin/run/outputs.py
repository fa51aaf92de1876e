"""The files of a run, the same for a simulation and a hardware run.

:func:`judge` adds the verdicts of the scenario's declared checks to a run's
summary (``checks``, ``checks_failed``); :func:`write_run_outputs` writes, into
the run's folder, the time series (``timeseries.csv`` / ``.npz``) and its PNG
plots, ``summary.json`` (strict JSON: NaN as ``null``, infinities as
``"inf"``) and last ``report.html``, which embeds the plots and links every
other file of the folder.  ``scenario.yaml`` is written at the start of a run
(:func:`drake_skin.run.scenario_yaml.write_scenario_yaml`), so that a failed
run keeps it too.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from drake_skin.expectations import Verdict, evaluate
from drake_skin.run.recording import plot_time_series, write_time_series
from drake_skin.run.report import REPORT_NAME, write_report
from drake_skin.scenario import Scenario
from drake_skin.skin.layout import SkinLayout

__all__ = ["SUMMARY_NAME", "jsonable", "judge", "write_run_outputs"]

#: The summary's file name in a run's folder.
SUMMARY_NAME = "summary.json"


def jsonable(value):
    """``value`` with numpy types as Python ones, NaN as None and infinities as
    ``"inf"`` / ``"-inf"``: what :func:`json.dumps` writes as strict JSON."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def judge(scenario: Scenario, summary: dict) -> list[Verdict]:
    """Evaluate ``scenario.checks`` on ``summary`` (as ``summary.json`` will hold it);
    store the verdicts in it as ``checks`` (one dict a check) and ``checks_failed``."""
    verdicts = evaluate(scenario.checks, jsonable(summary))
    summary["checks"] = [dataclasses.asdict(v) for v in verdicts]
    summary["checks_failed"] = sum(not v.passed for v in verdicts)
    return verdicts


def write_run_outputs(out_dir: str | Path, scenario: Scenario, summary: dict, *,
                      verdicts: list[Verdict], series: dict[str, np.ndarray] | None = None,
                      layout: SkinLayout | None = None, files: Iterable[str | Path] = (),
                      report: bool = True) -> list[Path]:
    """Write a run's time series and plots (when ``series``), ``summary.json`` and
    ``report.html`` (when ``report``) to ``out_dir``; return every file of the run.

    ``files`` are the run's other files, already written (``scenario.yaml``, the
    recording, ...); ``summary["files"]`` lists them all.  The plots mark the
    summary's ``mode_events`` and ``autonomy_events``; ``layout`` labels the
    segments.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [Path(f) for f in files]
    if series is not None:
        written += write_time_series(series, out)
        written += plot_time_series(series, out, layout=layout,
                                    mode_events=summary.get("mode_events", []),
                                    autonomy_events=summary.get("autonomy_events", []))
    written.append(out / SUMMARY_NAME)
    if report:
        written.append(out / REPORT_NAME)
    summary["files"] = [str(f) for f in written if f.name != SUMMARY_NAME]
    written_summary = jsonable(summary)
    (out / SUMMARY_NAME).write_text(json.dumps(written_summary, indent=2, allow_nan=False)
                                    + "\n")
    if report:  # last: it embeds the plots and links every other file
        write_report(out, scenario, written_summary, verdicts)
    return written
