"""Time series of a run: what ``drake-skin simulate`` writes besides the summary.

**Sampling.**  :class:`TimeSeriesRecorder` samples the logged ports at every
control tick, the instants the outcome monitors sample, so every peak in
``summary.json`` (``metrics.contact.peak_pressure``, ...) is a sample of the
series.  A run of at most :data:`MAX_ROWS` ticks keeps every tick.  A longer
run keeps, per interval of ``m`` ticks (:func:`interval_ticks`: 5, 10, 20,
50, ... ticks, the fewest that fit), each column's minimum and maximum in the
order they occurred, as two rows timed at the interval's first and last tick:
every peak and every short tap stays in the file, displaced by less than one
interval (a monotonic column's rows are its samples at those two ticks).
The last row is always the final instant: the state the run ends in.  A 30 s
run at a 1 ms tick keeps 10 ms intervals: 6,001 rows.

**Files** (:func:`write_time_series`):

- ``timeseries.csv``: a header row of column names, then one row per sample
  (``pandas.read_csv`` or ``numpy.genfromtxt(..., names=True, delimiter=",")``);
- ``timeseries.npz``: the same columns as arrays by name (``numpy.load``).

**Columns** (segments by id in layout order, joints in ``ROBOT_JOINTS`` order;
a column is there when its port was logged):

- ``time`` [s];
- ``pressure.<id>`` [N]: the mapped pressure (``skin.contacts``);
- ``active.<id>``: 1 while the mapper reports the segment in contact;
- ``motion.<id>``: 1 while its contact passes the motion hold-back
  (``skin.motion_contacts``): 0 during a press shorter than the alphabet's
  pulse length, so a tap that is active but never passes moved nothing;
- ``mode.<id>``: its :class:`~drake_skin.signals.Mode` value (0 OFF, 1 PUSH, ...);
- ``wrench.<link>.<Mx|My|Mz|Fx|Fy|Fz>`` [N m | N]: the skin's motion wrench on
  each skin link (``skin.link_wrenches``, link frame, about its control point);
- ``tau.<joint>`` [N m | N]: the superimposed J^T generalized forces;
- ``q.<joint>`` [rad | m], ``v.<joint>`` [rad/s | m/s]: the measured state;
- ``cmd.q_d.<arm joint>`` [rad], ``cmd.v_d.<arm joint>`` [rad/s]: the arm
  command; ``cmd.base.v`` [m/s], ``cmd.base.omega`` [rad/s]: the base twist;
  ``cmd.gripper.opening`` [m]: the gripper command.

**Plots** (:func:`plot_time_series`, matplotlib's Agg canvas, built by
:func:`time_series_figures`): ``pressures.png`` (each touched segment, labelled
with its id and link; the overall peak marked), ``joint_positions.png`` (q - q0
by group: arm [rad], base x/y [m], base yaw [rad], gripper [m]),
``joint_torques.png`` (by group, or why there is none: :func:`torque_note`) and
``commands.png`` (arm, base and gripper commands); the pressure and command
plots mark the mode changes, phases, behaviours and autonomy events of the
summary's ``mode_events`` and ``autonomy_events`` (:func:`event_marks`).
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiagramBuilder,
    DiscreteValues,
    LeafSystem,
    OutputPort,
)
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, VectorLogSink

from drake_skin.jit import kernel
from drake_skin.signals import (
    ARM_JOINTS,
    BASE_JOINTS,
    FINGER_JOINTS,
    PORT_ARM_DESIRED_STATE,
    PORT_BASE_TWIST,
    PORT_GRIPPER_COMMAND,
    PORT_TIME_SERIES,
    PORT_TIME_SERIES_VECTORS,
    ROBOT_JOINTS,
    LinkWrenches,
    Mode,
    SkinContacts,
)
from drake_skin.skin.layout import SkinLayout

__all__ = [
    "MAX_ROWS", "WRENCH_AXES", "TimeSeriesLogs", "TimeSeriesRecorder", "add_time_series",
    "collect_time_series", "envelope_tick", "event_marks", "interval_ticks", "plot_time_series",
    "segment_label", "time_series_figures", "torque_note", "write_time_series",
]

WRENCH_AXES = ("Mx", "My", "Mz", "Fx", "Fy", "Fz")
#: The most rows a run's time series keeps before it is reduced to interval envelopes.
MAX_ROWS = 10_000
# Modes whose force law moves the robot (drake_skin.controller.wrench_aggregator).
_MOTION_MODES = (int(Mode.PUSH), int(Mode.PULL))


# --------------------------------------------------------------------------- sampling


def interval_ticks(duration: float, tick: float, max_rows: int = MAX_ROWS) -> int:
    """Control ticks per logged interval for a run of ``duration`` seconds.

    1 (every tick) while the run has at most ``max_rows`` ticks; else the
    smallest of 5, 10, 20, 50, 100, ... whose two rows per interval, plus the
    final instant, fit in ``max_rows``.
    """
    if not (tick > 0 and duration >= 0 and max_rows >= 5):
        raise ValueError(f"interval_ticks: need tick > 0, duration >= 0, max_rows >= 5; got "
                         f"tick {tick}, duration {duration}, max_rows {max_rows}")
    ticks = math.floor(duration / tick + 1e-9) + 1
    if ticks <= max_rows:
        return 1
    scale = 1
    while True:
        for m in (5 * scale, 10 * scale, 20 * scale):
            if 2 * (math.ceil(ticks / m) + 1) + 1 <= max_rows:
                return m
        scale *= 10


def _interval_of(t: float, interval: float) -> int:
    """The index k of the interval [k T, (k + 1) T) holding t, with the products
    ``k * T`` that Drake computes for a periodic event of period T: the sink that
    publishes every T sees interval k complete at (k + 1) T."""
    k = math.floor(t / interval)
    if (k + 1) * interval <= t:
        k += 1
    elif k * interval > t:
        k -= 1
    return k


@dataclass(frozen=True)
class _Channel:
    """One logged abstract input port: its name, model value, columns and how its
    value fills them (``fill(value, row_slice)``)."""

    name: str
    model: AbstractValue
    columns: tuple[str, ...]
    fill: Callable[[object, np.ndarray], None]


@kernel
def envelope_tick(state: np.ndarray, x: np.ndarray, t: float, k: int) -> None:
    """One sample ``x`` at time ``t`` of interval ``k`` into a
    :class:`TimeSeriesRecorder` state, in place: a new interval starts at ``x``;
    the same one keeps each column's min and max and the times they occurred."""
    n = x.shape[0]
    lo, hi, t_lo, t_hi = 3, 3 + n, 3 + 2 * n, 3 + 3 * n
    if k != state[0]:
        state[0], state[1], state[2] = k, t, t
        for i in range(n):
            state[lo + i], state[hi + i], state[t_lo + i], state[t_hi + i] = x[i], x[i], t, t
        return
    state[2] = t
    for i in range(n):
        if x[i] < state[lo + i]:
            state[lo + i], state[t_lo + i] = x[i], t
        if x[i] > state[hi + i]:
            state[hi + i], state[t_hi + i] = x[i], t


