"""The differential-drive platform as a unicycle: (v, ω) in, base desired state out.

The platform is modelled as an actuated x / y / yaw chain whose implicit PD
actuators track a desired state; this system is the only thing that writes that
desired state, and it integrates the unicycle model

    ẋ = v cos θ,   ẏ = v sin θ,   θ̇ = ω,

so the base can only roll forward/backward and turn, never slide sideways (the
non-holonomic constraint holds by construction of the reference; the PD keeps
the tracking error small).

.. code-block:: text

                      ┌──────────────────────┐
    base.twist_command│ UnicycleBaseDriver   ├─► base.desired_state [x y θ ẋ ẏ θ̇]
       [v, ω] ───────►│                      ├─► base.pose_reference [x y θ]
                      └──────────────────────┘

The desired state is ``[x, y, θ, v cos θ, v sin θ, ω]`` after the tick's step;
the system is made of Drake's C++ primitives (no Python per tick).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.symbolic import MakeVectorVariable, cos, if_then_else, logical_and, sin
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Demultiplexer, SymbolicVectorSystem

from drake_skin.signals import PORT_BASE_DESIRED_STATE, PORT_BASE_POSE_REFERENCE, PORT_BASE_TWIST


def _unicycle_step(x: float, y: float, th: float, v: float, omega: float,
                   dt: float) -> tuple[float, float, float]:
    """:func:`unicycle_step` on floats (the same arithmetic)."""
    dth = omega * dt
    half = 0.5 * dth
    # The chord of the arc: length v dt sin(dth/2) / (dth/2), along the mid
    # heading.  Exact, and without the cancellation of the radius form
    # r (sin(th + dth) - sin(th)) when dth is small but not zero.
    chord = v * dt * (math.sin(half) / half if half != 0.0 else 1.0)
    mid = th + half
    return x + chord * math.cos(mid), y + chord * math.sin(mid), th + dth


def unicycle_step(pose: np.ndarray, v: float, omega: float, dt: float) -> np.ndarray:
    """Exact integration of the unicycle over ``dt`` for constant (v, ω)."""
    x, y, th = (float(a) for a in pose)
    return np.array(_unicycle_step(x, y, th, float(v), float(omega), float(dt)))


class UnicycleBaseDriver(Diagram):
    """Integrates the commanded twist into the platform's desired state.

    Built of Drake's C++ systems, so a tick costs no Python: a discrete-time
    :class:`~pydrake.systems.primitives.SymbolicVectorSystem` whose state is the
    motion since ``initial_pose`` and the desired velocities, ``s = [x - x0,
    y - y0, θ - θ0, ẋ, ẏ, θ̇]``, stepped by :func:`unicycle_step`'s chord rule
    (a non-finite twist counts as zero), and a Demultiplexer for the pose.
    """

    def __init__(self, initial_pose: np.ndarray, period: float):
        super().__init__()
        self._period = dt = float(period)
        x0, y0, th0 = (float(a) for a in initial_pose)
        s, u = MakeVectorVariable(6, "s"), MakeVectorVariable(2, "u")
        finite = logical_and(abs(u[0]) < math.inf, abs(u[1]) < math.inf)
        v, omega = if_then_else(finite, u[0], 0.0), if_then_else(finite, u[1], 0.0)
        th = th0 + s[2]
        half = 0.5 * (omega * dt)
        chord = v * dt * if_then_else(half == 0.0, 1.0, sin(half) / half)
        mid, th_new = th + half, th + omega * dt
        step = SymbolicVectorSystem(
            state=s, input=u, time_period=dt,
            dynamics=[s[0] + chord * cos(mid), s[1] + chord * sin(mid), s[2] + omega * dt,
                      v * cos(th_new), v * sin(th_new), omega],
            output=[x0 + s[0], y0 + s[1], th0 + s[2], s[3], s[4], s[5]])
        builder = DiagramBuilder()
        builder.AddNamedSystem("unicycle", step)
        split = builder.AddNamedSystem("pose", Demultiplexer([3, 3]))
        builder.Connect(step.get_output_port(), split.get_input_port())
        builder.ExportInput(step.get_input_port(), PORT_BASE_TWIST)
        builder.ExportOutput(step.get_output_port(), PORT_BASE_DESIRED_STATE)
        builder.ExportOutput(split.get_output_port(0), PORT_BASE_POSE_REFERENCE)
        builder.BuildInto(self)
        self.twist_input = self.GetInputPort(PORT_BASE_TWIST)
        self.desired_state_output = self.GetOutputPort(PORT_BASE_DESIRED_STATE)
        self.pose_output = self.GetOutputPort(PORT_BASE_POSE_REFERENCE)
