"""One sampler for the monitors: :class:`MonitorSampler` and its compiled kernel.

The sampler takes the contact, joint-limit, base-motion and segment-motion
monitors' states as spans of its own and advances them all with one periodic event
and one call of :func:`monitors_sample` (or :func:`monitors_sample_skin_state`, with
the skin truth read from the simulated skin's state vector).  Members built with
``truth=False`` (a run without the simulated skin) get the touch from the
mapper's contacts instead of the truth.

Cost: each monitor's sample is one compiled kernel (``contact_sample``,
``joint_limit_sample``, ``base_motion_sample``, ``segment_motion_sample``) on
its discrete state; the sampler runs all of them in one call
(:func:`monitors_sample`, which also computes the tracked links' poses from q
with :func:`~drake_skin.controller.jacobian_torque.forward_kinematics`), after reading each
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
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from drake_skin.controller.jacobian_torque import forward_kinematics, pose_matrix
from drake_skin.jit import kernel
from drake_skin.run.monitors.base_motion import BaseMotionMonitor, base_motion_sample
from drake_skin.run.monitors.contact import _NUM_BLOCKS, ContactMonitor, contact_sample
from drake_skin.run.monitors.joint_limits import JointLimitMonitor, joint_limit_sample
from drake_skin.run.monitors.monitor import Monitor
from drake_skin.run.monitors.segment_motion import (
    _M_WIDTH,
    SegmentMotionMonitor,
    segment_motion_sample,
)
from drake_skin.signals import (
    NUM_ROBOT_DOFS,
    PORT_ROBOT_STATE,
    PORT_SKIN_CONTACTS,
    PORT_SKIN_STATE,
    PORT_SKIN_TRUTH,
    SkinContacts,
)
from drake_skin.station.sim_skin import SkinTruth

__all__ = ["MonitorSampler", "monitors_sample", "monitors_sample_skin_state"]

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
    arrays (without the truth: zero forces and the mapped contacts' ``active``,
    ``point`` and ``lam_alpha``), ``pressure``/``active`` the mapped contacts';
    ``ints``/``floats`` the packed configuration (see :class:`MonitorSampler`).  Each member is
    :func:`contact_sample`, :func:`joint_limit_sample`, :func:`base_motion_sample`
    or :func:`segment_motion_sample` on its span of ``x``, the last with the
    tracked links' poses from :func:`~drake_skin.controller.jacobian_torque.forward_kinematics`.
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
    ``skin.contacts`` (contact; and segment motion built with ``truth=False``).
    The contact and segment-motion members either both read the truth or both
    not (``truth=False``: no ``sim.skin_truth`` input, the touch is the mapper's).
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
        truths = {m.truth for m in self.members
                  if isinstance(m, ContactMonitor | SegmentMotionMonitor)}
        if len(truths) > 1:
            raise ValueError("MonitorSampler: the contact and segment-motion monitors must "
                             "both read the skin truth or both not (truth=False)")
        #: Whether the touch is the simulated skin's truth (False: the mapper's contacts).
        self.truth = truths != {False}
        num_segments = 0
        for monitor in self.members:
            if monitor._sampler is not None:
                raise ValueError(f"MonitorSampler: {monitor} is sampled already")
            if isinstance(monitor, ContactMonitor):
                slot = _I_CONTACT
                ints[_I_SEGMENTS] = num_segments = monitor._n
                needs |= {PORT_SKIN_TRUTH, PORT_SKIN_CONTACTS} if monitor.truth \
                    else {PORT_SKIN_CONTACTS}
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
                num_segments = monitor._num_segments
                needs |= {PORT_ROBOT_STATE, PORT_SKIN_TRUTH if monitor.truth
                          else PORT_SKIN_CONTACTS}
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
        self._no_force = np.zeros(num_segments)  # the true force without the truth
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
        contacts: SkinContacts = eval_contacts(context)
        if not self.truth:  # the touch is the mapper's: in contact while active
            monitors_sample(discrete_state.get_mutable_value(), context.get_time(),
                            eval_state(context), self._no_force, contacts.active,
                            contacts.point, contacts.lam_alpha, contacts.pressure,
                            contacts.active, ints, floats)
            return
        truth = eval_truth(context)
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
    (:func:`drake_skin.station.sim_skin.truth_offsets`)."""
    n = offsets[1] - offsets[0]
    pressed = skin[offsets[0]:offsets[0] + n] != 0.0
    force = np.ascontiguousarray(skin[offsets[1]:offsets[1] + n])
    point = np.ascontiguousarray(skin[offsets[2]:offsets[2] + 3 * n]).reshape((n, 3))
    lam_alpha = np.ascontiguousarray(skin[offsets[3]:offsets[3] + 2 * n]).reshape((n, 2))
    monitors_sample(x, t, state, force, pressed, point, lam_alpha, pressure, active, ints,
                    floats)
