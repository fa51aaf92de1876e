"""Outcome monitors: LeafSystems that accumulate a run's metrics for ``summary.json``.

Each monitor samples its inputs with a periodic discrete update (every
``period``, by default the control period), keeps what it learns in its
discrete state, and answers ``metrics(context) -> dict`` (JSON-able) at the end
of the run.  ``build_diagram`` wires them into ``BuiltDiagram.monitors``:

==================  ================================  =====================================
name                monitor                           inputs
==================  ================================  =====================================
``contact``         :class:`ContactMonitor`           ``sim.skin_truth``, ``skin.contacts``
``joint_limits``    :class:`JointLimitMonitor`        ``robot.state_measured``
``base``            :class:`BaseMotionMonitor`        ``robot.state_measured``
``counters``        :class:`CounterMonitor`           ``skin.diagnostics``,
                                                      ``controller.status``
``segment_motion``  :class:`SegmentMotionMonitor`     ``sim.body_poses``, ``sim.skin_truth``
==================  ================================  =====================================

What they measure:

- **contact**: per segment the peak mapped pressure (``skin.contacts``) and the
  peak true normal force (``sim.skin_truth``), the time in contact, the first
  and last contact times; the overall peaks (time, segment, value).
- **joint_limits**: per robot joint the range of q seen, the smallest distance
  to a limit, the peak |v|; the number of samples with any q outside its limits
  by more than ``position_tolerance`` (must be 0) and with any |v| above
  ``(1 + velocity_tolerance)`` times the plant's velocity limit.
- **base**: the platform's displacement and heading change, the peak lateral
  slip speed ``|−ẋ sin θ + ẏ cos θ|`` (the differential drive's constraint),
  the peak forward speed and turn rate.
- **counters**: the mapper's fault totals by kind and the controller's
  saturation counters.  Both are cumulative upstream already, so this monitor
  has no state and no event: it reads them at the end.
- **segment_motion**: for the segments the hand script touches, the motion of
  the link's material point under the touch along the outward normal while
  the segment is in contact (true force and spot), from the world poses: a
  Push evades when this travel is negative; and the net displacement of the
  script's spot on the segment.

Cost: each sample is one compiled kernel (``contact_sample``,
``joint_limit_sample``, ``base_motion_sample``, ``segment_motion_sample``) on
the discrete state, called with the input values; measured on the push
scenario (callbacks alone, warm): contact 4 µs, joint limits 2, base 1.6,
segment motion 9.5 (of which 5 µs is reading ``sim.body_poses``, a list of
every body's pose), about 17 µs per 1 ms tick together.  They sample every
control period because their metrics need every sample (peaks, sample
counts, path length, per-step normal velocities).  The counters monitor costs
nothing until ``metrics`` is called.

Pure functions carry the arithmetic and are tested directly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, DiscreteValues, LeafSystem

from drake_skin.can_frames import FaultKind
from drake_skin.controller import NUM_STATUS, Status
from drake_skin.jit import kernel
from drake_skin.segment_mapper import PORT_SKIN_DIAGNOSTICS, SkinDiagnostics
from drake_skin.segments import contact_points
from drake_skin.signals import (
    NUM_ROBOT_DOFS,
    PORT_CONTROLLER_STATUS,
    PORT_ROBOT_STATE,
    PORT_SKIN_CONTACTS,
    ROBOT_JOINTS,
    SkinContacts,
)
from drake_skin.sim_skin import SkinTruth
from drake_skin.skin_layout import SkinLayout

PORT_SKIN_TRUTH = "sim.skin_truth"
PORT_BODY_POSES = "sim.body_poses"

#: Default tolerance [rad or m] beyond a position limit that counts as a violation.
POSITION_TOLERANCE = 1e-3
#: Default relative tolerance above a velocity limit that counts as a violation.
VELOCITY_TOLERANCE = 0.05

__all__ = [
    "POSITION_TOLERANCE", "VELOCITY_TOLERANCE", "BaseMotionMonitor", "ContactMonitor",
    "CounterMonitor", "JointLimitMonitor", "Monitor", "SegmentMotionMonitor",
    "TrackedSpot", "add_monitors", "hand_spots", "lateral_slip", "limit_excess", "patch_normal",
    "robot_joint_limits",
]


# --------------------------------------------------------------------------- math


def limit_excess(x: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """How far each ``x`` lies outside ``[lower, upper]`` (0 inside)."""
    return np.maximum(np.maximum(lower - x, x - upper), 0.0)


def lateral_slip(xdot: float, ydot: float, yaw: float) -> float:
    """Sideways speed of the platform ``−ẋ sin θ + ẏ cos θ`` [m/s] (0 for a unicycle)."""
    return float(-xdot * np.sin(yaw) + ydot * np.cos(yaw))


def robot_joint_limits(plant: MultibodyPlant, instance_name: str = "robot"
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q_min, q_max, v_max) over :data:`~drake_skin.signals.ROBOT_JOINTS`."""
    instance = plant.GetModelInstanceByName(instance_name)
    joints = [plant.GetJointByName(name, instance) for name in ROBOT_JOINTS]
    q_min = np.array([j.position_lower_limits()[0] for j in joints])
    q_max = np.array([j.position_upper_limits()[0] for j in joints])
    v_max = np.array([j.velocity_upper_limits()[0] for j in joints])
    return q_min, q_max, v_max


