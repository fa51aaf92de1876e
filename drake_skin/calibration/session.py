"""The calibration procedure as a state machine: :class:`CalibrationSession`.

Fed with the frames of any source (``session.step(t, frames)``), it runs the
tare, prompts every point (:class:`Prompt`), records or rejects each attempt,
fits each segment, writes the calibration file and asks the check points,
saving its progress after every attempt; the user hears of it through
:class:`SessionEvent`.  The procedure is described in the package docstring
(:mod:`drake_skin.calibration`) and ``docs/calibration.md``.
"""

import logging
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from drake_skin.calibration.config import CalibrationConfig
from drake_skin.calibration.points import (
    _located_point,
    _side_lengths,
    characteristic_points,
    check_points,
    culprit_point,
    fit_k_press,
    fit_quad,
)
from drake_skin.calibration.press import Outcome, PressDetector, PressResult
from drake_skin.calibration.progress import (
    _key,
    _Progress,
    atomic_write_text,
    layout_fingerprint,
    progress_path,
)
from drake_skin.calibration.report import SegmentReport, segment_reports
from drake_skin.errors import CalibrationError, ConfigError
from drake_skin.skin.layout import SkinLayout, load_skin_layout, skin_layout_to_yaml
from drake_skin.skin.segments import contact_points, quad_is_valid

__all__ = ["CalibrationSession", "Prompt", "SessionEvent"]

_logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Prompt:
    """One highlighted point to press."""

    kind: str  # "calibrate" or "check"
    segment_id: int
    index: int  # layout index of the segment
    point: int  # position in the segment's point list
    lam: float
    alpha: float
    label: str
    attempt: int  # 0 for the first try
    number: int  # 1-based position among all points of this kind
    total: int

    def text(self) -> str:
        what = "check: press" if self.kind == "check" else "press"
        again = f" (again: attempt {self.attempt + 1})" if self.attempt else ""
        return (f"[{self.number}/{self.total}] {what} segment {self.segment_id} at its "
                f"{self.label} (lambda {self.lam:.2f}, alpha {self.alpha:.2f}){again}")


@dataclass(frozen=True)
class SessionEvent:
    """Something the user should hear about; ``kind`` is one of
    ``tare``, ``tare_restarted``, ``tare_done``, ``prompt``, ``recorded``,
    ``mistake``, ``segment_done``, ``written``, ``check_recorded``, ``done``, and
    ``found`` (when the session opens: something found on disk and what was done)."""

    kind: str
    message: str
    prompt: Prompt | None = None
    result: PressResult | None = None


