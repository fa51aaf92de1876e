"""The files beside the calibration file, and the progress saved after every attempt.

``OUT.progress.json`` (:func:`progress_path`) holds a session's progress
(``_Progress``, JSON); ``OUT.report.json`` (:func:`report_path`) its report.
Also :func:`layout_fingerprint` (is it the same skin geometry?) and
:func:`atomic_write_text`.

A progress file is validated in full when it is loaded (``_Progress.load``):
its schema (every field present, of its type, no unknown field, no duplicate
key), every number finite and in its range (readings in the ADC's 0..5 V,
(λ, α) in [0, 1], gains > 0, quads strictly convex), every key naming a
requested segment and one of its points, and the fields consistent with each
other: the attempts of every point are its mistakes plus its recorded press,
a fit exactly when all of a segment's points are recorded, ``written`` only
with every fit, ``complete`` only with every point, fit and check point.
``_Progress.check_layout`` checks it against the layout it belongs to (the
previous calibration of every segment of the layout, no other).  A file that
fails any check raises a one-line :class:`~drake_skin.errors.ConfigError`
naming the file, the item (``segment 3, point 1``) and the field
(``points.3:1.u``); it is never used and never overwritten
(:data:`START_OVER` says how to start over).
"""

import hashlib
import json
import math
import os
import re
import tempfile
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import NoReturn

import numpy as np

from drake_skin.calibration.config import CHECK_POINTS
from drake_skin.errors import ConfigError
from drake_skin.skin.frames import ADC_MAX, VOLTS_PER_LSB
from drake_skin.skin.layout import SkinLayout
from drake_skin.skin.segments import quad_is_valid

__all__ = [
    "PROGRESS_FORMAT",
    "START_OVER",
    "atomic_write_text",
    "layout_fingerprint",
    "progress_path",
    "report_path",
]

#: ``format`` field of a progress file.
PROGRESS_FORMAT = "drake_skin calibration progress 2"
#: How to start over; ends every refusal of a progress file.
START_OVER = ("to start over, delete the file or run with --restart "
              "(CalibrationSession(restart=True))")
#: The largest voltage a frame can carry [V] (a 12-bit ADC code).
V_MAX = ADC_MAX * VOLTS_PER_LSB
#: The outcomes of a mistake: every Outcome but "recorded"; a check point has no fit.
_FIT_OUTCOMES = ("invalid_quad", "inconsistent")
_PRESS_OUTCOMES = ("wrong_segment", "multiple_segments", "timeout", "unstable")
_KEY = re.compile(r"(check )?([1-9][0-9]*):(0|[1-9][0-9]*)")
_ID = re.compile(r"[1-9][0-9]*")


def progress_path(out: str | Path) -> Path:
    """The progress file of the calibration written to ``out``: ``OUT.progress.json``."""
    out = Path(out)
    return out.with_name(out.name + ".progress.json")


def report_path(out: str | Path) -> Path:
    """The report of the calibration written to ``out``: ``OUT.report.json``."""
    out = Path(out)
    return out.with_name(out.name + ".report.json")


def layout_fingerprint(layout: SkinLayout) -> str:
    """A hash of the layout's geometry (ids, CAN ids, links, corners, normals, bulge)."""
    h = hashlib.sha256()
    for arr in (layout.ids, layout.can_ids):
        h.update(np.asarray(arr, np.int64).tobytes())
    h.update("\n".join(layout.links + layout.geometry_names).encode())
    for arr in (layout.corners, layout.normals, layout.bulge):
        h.update(np.round(np.asarray(arr, float), 9).tobytes())
    return h.hexdigest()[:16]


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (a temporary file beside it, then rename).

    Raises OSError if ``path`` is not a file afterwards.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    if not path.is_file():
        raise OSError(f"{path}: not there after writing it")


def _key(segment_id: int, point: int) -> str:
    return f"{segment_id}:{point}"