def _float(x) -> float | None:
    """A JSON-friendly float (None for ±inf / nan)."""
    x = float(x)
    return x if np.isfinite(x) else None


@kernel
def _nan_max(a: float, b: float) -> float:
    """``np.maximum`` of two floats (NaN wins)."""
    if a != a or b != b:
        return a + b
    return a if a >= b else b


@kernel
def _nan_min(a: float, b: float) -> float:
    """``np.minimum`` of two floats (NaN wins)."""
    if a != a or b != b:
        return a + b
    return a if a <= b else b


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

    Nothing happens (returns False) when no segment is pressed (true force) and
    none is active (mapped); otherwise the per-segment peaks, the samples in
    contact, first and last contact times and the overall peaks are updated.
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


@kernel
def joint_limit_sample(x: np.ndarray, state: np.ndarray, q_min: np.ndarray, q_max: np.ndarray,
                       v_bound: np.ndarray, position_tolerance: float) -> None:
    """One :class:`JointLimitMonitor` sample of ``state`` [q; v] on its state ``x``, in place
    (:func:`limit_excess`, the violation counts, the ranges and peaks)."""
    nq = q_min.shape[0]
    seen_min, seen_max, peak_speed, peak_excess = 3, 3 + nq, 3 + 2 * nq, 3 + 3 * nq
    position_violation = False
    velocity_violation = False
    for k in range(nq):
        q = state[k]
        speed = abs(state[nq + k])
        excess = _nan_max(_nan_max(q_min[k] - q, q - q_max[k]), 0.0)
        position_violation = position_violation or excess > position_tolerance
        velocity_violation = velocity_violation or speed > v_bound[k]
        x[seen_min + k] = _nan_min(x[seen_min + k], q)
        x[seen_max + k] = _nan_max(x[seen_max + k], q)
        x[peak_speed + k] = _nan_max(x[peak_speed + k], speed)
        x[peak_excess + k] = _nan_max(x[peak_excess + k], excess)
    x[0] += 1.0
    x[1] += 1.0 if position_violation else 0.0
    x[2] += 1.0 if velocity_violation else 0.0


class Monitor(LeafSystem):
    """Base of the monitors: ``metrics(context)`` takes this system's or the root's context."""

    def metrics(self, context: Context) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def _own(self, context: Context) -> Context:
        try:
            self.ValidateContext(context)
        except RuntimeError:  # the root's context
            context = self.GetMyContextFromRoot(context)
        return context


# --------------------------------------------------------------------------- contacts

# Layout of ContactMonitor's state: per-segment blocks of N, then the peaks.
_PEAK_P, _PEAK_F, _SAMPLES, _FIRST, _LAST = range(5)
_NUM_BLOCKS = 5
_T_PF, _PF, _SEG_PF, _T_PP, _PP, _SEG_PP = range(6)


