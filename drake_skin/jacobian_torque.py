"""Jacobian-transpose torque system: link wrenches to generalized forces (eq. 15).

``tau = sum_sources sum_links J_B(p)^T [M; F]``.  Every wrench source (the skin
aggregator, a self-collision wrench generator, ...) delivers the same
:class:`~drake_skin.signals.LinkWrenches` form, so the system simply has one
abstract input per source and superimposes them (paper section 7).

Frames.  A :class:`LinkWrenches` wrench is ``[M; F]`` about the control point p,
expressed in the link frame B.  ``CalcJacobianSpatialVelocity(ctx, kV, B, p_BoBp_B,
world, B)`` returns the Jacobian of the spatial velocity of the point of B at p,
measured in world but *expressed in B* (rows ``[angular; translational]``), so
``J^T [M; F]`` pairs quantities in the same frame and no rotation is needed.
(With ``frame_E = world`` one would first rotate the wrench by ``R_WB``; the
result is identical, power being frame-invariant.)

Cost.  Before the Jacobians, each source's wrench is shifted from its control
point to the body origin Bo (``M_Bo = M_p + p x F``, exact: the torque does not
depend on the point).  Then all sources acting on one body share a single
Jacobian evaluation at Bo, so a second source costs a few numpy operations, not
a second set of Jacobians.  Links whose wrench is inactive in every source are
skipped, and the Jacobians are kept while q does not change.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable, ModelInstanceIndex
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from drake_skin.signals import PORT_ROBOT_STATE, ROBOT_INSTANCE, LinkWrenches
from drake_skin.wrench_aggregator import shift_wrench

PORT_JOINT_TORQUES = "robot.joint_torques"


def resolve_model_instance(plant: MultibodyPlant,
                           model_instance: ModelInstanceIndex | str | None) -> ModelInstanceIndex:
    """The robot's model instance: given, named, or the plant's ``robot`` instance."""
    if model_instance is None:
        model_instance = ROBOT_INSTANCE
    if isinstance(model_instance, str):
        if not plant.HasModelInstanceNamed(model_instance):
            raise ValueError(f"the plant has no model instance named {model_instance!r}")
        return plant.GetModelInstanceByName(model_instance)
    return model_instance


def torque_from_wrenches(jacobians: np.ndarray, wrenches: np.ndarray) -> np.ndarray:
    """``sum_l J_l^T W_l`` for stacked Jacobians (L, 6, nv) and wrenches (L, 6)."""
    return np.einsum("lrv,lr->v", jacobians, wrenches)


class JacobianTransposeTorque(LeafSystem):
    """Superimposed ``J^T [M; F]`` over all links of all wrench sources.

    .. code-block:: text

                            ┌─────────────────────────┐
      robot.state_measured ─┤                         │
          link_wrenches_0 ─┤ JacobianTransposeTorque ├─ robot.joint_torques
                      ... ─┤                         │
        link_wrenches_k-1 ─┤                         │
                            └─────────────────────────┘

    - ``robot.state_measured``: the robot instance's ``[q; v]``; only q is used,
      written into the system's *own* plant context (created once), never the
      station plant's.
    - ``link_wrenches_i`` (names configurable): abstract :class:`LinkWrenches`;
      each value's ``body_names`` must be bodies of the robot instance.
    - ``robot.joint_torques``: generalized forces over the robot instance's
      velocities (nv = 13 for the robot), columns of other instances dropped.
      Non-finite q gives a NaN output (the controller faults on it).
    """

    def __init__(self, plant: MultibodyPlant,
                 model_instance: ModelInstanceIndex | str | None = None,
                 body_names: Sequence[str] | None = None, *, num_wrench_inputs: int = 1,
                 wrench_input_names: Sequence[str] | None = None):
        super().__init__()
        if not plant.is_finalized():
            raise ValueError("the plant must be finalized")
        if wrench_input_names is None:
            if num_wrench_inputs < 1:
                raise ValueError(f"num_wrench_inputs must be >= 1 (got {num_wrench_inputs})")
            wrench_input_names = [f"link_wrenches_{i}" for i in range(num_wrench_inputs)]
        self._plant = plant
        self._instance = instance = resolve_model_instance(plant, model_instance)
        self._plant_context = plant.CreateDefaultContext()
        self._world = plant.world_frame()
        self._nq = plant.num_positions(instance)
        nv = plant.num_velocities(instance)
        self._v_index = plant.GetVelocitiesFromArray(
            instance, np.arange(plant.num_velocities(), dtype=float)).astype(int)
        if body_names is None:
            body_names = [plant.get_body(i).name() for i in plant.GetBodyIndices(instance)]
        self.body_names = tuple(body_names)
        self._frames = [plant.GetBodyByName(name, instance).body_frame()
                        for name in self.body_names]
        self._body_index = {name: i for i, name in enumerate(self.body_names)}
        if np.array_equal(self._v_index, np.arange(plant.num_velocities())):
            self._v_index = None  # the robot is the plant's only instance with velocities
        self._zero_torque = np.zeros(nv)
        self._maps: dict[tuple[str, ...], np.ndarray] = {}  # names -> rows
        # Kinematics of the last q (a cache; never part of the Drake context).
        self._q_set: np.ndarray | None = None
        self._jacobian_cache: dict[int, np.ndarray] = {}
        self._stack_key: bytes | None = None
        self._stack: np.ndarray | None = None
        self._origin = np.zeros(3)

        self.state_input = self.DeclareVectorInputPort(PORT_ROBOT_STATE,
                                                       self._nq + nv)
        model = AbstractValue.Make(LinkWrenches.zeros(()))
        self.wrench_inputs = [self.DeclareAbstractInputPort(name, model)
                              for name in wrench_input_names]
        self.joint_torques_output = self.DeclareVectorOutputPort(
            PORT_JOINT_TORQUES, nv, self._calc_joint_torques,
            prerequisites_of_calc={self.all_input_ports_ticket()})

    def get_wrench_input_port(self, i: int = 0):
        """The i-th LinkWrenches input port."""
        return self.wrench_inputs[i]

    def _rows(self, names: tuple[str, ...]) -> np.ndarray:
        """Our body index of each row of a value with these ``body_names``."""
        rows = self._maps.get(names)
        if rows is None:
            unknown = [n for n in names if n not in self._body_index]
            if unknown:
                raise ValueError(f"JacobianTransposeTorque: bodies {unknown} are not among "
                                 f"the bodies it was built for {list(self.body_names)}")
            rows = np.array([self._body_index[n] for n in names], dtype=np.int64)
            self._maps[names] = rows
        return rows

    def _jacobians(self, q: np.ndarray, bodies: np.ndarray) -> np.ndarray:
        """Stacked ``J_B(Bo)`` (len(bodies), 6, nv) at ``q``, expressed in B.

        Positions are set in the own plant context only when q changed; the
        Jacobians of the current q are kept (per body, and the last stack), so a
        tick with an unchanged q and the same touched links computes none.
        """
        if self._q_set is None or not np.array_equal(q, self._q_set):
            self._plant.SetPositions(self._plant_context, self._instance, q)
            self._q_set = np.array(q)
            self._jacobian_cache.clear()
            self._stack_key = None
        key = bodies.tobytes()
        if key != self._stack_key:
            cache = self._jacobian_cache
            for i in bodies.tolist():
                if i not in cache:
                    cache[i] = self._plant.CalcJacobianSpatialVelocity(
                        self._plant_context, JacobianWrtVariable.kV, self._frames[i],
                        self._origin, self._world, self._frames[i])
            self._stack = np.array([cache[i] for i in bodies.tolist()])
            self._stack_key = key
        return self._stack

    def _calc_joint_torques(self, context: Context, output: BasicVector) -> None:
        q = self.state_input.Eval(context)[:self._nq]
        if np.count_nonzero(np.isfinite(q)) != len(q):
            output.SetFromVector(np.full(len(self._zero_torque), np.nan))
            return
        # Accumulate every source's wrench about each body's origin Bo.
        total = np.zeros((len(self.body_names), 6))
        hit = np.zeros(len(self.body_names), bool)
        for port in self.wrench_inputs:
            value: LinkWrenches = port.Eval(context)
            k = np.flatnonzero(value.active)
            if not len(k):
                continue
            rows = self._rows(value.body_names)[k]
            wrench = value.wrench[k]
            about_origin = shift_wrench(wrench, value.point[k], self._origin)
            total[rows] += about_origin  # rows are distinct: one row per body
            hit[rows] = True
        touched = np.flatnonzero(hit)
        if not len(touched):
            output.SetFromVector(self._zero_torque)
            return
        tau = torque_from_wrenches(self._jacobians(q, touched), total[touched])
        output.SetFromVector(tau if self._v_index is None else tau[self._v_index])


__all__ = ["PORT_JOINT_TORQUES", "JacobianTransposeTorque", "resolve_model_instance",
           "torque_from_wrenches"]
