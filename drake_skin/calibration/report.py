"""How the calibration went, per segment: :class:`SegmentReport`.

:func:`segment_reports` of a session, as a text table (:func:`format_report`),
as a few lines over all segments (:func:`format_summary`) or as JSON
(:func:`write_report`, ``OUT.report.json``).
"""

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from drake_skin.calibration.points import _located_point
from drake_skin.calibration.progress import _key, atomic_write_text
from drake_skin.skin.segments import contact_points

if TYPE_CHECKING:
    from drake_skin.calibration.session import CalibrationSession

__all__ = ["SegmentReport", "format_report", "format_summary", "segment_reports",
           "write_report"]


@dataclass
class SegmentReport:
    """How one segment's calibration went."""

    segment_id: int
    link: str
    points: int  # characteristic points
    attempts: int  # presses asked for (points + repeats)
    mistakes: dict[str, int]  # outcome -> count
    residual_rms_mv: float  # RMS distance of the points' readings from the fitted map [mV]
    residual_rms_mm: float  # ... and of the points from where the fit locates them [mm]
    corner_shift_v: float  # largest corner change against the previous calibration [V]
    k_press_before: float
    k_press_after: float
    tare_before_mv: float
    tare_after_mv: float
    check_error_before_mm: float | None  # mean localisation error at the check points
    check_error_after_mm: float | None
    extra: dict = field(default_factory=dict)  # e.g. simulation-only truth comparisons


def segment_reports(session: "CalibrationSession") -> list[SegmentReport]:
    """Per-segment report of a session whose fits are done.

    The check-point error compares where the previous and the new calibration
    locate each check press with the reference spot: the true spot when the
    press came with one (simulation), else the highlighted point.
    """
    prog = session.progress
    layout = session.layout
    out = []
    for sid in session.segment_ids:
        i = session.index[sid]
        fit = prog.fits.get(str(sid))
        if fit is None:
            continue
        mistakes: dict[str, int] = {}
        for m in prog.mistakes:
            if m["segment"] == sid:
                mistakes[m["outcome"]] = mistakes.get(m["outcome"], 0) + 1
        attempts = sum(n for key, n in prog.attempts.items()
                       if key.split(" ")[-1].split(":")[0] == str(sid))
        errors_before, errors_after = [], []
        for k, point in enumerate(session.checks):
            rec = prog.checks.get(_key(sid, k))
            if rec is None:
                continue
            ref = rec.get("spot") or [point.lam, point.alpha]
            c_ref, _ = contact_points(layout.corners[i], layout.normals[i], ref[0], ref[1],
                                      layout.bulge[i])
            before = session.before(sid)
            for quad, errors in ((before["voltages"], errors_before),
                                 (fit["voltages"], errors_after)):
                errors.append(float(np.linalg.norm(_located_point(layout, i, quad, rec["u"])
                                                   - c_ref)))
        out.append(SegmentReport(
            segment_id=sid, link=layout.links[i], points=len(session.plan[sid]),
            attempts=attempts, mistakes=mistakes,
            residual_rms_mv=fit["residual_rms"] * 1e3, residual_rms_mm=fit["residual_rms_mm"],
            corner_shift_v=float(np.max(np.linalg.norm(
                np.asarray(fit["voltages"]) - np.asarray(session.before(sid)["voltages"]),
                axis=1))),
            k_press_before=session.before(sid)["k_press"], k_press_after=float(fit["k_press"]),
            tare_before_mv=session.before(sid)["tare"] * 1e3, tare_after_mv=fit["tare"] * 1e3,
            check_error_before_mm=float(np.mean(errors_before)) * 1e3 if errors_before else None,
            check_error_after_mm=float(np.mean(errors_after)) * 1e3 if errors_after else None))
    return out