class ContactMonitor(Monitor):
    """Per-segment peak pressure (mapped) and peak contact force (true).

    .. code-block:: text

                        ┌────────────────┐
      sim.skin_truth ──►│ ContactMonitor │
      skin.contacts ───►│  (state only)  │
                        └────────────────┘

    State (discrete, updated every ``period``): per segment the peak mapped
    pressure, the peak true force, the samples in contact (true force above the
    sim skin's press threshold), the first and last contact times; then the
    time, value and segment index of the overall peak force and pressure.
    """

    def __init__(self, layout: SkinLayout, *, period: float = 1e-3):
        super().__init__()
        self.layout = layout
        self.period = float(period)
        self._n = n = layout.num_segments
        initial = np.zeros(_NUM_BLOCKS * n + 6)
        initial[_FIRST * n:(_FIRST + 1) * n] = np.inf
        initial[_LAST * n:(_LAST + 1) * n] = -np.inf
        initial[_NUM_BLOCKS * n + _SEG_PF] = -1
        initial[_NUM_BLOCKS * n + _SEG_PP] = -1
        self.truth_input = self.DeclareAbstractInputPort(
            PORT_SKIN_TRUTH, AbstractValue.Make(SkinTruth(
                np.zeros(n, bool), np.zeros(n), np.zeros((n, 3)), np.zeros((n, 2)))))
        self.contacts_input = self.DeclareAbstractInputPort(
            PORT_SKIN_CONTACTS, AbstractValue.Make(SkinContacts.zeros(n)))
        self._state_index = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._on_sample)

    def _on_sample(self, context: Context, discrete_state: DiscreteValues) -> None:
        truth: SkinTruth = self.truth_input.Eval(context)
        contacts: SkinContacts = self.contacts_input.Eval(context)
        # The state starts as the current one: unchanged when nothing touches.
        contact_sample(discrete_state.get_mutable_value(self._state_index), self._n,
                       context.get_time(), truth.force, truth.pressed, contacts.pressure,
                       contacts.active)

    def metrics(self, context: Context) -> dict:
        """``{segments: {id: {...}}, peak_contact_force: {...}, peak_pressure: {...}}``.

        Only segments that were ever touched or read a pressure are listed.
        """
        context = self._own(context)
        n = self._n
        x = context.get_discrete_state(self._state_index).value()
        blocks = x[:_NUM_BLOCKS * n].reshape(_NUM_BLOCKS, n)
        peaks = x[_NUM_BLOCKS * n:]
        ids = self.layout.ids
        segments = {}
        for i in np.flatnonzero((blocks[_PEAK_P] > 0) | (blocks[_PEAK_F] > 0)):
            segments[str(int(ids[i]))] = {
                "link": self.layout.links[i],
                "peak_pressure": float(blocks[_PEAK_P, i]),
                "peak_contact_force": float(blocks[_PEAK_F, i]),
                "contact_time_s": float(blocks[_SAMPLES, i] * self.period),
                "first_contact_s": _float(blocks[_FIRST, i]),
                "last_contact_s": _float(blocks[_LAST, i]),
            }

        def peak(t_index: int, v_index: int, s_index: int) -> dict:
            s = int(peaks[s_index])
            return {"segment": int(ids[s]) if s >= 0 else None,
                    "time_s": float(peaks[t_index]) if s >= 0 else None,
                    "value": float(peaks[v_index])}

        return {"segments": segments,
                "peak_contact_force": peak(_T_PF, _PF, _SEG_PF),
                "peak_pressure": peak(_T_PP, _PP, _SEG_PP)}


# --------------------------------------------------------------------------- joint limits

_NQ = NUM_ROBOT_DOFS


