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
Jacobian at Bo.  When every body's path to the world is made of revolute,
prismatic and weld joints of the robot instance (the robot is), the joint tree
is extracted from the plant once (:func:`kinematic_tree`) and one compiled
kernel per tick does the forward kinematics and ``sum J^T W`` directly
(:func:`tree_jacobians` gives the same Jacobians as Drake's
``CalcJacobianSpatialVelocity``, to rounding; the tests check it); no plant
context is touched.  Any other plant keeps Drake's Jacobians on the system's own
plant context, set only when q changed and kept per body for that q.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable, ModelInstanceIndex

from drake_skin.controller.stage import Input, Output, Stage
from drake_skin.controller.wrench_aggregator import shift_wrench
from drake_skin.jit import kernel
from drake_skin.signals import PORT_JOINT_TORQUES, PORT_ROBOT_STATE, ROBOT_INSTANCE, LinkWrenches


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


# --------------------------------------------------------------------------- kinematics

#: Joint types the own kinematics handles (any other joint on a path: Drake's path).
_WELD, _REVOLUTE, _PRISMATIC = 0, 1, 2
_JOINT_TYPES = {"weld": _WELD, "revolute": _REVOLUTE, "prismatic": _PRISMATIC}
# Columns of KinematicTree.ints and .floats.
_PARENT, _TYPE, _QI, _VI = 0, 1, 2, 3
_R_PF, _P_PF, _R_MC, _P_MC, _AXIS = slice(0, 9), slice(9, 12), slice(12, 21), slice(21, 24), \
    slice(24, 27)


@dataclass(frozen=True, eq=False)
class KinematicTree:
    """The joints between the world and some bodies, as arrays for the kernels.

    Node k is one body and the joint that carries it (from its parent body's frame
    P via the joint frames F -> M to its body frame C).  ``ints[k]``: ``[parent node
    (-1: world), joint type (weld 0, revolute 1, prismatic 2), q index, v index]``
    (indices into the instance's q / v, -1 for a weld).  ``floats[k]``: ``[R_PF (9,
    row-major), p_PF, R_MC (9), p_MC, axis_F]`` (a weld's fixed ``X_FM`` folded into
    ``X_PF``).  Parents come before their children.  ``body_node[b]`` is the node of
    body b of ``body_names``.
    """

    ints: np.ndarray  # (K, 4) int64
    floats: np.ndarray  # (K, 27) float64
    body_node: np.ndarray  # (B,) int64
    nv: int  # the instance's velocity count (the torque's size)


def _pose_row(X) -> np.ndarray:
    return np.concatenate([X.rotation().matrix().reshape(-1), X.translation()])


def kinematic_tree(plant: MultibodyPlant, instance: ModelInstanceIndex,
                   body_names: Sequence[str]) -> KinematicTree | None:
    """Extract the tree of revolute, prismatic and weld joints carrying the bodies.

    Returns ``None`` when a body's path to the world has any other joint, a joint
    of another model instance with degrees of freedom, or a body without an
    inboard joint: such a plant keeps Drake's Jacobians.
    """
    world = plant.world_body().index()
    inboard = {}
    for index in plant.GetJointIndices():
        joint = plant.get_joint(index)
        inboard[joint.child_body().index()] = joint
    q_of = {int(k): i for i, k in enumerate(plant.GetPositionsFromArray(
        instance, np.arange(plant.num_positions(), dtype=float)).astype(int))}
    v_of = {int(k): i for i, k in enumerate(plant.GetVelocitiesFromArray(
        instance, np.arange(plant.num_velocities(), dtype=float)).astype(int))}
    nodes: dict[int, int] = {}  # body index -> node
    ints: list[list[int]] = []
    floats: list[np.ndarray] = []

    def node_of(body_index) -> int | None:
        if body_index == world:
            return -1
        if int(body_index) in nodes:
            return nodes[int(body_index)]
        joint = inboard.get(body_index)
        if joint is None or joint.type_name() not in _JOINT_TYPES:
            return None
        kind = _JOINT_TYPES[joint.type_name()]
        if kind != _WELD and (joint.position_start() not in q_of
                              or joint.velocity_start() not in v_of):
            return None
        parent = node_of(joint.parent_body().index())
        if parent is None:
            return None
        X_PF = joint.frame_on_parent().GetFixedPoseInBodyFrame()
        X_MC = joint.frame_on_child().GetFixedPoseInBodyFrame().inverse()
        axis = np.zeros(3)
        if kind == _WELD:
            X_PF = X_PF @ joint.X_FM()
        elif kind == _REVOLUTE:
            axis = np.asarray(joint.revolute_axis(), float)
        else:
            axis = np.asarray(joint.translation_axis(), float)
        ints.append([parent, kind, q_of.get(joint.position_start(), -1) if kind else -1,
                     v_of.get(joint.velocity_start(), -1) if kind else -1])
        floats.append(np.concatenate([_pose_row(X_PF), _pose_row(X_MC), axis]))
        nodes[int(body_index)] = len(ints) - 1
        return nodes[int(body_index)]

    body_node = []
    for name in body_names:
        node = node_of(plant.GetBodyByName(name, instance).index())
        if node is None:
            return None
        body_node.append(node)
    return KinematicTree(np.array(ints, np.int64).reshape(-1, 4),
                         np.array(floats, float).reshape(-1, 27),
                         np.array(body_node, np.int64), plant.num_velocities(instance))


