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
       [v, ω] ───────►│ (discrete [x y θ v ω])├─► base.pose_reference [x y θ]
                      └──────────────────────┘
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


def unicycle_step(pose: np.ndarray, v: float, omega: float, dt: float) -> np.ndarray:
    """Exact integration of the unicycle over ``dt`` for constant (v, ω)."""
    x, y, th = pose
    dth = omega * dt
    if abs(dth) < 1e-9:
        # Straight line (second-order accurate in dth).
        mid = th + 0.5 * dth
        return np.array([x + v * dt * np.cos(mid), y + v * dt * np.sin(mid), th + dth])
    r = v / omega
    return np.array([x + r * (np.sin(th + dth) - np.sin(th)),
                     y - r * (np.cos(th + dth) - np.cos(th)), th + dth])


class UnicycleBaseDriver(LeafSystem):
    """Integrates the commanded twist into the platform's desired state."""

    def __init__(self, initial_pose: np.ndarray, period: float):
        super().__init__()
        self._period = float(period)
        initial = np.concatenate([np.asarray(initial_pose, float), [0.0, 0.0]])
        self._state_index = self.DeclareDiscreteState(initial)
        self.twist_input = self.DeclareVectorInputPort("base.twist_command", 2)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._on_update)
        self.desired_state_output = self.DeclareVectorOutputPort(
            "base.desired_state", 6, self._calc_desired_state,
            prerequisites_of_calc={self.xd_ticket()})
        self.pose_output = self.DeclareVectorOutputPort(
            "base.pose_reference", 3, self._calc_pose, prerequisites_of_calc={self.xd_ticket()})

    def _on_update(self, context, discrete_state):
        s = context.get_discrete_state(self._state_index).get_value()
        v, omega = self.twist_input.Eval(context)
        if not (np.isfinite(v) and np.isfinite(omega)):
            v, omega = 0.0, 0.0
        pose = unicycle_step(s[:3], v, omega, self._period)
        discrete_state.set_value(self._state_index, np.concatenate([pose, [v, omega]]))

    def _calc_desired_state(self, context, output: BasicVector):
        x, y, th, v, omega = context.get_discrete_state(self._state_index).get_value()
        output.SetFromVector([x, y, th, v * np.cos(th), v * np.sin(th), omega])

    def _calc_pose(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._state_index).get_value()[:3])
