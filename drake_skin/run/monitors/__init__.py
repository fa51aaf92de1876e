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

On the hardware station (no ``sim.*`` ports) the same monitors run on the
measured data: the contact and segment-motion monitors are built with
``truth=False`` and read ``skin.contacts`` instead of ``sim.skin_truth`` (a
segment is in contact while the mapper reports it active, at the mapped point);
the contact metrics then have no ``peak_contact_force``, which only a
simulation knows (the mapped ``peak_pressure`` is the skin's estimate of the
force, in N).

What they measure:

- **contact**: per segment the peak mapped pressure (``skin.contacts``) and the
  peak true normal force (``sim.skin_truth``; simulation only), the time in
  contact, the first and last contact times; the overall peaks (time, segment,
  value).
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
  the segment is in contact (true force and spot; on hardware the mapper's
  active flag and point), from the world poses: a
  Push evades when this travel is negative; and the net displacement of the
  script's spot on the segment.

Modules: :mod:`~drake_skin.run.monitors.monitor` (the :class:`Monitor` base and
what the monitors share), one per monitor with its compiled sample
(:mod:`~drake_skin.run.monitors.contact`, :mod:`~drake_skin.run.monitors.joint_limits`,
:mod:`~drake_skin.run.monitors.base_motion`, :mod:`~drake_skin.run.monitors.counters`,
:mod:`~drake_skin.run.monitors.segment_motion`),
:mod:`~drake_skin.run.monitors.sampler` (:class:`MonitorSampler`, its kernel and what
a tick costs) and :mod:`~drake_skin.run.monitors.wiring` (:func:`add_monitors`).

Pure functions carry the arithmetic and are tested directly.
"""
