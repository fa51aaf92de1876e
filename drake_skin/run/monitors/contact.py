"""The contact monitor: per-segment peak mapped pressure and peak true contact force.

:class:`ContactMonitor` and its compiled sample :func:`contact_sample` on the
monitor's state (per-segment blocks, then the overall peaks).  With the
simulated skin's truth (``sim.skin_truth``) "in contact" is the true press and
the peak force the true one; without it (``truth=False``: a hardware run)
"in contact" is the mapper's ``active`` and there is no true force.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, DiscreteValues

from drake_skin.jit import kernel
from drake_skin.run.monitors.monitor import Monitor, _float, _nan_max
from drake_skin.signals import PORT_SKIN_CONTACTS, PORT_SKIN_TRUTH, SkinContacts
from drake_skin.skin.layout import SkinLayout
from drake_skin.station.sim_skin import SkinTruth

__all__ = ["ContactMonitor", "contact_sample"]

# Layout of ContactMonitor's state: per-segment blocks of N, then the peaks.
_PEAK_P, _PEAK_F, _SAMPLES, _FIRST, _LAST = range(5)
_NUM_BLOCKS = 5
_T_PF, _PF, _SEG_PF, _T_PP, _PP, _SEG_PP = range(6)


@kernel
def _argmax(x: np.ndarray) -> int:
    """``np.argmax`` (the first maximum; the first NaN if any)."""
    best = 0
    for i in range(x.shape[0]):
        if x[i] != x[i]:
            return i
        if x[i] > x[best]:
            best = i
    return best


@kernel
def contact_sample(x: np.ndarray, n: int, t: float, force: np.ndarray, pressed: np.ndarray,
                   pressure: np.ndarray, active: np.ndarray) -> bool:
    """One :class:`ContactMonitor` sample on its state ``x``, in place.

    ``pressed`` says which segments are in contact (the true press, or the
    mapper's ``active`` without the truth), ``force`` the true forces (zeros
    without the truth).  Nothing happens (returns False) when no segment is
    pressed and none is active (mapped); otherwise the per-segment peaks, the
    samples in contact, first and last contact times and the overall peaks are
    updated.
    """
    any_pressed = False
    for i in range(n):
        if pressed[i] or active[i]:
            any_pressed = True
            break
    if not any_pressed:
        return False
    peak_p, peak_f = _PEAK_P * n, _PEAK_F * n
    samples, first, last = _SAMPLES * n, _FIRST * n, _LAST * n
    for i in range(n):
        x[peak_p + i] = _nan_max(x[peak_p + i], pressure[i])
        x[peak_f + i] = _nan_max(x[peak_f + i], force[i])
        if pressed[i]:
            x[samples + i] += 1.0
            if x[first + i] > t:
                x[first + i] = t
            x[last + i] = t
    peaks = _NUM_BLOCKS * n
    i = _argmax(force)
    if force[i] > x[peaks + _PF]:
        x[peaks + _T_PF], x[peaks + _PF], x[peaks + _SEG_PF] = t, force[i], i
    j = _argmax(pressure)
    if pressure[j] > x[peaks + _PP]:
        x[peaks + _T_PP], x[peaks + _PP], x[peaks + _SEG_PP] = t, pressure[j], j
    return True


class ContactMonitor(Monitor):
    """Per-segment peak pressure (mapped) and peak contact force (true).

    .. code-block:: text

                        ┌────────────────┐
      sim.skin_truth ──►│ ContactMonitor │   (sim.skin_truth only with truth=True)
      skin.contacts ───►│  (state only)  │
                        └────────────────┘

    State (discrete, updated every ``period``): per segment the peak mapped
    pressure, the peak true force, the samples in contact, the first and last
    contact times; then the time, value and segment index of the overall peak
    force and pressure.

    ``truth`` (default): a segment is in contact while its true force is above
    the sim skin's press threshold (``sim.skin_truth``), and the true force's
    peaks are kept.  ``truth=False`` (a run without the simulated skin, e.g. on
    the hardware station): a segment is in contact while the mapper reports it
    ``active`` (``skin.contacts``), and the metrics have no
    ``peak_contact_force``: the force on the skin is not measured there (the
    mapped pressure, ``peak_pressure``, is the skin's estimate of it, in N).
    """

    def __init__(self, layout: SkinLayout, *, period: float = 1e-3, truth: bool = True):
        super().__init__()
        self.layout = layout
        self.period = float(period)
        #: Whether "in contact" and the peak force come from the simulated skin's truth.
        self.truth = bool(truth)
        self._n = n = layout.num_segments
        initial = np.zeros(_NUM_BLOCKS * n + 6)
        initial[_FIRST * n:(_FIRST + 1) * n] = np.inf
        initial[_LAST * n:(_LAST + 1) * n] = -np.inf
        initial[_NUM_BLOCKS * n + _SEG_PF] = -1
        initial[_NUM_BLOCKS * n + _SEG_PP] = -1
        self.truth_input = None
        if self.truth:
            self.truth_input = self.DeclareAbstractInputPort(
                PORT_SKIN_TRUTH, AbstractValue.Make(SkinTruth(
                    np.zeros(n, bool), np.zeros(n), np.zeros((n, 3)), np.zeros((n, 2)))))
        self.contacts_input = self.DeclareAbstractInputPort(
            PORT_SKIN_CONTACTS, AbstractValue.Make(SkinContacts.zeros(n)))
        self._no_force = np.zeros(n)  # the force without the truth: none measured
        self._initial = initial
        self._state_index = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._on_sample)

    def _on_sample(self, context: Context, discrete_state: DiscreteValues) -> None:
        contacts: SkinContacts = self.contacts_input.Eval(context)
        if self.truth_input is not None:
            truth: SkinTruth = self.truth_input.Eval(context)
            force, pressed = truth.force, truth.pressed
        else:
            force, pressed = self._no_force, contacts.active
        # The state starts as the current one: unchanged when nothing touches.
        contact_sample(discrete_state.get_mutable_value(self._state_index), self._n,
                       context.get_time(), force, pressed, contacts.pressure, contacts.active)

    def metrics(self, context: Context) -> dict:
        """``{segments: {id: {...}}, peak_contact_force: {...}, peak_pressure: {...}}``.

        Only segments that were ever touched or read a pressure are listed.
        Without the truth there is no ``peak_contact_force`` (class docstring).
        """
        n = self._n
        x = self._state(context)
        blocks = x[:_NUM_BLOCKS * n].reshape(_NUM_BLOCKS, n)
        peaks = x[_NUM_BLOCKS * n:]
        ids = self.layout.ids
        segments = {}
        for i in np.flatnonzero((blocks[_PEAK_P] > 0) | (blocks[_PEAK_F] > 0)):
            segment = {"link": self.layout.links[i],
                       "peak_pressure": float(blocks[_PEAK_P, i])}
            if self.truth:
                segment["peak_contact_force"] = float(blocks[_PEAK_F, i])
            segment.update({
                "contact_time_s": float(blocks[_SAMPLES, i] * self.period),
                "first_contact_s": _float(blocks[_FIRST, i]),
                "last_contact_s": _float(blocks[_LAST, i]),
            })
            segments[str(int(ids[i]))] = segment

        def peak(t_index: int, v_index: int, s_index: int) -> dict:
            s = int(peaks[s_index])
            return {"segment": int(ids[s]) if s >= 0 else None,
                    "time_s": float(peaks[t_index]) if s >= 0 else None,
                    "value": float(peaks[v_index])}

        out = {"segments": segments}
        if self.truth:
            out["peak_contact_force"] = peak(_T_PF, _PF, _SEG_PF)
        out["peak_pressure"] = peak(_T_PP, _PP, _SEG_PP)
        return out