@dataclass
class _Progress:
    """What is saved after every attempt (JSON; floats round-trip exactly)."""

    layout: str
    fingerprint: str
    segments: list[int]
    plan: dict[str, list[list[float]]]  # segment id -> [[lam, alpha], ...]
    check_points: int = 0  # check points per segment
    tare: dict[str, float] | None = None
    points: dict[str, dict] = field(default_factory=dict)  # "id:k" -> {u, up, force}
    attempts: dict[str, int] = field(default_factory=dict)  # "id:k" or "check id:k" -> n
    mistakes: list[dict] = field(default_factory=list)
    fits: dict[str, dict] = field(default_factory=dict)  # segment id -> fit
    written: bool = False
    checks: dict[str, dict] = field(default_factory=dict)  # "id:k" -> {u, up, force, spot}
    complete: bool = False
    # The calibration the session started from, for every segment of the layout
    # (segment id -> {voltages, k_press, tare}): the prior of the fits, the
    # "before" of the report and the segments not requested of the file written
    # (also after a resume that finds the new file already written, or missing).
    before: dict[str, dict] = field(default_factory=dict)

    def to_json(self) -> str:
        data = {"format": PROGRESS_FORMAT, **self.__dict__}
        return json.dumps(data, indent=1, allow_nan=False) + "\n"

    @classmethod
    def load(cls, path: Path) -> "_Progress":
        """Read and validate the progress file ``path`` (module docstring); ConfigError."""
        where = str(path)
        try:
            text = Path(path).read_text()
        except (OSError, ValueError) as exc:
            raise ConfigError(f"cannot read it ({exc}); {START_OVER}", where=where) from None
        try:
            data = json.loads(text, object_pairs_hook=_no_duplicates)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"not valid JSON ({exc.msg} at line {exc.lineno} column "
                              f"{exc.colno}); {START_OVER}", where=where) from None
        except _DuplicateKeyError as exc:
            raise ConfigError(f"duplicate key {exc.args[0]!r}; {START_OVER}",
                              where=where) from None
        except (ValueError, RecursionError) as exc:
            raise ConfigError(f"not valid JSON ({type(exc).__name__}); {START_OVER}",
                              where=where) from None
        return cls.from_data(data, where)

    @classmethod
    def from_data(cls, data, where: str) -> "_Progress":
        """A progress from its parsed JSON ``data``, validated (module docstring)."""
        return cls(**_Reader(where).progress(data))

    def check_layout(self, layout: SkinLayout, where: str) -> None:
        """Raise ConfigError unless this is a progress of ``layout``'s segments.

        For a progress whose fingerprint is ``layout``'s: ``before`` holds
        every segment of the layout and no other.
        """
        ids = [str(int(i)) for i in layout.ids]
        if sorted(self.before, key=int) != sorted(ids, key=int):
            missing = sorted(set(ids) - set(self.before), key=int)
            other = sorted(set(self.before) - set(ids), key=int)
            what = (f"lacks segment {missing[0]}" if missing else
                    f"has segment {other[0]}, which is not")
            raise ConfigError(f"{what} in the layout {layout.source} ({len(self.before)} "
                              f"segments, the layout {len(ids)}); {START_OVER}",
                              where=where, field="before")


class _DuplicateKeyError(ValueError):
    pass


def _no_duplicates(pairs):
    out = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKeyError(k)
        out[k] = v
    return out