def format_report(reports: Sequence[SegmentReport]) -> str:
    """The reports as a text table (with the simulation's random-press errors if present)."""
    def mm(x):
        return "   -" if x is None else f"{x:4.1f}"

    sim = any("random_presses" in r.extra for r in reports)
    lines = ["segment  link          pts  tries  fit rms   k_press before/after  "
             "tare mV before/after  check err mm before/after  "
             + ("random presses mm before/after  " if sim else "") + "mistakes"]
    for r in reports:
        mistakes = ", ".join(f"{k} {v}" for k, v in sorted(r.mistakes.items())) or "-"
        random = ""
        if sim:
            e = r.extra.get("random_presses", {})
            random = (f"{mm(e.get('before_mean_mm')):>18s} / "
                      f"{mm(e.get('after_mean_mm')):<11s}  ")
        lines.append(
            f"{r.segment_id:7d}  {r.link:12s}  {r.points:3d}  {r.attempts:5d}  "
            f"{r.residual_rms_mm:4.1f} mm  {r.k_press_before:8.3g} / {r.k_press_after:<8.3g}  "
            f"{r.tare_before_mv:8.1f} / {r.tare_after_mv:<8.1f}  "
            f"{mm(r.check_error_before_mm):>13s} / {mm(r.check_error_after_mm):<10s}  "
            f"{random}{mistakes}")
    return "\n".join(lines)


def format_summary(reports: Sequence[SegmentReport], *, seconds: float | None = None) -> str:
    """The reports in a few lines: counts, mistakes, and the errors before and after.

    A mean is over the segments that have the figure; "worst" names the segment
    with the largest error after calibrating.  ``seconds``: how long it took.
    """
    if not reports:
        return "no segment calibrated"
    points = sum(r.points for r in reports)
    attempts = sum(r.attempts for r in reports)
    mistakes: dict[str, int] = {}
    for r in reports:
        for kind, count in r.mistakes.items():
            mistakes[kind] = mistakes.get(kind, 0) + count
    took = "" if seconds is None else f" in {_duration(seconds)}"
    told = ", ".join(f"{kind.replace('_', ' ')} {n}" for kind, n in sorted(mistakes.items()))
    lines = [f"calibrated {len(reports)} segment{'s' if len(reports) != 1 else ''}{took}: "
             f"{points} points, {attempts} presses asked for"
             + (f"; mistakes: {told}" if told else "; no mistakes")]

    def before_after(title: str, pairs: list[tuple[int, float, float]]) -> None:
        if pairs:
            worst = max(pairs, key=lambda p: p[2])
            lines.append(f"{title}: {np.mean([p[1] for p in pairs]):.2f} mm before, "
                         f"{np.mean([p[2] for p in pairs]):.2f} mm after (mean; worst after: "
                         f"segment {worst[0]}, {worst[2]:.2f} mm)")

    before_after("check points, localisation error", [
        (r.segment_id, r.check_error_before_mm, r.check_error_after_mm) for r in reports
        if r.check_error_before_mm is not None and r.check_error_after_mm is not None])
    before_after("random presses against the simulated truth", [
        (r.segment_id, r.extra["random_presses"]["before_mean_mm"],
         r.extra["random_presses"]["after_mean_mm"]) for r in reports
        if r.extra.get("random_presses")])
    worst = max(reports, key=lambda r: r.residual_rms_mm)
    lines.append(f"fit residual: median {np.median([r.residual_rms_mm for r in reports]):.2f} "
                 f"mm, worst {worst.residual_rms_mm:.2f} mm (segment {worst.segment_id})")
    return "\n".join(lines)


def _duration(seconds: float) -> str:
    minutes, rest = divmod(round(seconds), 60)
    return f"{minutes} min {rest} s" if minutes else f"{seconds:.1f} s"


def write_report(path: str | Path, reports: Sequence[SegmentReport], **extra) -> None:
    """The reports (and any ``extra`` fields) as JSON, written atomically."""
    data = {**extra, "segments": [r.__dict__ for r in reports]}
    atomic_write_text(path, json.dumps(data, indent=1, default=float) + "\n")