class CalibrationSession:
    """The calibration procedure as a state machine over frames (package docstring).

    ``CalibrationSession(layout, segment_ids, out)``: ``layout`` is the current
    calibration (geometry and previous voltages, gains, tares: the one the
    result starts from); ``out`` the calibration file to write (its progress
    file is :func:`~drake_skin.calibration.progress.progress_path`).  Then call
    :meth:`step` with every tick's frames until :attr:`done`::

        session = CalibrationSession(layout, [3, 21], "calib.yaml", on_event=show)
        while not session.done:
            session.step(clock(), frames_since_last_call(), force=gauge())

    ``t`` must not decrease during an attempt; between attempts the clock may
    restart (the simulation restarts it for every press): a smaller ``t``
    starts the current attempt afresh.  ``on_event(event)`` is called for each
    :class:`SessionEvent` after its progress has been saved, so it may stop the
    calibration (raise) at any time without losing anything.

    Opening a session reads the progress file, if there is one (and not
    ``restart``), validated in full (:mod:`~drake_skin.calibration.progress`:
    a corrupt one raises ConfigError and is left alone).  It resumes a
    progress of the same layout, segments and points; a finished calibration
    of anything else is replaced by a new one.  When the progress says the
    calibration file is written, the file on disk is checked: missing or
    unreadable, it is rewritten from the progress (the starting calibration
    ``before`` and the fits); readable with other values for the calibrated
    segments, it is a CalibrationError.  What was found and done is in
    :attr:`found` and the ``found`` events.
    """

    def __init__(self, layout: SkinLayout, segment_ids: Sequence[int], out: str | Path, *,
                 config: CalibrationConfig | None = None,
                 on_event: Callable[[SessionEvent], None] | None = None,
                 restart: bool = False, header: str | None = None):
        self.layout = layout
        self.config = config or CalibrationConfig()
        self.config.validate()
        self.out = Path(out)
        self.progress_file = progress_path(self.out)
        self.on_event = on_event
        self.header = header
        ids = [int(i) for i in segment_ids]
        if not ids or len(set(ids)) != len(ids):
            raise ConfigError(f"need distinct segment ids, got {ids}", where="segments")
        self.segment_ids = ids
        unknown = [i for i in ids if i not in set(layout.ids.tolist())]
        if unknown:
            raise ConfigError(f"no segment(s) {unknown} in the layout", where=layout.source)
        self.index = {i: layout.index_of_id(i) for i in ids}
        self.plan = {i: characteristic_points(layout, self.index[i], self.config) for i in ids}
        self.checks = check_points(self.config)
        self.detector = PressDetector(layout, self.config)
        self._events: list[SessionEvent] = []
        #: What was found on disk when the session opened, and what was done about it.
        self.found: list[str] = []
        #: Whether the session goes on with the progress file it found.
        self.resumed = False
        self.progress = self._open_progress(restart)
        for sid, before in self.progress.before.items():  # the previous gains and tares
            i = layout.index_of_id(int(sid))
            self.detector.k_press[i] = before["k_press"]
            self.detector.tare[i] = before["tare"]
        if self.progress.tare is not None:
            self._apply_tare()
        self.phase = "start"  # start, tare, press, release, done
        self.prompt: Prompt | None = None
        self.prompt_serial = 0  # +1 for every prompt issued
        self._last_t: float | None = None
        self._tare_t0: float | None = None
        self._tare_up: dict[int, list[float]] = {}
        self._tare_touched = False
        if self.progress.complete:
            self.phase = "done"
        if self.progress.written:
            self._check_written_file()
        self._flush()

    # ------------------------------------------------------------------ progress

    def _new_progress(self) -> _Progress:
        L = self.layout
        return _Progress(layout=L.source, fingerprint=layout_fingerprint(L),
                         segments=list(self.segment_ids),
                         plan={str(i): [[p.lam, p.alpha] for p in self.plan[i]]
                               for i in self.segment_ids},
                         check_points=len(self.checks),
                         before={str(int(sid)): {"voltages": L.voltages[i].tolist(),
                                                 "k_press": float(L.k_press[i]),
                                                 "tare": float(L.tare[i])}
                                 for i, sid in enumerate(L.ids)})

    def _note(self, message: str) -> None:
        """Something found on disk and what was done (``found`` event, :attr:`found`)."""
        self.found.append(message)
        self._emit("found", message)

    def _open_progress(self, restart: bool) -> _Progress:
        fresh = self._new_progress()
        where = str(self.progress_file)
        if not self.progress_file.exists():
            return fresh
        if restart:
            self._note(f"{where}: discarded (restart); starting afresh")
            return fresh
        old = _Progress.load(self.progress_file)  # validated in full (ConfigError)
        if old.fingerprint == fresh.fingerprint:
            old.check_layout(self.layout, where)
        same = (old.fingerprint == fresh.fingerprint and old.segments == fresh.segments
                and old.plan == fresh.plan)
        if same and (old.complete or old.check_points == fresh.check_points):
            self.resumed = True
            if not old.complete:
                _logger.info("%s: resuming (%d points recorded)", where, len(old.points))
            return old
        if old.complete:  # a finished calibration of something else: start anew
            self._note(f"{where}: holds a finished calibration of segments {old.segments} "
                       f"(other segments, points or layout); starting a new one of "
                       f"{fresh.segments}, which replaces it")
            return fresh
        if old.fingerprint != fresh.fingerprint:
            raise CalibrationError(
                f"an unfinished calibration of another skin layout ({old.layout}) is in "
                "progress; finish it, or restart to discard it", where=where, field="fingerprint")
        if old.segments == fresh.segments:
            name = "plan" if old.plan != fresh.plan else "check_points"
            raise CalibrationError(
                "an unfinished calibration of the same segments with other points (another "
                "calibration config) is in progress; finish it with the same config, or restart "
                "to discard it", where=where, field=name)
        raise CalibrationError(
            f"an unfinished calibration of segments {old.segments} is in progress, not of "
            f"{fresh.segments}; finish it with the same segments, or restart to discard it",
            where=where, field="segments")

    def _save(self) -> None:
        self.progress_file.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.progress_file, self.progress.to_json())

    def _apply_tare(self) -> None:
        for sid, value in self.progress.tare.items():
            self.detector.tare[self.index[int(sid)]] = value

    # ------------------------------------------------------------------ driving

    @property
    def done(self) -> bool:
        return self.phase == "done"

    def start(self) -> list[SessionEvent]:
        """Issue the first prompt (or start the tare) before any tick; returns the events.

        :meth:`step` calls it when needed; call it to know the first prompt early.
        """
        if self.phase != "start":
            return []
        self._events = []
        self._advance()
        return self._flush()

    def step(self, t: float, frames=(), *, force: float | None = None,
             spot=None) -> list[SessionEvent]:
        """Advance with one tick's ``frames`` at time ``t`` [s]; returns the new events.

        ``force``: the force gauge's reading [N] (None: unknown, k_press is then
        kept); ``spot``: the true (λ, α) of every segment (N, 2), simulation only.
        """
        if self.phase == "done":
            return []
        self._events = []
        if self._last_t is not None and t < self._last_t:
            self._restart_clock()
        self._last_t = t
        if self.phase == "start":
            self._advance()
        tick = self.detector.ingest(t, frames, force, spot)
        if self.phase == "tare":
            self._step_tare(t, tick)
        elif self.phase == "press":
            result = self.detector.poll(t)
            if result is not None:
                self._on_result(result)
        elif self.phase == "release" and self.detector.released(t):
            self._advance()
        return self._flush()

    def _flush(self) -> list[SessionEvent]:
        events, self._events = self._events, []
        for event in events:
            _logger.debug("calibration: %s", event.message)
            if self.on_event is not None:
                self.on_event(event)
        return events

    def _emit(self, kind: str, message: str, prompt: Prompt | None = None,
              result: PressResult | None = None) -> None:
        self._events.append(SessionEvent(kind, message, prompt, result))

    def _restart_clock(self) -> None:
        expected = self.detector.expected
        self.detector.arm(expected)
        self._tare_t0 = None
        self._tare_up = {}

    def _advance(self) -> None:
        """Go to the next thing to do: tare, a point, the file, a check point, done."""
        if self.progress.tare is None:
            self.phase, self.prompt = "tare", None
            self.detector.arm(None)
            self._tare_t0, self._tare_up = None, {}
            self._emit("tare", f"tare: do not touch the skin for {self.config.tare_duration:g} s")
            return
        prompt = self._next_calibration_prompt()
        if prompt is None and not self.progress.written:
            self._write_calibration()
        if prompt is None:
            prompt = self._next_check_prompt()
        if prompt is None:
            self.phase, self.prompt = "done", None
            self.progress.complete = True
            self._save()
            self._emit("done", f"calibration of segments {self.segment_ids} complete")
            return
        self.phase, self.prompt = "press", prompt
        self.prompt_serial += 1
        self.detector.arm(prompt.index)
        self._emit("prompt", prompt.text(), prompt)

    def _next_calibration_prompt(self) -> Prompt | None:
        total = sum(len(p) for p in self.plan.values())
        number = 0
        for sid in self.segment_ids:
            for k, point in enumerate(self.plan[sid]):
                number += 1
                key = _key(sid, k)
                if key not in self.progress.points:
                    return Prompt("calibrate", sid, self.index[sid], k, point.lam, point.alpha,
                                  point.label, self.progress.attempts.get(key, 0), number, total)
        return None

    def _next_check_prompt(self) -> Prompt | None:
        total = len(self.checks) * len(self.segment_ids)
        number = 0
        for sid in self.segment_ids:
            for k, point in enumerate(self.checks):
                number += 1
                key = _key(sid, k)
                if key not in self.progress.checks:
                    return Prompt("check", sid, self.index[sid], k, point.lam, point.alpha,
                                  point.label, self.progress.attempts.get("check " + key, 0),
                                  number, total)
        return None

    # ------------------------------------------------------------------ tare

    def _step_tare(self, t: float, tick) -> None:
        cfg = self.config
        if self._tare_t0 is None:
            self._tare_t0 = t
        if self.detector.touching(t).any():
            if not self._tare_touched:
                self._emit("tare_restarted", "tare: the skin was touched; restarting the tare")
            self._tare_touched = True
            self._tare_t0, self._tare_up = t, {}
            return
        self._tare_touched = False
        idx, up, idle = tick
        wanted = {self.index[sid]: sid for sid in self.segment_ids}
        for i, value in zip(idx[idle].tolist(), up[idle].tolist(), strict=True):
            sid = wanted.get(i)
            if sid is not None:
                self._tare_up.setdefault(sid, []).append(value)
        elapsed = t - self._tare_t0
        counts = {sid: len(self._tare_up.get(sid, ())) for sid in self.segment_ids}
        if elapsed >= cfg.tare_duration and min(counts.values()) >= cfg.tare_min_frames:
            self.progress.tare = {str(sid): float(np.mean(self._tare_up[sid]))
                                  for sid in self.segment_ids}
            self._apply_tare()
            self._save()
            self._emit("tare_done", "tare: " + ", ".join(
                f"{sid}: {self.progress.tare[str(sid)] * 1e3:.1f} mV" for sid in self.segment_ids))
            self._advance()
        elif elapsed >= cfg.tare_timeout:
            silent = [sid for sid, c in counts.items() if c < cfg.tare_min_frames]
            names = ", ".join(map(str, silent[:6])) + (
                f", ... ({len(silent)} in all)" if len(silent) > 6 else "")
            raise CalibrationError(
                f"sent fewer than {cfg.tare_min_frames} idle frames in {cfg.tare_timeout:g} s: "
                "is it connected?", where=str(self.out),
                item="segment" + ("s " if len(silent) > 1 else " ") + names, field="tare")

    # ------------------------------------------------------------------ attempts

    def _on_result(self, result: PressResult) -> None:
        prompt = self.prompt
        check = prompt.kind == "check"
        key = ("check " if check else "") + _key(prompt.segment_id, prompt.point)
        self.progress.attempts[key] = self.progress.attempts.get(key, 0) + 1
        self.phase = "release"
        if result.outcome is Outcome.RECORDED:
            record = {"u": list(result.u), "up": result.up, "force": result.force}
            if check:
                record["spot"] = None if result.spot is None else list(result.spot)
                self.progress.checks[_key(prompt.segment_id, prompt.point)] = record
                self._save()
                self._emit("check_recorded", f"check point {prompt.label} of segment "
                           f"{prompt.segment_id} recorded", prompt, result)
                return
            self.progress.points[_key(prompt.segment_id, prompt.point)] = record
            complete = all(_key(prompt.segment_id, k) in self.progress.points
                           for k in range(len(self.plan[prompt.segment_id])))
            self._emit("recorded", f"segment {prompt.segment_id} {prompt.label}: "
                       f"u = ({result.u[0]:.3f}, {result.u[1]:.3f}) V" +
                       ("" if result.force is None else f", {result.force:.2f} N"),
                       prompt, result)
            if complete:
                self._fit_segment(prompt)
            self._save()
            return
        self._mistake(prompt, result, key)
        self._save()

    def _mistake(self, prompt: Prompt, result: PressResult, key: str) -> None:
        self.progress.mistakes.append({
            "kind": prompt.kind, "segment": prompt.segment_id, "point": prompt.point,
            "attempt": prompt.attempt, "outcome": result.outcome.value, "detail": result.detail})
        self._emit("mistake", f"{result.outcome.value.replace('_', ' ')}: {result.detail}; "
                   f"press segment {prompt.segment_id} {prompt.label} again", prompt, result)
        if self.progress.attempts.get(key, 0) >= self.config.max_attempts:
            self._save()
            raise CalibrationError(
                f"{prompt.label}: {self.config.max_attempts} failed attempts (last: "
                f"{result.outcome.value}); progress is saved, run again to resume",
                where=str(self.out), item=f"segment {prompt.segment_id}", field="points")

    def _fit_segment(self, prompt: Prompt) -> None:
        sid = prompt.segment_id
        plan = self.plan[sid]
        la = np.array([[p.lam, p.alpha] for p in plan])
        records = [self.progress.points[_key(sid, k)] for k in range(len(plan))]
        u = np.array([r["u"] for r in records])
        try:
            quad, residual = fit_quad(la, u, prior=self.before(sid)["voltages"],
                                      reading_sigma=self._reading_sigma(sid),
                                      prior_sigma=self.config.prior_spread)
        except ValueError as exc:
            raise CalibrationError(str(exc), where=str(self.out), item=f"segment {sid}",
                                   field="voltages") from None
        redo, outcome, detail = None, None, ""
        if not quad_is_valid(quad):
            redo = culprit_point(quad, la)
            redo = prompt.point if redo is None else redo
            outcome = Outcome.INVALID_QUAD
            detail = (f"the fitted voltage quad {np.round(quad, 3).tolist()} is not convex; "
                      f"the {plan[redo].label} looks wrong")
        else:
            miss = self._position_residual(sid, quad, la, u)
            if len(plan) > 4 and miss.max() > self.config.max_residual:
                redo = int(np.argmax(miss))
                outcome = Outcome.INCONSISTENT
                detail = (f"the fit locates the {plan[redo].label} {miss[redo] * 1e3:.1f} mm "
                          f"from it (limit {self.config.max_residual * 1e3:g} mm)")
        if redo is not None:
            del self.progress.points[_key(sid, redo)]
            # (The redo is asked with the next attempt number of that point.)
            redo_prompt = replace(prompt, point=redo, label=plan[redo].label,
                                  lam=plan[redo].lam, alpha=plan[redo].alpha,
                                  attempt=self.progress.attempts.get(_key(sid, redo), 1) - 1)
            self._mistake(redo_prompt, PressResult(outcome, self._last_t, (self.index[sid],),
                                                   detail=detail), _key(sid, redo))
            return
        tare = self.progress.tare[str(sid)]
        k = fit_k_press([r["up"] for r in records], tare,
                        [np.nan if r["force"] is None else r["force"] for r in records])
        self.progress.fits[str(sid)] = {
            "voltages": quad.tolist(),
            "k_press": self.before(sid)["k_press"] if k is None else k,
            "tare": tare,
            "residual_rms": float(np.sqrt(np.mean(residual**2))),
            "residual_rms_mm": float(np.sqrt(np.mean(miss**2))) * 1e3,
            "k_press_fitted": k is not None,
        }
        self._emit("segment_done", f"segment {sid} calibrated: voltages "
                   f"{np.round(quad, 3).tolist()}, k_press "
                   f"{self.progress.fits[str(sid)]['k_press']:.3g} N/V, tare {tare * 1e3:.1f} mV")

    def before(self, sid: int) -> dict:
        """Segment ``sid``'s calibration before this session: voltages, k_press, tare."""
        return self.progress.before[str(sid)]

    def _reading_sigma(self, sid: int) -> float:
        """The pressing accuracy in volts: ``press_accuracy`` times the quad's V/m."""
        cfg = self.config
        i = self.index[sid]
        v = np.asarray(self.before(sid)["voltages"])
        side_l, side_a = _side_lengths(self.layout, i)
        volts_per_m = 0.25 * (np.linalg.norm(v[3] - v[0]) + np.linalg.norm(v[2] - v[1])) / \
            side_l + 0.25 * (np.linalg.norm(v[1] - v[0]) + np.linalg.norm(v[2] - v[3])) / side_a
        return cfg.press_accuracy * volts_per_m

    def _position_residual(self, sid: int, quad, la, u) -> np.ndarray:
        """Distance [m] on the patch between each point and where ``quad`` locates its reading."""
        i = self.index[sid]
        L = self.layout
        return np.linalg.norm(_located_point(L, i, quad, u) - contact_points(
            L.corners[i], L.normals[i], la[:, 0], la[:, 1], L.bulge[i])[0], axis=-1)

    # ------------------------------------------------------------------ result

    def calibrated_layout(self) -> SkinLayout:
        """The calibration the session started from with the fitted segments replaced.

        All requested segments must be fitted.  The starting calibration is the
        progress file's (``before``), the geometry the session's layout.
        """
        missing = [sid for sid in self.segment_ids if str(sid) not in self.progress.fits]
        if missing:
            raise CalibrationError(f"segments {missing} are not calibrated yet",
                                   where=str(self.out))
        voltages = self.layout.voltages.copy()
        k_press = self.layout.k_press.copy()
        tare = self.layout.tare.copy()
        for sid, value in [*self.progress.before.items(), *self.progress.fits.items()]:
            i = self.layout.index_of_id(int(sid))
            voltages[i] = value["voltages"]
            k_press[i] = value["k_press"]
            tare[i] = value["tare"]
        return replace(self.layout, voltages=voltages, k_press=k_press, tare=tare,
                       source=str(self.out))

    def _check_written_file(self) -> None:
        """The progress says the calibration file is written: is it there, and is it ours?

        Missing or unreadable: rewritten from the progress.  Readable but with
        other geometry or other values for the calibrated segments: a
        CalibrationError (it is not overwritten).
        """
        if not self.out.exists():
            state = "missing"
        else:
            try:
                disk = load_skin_layout(self.out)
            except (OSError, RuntimeError, ValueError) as exc:  # ConfigError among them
                state = f"unreadable ({_one_line(exc)})"
            else:
                self._compare_written(disk)
                return
        self._note(f"{self.out}: {state}, though {self.progress_file.name} says it was "
                   "written; rewriting it from the progress file")
        self._write_calibration(rewrite=True)

    def _compare_written(self, disk: SkinLayout) -> None:
        advice = (f"delete {self.out.name} to have it rewritten from {self.progress_file.name}, "
                  "or restart to calibrate again")
        if layout_fingerprint(disk) != self.progress.fingerprint:
            raise CalibrationError(f"its geometry is not the one calibrated in "
                                   f"{self.progress_file.name}; {advice}", where=str(self.out))
        for sid in self.segment_ids:
            fit = self.progress.fits[str(sid)]
            i = disk.index_of_id(sid)
            for name, value in (("voltages", disk.voltages[i]), ("k_press", disk.k_press[i]),
                                ("tare", disk.tare[i])):
                if not np.allclose(value, fit[name], rtol=0.0, atol=1e-8):
                    raise CalibrationError(
                        f"{np.round(value, 6).tolist()} is not the calibration recorded in "
                        f"{self.progress_file.name} ({np.round(fit[name], 6).tolist()}); "
                        f"{advice}", where=str(self.out), item=f"segment {sid}", field=name)

    def _write_calibration(self, *, rewrite: bool = False) -> None:
        layout = self.calibrated_layout()
        header = self.header or (
            f"Skin calibration (drake-skin calibrate, paper section 4.4).\n"
            f"Segments calibrated: {', '.join(map(str, self.segment_ids))}; the others are "
            f"as in {Path(self.progress.layout).name}.")
        text = skin_layout_to_yaml(layout, header=header)
        # Validate what will be written by loading it back, before replacing anything.
        self.out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.out.parent, prefix=f".{self.out.name}.",
                                   suffix=".yaml")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            loaded = load_skin_layout(tmp)
            if layout_fingerprint(loaded) != layout_fingerprint(self.layout):
                raise CalibrationError("the written file does not reload to the same geometry",
                                       where=str(self.out))
            os.replace(tmp, self.out)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        if not self.out.is_file():
            raise CalibrationError("not there after writing it", where=str(self.out))
        if not self.progress.written:
            self.progress.written = True
            self._save()
        self._emit("written", f"{'rewrote' if rewrite else 'wrote'} {self.out}")

    def reports(self) -> list["SegmentReport"]:
        """Per-segment report (see :func:`~drake_skin.calibration.report.segment_reports`)."""
        return segment_reports(self)


def _one_line(exc: BaseException) -> str:
    """The first non-empty line of an exception's message."""
    return next((line.strip() for line in str(exc).splitlines() if line.strip()),
                type(exc).__name__)