class JointLimitMonitor(Monitor):
    """Joint position and velocity limits of the robot, sampled every ``period``.

    .. code-block:: text

                              ┌───────────────────┐
      robot.state_measured ──►│ JointLimitMonitor │
                              └───────────────────┘

    A sample *violates* the position limits when any joint's q lies outside
    ``[q_min, q_max]`` by more than ``position_tolerance``, the velocity limits
    when any ``|v| > (1 + velocity_tolerance) v_max`` (the plant's limits;
    the simulated plant does not enforce them, the controller must).

    State (discrete): ``[samples, position_violations, velocity_violations,
    q_seen_min (13), q_seen_max (13), peak |v| (13), peak position excess (13)]``.
    """

    def __init__(self, q_min: np.ndarray, q_max: np.ndarray, v_max: np.ndarray, *,
                 period: float = 1e-3, position_tolerance: float = POSITION_TOLERANCE,
                 velocity_tolerance: float = VELOCITY_TOLERANCE,
                 joint_names: Sequence[str] = ROBOT_JOINTS):
        super().__init__()
        self.q_min, self.q_max, self.v_max = (np.asarray(a, float) for a in (q_min, q_max, v_max))
        self.joint_names = tuple(joint_names)
        self._nq = nq = len(self.joint_names)
        for a in (self.q_min, self.q_max, self.v_max):
            if a.shape != (nq,):
                raise ValueError(f"JointLimitMonitor: limits need shape ({nq},), got {a.shape}")
        self.position_tolerance = float(position_tolerance)
        self.velocity_tolerance = float(velocity_tolerance)
        self._v_bound = (1.0 + self.velocity_tolerance) * self.v_max
        initial = np.concatenate([np.zeros(3), np.full(nq, np.inf), np.full(nq, -np.inf),
                                  np.zeros(2 * nq)])
        self.state_input = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * nq)
        self._state_index = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(float(period), 0.0, self._on_sample)

    @classmethod
    def from_plant(cls, plant: MultibodyPlant, **kwargs) -> JointLimitMonitor:
        """Limits of the plant's ``robot`` instance over ROBOT_JOINTS."""
        return cls(*robot_joint_limits(plant), **kwargs)

    def _blocks(self, x: np.ndarray) -> np.ndarray:
        return x[3:].reshape(4, self._nq)

    def _on_sample(self, context: Context, discrete_state: DiscreteValues) -> None:
        joint_limit_sample(discrete_state.get_mutable_value(self._state_index),
                           self.state_input.Eval(context), self.q_min, self.q_max,
                           self._v_bound, self.position_tolerance)

    def metrics(self, context: Context) -> dict:
        """Violation counts and, per joint, the range seen, margin and peak speed."""
        context = self._own(context)
        x = context.get_discrete_state(self._state_index).value()
        seen_min, seen_max, peak_speed, peak_excess = self._blocks(x)
        joints = {}
        for k, name in enumerate(self.joint_names):
            sampled = np.isfinite(seen_min[k])
            margin = min(seen_min[k] - self.q_min[k], self.q_max[k] - seen_max[k])
            joints[name] = {
                "q_min_seen": _float(seen_min[k]) if sampled else None,
                "q_max_seen": _float(seen_max[k]) if sampled else None,
                "lower_limit": _float(self.q_min[k]),
                "upper_limit": _float(self.q_max[k]),
                "min_margin": _float(margin) if sampled else None,
                "peak_position_excess": float(peak_excess[k]),
                "peak_speed": float(peak_speed[k]),
                "velocity_limit": _float(self.v_max[k]),
            }
        return {"samples": int(x[0]), "position_violations": int(x[1]),
                "velocity_violations": int(x[2]),
                "position_tolerance": self.position_tolerance,
                "velocity_tolerance": self.velocity_tolerance, "joints": joints}


# --------------------------------------------------------------------------- base

# BaseMotionMonitor state.
(_B_INIT, _B_X0, _B_Y0, _B_YAW0, _B_X, _B_Y, _B_YAW, _B_DISP, _B_DYAW, _B_SLIP, _B_V, _B_W,
 _B_PATH) = range(13)