class TimeSeriesRecorder(LeafSystem):
    """Samples its inputs every control tick; keeps the current interval's envelope.

    .. code-block:: text

                                 ┌────────────────────┐
      <one abstract input per ──►│                    │
       logged abstract port>     │ TimeSeriesRecorder ├──► time_series.interval
      time_series.vectors ──────►│                    │
                                 └────────────────────┘

    ``time_series.vectors``: the logged vector ports, concatenated (one
    Multiplexer: one read per tick); its columns are ``vector_columns``.

    State (discrete, updated every ``period`` from t = 0), over the C
    ``columns``: when an interval is one tick ``[index, time, sample (C)]``,
    which is also the output; else ``[interval index, first tick time, last
    tick time, min (C), max (C), time of min (C), time of max (C)]``
    (:func:`envelope_tick`) and the output ``[index, first time, last time,
    first extreme (C), second extreme (C)]``: each column's min and max in the
    order they occurred.  Either output is a function of the state only;
    :meth:`rows` unpacks logged outputs.
    """

    def __init__(self, channels: Sequence[_Channel], vector_columns: Sequence[str], *,
                 period: float, ticks: int = 1):
        super().__init__()
        self._channels = tuple(channels)
        self.columns: tuple[str, ...] = (
            *(c for ch in self._channels for c in ch.columns), *vector_columns)
        self.period, self.ticks = float(period), int(ticks)
        self.interval = self.period * self.ticks
        n = len(self.columns)
        self._readers, start = [], 0  # (port, fill, its slice of a row)
        for ch in self._channels:
            port = self.DeclareAbstractInputPort(ch.name, ch.model)
            self._readers.append((port, ch.fill, slice(start, start + len(ch.columns))))
            start += len(ch.columns)
        self._vector_slice = slice(start, n)
        self.vectors_input = (self.DeclareVectorInputPort(PORT_TIME_SERIES_VECTORS,
                                                          len(vector_columns))
                              if vector_columns else None)
        initial = np.zeros(2 + n if self.ticks == 1 else 3 + 4 * n)
        initial[0] = -1.0  # no interval yet
        self._state_index = self.DeclareDiscreteState(initial)
        if self.ticks == 1:  # the state is the output: copied in C++, no Python per tick
            self.interval_output = self.DeclareStateOutputPort(PORT_TIME_SERIES,
                                                               self._state_index)
        else:
            self.interval_output = self.DeclareVectorOutputPort(
                PORT_TIME_SERIES, 3 + 2 * n, self._calc_interval,
                prerequisites_of_calc={self.discrete_state_ticket(self._state_index)})
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._on_tick)

    def sample(self, context: Context, out: np.ndarray | None = None) -> np.ndarray:
        """The logged ports' values now, as one row over ``columns`` (into ``out``)."""
        x = np.empty(len(self.columns)) if out is None else out
        for port, fill, part in self._readers:
            fill(port.Eval(context), x[part])
        if self.vectors_input is not None:
            x[self._vector_slice] = self.vectors_input.Eval(context)
        return x

    def _on_tick(self, context: Context, discrete_state: DiscreteValues) -> None:
        t = context.get_time()
        state = discrete_state.get_mutable_vector(self._state_index).get_mutable_value()
        k = _interval_of(t, self.interval)
        if self.ticks == 1:
            state[0], state[1] = k, t
            self.sample(context, state[2:])
        else:
            envelope_tick(state, self.sample(context), t, k)

    def _calc_interval(self, context: Context, output: BasicVector) -> None:
        n = len(self.columns)
        s = context.get_discrete_state(self._state_index).get_value()
        lo, hi, t_lo, t_hi = (s[3 + i * n:3 + (i + 1) * n] for i in range(4))
        low_first = t_lo <= t_hi
        output.SetFromVector(np.concatenate([s[:3], np.where(low_first, lo, hi),
                                             np.where(low_first, hi, lo)]))

    def rows(self, logged: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(interval index, time, values)`` of logged outputs (one per column of
        ``logged``), one row per sample, in time order; empty intervals left out."""
        logged = logged[:, logged[0] >= 0]
        n = len(self.columns)
        if self.ticks == 1:
            return logged[0], logged[1], logged[2:].T
        index = np.repeat(logged[0], 2)
        time = logged[1:3].T.reshape(-1)
        values = np.stack([logged[3:3 + n].T, logged[3 + n:].T], axis=1).reshape(-1, n)
        return index, time, values


@dataclass
class TimeSeriesLogs:
    """A run's time-series recorder and the sink that logs its intervals."""

    recorder: TimeSeriesRecorder
    sink: VectorLogSink

    @property
    def columns(self) -> tuple[str, ...]:
        return self.recorder.columns


def _fill_contacts(c: SkinContacts, out: np.ndarray) -> None:
    n = len(c.pressure)
    out[:n] = c.pressure
    out[n:] = c.active


def _fill_motion(c: SkinContacts, out: np.ndarray) -> None:
    out[:] = c.active


def _wrench_fill(names: tuple[str, ...]) -> Callable[[LinkWrenches, np.ndarray], None]:
    index = {name: i for i, name in enumerate(names)}

    def fill(w: LinkWrenches, out: np.ndarray) -> None:
        rows = out.reshape(len(names), 6)
        if w.body_names == names:
            rows[:] = w.wrench
            return
        rows[:] = 0.0
        for k, name in enumerate(w.body_names):  # a source over other links: by name
            if name in index:
                rows[index[name]] = w.wrench[k]

    return fill


def _command_columns(name: str, size: int) -> tuple[str, ...]:
    if name == PORT_ARM_DESIRED_STATE:
        return tuple([f"cmd.q_d.{j}" for j in ARM_JOINTS] + [f"cmd.v_d.{j}" for j in ARM_JOINTS])
    if name == PORT_BASE_TWIST:
        return ("cmd.base.v", "cmd.base.omega")
    if name == PORT_GRIPPER_COMMAND:
        return ("cmd.gripper.opening",)
    return tuple(f"cmd.{name}.{k}" for k in range(size))


def add_time_series(builder: DiagramBuilder, *, layout: SkinLayout, period: float,
                    duration: float, max_rows: int = MAX_ROWS,
                    contacts: OutputPort | None = None,
                    motion_contacts: OutputPort | None = None,
                    modes: OutputPort | None = None,
                    link_wrenches: OutputPort | None = None,
                    joint_torques: OutputPort | None = None,
                    robot_state: OutputPort | None = None,
                    commands: Iterable[OutputPort] = ()) -> TimeSeriesLogs:
    """Adds a :class:`TimeSeriesRecorder` of the given ports, sampled every ``period``
    (the control tick), and the sink that logs it, sized for a run of ``duration``
    seconds (:func:`interval_ticks`); columns as in the module docstring."""
    ids = [int(i) for i in layout.ids]
    names = tuple(layout.link_names)
    contacts_model = AbstractValue.Make(SkinContacts.zeros(len(ids)))
    abstract = [
        (contacts, contacts_model, [f"pressure.{i}" for i in ids] + [f"active.{i}" for i in ids],
         _fill_contacts),
        (motion_contacts, contacts_model, [f"motion.{i}" for i in ids], _fill_motion),
        (link_wrenches, AbstractValue.Make(LinkWrenches.zeros(names)),
         [f"wrench.{link}.{axis}" for link in names for axis in WRENCH_AXES],
         _wrench_fill(names)),
    ]
    vectors = [(modes, [f"mode.{i}" for i in ids]),
               (joint_torques, [f"tau.{j}" for j in ROBOT_JOINTS]),
               (robot_state, [f"q.{j}" for j in ROBOT_JOINTS] + [f"v.{j}" for j in ROBOT_JOINTS])]
    vectors += [(port, _command_columns(port.get_name(), port.size())) for port in commands]
    vectors = [(port, tuple(columns)) for port, columns in vectors if port is not None]
    for port, columns in vectors:
        if port.size() != len(columns):
            raise ValueError(f"time series: port {port.get_name()} has {port.size()} entries, "
                             f"expected {len(columns)}")
    channels = [(port, _Channel(port.get_name(), model, tuple(columns), fill))
                for port, model, columns, fill in abstract if port is not None]
    recorder = builder.AddNamedSystem("time_series", TimeSeriesRecorder(
        [ch for _, ch in channels], [c for _, columns in vectors for c in columns],
        period=period, ticks=interval_ticks(duration, period, max_rows)))
    for port, ch in channels:
        builder.Connect(port, recorder.GetInputPort(ch.name))
    if vectors:
        mux = builder.AddNamedSystem("time_series_vectors",
                                     Multiplexer([port.size() for port, _ in vectors]))
        for k, (port, _) in enumerate(vectors):
            builder.Connect(port, mux.get_input_port(k))
        builder.Connect(mux.get_output_port(0), recorder.vectors_input)
    sink = LogVectorOutput(recorder.interval_output, builder, publish_period=recorder.interval)
    sink.set_name("time_series_log")
    return TimeSeriesLogs(recorder=recorder, sink=sink)


def collect_time_series(logs: TimeSeriesLogs, root_context: Context) -> dict[str, np.ndarray]:
    """The samples by column name, plus ``time``: the logged intervals, the one in
    progress and the final instant (the ports' values at ``root_context``'s time)."""
    recorder = logs.recorder
    logged = logs.sink.FindLog(root_context).data()
    own = recorder.GetMyContextFromRoot(root_context)
    current = recorder.interval_output.Eval(own)[:, None]
    index, time, values = recorder.rows(logged)
    if current[0, 0] >= 0 and (len(index) == 0 or current[0, 0] > index[-1]):
        _, t, v = recorder.rows(current)
        time, values = np.concatenate([time, t]), np.concatenate([values, v])
    t_end = own.get_time()
    if len(time) == 0 or t_end > time[-1]:
        time = np.append(time, t_end)
        values = np.concatenate([values, recorder.sample(own)[None, :]])
    return {"time": time, **{c: values[:, k] for k, c in enumerate(recorder.columns)}}


def write_time_series(series: dict[str, np.ndarray], out_dir: str | Path) -> list[Path]:
    """Writes ``timeseries.csv`` and ``timeseries.npz``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = list(series)
    table = np.column_stack([series[k] for k in names]) if names else np.zeros((0, 0))
    csv = out / "timeseries.csv"
    np.savetxt(csv, table, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
    npz = out / "timeseries.npz"
    np.savez_compressed(npz, **series)
    return [csv, npz]


# --------------------------------------------------------------------------- plots


def segment_label(layout: SkinLayout, segment: int) -> str:
    """``"24 (arm_link3)"``: a segment's id and the link it sits on."""
    return f"{segment} ({layout.links[layout.index_of_id(segment)]})"


def _touched(series: dict[str, np.ndarray], layout: SkinLayout) -> list[int]:
    """Ids of the segments that read a pressure or were active, by first touch."""
    found = []
    for i in (int(i) for i in layout.ids):
        on = _touch_mask(series, i)
        if on is not None and on.any():
            found.append((int(np.argmax(on)), i))
    return [i for _, i in sorted(found)]


def _touch_mask(series: dict[str, np.ndarray], segment: int) -> np.ndarray | None:
    pressure, active = series.get(f"pressure.{segment}"), series.get(f"active.{segment}")
    if pressure is None and active is None:
        return None
    on = np.zeros(len(series["time"]), bool)
    for column in (pressure, active):
        if column is not None:
            on |= column > 0
    return on


def _mode_names(values: np.ndarray) -> list[str]:
    names = []
    for v in sorted({int(v) for v in values if np.isfinite(v)}):
        try:
            names.append(Mode(v).name)
        except ValueError:
            names.append(str(v))
    return names


def torque_note(series: dict[str, np.ndarray], layout: SkinLayout) -> str | None:
    """Why no joint torque was commanded, from the series; None when one was.

    Per touched segment: its presses never passed the motion hold-back
    (``motion.<id>`` stayed 0: taps), and/or it was only in modes without a
    force law (``mode.<id>`` not PUSH or PULL) while it passed (or, if it never
    did, while it was touched); else its force law gave no wrench.
    """
    tau = [k for k in series if k.startswith("tau.")]
    if any(np.any(series[k] != 0) for k in tau):
        return None
    touched = _touched(series, layout)
    if not touched:
        return "No joint torque was commanded: no segment was touched."
    lines = []
    for i in touched:
        on = _touch_mask(series, i)
        why = []
        motion = series.get(f"motion.{i}")
        if motion is not None and not np.any(motion[on] > 0):
            why.append("its presses were held back by the tactile alphabet "
                       "(none outlasted the pulse length)")
        elif motion is not None:
            on = on & (motion > 0)
        mode = series.get(f"mode.{i}")
        if mode is not None and not np.isin(mode[on], _MOTION_MODES).any():
            names = _mode_names(mode[on])
            why.append(f"it was in mode {', '.join(names)}, which has no force law")
        if not why:
            why.append("its force law gave no wrench")
        lines.append(f"segment {segment_label(layout, i)} was touched, but no torque was "
                     f"commanded: {' and '.join(why)}")
    return "\n".join(lines)


#: Mode-event kinds marked on the plots (symbols and rejections are not: a symbol
#: shows as the mode change it causes).
MARKED_MODE_EVENTS = ("mode", "phase", "behaviour", "command")


def event_marks(mode_events: Sequence[dict] = (),
                autonomy_events: Sequence[dict] = ()) -> list[tuple[float, str]]:
    """``(time, label)`` of the events to mark, in time order, from the summary's
    ``mode_events`` (kinds :data:`MARKED_MODE_EVENTS`) and ``autonomy_events``
    (every kind): ``"mode 24: OFF -> PUSH (alphabet:double_tap_short)"``."""
    marks = []
    for source, events in (("", mode_events), ("autonomy ", autonomy_events)):
        for e in events:
            if not source and e["kind"] not in MARKED_MODE_EVENTS:
                continue
            segments = list(e.get("segments", ()))
            where = ""
            if segments:
                where = " " + ",".join(map(str, segments[:4])) + ("..." if len(segments) > 4
                                                                  else "")
            detail = f": {e['detail']}" if e.get("detail") else ""
            marks.append((float(e["time"]), f"{source}{e['kind']}{where}{detail}"))
    return sorted(marks, key=lambda m: m[0])


_STYLES = ("-", "--", "-.", ":")
_WIDTH = 11.0  # [in] figure width
_ROW, _SINGLE_ROW = 2.3, 3.4  # [in] height of a subplot in a stack, of a lone one
_MAX_MARKS = 24  # events listed under a plot; the rest are counted


def _style(k: int) -> dict:
    """The k-th line of an axes: a distinct colour (tab10) and line style."""
    return {"color": f"C{k % 10}", "linestyle": _STYLES[k % len(_STYLES)], "linewidth": 1.3}


def _legend(ax, **kw) -> None:
    """The axes' legend outside it, on the right."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False,
                  borderaxespad=0.0, **kw)


def _group_marks(marks: list[tuple[float, str]], span: float) -> list[tuple[float, list[str]]]:
    """Marks closer than 0.5 % of the time span in one group (one line, one number)."""
    groups: list[tuple[float, list[str]]] = []
    for t, label in marks:
        if groups and t - groups[-1][0] <= 0.005 * span:
            groups[-1][1].append(label)
        else:
            groups.append((t, [label]))
    return groups


def _figure(rows: int, marks: list[tuple[float, str]], span: float, *, title: str):
    """``rows`` stacked axes sharing the time axis, the marks drawn on each as
    vertical lines numbered on the top one, and below them the numbered key."""
    from matplotlib.figure import Figure

    groups = _group_marks(marks, span)
    lines = []
    for k, (t, labels) in enumerate(groups, 1):
        lines += [f"{k:>2}  t = {t:7.3f} s  {labels[0]}"]
        lines += [f"{'':>2}  {'':13}  {label}" for label in labels[1:]]
    if len(lines) > _MAX_MARKS:
        lines = [*lines[:_MAX_MARKS - 1], f"... and {len(lines) - _MAX_MARKS + 1} more events "
                 "in summary.json"]
    key = 0.15 * len(lines) + 0.25 if lines else 0.0
    row = _ROW if rows > 1 else _SINGLE_ROW
    fig = Figure(figsize=(_WIDTH, row * rows + key + 0.5), dpi=100, layout="constrained")
    grid = fig.add_gridspec(rows + bool(lines), 1,
                            height_ratios=[row] * rows + ([key] if lines else []))
    axes = [fig.add_subplot(grid[0])]
    axes += [fig.add_subplot(grid[r], sharex=axes[0]) for r in range(1, rows)]
    for ax in axes:
        ax.grid(alpha=0.3)
        for t, _ in groups:
            ax.axvline(t, color="0.5", linewidth=0.8, linestyle=(0, (4, 3)), zorder=0,
                       gid="event")
    for ax in axes[:-1]:
        ax.tick_params(labelbottom=False)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title)
    for k, (t, _) in enumerate(groups, 1):
        axes[0].annotate(str(k), (t, 1.0), xycoords=("data", "axes fraction"), xytext=(0, 2),
                         textcoords="offset points", ha="center", va="bottom", fontsize=7,
                         color="0.3")
    if lines:
        ax_key = fig.add_subplot(grid[rows])
        ax_key.axis("off")
        ax_key.text(0.0, 1.0, "\n".join(lines), va="top", ha="left", fontsize=7,
                    family="monospace", transform=ax_key.transAxes)
    return fig, axes


def _at_least(ax, half_span: float) -> None:
    """Widens the y range to at least +-``half_span`` around its middle, so that
    numerical noise reads as the flat line it is."""
    lo, hi = ax.get_ylim()
    if hi - lo < 2 * half_span:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - half_span, mid + half_span)


def _span(series) -> float:
    t = series["time"]
    return float(t[-1] - t[0]) if len(t) else 0.0


def _pressure_figure(series, layout, marks):
    t = series["time"]
    fig, (ax,) = _figure(1, marks, _span(series),
                         title="Mapped pressure of the touched segments")
    best = None
    for k, i in enumerate(_touched(series, layout)):
        p = series[f"pressure.{i}"]
        ax.plot(t, p, label=f"{segment_label(layout, i)}: peak {np.max(p):.2f} N",
                **_style(k))
        j = int(np.argmax(p))
        if best is None or p[j] > best[0]:
            best = (p[j], t[j])
    ax.set_ylabel("p [N]")
    if best is None:
        ax.text(0.5, 0.5, "no segment was touched", transform=ax.transAxes, ha="center")
    else:
        p, when = best
        ax.plot([when], [p], "v", color="k", markersize=6)
        right = when < 0.5 * (t[0] + t[-1])
        ax.annotate(f"peak {p:.2f} N at {when:.3f} s", (when, p), xytext=(
            6 if right else -6, 4), textcoords="offset points", ha="left" if right else "right",
            va="bottom", fontsize=8)
        ax.set_ylim(bottom=min(0.0, ax.get_ylim()[0]), top=1.15 * p)
    _legend(ax, title="segment (link)", title_fontsize=8)
    return fig


# Joint groups of the position and torque plots: (name, joints, unit of q, of tau,
# the smallest half range of the q - q0 axis, of the tau axis).
_GROUPS = (
    ("arm", ARM_JOINTS, "rad", "N m", 0.01, 0.1),
    ("base x, y", BASE_JOINTS[:2], "m", "N", 0.001, 0.1),
    ("base yaw", BASE_JOINTS[2:], "rad", "N m", 0.01, 0.1),
    ("gripper", FINGER_JOINTS, "m", "N", 0.001, 0.1),
)


def _positions_figure(series, marks):
    t = series["time"]
    groups = [g for g in _GROUPS if all(f"q.{j}" in series for j in g[1])]
    fig, axes = _figure(len(groups), marks, _span(series),
                        title="Measured joint motion q - q0 (q0: the position at t = 0)")
    for ax, (name, joints, unit, _, half, _) in zip(axes, groups, strict=True):
        for k, j in enumerate(joints):
            q = series[f"q.{j}"]
            q0 = round(float(q[0]), 3) + 0.0  # no "-0.000"
            ax.plot(t, q - q[0], label=f"{j}  q0 = {q0:+.3f} {unit}", **_style(k))
        ax.set_ylabel(f"{name}\nq - q0 [{unit}]")
        _at_least(ax, half)
        _legend(ax)
    return fig


def _torques_figure(series, layout, marks):
    t = series["time"]
    title = "Superimposed J^T joint torques of the skin"
    note = torque_note(series, layout)
    if note is not None:
        fig, (ax,) = _figure(1, marks, _span(series), title=title)
        ax.set_yticks([])
        ax.set_xlim(t[0], t[-1])
        text = "\n".join(textwrap.fill(line, 110) for line in note.splitlines())
        ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", fontsize=9,
                linespacing=1.4, in_layout=False)
        return fig
    groups = [g for g in _GROUPS if any(np.any(series.get(f"tau.{j}", 0.0) != 0) for j in g[1])]
    fig, axes = _figure(len(groups), marks, _span(series), title=title)
    for ax, (name, joints, _, unit, _, half) in zip(axes, groups, strict=True):
        for k, j in enumerate(joints):
            ax.plot(t, series[f"tau.{j}"], label=j, **_style(k))
        ax.set_ylabel(f"{name}\ntau [{unit}]")
        _at_least(ax, half)
        _legend(ax)
    return fig


# Rows of the command plot: (name, [(column, label)], unit, the smallest half range).
_COMMAND_ROWS = (
    ("arm v_d", tuple((f"cmd.v_d.{j}", j) for j in ARM_JOINTS), "rad/s", 0.01),
    ("base v", (("cmd.base.v", "v"),), "m/s", 0.001),
    ("base omega", (("cmd.base.omega", "omega"),), "rad/s", 0.01),
    ("gripper opening", (("cmd.gripper.opening", "opening"),), "m", 0.001),
)


def _commands_figure(series, marks):
    t = series["time"]
    rows = [r for r in _COMMAND_ROWS if all(c in series for c, _ in r[1])]
    fig, axes = _figure(len(rows), marks, _span(series), title="Commands to the robot")
    for ax, (name, columns, unit, half) in zip(axes, rows, strict=True):
        for k, (column, label) in enumerate(columns):
            ax.plot(t, series[column], label=label, **_style(k))
        ax.set_ylabel(f"{name}\n[{unit}]")
        values = np.concatenate([series[c] for c, _ in columns])
        if np.all(values == values[0]):
            ax.text(0.01, 0.92, f"constant {values[0]:g} {unit}", transform=ax.transAxes,
                    fontsize=8, va="top", color="0.3")
        _at_least(ax, half)
        if len(columns) > 1:
            _legend(ax)
    return fig


def time_series_figures(series: dict[str, np.ndarray], *, layout: SkinLayout,
                        mode_events: Sequence[dict] = (),
                        autonomy_events: Sequence[dict] = ()) -> dict:
    """The plots of a run's series as matplotlib Figures, by file stem (``pressures``,
    ``joint_positions``, ``joint_torques``, ``commands``); a plot whose columns
    are missing (or a series without samples) is left out."""
    if len(series.get("time", ())) == 0:
        return {}
    marks = event_marks(mode_events, autonomy_events)
    figures = {}
    if any(k.startswith("pressure.") for k in series):
        figures["pressures"] = _pressure_figure(series, layout, marks)
    if any(k.startswith("q.") for k in series):
        figures["joint_positions"] = _positions_figure(series, marks)
    if any(k.startswith("tau.") for k in series):
        figures["joint_torques"] = _torques_figure(series, layout, marks)
    if any(k.startswith("cmd.") for k in series):
        figures["commands"] = _commands_figure(series, marks)
    return figures


def plot_time_series(series: dict[str, np.ndarray], out_dir: str | Path, *,
                     layout: SkinLayout, mode_events: Sequence[dict] = (),
                     autonomy_events: Sequence[dict] = ()) -> list[Path]:
    """Writes the PNG plots of :func:`time_series_figures`; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, fig in time_series_figures(series, layout=layout, mode_events=mode_events,
                                         autonomy_events=autonomy_events).items():
        path = out / f"{name}.png"
        fig.savefig(path)
        written.append(path)
    return written
