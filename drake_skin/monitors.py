"""Outcome monitors: LeafSystems that accumulate a run's metrics for ``summary.json``.

Each monitor samples its inputs every ``period`` (by default the control
period), keeps what it learns in discrete state, and answers
``metrics(context) -> dict`` (JSON-able) at the end of the run.  On its own a
monitor is a system with its own periodic discrete update; ``build_diagram``
(:func:`add_monitors`) instead has one :class:`MonitorSampler` sample them all
with a single event, and returns them by name in ``BuiltDiagram.monitors``:

==================  ================================  =====================================
name                monitor                           inputs (in the diagram)
==================  ================================  =====================================
``contact``         :class:`ContactMonitor`           ``sim.skin_truth``, ``skin.contacts``
``joint_limits``    :class:`JointLimitMonitor`        ``robot.state_measured``
``base``            :class:`BaseMotionMonitor`        ``robot.state_measured``
``counters``        :class:`CounterMonitor`           ``skin.diagnostics``,
                                                      ``controller.status``
``segment_motion``  :class:`SegmentMotionMonitor`     ``robot.state_measured`` (own forward
                                                      kinematics), ``sim.skin_truth``
==================  ================================  =====================================

All but the counters are members of the sampler (system ``monitor_sampler``,
which has the inputs); the counters monitor is a system of its own
(``monitor_counters``).  A :class:`SegmentMotionMonitor` on its own reads the
link poses from ``sim.body_poses`` instead of the robot's state.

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

Cost: each monitor's sample is one compiled kernel (``contact_sample``,
``joint_limit_sample``, ``base_motion_sample``, ``segment_motion_sample``) on
its discrete state; the sampler runs all of them in one call
(:func:`monitors_sample`, which also computes the tracked links' poses from q
with :func:`~drake_skin.jacobian_torque.forward_kinematics`), after reading each
input once.  Measured in the push closed loop (perf_counter around the
callbacks, warm, 1 ms ticks): the sampler's callback 25-33 µs per tick, of
which the robot state's Eval 2-2.5, ``sim.skin_truth``'s 8-25 and
``skin.contacts``' 5-7 (mostly their upstream output calcs, which nothing else
in the loop evaluates; the truth's builds a SkinTruth on each touched tick),
the state accessors 1.3-1.5 and the kernel call 7-10 (about 3 of it numba's
dispatch of 11 arguments); plus Drake's ~3-4 µs for the one event.  The four
monitors sampling themselves took 61-77 µs in their callbacks (reading
``sim.body_poses`` ~15 of it, the robot state twice) plus four events.  They
sample every control period because their metrics need every sample (peaks,
sample counts, path length, per-step normal velocities).  The counters monitor
costs nothing until ``metrics`` is called.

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
from drake_skin.jacobian_torque import forward_kinematics, kinematic_tree, pose_matrix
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
from drake_skin.sim_skin import PORT_SKIN_STATE, SkinTruth, truth_offsets
from drake_skin.skin_layout import SkinLayout

PORT_SKIN_TRUTH = "sim.skin_truth"
PORT_BODY_POSES = "sim.body_poses"

#: Default tolerance [rad or m] beyond a position limit that counts as a violation.
POSITION_TOLERANCE = 1e-3
#: Default relative tolerance above a velocity limit that counts as a violation.
VELOCITY_TOLERANCE = 0.05

__all__ = [
    "POSITION_TOLERANCE", "VELOCITY_TOLERANCE", "BaseMotionMonitor", "ContactMonitor",
    "CounterMonitor", "JointLimitMonitor", "Monitor", "MonitorSampler", "SegmentMotionMonitor",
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
    """Base of the monitors: ``metrics(context)`` takes this system's or the root's context.

    A monitor that a :class:`MonitorSampler` samples is not a system of the
    diagram itself: its state is a span of the sampler's, and its
    ``GetMyContextFromRoot`` and ``metrics`` use the sampler's context.
    """

    #: The MonitorSampler that samples this monitor (None: it samples itself) and the
    #: span of the sampler's state that is this monitor's.
    _sampler: LeafSystem | None = None
    _span: slice = slice(0)

    def metrics(self, context: Context) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def GetMyContextFromRoot(self, root_context: Context) -> Context:  # noqa: N802 (System's)
        """The context of this monitor's state in the root's: the sampler's, if any."""
        if self._sampler is not None:
            return self._sampler.GetMyContextFromRoot(root_context)
        return super().GetMyContextFromRoot(root_context)

    def _own(self, context: Context) -> Context:
        system = self._sampler if self._sampler is not None else self
        try:
            system.ValidateContext(context)
        except RuntimeError:  # the root's context
            context = system.GetMyContextFromRoot(context)
        return context

    def _state(self, context: Context) -> np.ndarray:
        """This monitor's discrete state (its own, or its span of the sampler's)."""
        context = self._own(context)
        if self._sampler is not None:
            return context.get_discrete_state(0).value()[self._span]
        return context.get_discrete_state(self._state_index).value()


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
        self._initial = initial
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
        n = self._n
        x = self._state(context)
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
        self.period = float(period)
        self.state_input = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * nq)
        self._initial = initial
        self._state_index = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._on_sample)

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
        x = self._state(context)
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
        self.period = float(period)
        self.state_input = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * NUM_ROBOT_DOFS)
        self._initial = np.zeros(13)
        self._state_index = self.DeclareDiscreteState(self._initial)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._on_sample)

    def _on_sample(self, context: Context, discrete_state: DiscreteValues) -> None:
        # The state starts as the current one.
        base_motion_sample(discrete_state.get_mutable_value(self._state_index),
                           self.state_input.Eval(context), _NQ)

    def metrics(self, context: Context) -> dict:
        """Start and end pose, displacement, peak slip and speeds."""
        s = self._state(context)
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
        #: The tracked links' kinematics from the robot's q (None: a joint the compiled
        #: forward kinematics does not handle); a MonitorSampler needs it.
        self.tree = kinematic_tree(plant, robot, [layout.links[i] for i in index])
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
        self._initial = initial.reshape(-1)
        self._state_index = self.DeclareDiscreteState(self._initial)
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
        rows = self._state(context).reshape(self._k, _M_WIDTH)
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