@kernel
def base_motion_sample(s: np.ndarray, state: np.ndarray, nq: int) -> None:
    """One :class:`BaseMotionMonitor` sample of ``state`` [q (nq); v (nq)] on its state
    ``s``, in place (the first sample's pose is the start pose)."""
    x, y, yaw = state[0], state[1], state[2]
    xdot, ydot, wz = state[nq], state[nq + 1], state[nq + 2]
    if s[_B_INIT] < 0.5:
        s[_B_INIT], s[_B_X0], s[_B_Y0], s[_B_YAW0] = 1.0, x, y, yaw
        s[_B_X], s[_B_Y] = x, y
    c, sn = math.cos(yaw), math.sin(yaw)
    s[_B_PATH] += math.hypot(x - s[_B_X], y - s[_B_Y])
    s[_B_X], s[_B_Y], s[_B_YAW] = x, y, yaw
    # max(a, b) as Python's: b only if b > a.
    disp = math.hypot(x - s[_B_X0], y - s[_B_Y0])
    s[_B_DISP] = disp if disp > s[_B_DISP] else s[_B_DISP]
    dyaw = abs(yaw - s[_B_YAW0])
    s[_B_DYAW] = dyaw if dyaw > s[_B_DYAW] else s[_B_DYAW]
    slip = abs(-xdot * sn + ydot * c)
    s[_B_SLIP] = slip if slip > s[_B_SLIP] else s[_B_SLIP]
    forward = abs(xdot * c + ydot * sn)
    s[_B_V] = forward if forward > s[_B_V] else s[_B_V]
    turn = abs(wz)
    s[_B_W] = turn if turn > s[_B_W] else s[_B_W]


class BaseMotionMonitor(Monitor):
    """The platform's motion: displacement, heading, lateral slip, speeds.

    .. code-block:: text

                              ┌───────────────────┐
      robot.state_measured ──►│ BaseMotionMonitor │
                              └───────────────────┘

    State (discrete): ``[initialized, x0, y0, θ0, x, y, θ, peak |Δp|, peak |Δθ|,
    peak |slip|, peak |v_forward|, peak |ω|, path length]``; the start pose is
    the first sample's.
    """

    def __init__(self, *, period: float = 1e-3):
        super().__init__()
        self.state_input = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * NUM_ROBOT_DOFS)
        self._state_index = self.DeclareDiscreteState(13)
        self.DeclarePeriodicDiscreteUpdateEvent(float(period), 0.0, self._on_sample)

    def _on_sample(self, context: Context, discrete_state: DiscreteValues) -> None:
        # The state starts as the current one.
        base_motion_sample(discrete_state.get_mutable_value(self._state_index),
                           self.state_input.Eval(context), _NQ)

    def metrics(self, context: Context) -> dict:
        """Start and end pose, displacement, peak slip and speeds."""
        context = self._own(context)
        s = context.get_discrete_state(self._state_index).value()
        return {
            "start_pose": [float(s[_B_X0]), float(s[_B_Y0]), float(s[_B_YAW0])],
            "final_pose": [float(s[_B_X]), float(s[_B_Y]), float(s[_B_YAW])],
            "final_displacement_m": float(np.hypot(s[_B_X] - s[_B_X0], s[_B_Y] - s[_B_Y0])),
            "final_yaw_change_rad": float(s[_B_YAW] - s[_B_YAW0]),
            "peak_displacement_m": float(s[_B_DISP]),
            "peak_yaw_change_rad": float(s[_B_DYAW]),
            "peak_lateral_slip_mps": float(s[_B_SLIP]),
            "peak_forward_speed_mps": float(s[_B_V]),
            "peak_yaw_rate_radps": float(s[_B_W]),
            "path_length_m": float(s[_B_PATH]),
        }


# --------------------------------------------------------------------------- counters


class CounterMonitor(Monitor):
    """The mapper's fault totals and the controller's saturation counters.

    .. code-block:: text

                           ┌────────────────┐
      skin.diagnostics ───►│ CounterMonitor │   (no state: both inputs are
      controller.status ──►│                │    cumulative counters already)
                           └────────────────┘
    """

    def __init__(self, num_segments: int):
        super().__init__()
        self.diagnostics_input = self.DeclareAbstractInputPort(
            PORT_SKIN_DIAGNOSTICS, AbstractValue.Make(SkinDiagnostics.zeros(num_segments)))
        self.status_input = self.DeclareVectorInputPort(PORT_CONTROLLER_STATUS, NUM_STATUS)

    def metrics(self, context: Context) -> dict:
        """``{skin_faults: {frames, readings, total, by_kind}, controller: {...}}``."""
        context = self._own(context)
        out = {}
        if self.diagnostics_input.HasValue(context):
            d: SkinDiagnostics = self.diagnostics_input.Eval(context)
            by_kind = d.by_kind()
            faults = sum(v for k, v in by_kind.items() if k != FaultKind.OK.name)
            out["skin_faults"] = {"frames": int(d.frames), "readings": int(d.readings),
                                  "total": int(faults), "by_kind": by_kind}
        if self.status_input.HasValue(context):
            status = self.status_input.Eval(context)
            out["controller"] = {s.name.lower(): int(status[s]) for s in Status}
        return out