def _show(value) -> str:
    """A JSON value for a message: its JSON type and a short text."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    kind = {str: "a string", list: "a list", dict: "an object"}.get(type(value), "")
    text = json.dumps(value)
    text = text if len(text) <= 40 else text[:37] + "..."
    return f"{kind} {text}".strip()


def _item(key: str) -> str:
    """``"3:1"`` -> ``segment 3, point 1``; ``"check 3:0"`` -> ``segment 3, check point 0``."""
    m = _KEY.fullmatch(key)
    if m is None:
        return f"key {key!r}"
    return f"segment {m[2]}, {'check ' if m[1] else ''}point {m[3]}"


class _Reader:
    """Validates the parsed JSON of a progress file; every failure is one ConfigError."""

    TOP = ("format", *(f.name for f in fields(_Progress)))

    def __init__(self, where: str):
        self.where = where

    def fail(self, field: str | None, message: str, item: str | None = None) -> NoReturn:
        raise ConfigError(f"{message}; {START_OVER}", where=self.where, item=item, field=field)

    # ---------------------------------------------------------------- types

    def obj(self, value, field: str | None, keys=None, item=None) -> dict:
        """A JSON object; with ``keys``, exactly those keys (in any order)."""
        if not isinstance(value, dict):
            self.fail(field, f"must be an object, got {_show(value)}", item)
        if keys is not None:
            for k in keys:
                if k not in value:
                    self.fail(f"{field}.{k}" if field else k, "missing", item)
            for k in value:
                if k not in keys:
                    self.fail(f"{field}.{k}" if field else k, "unknown field", item)
        return value

    def array(self, value, field: str, item=None, *, length: int | None = None,
              min_length: int = 0) -> list:
        if not isinstance(value, list):
            self.fail(field, f"must be a list, got {_show(value)}", item)
        if length is not None and len(value) != length:
            self.fail(field, f"must have {length} entries, got {len(value)}", item)
        if len(value) < min_length:
            self.fail(field, "must not be empty" if min_length == 1 else
                      f"must have at least {min_length} entries, got {len(value)}", item)
        return value

    def number(self, value, field: str, item=None, *, lo: float | None = None,
               hi: float | None = None, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(field, f"must be a number, got {_show(value)}", item)
        x = float(value) if not isinstance(value, int) or abs(value) < 2**63 else math.inf
        if not math.isfinite(x):
            self.fail(field, f"must be finite, got {_show(x)}", item)
        if positive and not x > 0.0:
            self.fail(field, f"must be > 0, got {x!r}", item)
        if (lo is not None and x < lo) or (hi is not None and x > hi):
            self.fail(field, f"must be in [{lo:g}, {hi:g}], got {x!r}", item)
        return x

    def integer(self, value, field: str, item=None, *, lo: int = 0,
                hi: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(field, f"must be an integer, got {_show(value)}", item)
        if value < lo or (hi is not None and value > hi):
            bound = f">= {lo}" if hi is None else f"in {lo}..{hi}"
            self.fail(field, f"must be {bound}, got {value}", item)
        return value

    def flag(self, value, field: str, item=None) -> bool:
        if not isinstance(value, bool):
            self.fail(field, f"must be true or false, got {_show(value)}", item)
        return value

    def text(self, value, field: str, item=None) -> str:
        if not isinstance(value, str):
            self.fail(field, f"must be a string, got {_show(value)}", item)
        return value

    def numbers(self, value, field: str, item, n: int, **bounds) -> list[float]:
        return [self.number(x, f"{field}[{j}]", item, **bounds)
                for j, x in enumerate(self.array(value, field, item, length=n))]

    def quad(self, value, field: str, item) -> list[list[float]]:
        quad = [self.numbers(row, f"{field}[{j}]", item, 2)
                for j, row in enumerate(self.array(value, field, item, length=4))]
        if not quad_is_valid(np.array(quad)):
            self.fail(field, f"the quad {quad} is not strictly convex", item)
        return quad

    def key(self, key: str, field: str, segments: dict, counts: dict, *,
            prefix: str = "") -> None:
        """Check the key ``"id:k"`` against the plan: ``counts[id]`` points in segment ``id``.

        ``prefix`` (``"check "``) names check points in the messages.
        """
        m = _KEY.fullmatch(key)
        if m is None or m[1]:
            self.fail(field, f"key {key!r} is not 'segment:point'")
        sid, k = int(m[2]), int(m[3])
        item = _item(prefix + key)
        if sid not in segments:
            self.fail(field, f"segment {sid} is not among the calibrated segments "
                      f"{list(segments)}", item)
        if k >= counts[sid]:
            self.fail(field, f"{prefix}point {k} does not exist (segment {sid} has "
                      f"{counts[sid]})", item)

    # ---------------------------------------------------------------- the file

    def progress(self, data) -> dict:
        data = self.obj(data, None)
        fmt = data.get("format")
        if fmt != PROGRESS_FORMAT:
            hint = (" (written by an older drake-skin)" if isinstance(fmt, str)
                    and fmt.startswith("drake_skin calibration progress") else "")
            self.fail("format", f"must be {PROGRESS_FORMAT!r}, got {_show(fmt)}{hint}")
        self.obj(data, None, self.TOP)
        out: dict = {"layout": self.text(data["layout"], "layout"),
                     "fingerprint": self.text(data["fingerprint"], "fingerprint")}
        ids = [self.integer(s, f"segments[{j}]", lo=1)
               for j, s in enumerate(self.array(data["segments"], "segments", min_length=1))]
        if len(set(ids)) != len(ids):
            self.fail("segments", f"repeats a segment: {ids}")
        segments = {sid: f"segment {sid}" for sid in ids}
        out["segments"] = ids
        out["plan"] = self.plan(data["plan"], segments)
        counts = {sid: len(out["plan"][str(sid)]) for sid in ids}
        out["check_points"] = n_checks = self.integer(data["check_points"], "check_points",
                                                      hi=len(CHECK_POINTS))
        out["before"] = self.before(data["before"], segments)
        out["tare"] = self.tare(data["tare"], segments)
        out["points"] = self.presses(data["points"], "points", segments, counts, check=False)
        out["checks"] = self.presses(data["checks"], "checks", segments,
                                     {sid: n_checks for sid in ids}, check=True)
        out["attempts"] = self.attempts(data["attempts"], segments, counts, n_checks)
        out["mistakes"] = self.mistakes(data["mistakes"], segments, counts, n_checks)
        out["fits"] = self.fits(data["fits"], segments, out)
        out["written"] = self.flag(data["written"], "written")
        out["complete"] = self.flag(data["complete"], "complete")
        self.consistent(out, counts)
        return out

    def plan(self, value, segments: dict) -> dict:
        value = self.obj(value, "plan", [str(s) for s in segments])
        return {str(sid): [self.numbers(p, f"plan.{sid}[{j}]", item, 2, lo=0.0, hi=1.0)
                           for j, p in enumerate(self.array(value[str(sid)], f"plan.{sid}",
                                                            item, min_length=4))]
                for sid, item in segments.items()}

    def before(self, value, segments: dict) -> dict:
        value = self.obj(value, "before")
        out = {}
        for key, rec in value.items():
            if _ID.fullmatch(key) is None:
                self.fail("before", f"key {key!r} is not a segment id")
            f = f"before.{key}"
            item = f"segment {key}"
            rec = self.obj(rec, f, ("voltages", "k_press", "tare"), item)
            out[key] = {"voltages": self.quad(rec["voltages"], f + ".voltages", item),
                        "k_press": self.number(rec["k_press"], f + ".k_press", item,
                                               positive=True),
                        "tare": self.number(rec["tare"], f + ".tare", item)}
        for sid in segments:
            if str(sid) not in out:
                self.fail("before", f"lacks segment {sid}, which is calibrated",
                          segments[sid])
        return out

    def tare(self, value, segments: dict) -> dict | None:
        if value is None:
            return None
        value = self.obj(value, "tare", [str(s) for s in segments])
        return {str(sid): self.number(value[str(sid)], f"tare.{sid}", item, lo=0.0, hi=V_MAX)
                for sid, item in segments.items()}

    def presses(self, value, name: str, segments: dict, counts: dict, *, check: bool) -> dict:
        value = self.obj(value, name)
        keys = ("u", "up", "force", "spot") if check else ("u", "up", "force")
        out = {}
        for key, rec in value.items():
            self.key(key, name, segments, counts, prefix="check " if check else "")
            f, item = f"{name}.{key}", _item(("check " if check else "") + key)
            rec = self.obj(rec, f, keys, item)
            press = {"u": self.numbers(rec["u"], f + ".u", item, 2, lo=0.0, hi=V_MAX),
                     "up": self.number(rec["up"], f + ".up", item, lo=0.0, hi=V_MAX),
                     "force": None if rec["force"] is None else
                     self.number(rec["force"], f + ".force", item)}
            if check:
                press["spot"] = None if rec["spot"] is None else \
                    self.numbers(rec["spot"], f + ".spot", item, 2, lo=0.0, hi=1.0)
            out[key] = press
        return out

    def attempts(self, value, segments: dict, counts: dict, n_checks: int) -> dict:
        value = self.obj(value, "attempts")
        checks = {sid: n_checks for sid in segments}
        for key, n in value.items():
            if key.startswith("check "):
                self.key(key[len("check "):], "attempts", segments, checks, prefix="check ")
            else:
                self.key(key, "attempts", segments, counts)
            self.integer(n, f"attempts.{key}", _item(key), lo=1)
        return dict(value)

    def mistakes(self, value, segments: dict, counts: dict, n_checks: int) -> list:
        out = []
        for j, rec in enumerate(self.array(value, "mistakes")):
            f = f"mistakes[{j}]"
            rec = self.obj(rec, f, ("kind", "segment", "point", "attempt", "outcome",
                                    "detail"))
            kind = self.text(rec["kind"], f + ".kind")
            if kind not in ("calibrate", "check"):
                self.fail(f + ".kind", f"must be 'calibrate' or 'check', got {_show(kind)}")
            sid = self.integer(rec["segment"], f + ".segment", lo=1)
            if sid not in segments:
                self.fail(f + ".segment", f"segment {sid} is not among the calibrated "
                          f"segments {list(segments)}")
            n = n_checks if kind == "check" else counts[sid]
            k = self.integer(rec["point"], f + ".point", segments[sid], hi=n - 1) if n else \
                self.fail(f + ".point", "the segment has no check points", segments[sid])
            item = _item(("check " if kind == "check" else "") + _key(sid, k))
            attempt = self.integer(rec["attempt"], f + ".attempt", item)
            outcome = self.text(rec["outcome"], f + ".outcome", item)
            allowed = _PRESS_OUTCOMES + (() if kind == "check" else _FIT_OUTCOMES)
            if outcome not in allowed:
                self.fail(f + ".outcome", f"must be one of {', '.join(allowed)}, got "
                          f"{_show(outcome)}", item)
            out.append({"kind": kind, "segment": sid, "point": k, "attempt": attempt,
                        "outcome": outcome, "detail": self.text(rec["detail"], f + ".detail",
                                                                item)})
        return out

    def fits(self, value, segments: dict, got: dict) -> dict:
        value = self.obj(value, "fits")
        keys = ("voltages", "k_press", "tare", "residual_rms", "residual_rms_mm",
                "k_press_fitted")
        out = {}
        for key, rec in value.items():
            sid = int(key) if _ID.fullmatch(key) else None
            if sid not in segments:
                self.fail("fits", f"key {key!r} is not among the calibrated segments "
                          f"{list(segments)}")
            f, item = f"fits.{key}", segments[sid]
            rec = self.obj(rec, f, keys, item)
            fit = {"voltages": self.quad(rec["voltages"], f + ".voltages", item),
                   "k_press": self.number(rec["k_press"], f + ".k_press", item, positive=True),
                   "tare": self.number(rec["tare"], f + ".tare", item, lo=0.0, hi=V_MAX),
                   "residual_rms": self.number(rec["residual_rms"], f + ".residual_rms", item,
                                               lo=0.0),
                   "residual_rms_mm": self.number(rec["residual_rms_mm"],
                                                  f + ".residual_rms_mm", item, lo=0.0),
                   "k_press_fitted": self.flag(rec["k_press_fitted"], f + ".k_press_fitted",
                                               item)}
            tare = (got["tare"] or {}).get(key)
            if fit["tare"] != tare:
                self.fail(f + ".tare", f"{fit['tare']!r} is not the segment's tare "
                          f"({_show(tare)})", item)
            if not fit["k_press_fitted"] and fit["k_press"] != got["before"][key]["k_press"]:
                self.fail(f + ".k_press", f"{fit['k_press']!r} is not fitted "
                          "(k_press_fitted: false), but differs from the previous "
                          f"{got['before'][key]['k_press']!r}", item)
            out[key] = fit
        return out

    # ---------------------------------------------------------------- consistency

    def consistent(self, p: dict, counts: dict) -> None:
        """The fields agree with each other (module docstring)."""
        ids = p["segments"]
        if p["tare"] is None and (p["points"] or p["checks"] or p["mistakes"]
                                  or p["attempts"]):
            self.fail("tare", "is null, but presses are recorded (they follow the tare)")
        for sid in ids:
            done = sum(_key(sid, k) in p["points"] for k in range(counts[sid]))
            if (str(sid) in p["fits"]) != (done == counts[sid]):
                what = ("has a fit" if str(sid) in p["fits"] else "has no fit") + \
                    f" with {done} of its {counts[sid]} points recorded"
                self.fail("fits", what, f"segment {sid}")
        # Every attempt at a point is one of its mistakes or its recorded press.
        made: dict[str, list[tuple[int, int]]] = {}
        for j, m in enumerate(p["mistakes"]):
            key = ("check " if m["kind"] == "check" else "") + _key(m["segment"], m["point"])
            made.setdefault(key, []).append((j, m["attempt"]))
        recorded = set(p["points"]) | {"check " + k for k in p["checks"]}
        for key in sorted(set(p["attempts"]) | set(made) | recorded):
            n = p["attempts"].get(key, 0)
            errors = made.get(key, [])
            if n != len(errors) + (key in recorded):
                self.fail(f"attempts.{key}", f"{n} attempts, but {len(errors)} mistakes and "
                          f"{'a' if key in recorded else 'no'} recorded press", _item(key))
            numbers = [a for _, a in errors]
            for j, a in errors:
                if a >= n or numbers.count(a) > 1:
                    self.fail(f"mistakes[{j}].attempt", f"attempt {a} is repeated or beyond "
                              f"the point's {n} attempts", _item(key))
        missing = _missing(p, counts, fits_only=True)
        if p["written"] and missing:
            self.fail("written", f"true, but {missing[1]}", missing[0])
        if not p["written"] and p["checks"]:
            self.fail("written", "false, but check points are recorded (they follow the "
                      "writing of the calibration file)")
        missing = _missing(p, counts)
        if p["complete"] and missing:
            self.fail("complete", f"true, but {missing[1]}", missing[0])


def _missing(p: dict, counts: dict, *, fits_only: bool = False) -> tuple[str | None, str] | None:
    """The first thing a finished calibration has that ``p`` lacks: (item, what), or None."""
    if p["tare"] is None:
        return None, "there is no tare"
    for sid in p["segments"]:
        done = sum(_key(sid, k) in p["points"] for k in range(counts[sid]))
        if done < counts[sid]:
            return f"segment {sid}", f"only {done} of its {counts[sid]} points are recorded"
        if str(sid) not in p["fits"]:
            return f"segment {sid}", "it has no fit"
    if fits_only:
        return None
    if not p["written"]:
        return None, "the calibration file is not written (written: false)"
    for sid in p["segments"]:
        done = sum(_key(sid, k) in p["checks"] for k in range(p["check_points"]))
        if done < p["check_points"]:
            return (f"segment {sid}", f"only {done} of its {p['check_points']} check points "
                    "are recorded")
    return None