# --------------------------------------------------------------------------- one sampler

# MonitorSampler's packed configuration.  Integers: where each member's state
# starts in the sampler's (-1: no such member), the sizes, then the arrays below.
(_I_CONTACT, _I_SEGMENTS, _I_JOINTS, _I_NQ, _I_BASE, _I_MOTION, _I_SPOTS, _I_NODES,
 _I_SEGMENT_INDEX, _I_BODY_NODE, _I_TREE_INTS, _I_Q_MIN, _I_Q_MAX, _I_V_BOUND, _I_C_B, _I_N_B,
 _I_CORNER_NORMALS, _I_TREE_FLOATS) = range(18)
_I_HEADER = 18
# Floats: the position tolerance, the period, then the arrays (offsets in the integers).
_F_TOLERANCE, _F_PERIOD = 0, 1
_F_HEADER = 2


@kernel
def monitors_sample(x: np.ndarray, t: float, state: np.ndarray, force: np.ndarray,
                    pressed: np.ndarray, point_link: np.ndarray, lam_alpha: np.ndarray,
                    pressure: np.ndarray, active: np.ndarray, ints: np.ndarray,
                    floats: np.ndarray) -> None:
    """One :class:`MonitorSampler` sample of all its members on its state ``x``, in place.

    ``state`` the robot's [q; v], ``force`` … ``lam_alpha`` the skin truth's
    arrays, ``pressure``/``active`` the mapped contacts'; ``ints``/``floats`` the
    packed configuration (see :class:`MonitorSampler`).  Each member is
    :func:`contact_sample`, :func:`joint_limit_sample`, :func:`base_motion_sample`
    or :func:`segment_motion_sample` on its span of ``x``, the last with the
    tracked links' poses from :func:`~drake_skin.jacobian_torque.forward_kinematics`.
    """
    at = ints[_I_CONTACT]
    if at >= 0:
        n = ints[_I_SEGMENTS]
        contact_sample(x[at:at + _NUM_BLOCKS * n + 6], n, t, force, pressed, pressure, active)
    nq = ints[_I_NQ]
    at = ints[_I_JOINTS]
    if at >= 0:
        q_min, q_max, v_bound = ints[_I_Q_MIN], ints[_I_Q_MAX], ints[_I_V_BOUND]
        joint_limit_sample(x[at:at + 3 + 4 * nq], state, floats[q_min:q_min + nq],
                           floats[q_max:q_max + nq], floats[v_bound:v_bound + nq],
                           floats[_F_TOLERANCE])
    at = ints[_I_BASE]
    if at >= 0:
        base_motion_sample(x[at:at + 13], state, nq)
    at = ints[_I_MOTION]
    k = ints[_I_SPOTS]
    if at >= 0 and k > 0:
        nodes = ints[_I_NODES]
        tree_ints, tree_floats = ints[_I_TREE_INTS], ints[_I_TREE_FLOATS]
        pose = np.empty((nodes, 18))
        forward_kinematics(state, ints[tree_ints:tree_ints + 4 * nodes].reshape((nodes, 4)),
                           floats[tree_floats:tree_floats + 27 * nodes].reshape((nodes, 27)),
                           pose)
        X_WB = np.empty((k, 3, 4))
        body_node = ints[_I_BODY_NODE]
        for j in range(k):
            pose_matrix(pose[ints[body_node + j]], X_WB[j])
        c_B, n_B, normals = ints[_I_C_B], ints[_I_N_B], ints[_I_CORNER_NORMALS]
        segment = ints[_I_SEGMENT_INDEX]
        segment_motion_sample(
            x[at:at + k * _M_WIDTH].reshape((k, _M_WIDTH)), X_WB,
            floats[c_B:c_B + 3 * k].reshape((k, 3)), floats[n_B:n_B + 3 * k].reshape((k, 3)),
            floats[normals:normals + 12 * k].reshape((k, 4, 3)),
            ints[segment:segment + k], pressed, point_link, lam_alpha, floats[_F_PERIOD])