# --------------------------------------------------------------------------- segment motion


class TrackedSpot:
    """A material point on a segment (id, λ, α): where a touch is expected."""

    __slots__ = ("alpha", "lam", "segment")

    def __init__(self, segment: int, lam: float = 0.5, alpha: float = 0.5):
        self.segment, self.lam, self.alpha = int(segment), float(lam), float(alpha)

    def __repr__(self) -> str:
        return f"TrackedSpot({self.segment}, {self.lam}, {self.alpha})"


def hand_spots(hand_config) -> list[TrackedSpot]:
    """The spots a hand script touches: the first (λ, α) named for each segment."""
    spots: dict[int, TrackedSpot] = {}
    if not getattr(hand_config, "enabled", False):
        return []
    for step in hand_config.script:
        if step.segment and step.segment not in spots and step.action in (
                "approach", "slide", "tap"):
            spots[step.segment] = TrackedSpot(step.segment, step.lam, step.alpha)
    return list(spots.values())


# SegmentMotionMonitor state per spot: one row of _M_WIDTH numbers.
_M_HAS_PREV = 0
_M_POSE = slice(1, 13)  # the link's pose X_WB at the previous sample, 3 x 4 row-major
_M_START = slice(13, 16)  # the spot's world position at the first sample
_M_NORMAL = slice(16, 19)  # ... and its outward normal
_M_TRAVEL, _M_SAMPLES, _M_VMAX, _M_VMIN = 19, 20, 21, 22
_M_WIDTH = 23


def patch_normal(normals: np.ndarray, lam: float, alpha: float) -> np.ndarray:
    """Outward unit normal of a patch at (λ, α): the normalized bilinear blend of the
    four corner normals (4, 3), as :func:`~drake_skin.segments.contact_points`."""
    a, b = 1.0 - lam, 1.0 - alpha
    n = np.dot((a * b, a * alpha, lam * alpha, lam * b), normals)
    return n / math.sqrt(n @ n)


@kernel
def segment_motion_sample(rows: np.ndarray, X_WB: np.ndarray, c_B: np.ndarray,
                          n_B: np.ndarray, corner_normals: np.ndarray, segment: np.ndarray,
                          pressed: np.ndarray, point_link: np.ndarray, lam_alpha: np.ndarray,
                          period: float) -> None:
    """One :class:`SegmentMotionMonitor` sample on its state ``rows`` (K, _M_WIDTH), in place.

    ``X_WB`` (K, 3, 4): the tracked links' poses now; ``c_B``/``n_B`` (K, 3) the
    tracked spots and normals, ``corner_normals`` (K, 4, 3), ``segment`` (K,) the
    segments' indices into the truth ``pressed``/``point_link``/``lam_alpha``.
    """
    for j in range(rows.shape[0]):
        row = rows[j]
        m = X_WB[j]
        i = segment[j]
        if row[_M_HAS_PREV] < 0.5:
            for a in range(3):
                row[13 + a] = (m[a, 0] * c_B[j, 0] + m[a, 1] * c_B[j, 1]
                               + m[a, 2] * c_B[j, 2] + m[a, 3])  # _M_START
                row[16 + a] = m[a, 0] * n_B[j, 0] + m[a, 1] * n_B[j, 1] + m[a, 2] * n_B[j, 2]
            row[_M_HAS_PREV] = 1.0
        elif pressed[i]:
            # The material point c moved by Δp = X(t) c − X(t − Δt) c; the normal at c
            # (patch_normal), in the world now.
            lam, alpha = lam_alpha[i, 0], lam_alpha[i, 1]
            wa, wb = 1.0 - lam, 1.0 - alpha
            w0, w1, w2, w3 = wa * wb, wa * alpha, lam * alpha, lam * wb
            nl = np.empty(3)
            for a in range(3):
                nl[a] = (w0 * corner_normals[j, 0, a] + w1 * corner_normals[j, 1, a]
                         + w2 * corner_normals[j, 2, a] + w3 * corner_normals[j, 3, a])
            norm = math.sqrt(nl[0] * nl[0] + nl[1] * nl[1] + nl[2] * nl[2])
            dot = 0.0
            for a in range(3):
                step = 0.0
                nw = 0.0
                for b in range(3):
                    step += (m[a, b] - row[1 + 4 * a + b]) * point_link[i, b]
                    nw += m[a, b] * (nl[b] / norm)
                step += m[a, 3] - row[1 + 4 * a + 3]
                dot += step * nw
            v = dot / period
            row[_M_TRAVEL] += v * period
            row[_M_SAMPLES] += 1.0
            row[_M_VMAX] = v if v > row[_M_VMAX] else row[_M_VMAX]
            row[_M_VMIN] = v if v < row[_M_VMIN] else row[_M_VMIN]
        for a in range(3):  # _M_POSE: X_WB, 3 x 4 row-major
            for b in range(4):
                row[1 + 4 * a + b] = m[a, b]