@kernel
def forward_kinematics(q, ints, floats, pose):
    """World poses of every node: ``pose[k] = [R_WC (9, row-major), p_WC (3), a_W (3),
    p_WM (3)]`` (the joint axis in world and the joint frame's origin)."""
    for k in range(ints.shape[0]):
        parent = ints[k, 0]
        f = floats[k]
        # X_WP (identity for the world).
        if parent < 0:
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, \
                0.0, 0.0, 1.0
            t0, t1, t2 = 0.0, 0.0, 0.0
        else:
            g = pose[parent]
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = g[0], g[1], g[2], g[3], g[4], \
                g[5], g[6], g[7], g[8]
            t0, t1, t2 = g[9], g[10], g[11]
        # X_WF = X_WP X_PF.
        f00 = r00 * f[0] + r01 * f[3] + r02 * f[6]
        f01 = r00 * f[1] + r01 * f[4] + r02 * f[7]
        f02 = r00 * f[2] + r01 * f[5] + r02 * f[8]
        f10 = r10 * f[0] + r11 * f[3] + r12 * f[6]
        f11 = r10 * f[1] + r11 * f[4] + r12 * f[7]
        f12 = r10 * f[2] + r11 * f[5] + r12 * f[8]
        f20 = r20 * f[0] + r21 * f[3] + r22 * f[6]
        f21 = r20 * f[1] + r21 * f[4] + r22 * f[7]
        f22 = r20 * f[2] + r21 * f[5] + r22 * f[8]
        u0 = t0 + r00 * f[9] + r01 * f[10] + r02 * f[11]
        u1 = t1 + r10 * f[9] + r11 * f[10] + r12 * f[11]
        u2 = t2 + r20 * f[9] + r21 * f[10] + r22 * f[11]
        # The joint axis in world (a_W = R_WF a_F = R_WM a_F).
        a0, a1, a2 = f[24], f[25], f[26]
        w0 = f00 * a0 + f01 * a1 + f02 * a2
        w1 = f10 * a0 + f11 * a1 + f12 * a2
        w2 = f20 * a0 + f21 * a1 + f22 * a2
        # X_WM = X_WF X_FM(q).
        kind = ints[k, 1]
        if kind == 1:  # R_FM = I cos + (1 - cos) a a^T + sin [a]x
            theta = q[ints[k, 2]]
            c, s = np.cos(theta), np.sin(theta)
            t = 1.0 - c
            m00, m01, m02 = c + t * a0 * a0, t * a0 * a1 - s * a2, t * a0 * a2 + s * a1
            m10, m11, m12 = t * a0 * a1 + s * a2, c + t * a1 * a1, t * a1 * a2 - s * a0
            m20, m21, m22 = t * a0 * a2 - s * a1, t * a1 * a2 + s * a0, c + t * a2 * a2
            r00 = f00 * m00 + f01 * m10 + f02 * m20
            r01 = f00 * m01 + f01 * m11 + f02 * m21
            r02 = f00 * m02 + f01 * m12 + f02 * m22
            r10 = f10 * m00 + f11 * m10 + f12 * m20
            r11 = f10 * m01 + f11 * m11 + f12 * m21
            r12 = f10 * m02 + f11 * m12 + f12 * m22
            r20 = f20 * m00 + f21 * m10 + f22 * m20
            r21 = f20 * m01 + f21 * m11 + f22 * m21
            r22 = f20 * m02 + f21 * m12 + f22 * m22
        else:
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = f00, f01, f02, f10, f11, f12, \
                f20, f21, f22
            if kind == 2:  # p_FM = a d
                d = q[ints[k, 2]]
                u0 += w0 * d
                u1 += w1 * d
                u2 += w2 * d
        out = pose[k]
        out[12], out[13], out[14] = w0, w1, w2
        out[15], out[16], out[17] = u0, u1, u2
        # X_WC = X_WM X_MC.
        out[0] = r00 * f[12] + r01 * f[15] + r02 * f[18]
        out[1] = r00 * f[13] + r01 * f[16] + r02 * f[19]
        out[2] = r00 * f[14] + r01 * f[17] + r02 * f[20]
        out[3] = r10 * f[12] + r11 * f[15] + r12 * f[18]
        out[4] = r10 * f[13] + r11 * f[16] + r12 * f[19]
        out[5] = r10 * f[14] + r11 * f[17] + r12 * f[20]
        out[6] = r20 * f[12] + r21 * f[15] + r22 * f[18]
        out[7] = r20 * f[13] + r21 * f[16] + r22 * f[19]
        out[8] = r20 * f[14] + r21 * f[17] + r22 * f[20]
        out[9] = u0 + r00 * f[21] + r01 * f[22] + r02 * f[23]
        out[10] = u1 + r10 * f[21] + r11 * f[22] + r12 * f[23]
        out[11] = u2 + r20 * f[21] + r21 * f[22] + r22 * f[23]