class MonitorSampler(LeafSystem):
    """Samples several monitors with one periodic event and one kernel call.

    .. code-block:: text

                              ┌────────────────┐
      robot.state_measured ──►│ MonitorSampler │   (the members' state, one vector)
      sim.skin_truth ────────►│                │
      skin.contacts ─────────►│                │
                              └────────────────┘

    The members (at most one each of :class:`ContactMonitor`,
    :class:`JointLimitMonitor`, :class:`BaseMotionMonitor` and
    :class:`SegmentMotionMonitor`, all with this ``period``) stop sampling
    themselves: their states become spans of this system's discrete state, which
    one periodic discrete update advances with :func:`monitors_sample`, and
    their ``metrics`` and ``GetMyContextFromRoot`` use this system's context.
    Their metrics are the same as sampling themselves (bit for bit), except that
    the segment-motion monitor takes its links' poses from the robot's q through
    the compiled forward kinematics (its ``tree``; Drake's poses to ~1e-15)
    instead of ``sim.body_poses``.

    The input ports are those the members need: ``robot.state_measured`` (joint
    limits, base, segment motion), ``sim.skin_truth`` (contact, segment motion),
    ``skin.contacts`` (contact).
    """

    def __init__(self, members: Sequence[Monitor], *, period: float = 1e-3,
                 skin_state: tuple[int, np.ndarray] | None = None):
        super().__init__()
        self.period = float(period)
        self.members = tuple(members)
        self._skin_offsets = None if skin_state is None else np.asarray(skin_state[1],
                                                                        np.int64)
        ints = np.full(_I_HEADER, -1, np.int64)
        ints[[_I_SEGMENTS, _I_NQ, _I_SPOTS, _I_NODES]] = 0, NUM_ROBOT_DOFS, 0, 0
        floats = np.zeros(_F_HEADER)
        floats[_F_PERIOD] = self.period
        extra_ints: list[np.ndarray] = []
        extra_floats: list[np.ndarray] = []

        def put_ints(slot: int, a) -> None:
            ints[slot] = _I_HEADER + sum(len(e) for e in extra_ints)
            extra_ints.append(np.asarray(a, np.int64).reshape(-1))

        def put_floats(slot: int, a) -> None:
            ints[slot] = _F_HEADER + sum(len(e) for e in extra_floats)
            extra_floats.append(np.asarray(a, float).reshape(-1))

        initial: list[np.ndarray] = []
        spans: list[slice] = []
        start = 0
        needs = set()
        for monitor in self.members:
            if monitor._sampler is not None:
                raise ValueError(f"MonitorSampler: {monitor} is sampled already")
            if isinstance(monitor, ContactMonitor):
                slot = _I_CONTACT
                ints[_I_SEGMENTS] = monitor._n
                needs |= {PORT_SKIN_TRUTH, PORT_SKIN_CONTACTS}
            elif isinstance(monitor, JointLimitMonitor):
                slot = _I_JOINTS
                if monitor._nq != NUM_ROBOT_DOFS:
                    raise ValueError(f"MonitorSampler: the joint limits need {NUM_ROBOT_DOFS} "
                                     f"joints, got {monitor._nq}")
                put_floats(_I_Q_MIN, monitor.q_min)
                put_floats(_I_Q_MAX, monitor.q_max)
                put_floats(_I_V_BOUND, monitor._v_bound)
                floats[_F_TOLERANCE] = monitor.position_tolerance
                needs.add(PORT_ROBOT_STATE)
            elif isinstance(monitor, BaseMotionMonitor):
                slot = _I_BASE
                needs.add(PORT_ROBOT_STATE)
            elif isinstance(monitor, SegmentMotionMonitor):
                slot = _I_MOTION
                tree = monitor.tree
                if tree is None:
                    raise ValueError("MonitorSampler: the segment motion's links have joints "
                                     "the compiled kinematics does not handle")
                ints[_I_SPOTS], ints[_I_NODES] = monitor._k, len(tree.ints)
                put_ints(_I_SEGMENT_INDEX, monitor._segment_index)
                put_ints(_I_BODY_NODE, tree.body_node)
                put_ints(_I_TREE_INTS, tree.ints)
                put_floats(_I_C_B, monitor._c_B)
                put_floats(_I_N_B, monitor._n_B)
                put_floats(_I_CORNER_NORMALS, monitor._corner_normals)
                put_floats(_I_TREE_FLOATS, tree.floats)
                needs |= {PORT_ROBOT_STATE, PORT_SKIN_TRUTH}
            else:
                raise TypeError(f"MonitorSampler: cannot sample {type(monitor).__name__}")
            if ints[slot] >= 0:
                raise ValueError(f"MonitorSampler: two {type(monitor).__name__}s")
            if monitor.period != self.period:
                raise ValueError("MonitorSampler: the members must share the period")
            size = len(monitor._initial)
            ints[slot] = start
            spans.append(slice(start, start + size))
            initial.append(monitor._initial)
            start += size
        for monitor, span in zip(self.members, spans, strict=True):
            monitor._sampler, monitor._span = self, span
        self._ints = np.concatenate([ints, *extra_ints])
        self._floats = np.concatenate([floats, *extra_floats])
        n = int(ints[_I_SEGMENTS])
        # Stand-ins for the inputs no member needs (never read by the kernel).
        self._no_state = np.zeros(2 * NUM_ROBOT_DOFS)
        self._no_truth = SkinTruth(np.zeros(n, bool), np.zeros(n), np.zeros((n, 3)),
                                   np.zeros((n, 2)))
        self._no_contacts = SkinContacts.zeros(n)
        self.state_input = self.truth_input = self.contacts_input = None
        if PORT_ROBOT_STATE in needs:
            self.state_input = self.DeclareVectorInputPort(PORT_ROBOT_STATE,
                                                           2 * NUM_ROBOT_DOFS)
        if PORT_SKIN_TRUTH in needs and skin_state is not None:
            self.truth_input = self.DeclareVectorInputPort(PORT_SKIN_STATE, int(skin_state[0]))
        elif PORT_SKIN_TRUTH in needs:
            self.truth_input = self.DeclareAbstractInputPort(
                PORT_SKIN_TRUTH, AbstractValue.Make(self._no_truth))
        if PORT_SKIN_CONTACTS in needs:
            self.contacts_input = self.DeclareAbstractInputPort(
                PORT_SKIN_CONTACTS, AbstractValue.Make(self._no_contacts))
        self.DeclareDiscreteState(np.concatenate([np.zeros(0), *initial]))
        if self.members:
            self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._on_sample)

        def constant(value):
            return lambda context: value

        # What a sample reads, bound once: each input's Eval (a stand-in for one
        # no member needs) and the configuration.
        self._sampling = (
            self.state_input.Eval if self.state_input is not None
            else constant(self._no_state),
            self.truth_input.Eval if self.truth_input is not None
            else constant(self._no_truth),
            self.contacts_input.Eval if self.contacts_input is not None
            else constant(self._no_contacts),
            self._ints, self._floats)

    def _on_sample(self, context: Context, discrete_state: DiscreteValues) -> None:
        # Each input read once; the state starts as the current one.
        eval_state, eval_truth, eval_contacts, ints, floats = self._sampling
        truth = eval_truth(context)
        contacts: SkinContacts = eval_contacts(context)
        if self._skin_offsets is not None and self.truth_input is not None:
            monitors_sample_skin_state(discrete_state.get_mutable_value(), context.get_time(),
                                       eval_state(context), truth, self._skin_offsets,
                                       contacts.pressure, contacts.active, ints, floats)
            return
        monitors_sample(discrete_state.get_mutable_value(), context.get_time(),
                        eval_state(context), truth.force, truth.pressed, truth.point_link,
                        truth.lam_alpha, contacts.pressure, contacts.active, ints, floats)