class SegmentMotionMonitor(Monitor):
    """How the touched point of a segment moves along its outward normal.

    .. code-block:: text

                          ┌──────────────────────┐
      sim.body_poses ────►│ SegmentMotionMonitor │
      sim.skin_truth ────►│                      │
                          └──────────────────────┘

    For each tracked segment, while its true force is above the press
    threshold, the *material point of the link under the touch* (the true
    contact spot ``c``, link frame) is followed from the previous sample to this
    one: ``Δp = X_WB(t) c − X_WB(t − Δt) c``, and ``Δp·n`` (``n`` the outward
    normal at ``c``, world) is its *contact travel*.  A Push that evades has
    negative travel and a normal velocity ``Δp·n / Δt`` that is ≤ 0 (up to the
    compliance of the drives).  This is the point's own motion, not the
    finger sliding over the patch.  The tracked spot (λ, α) (the script's, by
    default the centre) gives the link's net displacement along the start normal.

    State (discrete, one row per segment): has-previous, the link pose of the
    previous sample, the spot's start position and normal, contact travel,
    contact samples, max and min normal velocity in contact.
    """

    def __init__(self, plant: MultibodyPlant, layout: SkinLayout,
                 spots: Sequence[TrackedSpot], *, period: float = 1e-3,
                 instance_name: str = "robot"):
        super().__init__()
        self.spots = tuple(spots)
        self.period = float(period)
        self._k = k = len(self.spots)
        robot = plant.GetModelInstanceByName(instance_name)
        index = np.array([layout.index_of_id(s.segment) for s in self.spots], int)
        self._segment_index = index
        self._body_index = [int(plant.GetBodyByName(layout.links[i], robot).index())
                            for i in index]
        self._corner_normals = layout.normals[index]
        c, n = contact_points(layout.corners[index], layout.normals[index],
                              np.array([s.lam for s in self.spots]),
                              np.array([s.alpha for s in self.spots]), layout.bulge[index])
        self._c_B, self._n_B = c.reshape(k, 3), n.reshape(k, 3)
        self._X_WB = np.zeros((k, 3, 4))  # scratch: the tracked links' poses
        initial = np.zeros((k, _M_WIDTH))
        initial[:, _M_VMAX], initial[:, _M_VMIN] = -np.inf, np.inf
        self.poses_input = self.DeclareAbstractInputPort(
            PORT_BODY_POSES, plant.get_body_poses_output_port().Allocate())
        nseg = layout.num_segments
        self.truth_input = self.DeclareAbstractInputPort(
            PORT_SKIN_TRUTH, AbstractValue.Make(SkinTruth(
                np.zeros(nseg, bool), np.zeros(nseg), np.zeros((nseg, 3)),
                np.zeros((nseg, 2)))))
        self._state_index = self.DeclareDiscreteState(initial.reshape(-1))
        if k:
            self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._on_sample)

    def spot_in_world(self, poses) -> tuple[np.ndarray, np.ndarray]:
        """World positions (K, 3) and outward normals (K, 3) of the spots for body poses."""
        p = np.empty((self._k, 3))
        n = np.empty((self._k, 3))
        for j, b in enumerate(self._body_index):
            m = poses[b].GetAsMatrix34()
            p[j] = m[:, :3] @ self._c_B[j] + m[:, 3]
            n[j] = m[:, :3] @ self._n_B[j]
        return p, n

    def _on_sample(self, context: Context, discrete_state: DiscreteValues) -> None:
        poses = self.poses_input.Eval(context)
        truth: SkinTruth = self.truth_input.Eval(context)
        X_WB = self._X_WB
        for j, b in enumerate(self._body_index):
            X_WB[j] = poses[b].GetAsMatrix34()
        segment_motion_sample(
            discrete_state.get_mutable_value(self._state_index).reshape(self._k, _M_WIDTH),
            X_WB, self._c_B, self._n_B, self._corner_normals, self._segment_index,
            truth.pressed, truth.point_link, truth.lam_alpha, self.period)

    def metrics(self, context: Context) -> dict:
        """Per tracked segment id: contact time, contact travel along n, net displacement."""
        context = self._own(context)
        rows = context.get_discrete_state(self._state_index).value().reshape(self._k, _M_WIDTH)
        out = {}
        for j, spot in enumerate(self.spots):
            row = rows[j]
            samples = row[_M_SAMPLES]
            contact_time = samples * self.period
            m = row[_M_POSE].reshape(3, 4)
            moved = (m[:, :3] @ self._c_B[j] + m[:, 3]) - row[_M_START]
            out[str(spot.segment)] = {
                "spot": [spot.lam, spot.alpha],
                "contact_time_s": float(contact_time),
                "normal_travel_in_contact_m": float(row[_M_TRAVEL]),
                "mean_normal_velocity_in_contact_mps":
                    float(row[_M_TRAVEL] / contact_time) if samples else None,
                "max_normal_velocity_in_contact_mps": _float(row[_M_VMAX]),
                "min_normal_velocity_in_contact_mps": _float(row[_M_VMIN]),
                "displacement_m": float(np.linalg.norm(moved)),
                "normal_displacement_m": float(moved @ row[_M_NORMAL]),
            }
        return out


