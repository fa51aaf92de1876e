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

Both outputs are discrete state groups (the update writes the desired state
``[x, y, θ, v cos θ, v sin θ, ω]`` and the pose), so Drake serves them without
calling back into Python.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem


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


def desired_state(x: float, y: float, th: float, v: float, omega: float) -> list[float]:
    """The platform's desired state ``[x, y, θ, ẋ, ẏ, θ̇]`` for pose and twist."""
    return [x, y, th, v * math.cos(th), v * math.sin(th), omega]


class UnicycleBaseDriver(LeafSystem):
    """Integrates the commanded twist into the platform's desired state."""

    def __init__(self, initial_pose: np.ndarray, period: float):
        super().__init__()
        self._period = float(period)
        x, y, th = (float(a) for a in initial_pose)
        self._desired_index = self.DeclareDiscreteState(desired_state(x, y, th, 0.0, 0.0))
        self._pose_index = self.DeclareDiscreteState([x, y, th])
        self.twist_input = self.DeclareVectorInputPort("base.twist_command", 2)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._on_update)
        self.desired_state_output = self.DeclareStateOutputPort(
            "base.desired_state", self._desired_index)
        self.pose_output = self.DeclareStateOutputPort("base.pose_reference", self._pose_index)

    def _on_update(self, context, discrete_state):
        # ``discrete_state`` starts as a copy of the current one: read the pose from
        # it and write both groups in place (fewer calls into Drake than set_value).
        v, omega = self.twist_input.Eval(context).tolist()
        if not (math.isfinite(v) and math.isfinite(omega)):
            v, omega = 0.0, 0.0
        if v == 0.0 and omega == 0.0:
            # Standing still: the pose stays (x + 0 = x) and the desired state is
            # [x, y, θ, 0, 0, 0]; when its velocities are already 0 there is nothing
            # to write (the copy is the new state).
            desired = discrete_state.get_mutable_value(self._desired_index)
            if desired[3] == 0.0 and desired[4] == 0.0 and desired[5] == 0.0:
                return
        pose = discrete_state.get_mutable_value(self._pose_index)
        x, y, th = pose.tolist()
        x, y, th = _unicycle_step(x, y, th, v, omega, self._period)
        pose[:] = (x, y, th)
        # desired_state(x, y, th, v, omega), inline.
        discrete_state.get_mutable_value(self._desired_index)[:] = (
            x, y, th, v * math.cos(th), v * math.sin(th), omega)