@kernel
def _tree_jacobians(q, ints, floats, body_node, out):
    """``out[b] = J_B(Bo)`` (6, nv) of each body, expressed in B (Drake's kV rows
    ``[angular; translational]``)."""
    pose = np.empty((ints.shape[0], 18))
    forward_kinematics(q, ints, floats, pose)
    out[:] = 0.0
    col = np.empty(6)  # one column, world frame
    for b in range(body_node.shape[0]):
        nb = body_node[b]
        node = nb
        while node >= 0:
            kind = ints[node, 1]
            if kind != 0:
                v = ints[node, 3]
                if kind == 1:
                    r0 = pose[nb, 9] - pose[node, 15]
                    r1 = pose[nb, 10] - pose[node, 16]
                    r2 = pose[nb, 11] - pose[node, 17]
                    a0, a1, a2 = pose[node, 12], pose[node, 13], pose[node, 14]
                    col[0], col[1], col[2] = a0, a1, a2
                    col[3] = a1 * r2 - a2 * r1
                    col[4] = a2 * r0 - a0 * r2
                    col[5] = a0 * r1 - a1 * r0
                else:
                    col[0], col[1], col[2] = 0.0, 0.0, 0.0
                    col[3], col[4], col[5] = pose[node, 12], pose[node, 13], pose[node, 14]
                for i in range(3):  # R_BW = R_WB^T
                    out[b, i, v] = (pose[nb, i] * col[0] + pose[nb, 3 + i] * col[1]
                                    + pose[nb, 6 + i] * col[2])
                    out[b, 3 + i, v] = (pose[nb, i] * col[3] + pose[nb, 3 + i] * col[4]
                                        + pose[nb, 6 + i] * col[5])
            node = ints[node, 0]