# --------------------------------------------------------------------------- wiring


def add_monitors(builder: DiagramBuilder, *, station: Diagram, controller: Diagram,
                 plant: MultibodyPlant, layout: SkinLayout, scenario) -> dict[str, Monitor]:
    """Add the standard monitors of a simulated run to ``builder``; return them by name.

    ``station`` and ``controller`` are subsystems already in ``builder``;
    ``plant`` is the station's plant.  A monitor whose inputs the station does
    not export (a hardware station has no ``sim.*`` ports) is left out.
    The monitors sample every control period; the segment-motion monitor tracks
    the spots the scenario's hand script touches (:func:`hand_spots`).
    """
    period = float(scenario.controller.period)
    monitors: dict[str, Monitor] = {
        "contact": ContactMonitor(layout, period=period),
        "joint_limits": JointLimitMonitor.from_plant(plant, period=period),
        "base": BaseMotionMonitor(period=period),
        "counters": CounterMonitor(layout.num_segments),
    }
    spots = hand_spots(scenario.hand)
    if spots:
        monitors["segment_motion"] = SegmentMotionMonitor(plant, layout, spots, period=period)
    sources = {PORT_SKIN_TRUTH: station, PORT_BODY_POSES: station, PORT_ROBOT_STATE: station,
               PORT_SKIN_CONTACTS: controller, PORT_SKIN_DIAGNOSTICS: controller,
               PORT_CONTROLLER_STATUS: controller}
    added: dict[str, Monitor] = {}
    for name, monitor in monitors.items():
        inputs = [monitor.get_input_port(i) for i in range(monitor.num_input_ports())]
        if not all(sources[p.get_name()].HasOutputPort(p.get_name()) for p in inputs):
            continue  # e.g. a station without the sim.* ports: skip what it cannot feed
        builder.AddNamedSystem(f"monitor_{name}", monitor)
        for port in inputs:
            builder.Connect(sources[port.get_name()].GetOutputPort(port.get_name()), port)
        added[name] = monitor
    return added