@kernel
def monitors_sample_skin_state(x: np.ndarray, t: float, state: np.ndarray, skin: np.ndarray,
                               offsets: np.ndarray, pressure: np.ndarray, active: np.ndarray,
                               ints: np.ndarray, floats: np.ndarray) -> None:
    """:func:`monitors_sample` with the skin truth read from the simulated skin's
    state vector ``skin`` (``sim.skin_state``) at ``offsets``
    (:func:`drake_skin.sim_skin.truth_offsets`)."""
    n = offsets[1] - offsets[0]
    pressed = skin[offsets[0]:offsets[0] + n] != 0.0
    force = np.ascontiguousarray(skin[offsets[1]:offsets[1] + n])
    point = np.ascontiguousarray(skin[offsets[2]:offsets[2] + 3 * n]).reshape((n, 3))
    lam_alpha = np.ascontiguousarray(skin[offsets[3]:offsets[3] + 2 * n]).reshape((n, 2))
    monitors_sample(x, t, state, force, pressed, point, lam_alpha, pressure, active, ints,
                    floats)


# --------------------------------------------------------------------------- wiring


def add_monitors(builder: DiagramBuilder, *, station: Diagram, controller: Diagram,
                 plant: MultibodyPlant, layout: SkinLayout, scenario) -> dict[str, Monitor]:
    """Add the standard monitors of a simulated run to ``builder``; return them by name.

    ``station`` and ``controller`` are subsystems already in ``builder``;
    ``plant`` is the station's plant.  A monitor whose inputs the station does
    not export (a hardware station has no ``sim.*`` ports) is left out.
    The monitors sample every control period, all in one :class:`MonitorSampler`
    (system ``monitor_sampler``); the counters monitor is a system of its own
    (``monitor_counters``, no event).  The segment-motion monitor tracks the
    spots the scenario's hand script touches (:func:`hand_spots`); if the
    compiled kinematics cannot follow its links it samples itself from
    ``sim.body_poses`` (system ``monitor_segment_motion``).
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

    def connect(system: LeafSystem) -> None:
        for i in range(system.num_input_ports()):
            port = system.get_input_port(i)
            builder.Connect(sources[port.get_name()].GetOutputPort(port.get_name()), port)

    def available(names) -> bool:
        return all(sources[name].HasOutputPort(name) for name in names)

    added: dict[str, Monitor] = {}
    sampled: list[Monitor] = []
    for name, monitor in monitors.items():
        inputs = [monitor.get_input_port(i).get_name() for i in range(monitor.num_input_ports())]
        if not available(inputs):
            continue  # e.g. a station without the sim.* ports: skip what it cannot feed
        added[name] = monitor
        if isinstance(monitor, CounterMonitor) or (
                isinstance(monitor, SegmentMotionMonitor)
                and (monitor.tree is None or not available([PORT_ROBOT_STATE]))):
            builder.AddNamedSystem(f"monitor_{name}", monitor)
            connect(monitor)
        else:
            sampled.append(monitor)
    if sampled:
        # The skin truth as numbers when the station has them (no Python object a tick).
        skin_state = None
        if station.HasOutputPort(PORT_SKIN_STATE):
            skin_state = (station.GetOutputPort(PORT_SKIN_STATE).size(),
                          truth_offsets(layout.num_segments))
            sources[PORT_SKIN_STATE] = station
        connect(builder.AddNamedSystem("monitor_sampler", MonitorSampler(
            sampled, period=period, skin_state=skin_state)))
    return added