@kernel
def world_jacobians(q, ints, floats, body_node, pose, out):
    """``pose`` (K, 18): :func:`forward_kinematics`'s rows; ``out[b]`` (6, nv): body
    b's ``J_B(Bo)`` expressed in the world (``CalcJacobianSpatialVelocity(kV, B, 0,
    world, world)``)."""
    forward_kinematics(q, ints, floats, pose)
    _tree_jacobians(q, ints, floats, body_node, out)
    column = np.empty(3)
    for b in range(body_node.shape[0]):
        row = body_node[b]
        for v in range(out.shape[2]):
            for half in range(2):
                for i in range(3):
                    column[i] = out[b, 3 * half + i, v]
                for i in range(3):
                    out[b, 3 * half + i, v] = (pose[row, 3 * i] * column[0]
                                               + pose[row, 3 * i + 1] * column[1]
                                               + pose[row, 3 * i + 2] * column[2])


@kernel
def _tree_torque(q, ints, floats, body_node, wrench, hit, tau):
    """``tau = sum_b J_B(Bo)^T wrench[b]`` over the bodies with ``hit[b]``; wrenches
    ``[M; F]`` about Bo, expressed in B.  Non-finite q gives NaN."""
    tau[:] = 0.0
    for i in range(q.shape[0]):
        if not np.isfinite(q[i]):
            tau[:] = np.nan
            return
    pose = np.empty((ints.shape[0], 18))  # work arrays are the call's own (thread-safe)
    forward_kinematics(q, ints, floats, pose)
    for b in range(body_node.shape[0]):
        if not hit[b]:
            continue
        nb = body_node[b]
        g = pose[nb]
        w = wrench[b]
        # R_WB [M; F]
        m0 = g[0] * w[0] + g[1] * w[1] + g[2] * w[2]
        m1 = g[3] * w[0] + g[4] * w[1] + g[5] * w[2]
        m2 = g[6] * w[0] + g[7] * w[1] + g[8] * w[2]
        f0 = g[0] * w[3] + g[1] * w[4] + g[2] * w[5]
        f1 = g[3] * w[3] + g[4] * w[4] + g[5] * w[5]
        f2 = g[6] * w[3] + g[7] * w[4] + g[8] * w[5]
        node = nb
        while node >= 0:
            kind = ints[node, 1]
            if kind != 0:
                j = pose[node]
                a0, a1, a2 = j[12], j[13], j[14]
                if kind == 1:  # a . (M + r x F), r from the joint axis to Bo
                    r0, r1, r2 = g[9] - j[15], g[10] - j[16], g[11] - j[17]
                    t = (a0 * (m0 + r1 * f2 - r2 * f1) + a1 * (m1 + r2 * f0 - r0 * f2)
                         + a2 * (m2 + r0 * f1 - r1 * f0))
                else:
                    t = a0 * f0 + a1 * f1 + a2 * f2
                tau[ints[node, 3]] += t
            node = ints[node, 0]


@kernel
def _accumulate_about_origin(rows, point, wrench, active, total, hit):
    """``total[rows[k]] += [M + p x F; F]`` (the wrench about Bo) for active k."""
    for k in range(rows.shape[0]):
        if not active[k]:
            continue
        r = rows[k]
        p0, p1, p2 = point[k, 0], point[k, 1], point[k, 2]
        f0, f1, f2 = wrench[k, 3], wrench[k, 4], wrench[k, 5]
        total[r, 0] += wrench[k, 0] + (p1 * f2 - p2 * f1)
        total[r, 1] += wrench[k, 1] + (p2 * f0 - p0 * f2)
        total[r, 2] += wrench[k, 2] + (p0 * f1 - p1 * f0)
        total[r, 3] += f0
        total[r, 4] += f1
        total[r, 5] += f2
        hit[r] = True


@kernel
def one_source_torque(q, ints, floats, body_node, rows, point, wrench, active, tau):
    """:func:`_accumulate_about_origin` of one source, then :func:`_tree_torque`."""
    total = np.zeros((body_node.shape[0], 6))
    hit = np.zeros(body_node.shape[0], np.bool_)
    _accumulate_about_origin(rows, point, wrench, active, total, hit)
    _tree_torque(q, ints, floats, body_node, total, hit, tau)


@kernel
def pose_matrix(row, out):
    """``out`` (3, 4) = ``[R_WC | p_WC]`` of a :func:`forward_kinematics` pose row."""
    for a in range(3):
        for c in range(3):
            out[a, c] = row[3 * a + c]
        out[a, 3] = row[9 + a]


def tree_body_poses(tree: KinematicTree, q: np.ndarray) -> np.ndarray:
    """World poses ``[R_WB | p_WB]`` (B, 3, 4) of the tree's bodies for the instance's ``q``.

    Compiled (:func:`forward_kinematics`); a kernel that needs the poses of
    some bodies can call :func:`forward_kinematics` itself and read rows
    ``body_node`` of its ``pose`` (K, 18): ``[R_WC (9, row-major), p_WC (3), ...]``
    (:func:`pose_matrix` makes one such row a 3 x 4 matrix).
    """
    pose = np.empty((tree.ints.shape[0], 18))
    forward_kinematics(np.asarray(q, float), tree.ints, tree.floats, pose)
    rows = pose[tree.body_node]
    out = np.empty((len(tree.body_node), 3, 4))
    out[:, :, :3] = rows[:, :9].reshape(-1, 3, 3)
    out[:, :, 3] = rows[:, 9:12]
    return out


def tree_jacobians(tree: KinematicTree, q: np.ndarray) -> np.ndarray:
    """Stacked ``J_B(Bo)`` (B, 6, nv) of ``tree``'s bodies at the instance's ``q``,
    expressed in B: what ``CalcJacobianSpatialVelocity(kV, B, 0, world, B)`` gives."""
    out = np.zeros((len(tree.body_node), 6, tree.nv))
    _tree_jacobians(np.ascontiguousarray(q, dtype=float), tree.ints, tree.floats,
                    tree.body_node, out)
    return out


def tree_torque(tree: KinematicTree, q: np.ndarray, wrench: np.ndarray,
                hit: np.ndarray | None = None) -> np.ndarray:
    """``sum_b J_B(Bo)^T W_b`` (nv,) for wrenches (B, 6) about each body origin, in B."""
    wrench = np.ascontiguousarray(wrench, dtype=float)
    hit = np.ones(len(wrench), bool) if hit is None else np.ascontiguousarray(hit, bool)
    tau = np.zeros(tree.nv)
    _tree_torque(np.ascontiguousarray(q, dtype=float), tree.ints, tree.floats,
                 tree.body_node, wrench, hit, tau)
    return tau


# --------------------------------------------------------------------------- system

class JacobianTransposeTorque(Stage):
    """Superimposed ``J^T [M; F]`` over all links of all wrench sources.

    .. code-block:: text

                            ┌─────────────────────────┐
      robot.state_measured ─┤                         │
          link_wrenches_0 ─┤ JacobianTransposeTorque ├─ robot.joint_torques
                      ... ─┤                         │
        link_wrenches_k-1 ─┤                         │
                            └─────────────────────────┘

    - ``robot.state_measured``: the robot instance's ``[q; v]``; only q is used
      (by the own kinematics kernel, or written into the system's *own* plant
      context, created once, never the station plant's).
    - ``link_wrenches_i`` (names configurable): abstract :class:`LinkWrenches`;
      each value's ``body_names`` must be bodies of the robot instance.
    - ``robot.joint_torques``: generalized forces over the robot instance's
      velocities (nv = 13 for the robot), columns of other instances dropped.
      Non-finite q gives a NaN output (the controller faults on it).

    No state: a function of its inputs.
    """

    name = "jacobian_transpose"

    def __init__(self, plant: MultibodyPlant,
                 model_instance: ModelInstanceIndex | str | None = None,
                 body_names: Sequence[str] | None = None, *, num_wrench_inputs: int = 1,
                 wrench_input_names: Sequence[str] | None = None):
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
        # Own kinematics (a kernel over the joint tree) when every path is made of
        # revolute / prismatic / weld joints of the instance; else Drake's Jacobians.
        self._tree = kinematic_tree(plant, instance, self.body_names)
        self._last: tuple[tuple[str, ...] | None, np.ndarray | None] = (None, None)

        self.wrench_input_names = tuple(wrench_input_names)
        model = LinkWrenches.zeros(())
        self.inputs = (Input(PORT_ROBOT_STATE, size=self._nq + nv),
                       *(Input(name, model=model) for name in self.wrench_input_names))
        self.outputs = (Output(PORT_JOINT_TORQUES, size=nv, calc=self._calc_joint_torques,
                               reads=(PORT_ROBOT_STATE, *self.wrench_input_names)),)

    def _rows(self, names: tuple[str, ...]) -> np.ndarray:
        """Our body index of each row of a value with these ``body_names``."""
        last_names, last_rows = self._last  # one tuple: consistent without locks
        if names is last_names:  # the same tuple as last time: no hashing
            return last_rows
        rows = self._maps.get(names)
        if rows is None:
            unknown = [n for n in names if n not in self._body_index]
            if unknown:
                raise ValueError(f"JacobianTransposeTorque: bodies {unknown} are not among "
                                 f"the bodies it was built for {list(self.body_names)}")
            rows = np.array([self._body_index[n] for n in names], dtype=np.int64)
            self._maps[names] = rows
        self._last = (names, rows)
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

    def _calc_joint_torques(self, state, inputs, out: np.ndarray) -> None:
        self.joint_torques(inputs[PORT_ROBOT_STATE],
                           [inputs[name] for name in self.wrench_input_names], out)

    def one_source_constants(self, body_names: tuple[str, ...]) -> tuple | None:
        """``(nq, ints, floats, body_node, rows)`` for :func:`one_source_torque` of a
        wrench value with these ``body_names`` (``q = x[:nq]``); None when this
        system uses Drake's Jacobians (a joint the kernel does not model)."""
        tree = self._tree
        if tree is None:
            return None
        return (self._nq, tree.ints, tree.floats, tree.body_node, self._rows(body_names))

    def joint_torques(self, x: np.ndarray, wrenches: Sequence[LinkWrenches],
                      out: np.ndarray) -> None:
        """Writes sum_b J_b(q)ᵀ W_b of every source's link wrenches at state x into out.

        The system's output calculation without a context (the fused controller
        calls it too); ``wrenches``: one :class:`LinkWrenches` per wrench input.
        """
        q = x[:self._nq]
        if self._tree is None:
            self._with_drake(q, wrenches, out)
            return
        # Accumulate every source's wrench about each body's origin Bo, then one
        # kernel: forward kinematics and sum_b J_B^T W_b.
        tree = self._tree
        if len(wrenches) > 1:  # a source with no active link adds nothing: leave it out
            wrenches = [w for w in wrenches if w.active.any()] or wrenches[:1]
        if len(wrenches) == 1:  # the common case: one kernel call
            value = wrenches[0]
            one_source_torque(q, tree.ints, tree.floats, tree.body_node,
                               self._rows(value.body_names), value.point, value.wrench,
                               value.active, out)
            return
        total = np.zeros((len(self.body_names), 6))
        hit = np.zeros(len(self.body_names), bool)
        for value in wrenches:
            _accumulate_about_origin(self._rows(value.body_names), value.point, value.wrench,
                                     value.active, total, hit)
        _tree_torque(q, tree.ints, tree.floats, tree.body_node, total, hit, out)

    def _with_drake(self, q: np.ndarray, wrenches: Sequence[LinkWrenches],
                    out: np.ndarray) -> None:
        """The general path: Drake's Jacobians (any joint type)."""
        if np.count_nonzero(np.isfinite(q)) != len(q):
            out[:] = np.nan
            return
        # Accumulate every source's wrench about each body's origin Bo.
        total = np.zeros((len(self.body_names), 6))
        hit = np.zeros(len(self.body_names), bool)
        for value in wrenches:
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
            out[:] = self._zero_torque
            return
        tau = torque_from_wrenches(self._jacobians(q, touched), total[touched])
        out[:] = tau if self._v_index is None else tau[self._v_index]


__all__ = ["JacobianTransposeTorque", "KinematicTree", "kinematic_tree",
           "forward_kinematics", "one_source_torque", "pose_matrix", "resolve_model_instance",
           "torque_from_wrenches", "tree_body_poses", "tree_jacobians", "tree_torque",
           "world_jacobians"]
