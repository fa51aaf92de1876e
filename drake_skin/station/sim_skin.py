"""The simulated skin: plant contacts → the CAN frames the real segments would send.

.. code-block:: text

                          ┌───────────────┐
    sim.contact_results ─►│ SimulatedSkin ├─► skin.frames (list[can.Message])
    sim.body_poses ──────►│               ├─► sim.skin_truth (per-segment truth)
    robot.state_measured ►│               │
                          └───────────────┘

The touched segments' body poses come from the robot's own forward kinematics
(``jacobian_torque.forward_kinematics``) of ``robot.state_measured`` when that
input is connected (plant.get_state_output_port(robot)), else from
``sim.body_poses`` (same poses to ~1e-12).

Every tick (the control period) it finds the contacts on each segment's
collision geometry (point contact and hydroelastic); a segment with several
reports one pressure spot, their force-weighted mean, and one pressure, the
normal force, as the resistive foam does.  The spot is mapped to (λ, α) on the
segment's patch and then to voltages through the segment's *true* voltage quad,
which differs from the nominal calibration by a seeded per-segment distortion;
noise and 12-bit ADC quantization are added.  Frames leave by the skin's
event-driven protocol (:class:`drake_skin.skin.protocol.SkinTransmitter`):
pressed segments at their maximum rate, idle ones as keep-alives.

Cost: the state is one discrete vector and a tick is one compiled kernel
(:func:`skin_tick`) after reading the contact results; the outputs are built
from the state (cached by Drake); the per-segment
math (locating the spot, the readings) runs in compiled kernels
(:func:`locate_touches`, :func:`readings`), tested against the numpy
reference (``locate_on_patch`` of ``tests/oracles/segments_reference.py``,
``segments.contact_points``).
"""

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.systems.framework import LeafSystem

from drake_skin.controller.jacobian_torque import forward_kinematics, kinematic_tree, pose_matrix
from drake_skin.jit import kernel
from drake_skin.signals import (
    PORT_ROBOT_STATE,
    PORT_SIM_BODY_POSES,
    PORT_SIM_CONTACT_RESULTS,
    PORT_SKIN_FRAMES,
    PORT_SKIN_STATE,
    PORT_SKIN_TRUTH,
)
from drake_skin.skin.frames import (
    FrameList,
    SkinFrameCodec,
    Status,
    encode_word,
    messages_from_halves,
)
from drake_skin.skin.layout import SkinLayout
from drake_skin.skin.protocol import TransmitConfig, transmit_due, transmit_step
from drake_skin.skin.segments import DELTA_RTOL, quad_is_valid
from drake_skin.station.config import SimSkinConfig

V_MIN, V_MAX = 0.0, 5.0


@dataclass
class SkinTruth:
    """What the skin really felt this tick (simulation only, for tests)."""

    pressed: np.ndarray  # (N,) bool
    force: np.ndarray  # (N,) normal force [N]
    point_link: np.ndarray  # (N, 3) force-weighted contact spot, link frame
    lam_alpha: np.ndarray  # (N, 2)


NOISE_TABLE_SIZE = 1 << 16
_SATURATED, _IDLE = int(Status.SATURATED), int(Status.IDLE)


# --------------------------------------------------------------------------- the sensor's math
#
# ``feel`` maps each touched segment's force-weighted contact spot (link frame)
# to (λ, α) on its patch as the oracle ``locate_on_patch`` (tests/oracles/)
# does, then clamps to [0, 1]² and takes the patch normal there
# (``segments.contact_points``).  For the few segments a contact touches, numpy's
# per-call overhead dominates, so the same arithmetic runs compiled, per
# segment: the constants of each patch are tabulated once (:func:`patch_tables`).


def patch_tables(corners: np.ndarray, normals: np.ndarray, *, rtol: float = 1e-12) -> tuple:
    """Per-segment constants of :func:`locate_touches`: ``(sn, edges, e6, tol2, centre,
    basis, q)``, the quantities ``locate_on_patch`` and its initial guess derive from
    the corners (N, 4, 3) and normals (N, 4, 3), in the same arithmetic."""
    s = np.asarray(corners, dtype=float)
    nrm = np.broadcast_to(np.asarray(normals, dtype=float), s.shape)
    sn = np.ascontiguousarray(np.concatenate([s, nrm], axis=-1))  # (N, 4, 6)
    edges = np.ascontiguousarray(np.stack([sn[:, 3, :], sn[:, 1, :]], axis=1)
                                 - sn[:, 0:1, :])  # (N, 2, 6)
    e6 = np.ascontiguousarray(sn[:, 2, :] - sn[:, 3, :] - sn[:, 1, :] + sn[:, 0, :])
    tol2 = rtol * rtol * np.sum(edges[..., :3] ** 2, axis=(-2, -1))
    # The initial guess: the 2-D inverse in the corners' best-fit plane.
    centre = np.mean(s, axis=-2)
    plane = np.cross(s[:, 2, :] - s[:, 0, :], s[:, 1, :] - s[:, 3, :])
    plane = plane / np.sqrt(np.einsum("...i,...i->...", plane, plane))[:, None]
    e1 = (s[:, 3, :] + s[:, 2, :]) - (s[:, 0, :] + s[:, 1, :])  # along λ
    e1 = e1 - plane * np.einsum("...i,...i->...", e1, plane)[:, None]
    e1 = e1 / np.sqrt(np.einsum("...i,...i->...", e1, e1))[:, None]
    basis = np.ascontiguousarray(np.stack([e1, np.cross(plane, e1)], axis=-2))  # (N, 2, 3)
    q = np.ascontiguousarray((s - centre[:, None, :]) @ np.swapaxes(basis, -1, -2))  # (N, 4, 2)
    return sn, edges, e6, tol2, np.ascontiguousarray(centre), basis, q


@kernel
def _quad_inverse(q: np.ndarray, ux: float, uy: float) -> tuple:
    """(λ, α) of (ux, uy) in the 2-D quad ``q`` (4, 2): ``segments.QuadInverse`` with
    its Newton polish, for one point (the same arithmetic, scalar)."""
    v1x, v1y = q[0, 0], q[0, 1]
    ax, ay = q[3, 0] - v1x, q[3, 1] - v1y
    bx, by = q[1, 0] - v1x, q[1, 1] - v1y
    ex, ey = q[2, 0] - q[1, 0] - ax, q[2, 1] - q[1, 1] - ay
    ab = ax * by - ay * bx
    A = ex * by - ey * bx
    F = ex * ay - ey * ax
    sgn = 1.0 if ab + 0.5 * (A - F) >= 0.0 else -1.0
    dx, dy = ux - v1x, uy - v1y
    G = dx * by - dy * bx
    B = dx * ay - dy * ax
    de = dx * ey - dy * ex
    D = de - ab
    C = de + ab
    FG4 = 4.0 * F * G
    DD = D * D
    delta = DD - FG4
    no_preimage = delta < -DELTA_RTOL * (DD + abs(FG4))
    r = sgn * np.sqrt(max(delta, 0.0))
    t, t2 = D + r, D - r
    lam = t / (-2.0 * F) if abs(t) >= abs(t2) else (-2.0 * G) / t2
    t, t2 = C - r, C + r
    alpha = t / (-2.0 * A) if abs(t) >= abs(t2) else (-2.0 * B) / t2
    j1x, j1y = ax + alpha * ex, ay + alpha * ey
    j2x, j2y = bx + lam * ex, by + lam * ey
    rx = lam * ax + alpha * j2x - dx
    ry = lam * ay + alpha * j2y - dy
    det = j1x * j2y - j1y * j2x
    if no_preimage or det == 0.0:
        det = np.inf
    lam -= (rx * j2y - ry * j2x) / det
    alpha -= (j1x * ry - j1y * rx) / det
    return lam, alpha


@kernel
def _locate_on_patch(sn, edges, e6, tol2, centre, basis, q, i, x, iterations) -> tuple:
    """(λ, α) of the link-frame point ``x`` (3,) on patch ``i``: ``locate_on_patch``'s
    initial guess and Newton steps for one point (height not computed)."""
    d0, d1, d2 = x[0] - centre[i, 0], x[1] - centre[i, 1], x[2] - centre[i, 2]
    xq0 = d0 * basis[i, 0, 0] + d1 * basis[i, 0, 1] + d2 * basis[i, 0, 2]
    xq1 = d0 * basis[i, 1, 0] + d1 * basis[i, 1, 1] + d2 * basis[i, 1, 2]
    lam, alpha = _quad_inverse(q[i], xq0, xq1)
    lam = min(max(lam, -0.5), 1.5) if np.isfinite(lam) else 0.5
    alpha = min(max(alpha, -0.5), 1.5) if np.isfinite(alpha) else 0.5
    P = np.empty(3)
    m = np.empty(3)
    r = np.empty(3)
    c1 = np.empty(3)
    c2 = np.empty(3)
    k = 0.0
    for it in range(iterations + 1):
        w0 = (1.0 - lam) * (1.0 - alpha)
        w1 = (1.0 - lam) * alpha
        w2 = lam * alpha
        w3 = lam * (1.0 - alpha)
        for j in range(3):
            P[j] = w0 * sn[i, 0, j] + w1 * sn[i, 1, j] + w2 * sn[i, 2, j] + w3 * sn[i, 3, j]
            m[j] = (w0 * sn[i, 0, j + 3] + w1 * sn[i, 1, j + 3] + w2 * sn[i, 2, j + 3]
                    + w3 * sn[i, 3, j + 3])
        if it == 0:
            xm = (x[0] - P[0]) * m[0] + (x[1] - P[1]) * m[1] + (x[2] - P[2]) * m[2]
            k = xm / (m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
        for j in range(3):
            r[j] = P[j] + k * m[j] - x[j]
        if it == iterations or not (r[0] * r[0] + r[1] * r[1] + r[2] * r[2] > tol2[i]):
            break
        # Jacobian columns [∂(P + k m)/∂λ, ∂/∂α, m]; Cramer's rule with the adjugate.
        for j in range(3):
            c1[j] = (edges[i, 0, j] + alpha * e6[i, j]) + k * (edges[i, 0, j + 3]
                                                              + alpha * e6[i, j + 3])
            c2[j] = (edges[i, 1, j] + lam * e6[i, j]) + k * (edges[i, 1, j + 3]
                                                            + lam * e6[i, j + 3])
        a0 = c2[1] * m[2] - c2[2] * m[1]  # c2 × m
        a1 = c2[2] * m[0] - c2[0] * m[2]
        a2 = c2[0] * m[1] - c2[1] * m[0]
        b0 = m[1] * c1[2] - m[2] * c1[1]  # m × c1
        b1 = m[2] * c1[0] - m[0] * c1[2]
        b2 = m[0] * c1[1] - m[1] * c1[0]
        g0 = c1[1] * c2[2] - c1[2] * c2[1]  # c1 × c2
        g1 = c1[2] * c2[0] - c1[0] * c2[2]
        g2 = c1[0] * c2[1] - c1[1] * c2[0]
        den = c1[0] * a0 + c1[1] * a1 + c1[2] * a2
        s0 = (a0 * r[0] + a1 * r[1] + a2 * r[2]) / den
        s1 = (b0 * r[0] + b1 * r[1] + b2 * r[2]) / den
        s2 = (g0 * r[0] + g1 * r[1] + g2 * r[2]) / den
        lam -= s0 if np.isfinite(s0) else 0.0
        alpha -= s1 if np.isfinite(s1) else 0.0
        k -= s2 if np.isfinite(s2) else 0.0
    return lam, alpha


@kernel
def locate_touches(segment, sign, force, point, X_WB, sn, edges, e6, tol2, centre, basis, q,
                   press_threshold, out_force, out_point, out_lam_alpha, out_pressed) -> int:
    """What each segment feels from the contacts on it: the kernel of ``SimulatedSkin.feel``.

    Contact ``c`` acts on segment ``segment[c]`` with the world force
    ``sign[c] * force[c]`` (on the segment's body) at the world point
    ``point[c]``.  Per segment the spot is the force-magnitude-weighted mean of
    its points and the force the sum; both go to the link frame (``X_WB`` (N, 3,
    4), the body poses ``[R | p]``, read for touched segments only); the spot is
    located on the patch (``locate_on_patch``), clamped to [0, 1]², and the
    normal force is the compressive part along the patch normal there.  Writes
    the touched segments' rows of ``out_force`` (N,), ``out_point`` (N, 3),
    ``out_lam_alpha`` (N, 2) and ``out_pressed`` (N,) (force above
    ``press_threshold``); returns the number of touched segments.
    """
    n = out_force.shape[0]
    weight = np.zeros(n)
    point_w = np.zeros((n, 3))
    force_w = np.zeros((n, 3))
    for c in range(segment.shape[0]):
        i = segment[c]
        w = np.sqrt(force[c, 0] * force[c, 0] + force[c, 1] * force[c, 1]
                    + force[c, 2] * force[c, 2])
        weight[i] += w
        for j in range(3):
            point_w[i, j] += w * point[c, j]
            force_w[i, j] += sign[c] * force[c, j]
    x = np.empty(3)
    f = np.empty(3)
    touched = 0
    for i in range(n):
        if not weight[i] > 0.0:
            continue
        touched += 1
        for j in range(3):  # X_BW = X_WB⁻¹: x = Rᵀ p_W − Rᵀ p_WB, f = Rᵀ f_W
            xw = 0.0
            pb = 0.0
            fw = 0.0
            for a in range(3):
                xw += X_WB[i, a, j] * (point_w[i, a] / weight[i])
                pb += X_WB[i, a, j] * X_WB[i, a, 3]
                fw += X_WB[i, a, j] * force_w[i, a]
            x[j] = xw - pb
            f[j] = fw
        lam, alpha = _locate_on_patch(sn, edges, e6, tol2, centre, basis, q, i, x, 10)
        lam = 0.0 if lam < 0.0 else (1.0 if lam > 1.0 else lam)
        alpha = 0.0 if alpha < 0.0 else (1.0 if alpha > 1.0 else alpha)
        w0 = (1.0 - lam) * (1.0 - alpha)
        w1 = (1.0 - lam) * alpha
        w2 = lam * alpha
        w3 = lam * (1.0 - alpha)
        nx = w0 * sn[i, 0, 3] + w1 * sn[i, 1, 3] + w2 * sn[i, 2, 3] + w3 * sn[i, 3, 3]
        ny = w0 * sn[i, 0, 4] + w1 * sn[i, 1, 4] + w2 * sn[i, 2, 4] + w3 * sn[i, 3, 4]
        nz = w0 * sn[i, 0, 5] + w1 * sn[i, 1, 5] + w2 * sn[i, 2, 5] + w3 * sn[i, 3, 5]
        norm = np.sqrt(nx * nx + ny * ny + nz * nz)
        if norm > 0.0:
            nx, ny, nz = nx / norm, ny / norm, nz / norm
        # The foam feels the compressive normal force (force on the link along −n).
        fn = -(f[0] * nx + f[1] * ny + f[2] * nz)
        out_force[i] = fn if (fn > 0.0 or np.isnan(fn)) else 0.0
        for j in range(3):
            out_point[i, j] = x[j]
        out_lam_alpha[i, 0] = lam
        out_lam_alpha[i, 1] = alpha
        out_pressed[i] = out_force[i] > press_threshold
    return touched


def distort_quads(nominal: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Nominal quads (N, 4, 2) moved by N(0, σ) per corner, kept valid and in 0–5 V."""
    true = nominal.copy()
    todo = np.ones(len(nominal), bool)
    for _ in range(100):
        if not todo.any():
            break
        trial = nominal[todo] + rng.normal(0.0, sigma, nominal[todo].shape)
        ok = quad_is_valid(trial) & np.all((trial > V_MIN) & (trial < V_MAX), axis=(1, 2))
        idx = np.flatnonzero(todo)
        true[idx[ok]] = trial[ok]
        todo[idx[ok]] = False
    return true


@kernel
def _clip(u: float) -> float:
    """``np.clip(u, V_MIN, V_MAX)`` (NaN stays NaN)."""
    return V_MIN if u < V_MIN else (V_MAX if u > V_MAX else u)


@kernel
def readings(idx, pressed, lam_alpha, force, idle, true_voltages, true_tare, true_k_press,
             noise_table, position, voltage_noise, pressure_noise, ux, uy, up, status) -> int:
    """The readings the segments ``idx`` (k,) send: ``ux, uy, up`` [V] and ``status`` (k,).

    A pressed segment reads its spot (λ, α) through its true voltage quad, an
    unpressed one the patch centre; the pressure channel reads the true tare
    plus force / true k_press.  Gaussian noise (the seeded table, read in order
    from ``position``: first 2k values for (ux, uy) row by row, then k for up)
    and the 0–5 V range (clipped, ``Status.SATURATED``) as the ADC;
    ``Status.IDLE`` from the transmitter's idle flags.  Returns the new noise
    position.
    """
    size = noise_table.shape[0]
    k = idx.shape[0]
    for j in range(k):
        i = idx[j]
        lam, alpha = (lam_alpha[i, 0], lam_alpha[i, 1]) if pressed[i] else (0.5, 0.5)
        w0 = (1.0 - lam) * (1.0 - alpha)
        w1 = (1.0 - lam) * alpha
        w2 = lam * alpha
        w3 = lam * (1.0 - alpha)
        v = true_voltages[i]
        ux[j] = (w0 * v[0, 0] + w1 * v[1, 0] + w2 * v[2, 0] + w3 * v[3, 0]
                 + voltage_noise * noise_table[(position + 2 * j) % size])
        uy[j] = (w0 * v[0, 1] + w1 * v[1, 1] + w2 * v[2, 1] + w3 * v[3, 1]
                 + voltage_noise * noise_table[(position + 2 * j + 1) % size])
        f = force[i] if pressed[i] else 0.0
        up[j] = (true_tare[i] + f / true_k_press[i]
                 + pressure_noise * noise_table[(position + 2 * k + j) % size])
    for j in range(k):
        saturated = (up[j] >= V_MAX or ux[j] >= V_MAX or uy[j] >= V_MAX
                     or ux[j] <= V_MIN or uy[j] <= V_MIN)
        ux[j] = _clip(ux[j])
        uy[j] = _clip(uy[j])
        up[j] = _clip(up[j])
        status[j] = ((_SATURATED if saturated else 0) | (_IDLE if idle[idx[j]] else 0))
    return (position + 3 * k) % size


# --------------------------------------------------------------------------- the tick
#
# The skin's whole state is one discrete vector (Drake copies numbers cheaply;
# the outputs are built from it, cached by Drake per state):
#
#   [touched, noise position, frame count k, frame time, pose source, 0, 0, 0,
#    last_sent (N), counter (N), idle (N), sent_count (N)   -- the transmitter
#    pressed (N), force (N), point_link (3N), lam_alpha (2N) -- the truth
#    frame can ids (N), frame data (2N: low, high 32 bits per frame)]
#
# and one compiled kernel, :func:`skin_tick`, does a tick's work on it: the
# touched segments' truth (:func:`locate_touches`, the body poses by the robot's
# forward kinematics or given), the transmit rule (``skin_protocol``), the
# readings (:func:`readings`) and the frames' data (``can_frames.encode_word``).

_TOUCHED, _NOISE, _COUNT, _TIME, _SOURCE = 0, 1, 2, 3, 4
_HEADER = 8
# Pose source (state slot _SOURCE): not yet known, forward kinematics of the
# robot state input, the plant's body poses input.
_SOURCE_UNKNOWN, _SOURCE_FK, _SOURCE_POSES = 0.0, 1.0, 2.0
# Block offsets in units of N after the header.
_LAST, _COUNTER, _IDLE_B, _SENT, _PRESSED, _FORCE, _POINT, _LAM, _IDS, _DATA = (
    0, 1, 2, 3, 4, 5, 6, 9, 11, 12)
_STATE_BLOCKS = 14
# Float parameters (head of the packed constants).
_P_THRESHOLD, _P_VNOISE, _P_PNOISE, _P_MIN_INTERVAL, _P_KEEPALIVE = 0, 1, 2, 3, 4
_NUM_PARAMS = 8
# Int header: N, fk nodes, noise table size, then offsets of the float tables
# (_F_*) and of the int tables (_I_*).
_F_TABLES = ("sn", "edges", "e6", "tol2", "centre", "basis", "q", "voltages", "tare", "k_press",
             "can_ids", "dead", "fk_floats", "scaling", "noise")
_I_TABLES = ("seg_node", "fk_ints", "fields", "id_ok")
_I_HEAD = 3


def pack_constants(arrays_f: dict, arrays_i: dict, params) -> tuple[np.ndarray, np.ndarray]:
    """The constants of :func:`skin_tick` as one float64 and one int64 array (a kernel
    call with two arguments instead of twenty): ``params`` then the ``_F_TABLES``
    flattened; the int array holds N, the forward-kinematics node count and the
    noise table size, the offsets of every table, then the ``_I_TABLES``."""
    head = _I_HEAD + len(_F_TABLES) + len(_I_TABLES)
    floats = [np.asarray(params, float).ravel()]
    offsets_f, offsets_i, ints = [], [], []
    at = _NUM_PARAMS
    floats[0] = np.concatenate([floats[0], np.zeros(_NUM_PARAMS - len(floats[0]))])
    for name in _F_TABLES:
        a = np.asarray(arrays_f[name], float).ravel()
        offsets_f.append(at)
        floats.append(a)
        at += len(a)
    at = head
    for name in _I_TABLES:
        a = np.asarray(arrays_i[name], np.int64).ravel()
        offsets_i.append(at)
        ints.append(a)
        at += len(a)
    header = [len(arrays_f["tol2"]), len(np.asarray(arrays_i["fk_ints"]).reshape(-1, 4)),
              len(arrays_f["noise"])]
    cf = np.ascontiguousarray(np.concatenate(floats))
    ci = np.ascontiguousarray(np.concatenate([np.array(header + offsets_f + offsets_i,
                                                       np.int64)] + ints))
    # Writeable on purpose: numba types read-only arrays on its slow path (~2 us each).
    return cf, ci


@kernel
def _segment_tables(cf, ci) -> tuple:
    """Views of the per-segment tables packed by :func:`pack_constants`."""
    n = ci[0]
    o = ci[_I_HEAD:]
    return (cf[o[0]:o[0] + 24 * n].reshape((n, 4, 6)), cf[o[1]:o[1] + 12 * n].reshape((n, 2, 6)),
            cf[o[2]:o[2] + 6 * n].reshape((n, 6)), cf[o[3]:o[3] + n],
            cf[o[4]:o[4] + 3 * n].reshape((n, 3)), cf[o[5]:o[5] + 6 * n].reshape((n, 2, 3)),
            cf[o[6]:o[6] + 8 * n].reshape((n, 4, 2)), cf[o[7]:o[7] + 8 * n].reshape((n, 4, 2)),
            cf[o[8]:o[8] + n], cf[o[9]:o[9] + n], cf[o[10]:o[10] + n], cf[o[11]:o[11] + n])


@kernel
def skin_tick(x, t, n_hit, seg0, sign0, f0, p0, extra, q, work, cf, ci) -> int:
    """One tick of the simulated skin on its state vector ``x`` (in place).

    The contacts on segments: ``n_hit`` of them, the first ``(seg0, sign0, f0,
    p0)`` (segment, sign, world force (3,), world point (3,), as
    :func:`locate_touches` takes them), the others rows ``[segment, sign, force,
    point]`` of ``extra``.  The touched segments' body poses: by the robot's
    forward kinematics of ``q`` (its positions first) if the state's pose source
    says so, else already in ``work[:12N]`` (N, 3, 4).  Writes the truth, steps
    the transmitter, and for the segments that send the readings (noise from
    the state's position) and their frames' data.  Returns 0, or 1 if a frame
    fails the codec's checks (the frames' index, ux, uy, up, status and
    counter are then in ``work``, rows after the poses, for the error).
    """
    n, nk = ci[0], ci[1]
    o = ci[_I_HEAD:]
    no = len(_F_TABLES)
    sn, edges, e6, tol2, centre, basis, qp, tv, tare, kp, can_ids, dead = _segment_tables(cf, ci)
    fk_floats = cf[o[12]:o[12] + 27 * nk].reshape((nk, 27))
    scaling = cf[o[13]:o[13] + 12].reshape((4, 3))
    noise = cf[o[14]:o[14] + ci[2]]
    seg_node = ci[o[no]:o[no] + n]
    fk_ints = ci[o[no + 1]:o[no + 1] + 4 * nk].reshape((nk, 4))
    fields = ci[o[no + 2]:o[no + 2] + 14].reshape((7, 2))
    id_ok = ci[o[no + 3]:o[no + 3] + n]
    b = _HEADER
    last_sent = x[b + _LAST * n:b + (_LAST + 1) * n]
    counter = x[b + _COUNTER * n:b + (_COUNTER + 1) * n]
    idle, sent = x[b + _IDLE_B * n:b + (_IDLE_B + 1) * n], x[b + _SENT * n:b + (_SENT + 1) * n]
    t_pressed = x[b + _PRESSED * n:b + (_PRESSED + 1) * n]
    t_force = x[b + _FORCE * n:b + (_FORCE + 1) * n]
    t_point = x[b + _POINT * n:b + (_POINT + 3) * n].reshape((n, 3))
    t_lam = x[b + _LAM * n:b + (_LAM + 2) * n].reshape((n, 2))
    f_ids = x[b + _IDS * n:b + (_IDS + 1) * n]
    f_data = x[b + _DATA * n:b + (_DATA + 2) * n]
    # 1. What the skin feels.
    if x[_TOUCHED] != 0.0:
        for j in range(b + _PRESSED * n, b + (_LAM + 2) * n):
            x[j] = 0.0
        x[_TOUCHED] = 0.0
    if n_hit > 0:
        segment = np.empty(n_hit, np.int64)
        sign = np.empty(n_hit)
        force = np.empty((n_hit, 3))
        point = np.empty((n_hit, 3))
        segment[0], sign[0] = seg0, sign0
        for j in range(3):
            force[0, j], point[0, j] = f0[j], p0[j]
        for h in range(1, n_hit):
            segment[h], sign[h] = np.int64(extra[h - 1, 0]), extra[h - 1, 1]
            for j in range(3):
                force[h, j], point[h, j] = extra[h - 1, 2 + j], extra[h - 1, 5 + j]
        X_WB = work[:12 * n].reshape((n, 3, 4))
        if x[_SOURCE] == _SOURCE_FK:
            pose = work[12 * n:12 * n + 18 * nk].reshape((nk, 18))
            forward_kinematics(q, fk_ints, fk_floats, pose)
            for h in range(n_hit):
                pose_matrix(pose[seg_node[segment[h]]], X_WB[segment[h]])
        if locate_touches(segment, sign, force, point, X_WB, sn, edges, e6, tol2, centre, basis,
                          qp, cf[_P_THRESHOLD], t_force, t_point, t_lam, t_pressed):
            x[_TOUCHED] = 1.0
    # 2. The transmit rule (dead segments never count as pressed, never send).
    pressed = np.empty(n, np.bool_)
    for i in range(n):
        pressed[i] = t_pressed[i] != 0.0 and dead[i] == 0.0
    x[_COUNT] = 0.0
    if not transmit_due(t, pressed, last_sent, idle, cf[_P_MIN_INTERVAL], cf[_P_KEEPALIVE]):
        return 0
    out = np.empty(n, np.int64)
    k = transmit_step(t, pressed, last_sent, counter, idle, sent, cf[_P_MIN_INTERVAL],
                      cf[_P_KEEPALIVE], out)
    m = 0
    for j in range(k):
        if dead[out[j]] == 0.0:
            out[m] = out[j]
            m += 1
    if m == 0:
        return 0
    # 3. The readings and the frames' data.
    w = 12 * n + 18 * nk
    idx = out[:m]
    ux, uy, up = work[w + n:w + n + m], work[w + 2 * n:w + 2 * n + m], work[w + 3 * n:w + 3 * n + m]
    status = np.empty(m, np.int64)
    x[_NOISE] = readings(idx, pressed, t_lam, t_force, idle, tv, tare, kp, noise,
                         np.int64(x[_NOISE]), cf[_P_VNOISE], cf[_P_PNOISE], ux, uy, up, status)
    good = True
    for j in range(m):
        i = idx[j]
        c = np.int64(counter[i])
        ok, word = encode_word(ux[j], uy[j], up[j], c, status[j], fields, scaling)
        good = good and ok and id_ok[i] != 0
        f_ids[j] = can_ids[i]
        f_data[2 * j] = word & np.uint64(0xFFFFFFFF)
        f_data[2 * j + 1] = word >> np.uint64(32)
        work[w + j] = i
        work[w + 4 * n + j] = status[j]
        work[w + 5 * n + j] = c
    x[_COUNT] = m
    x[_TIME] = t
    return 0 if good else 1


#: The skin's whole state vector (a C++ state output; :func:`truth_offsets` says
#: where its truth lies), for readers that want the truth without a Python object.


def truth_offsets(n: int) -> np.ndarray:
    """Where the truth lies in the state vector of ``sim.skin_state`` (N segments):
    int64 offsets of ``[pressed (N, 1.0/0.0), force (N), point_link (N x 3,
    row-major), lam_alpha (N x 2)]``, the arrays of :class:`SkinTruth`; all zero
    after a tick in which nothing touched the skin."""
    b = _HEADER
    return np.array([b + _PRESSED * n, b + _FORCE * n, b + _POINT * n, b + _LAM * n], np.int64)


@kernel
def truth_arrays(x, n) -> tuple:
    """Copies of the truth in the state vector ``x``: ``(pressed, force, point_link,
    lam_alpha)`` as :class:`SkinTruth` holds them."""
    b = _HEADER
    pressed = np.empty(n, np.bool_)
    force = np.empty(n)
    point = np.empty((n, 3))
    lam = np.empty((n, 2))
    for i in range(n):
        pressed[i] = x[b + _PRESSED * n + i] != 0.0
        force[i] = x[b + _FORCE * n + i]
        for j in range(3):
            point[i, j] = x[b + _POINT * n + 3 * i + j]
        for j in range(2):
            lam[i, j] = x[b + _LAM * n + 2 * i + j]
    return pressed, force, point, lam


class SimulatedSkin(LeafSystem):
    """Plant contact results in, CAN frames out (see the module docstring)."""

    def __init__(self, plant: MultibodyPlant, scene_graph, layout: SkinLayout,
                 config: SimSkinConfig,
                 *, seed: int = 0, codec: SkinFrameCodec | None = None):
        super().__init__()
        self._layout = layout
        self._config = config
        self._codec = codec or SkinFrameCodec(can_ids=layout.can_ids)
        n = layout.num_segments
        rng = np.random.default_rng(seed)
        self.true_voltages = distort_quads(layout.voltages, config.quad_distortion, rng)
        self.true_k_press = layout.k_press * (1.0 + config.k_press_spread * rng.standard_normal(n))
        self.true_tare = np.clip(layout.tare + config.tare_spread * rng.standard_normal(n),
                                 0.0, 1.0)
        self._noise_table = np.random.default_rng(int(rng.integers(2**31))).standard_normal(
            NOISE_TABLE_SIZE)
        # Geometry id (its integer value) → segment index, and each segment's body index.
        inspector = scene_graph.model_inspector()
        self._segment_of_geometry = {}
        self._body_index = np.zeros(n, int)
        robot = plant.GetModelInstanceByName("robot")
        for i, (link, geometry) in enumerate(zip(layout.links, layout.geometry_names,
                                                 strict=True)):
            body = plant.GetBodyByName(link, robot)
            self._body_index[i] = int(body.index())
            for gid in plant.GetCollisionGeometriesForBody(body):
                if inspector.GetName(gid).split("::")[-1] == geometry:
                    self._segment_of_geometry[gid.get_value()] = i
        missing = sorted(set(range(n)) - set(self._segment_of_geometry.values()))
        if missing:
            raise ValueError(f"{layout.source}: no collision geometry for segment ids "
                             f"{layout.ids[missing].tolist()}")
        self._dead = np.isin(layout.ids, config.dead_segments)
        self._transmit = TransmitConfig(min_interval=config.min_interval,
                                        keepalive_period=config.keepalive_period)
        self._patches = patch_tables(layout.corners, layout.normals)
        self._press_threshold = float(config.press_threshold)
        self._body_of = self._body_index.tolist()
        # The robot's forward kinematics (None: its joints need Drake's body poses).
        links = list(dict.fromkeys(layout.links))
        self._tree = kinematic_tree(plant, robot, links)
        self._num_robot_state = plant.num_positions(robot) + plant.num_velocities(robot)
        self._pack_constants(links)
        # The state vector (see skin_tick) and its initial value; scratch arrays.
        self._x0 = np.zeros(_HEADER + _STATE_BLOCKS * n)
        self._x0[_HEADER + _LAST * n:_HEADER + (_LAST + 1) * n] = -np.inf
        self._x0[_HEADER + _COUNTER * n:_HEADER + (_COUNTER + 1) * n] = 15.0
        self._x0[_HEADER + _IDLE_B * n:_HEADER + (_IDLE_B + 1) * n] = 1.0
        nk = int(self._ci[1])
        self._work = np.zeros(12 * n + 18 * nk + 6 * n)
        self._X_WB = self._work[:12 * n].reshape(n, 3, 4)  # the given poses' rows
        self._extra = np.zeros((4, 8))  # contacts after the first (rows grow)
        self._zero3 = np.zeros(3)
        self._q0 = np.zeros(max(self._num_robot_state, 1))
        # What an untouched skin feels (shared: a stored truth is never changed).
        self._untouched = self._empty_truth()
        self._no_frames = FrameList()
        self.contact_input = self.DeclareAbstractInputPort(
            PORT_SIM_CONTACT_RESULTS, AbstractValue.Make(ContactResults()))
        self.poses_input = self.DeclareAbstractInputPort(
            PORT_SIM_BODY_POSES, plant.get_body_poses_output_port().Allocate())
        self.robot_state_input = self.DeclareVectorInputPort(
            PORT_ROBOT_STATE, self._num_robot_state)
        self._xd = self.DeclareDiscreteState(self._x0)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._on_initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period, 0.0, self._on_tick)
        ticket = {self.discrete_state_ticket(self._xd)}
        self.frames_output = self.DeclareAbstractOutputPort(
            PORT_SKIN_FRAMES, lambda: AbstractValue.Make(FrameList()), self._calc_frames,
            prerequisites_of_calc=ticket)
        self.truth_output = self.DeclareAbstractOutputPort(
            PORT_SKIN_TRUTH, lambda: AbstractValue.Make(self._empty_truth()), self._calc_truth,
            prerequisites_of_calc=ticket)
        self.state_output = self.DeclareStateOutputPort(PORT_SKIN_STATE, self._xd)

    def _pack_constants(self, links: list) -> None:
        layout, cfg, n = self._layout, self._config, self._layout.num_segments
        sn, edges, e6, tol2, centre, basis, q = self._patches
        tree = self._tree
        if tree is not None:
            fk_ints, fk_floats = tree.ints, tree.floats
            node_of_link = dict(zip(links, tree.body_node.tolist(), strict=True))
            seg_node = [node_of_link[link] for link in layout.links]
        else:
            fk_ints, fk_floats, seg_node = np.zeros((0, 4), np.int64), np.zeros((0, 27)), [0] * n
        fields, scaling = self._codec.encode_tables()
        can_ids = np.asarray(layout.can_ids, np.int64)
        known = set(self._codec.can_ids)
        id_ok = [int(i) in known for i in can_ids.tolist()]
        self._cf, self._ci = pack_constants(
            {"sn": sn, "edges": edges, "e6": e6, "tol2": tol2, "centre": centre, "basis": basis,
             "q": q, "voltages": self.true_voltages, "tare": self.true_tare,
             "k_press": self.true_k_press, "can_ids": can_ids, "dead": self._dead,
             "fk_floats": fk_floats, "scaling": scaling, "noise": self._noise_table},
            {"seg_node": seg_node, "fk_ints": fk_ints, "fields": fields, "id_ok": id_ok},
            [self._press_threshold, float(cfg.voltage_noise), float(cfg.pressure_noise),
             float(self._transmit.min_interval), float(self._transmit.keepalive_period)])

    # ----------------------------------------------------------------- state

    def _empty_truth(self) -> SkinTruth:
        n = self._layout.num_segments
        return SkinTruth(np.zeros(n, bool), np.zeros(n), np.zeros((n, 3)), np.zeros((n, 2)))

    def _pose_source(self, context) -> float:
        if self._tree is not None and self.robot_state_input.HasValue(context):
            return _SOURCE_FK
        return _SOURCE_POSES

    def _on_initialize(self, context, state):
        x = state.get_mutable_discrete_state(self._xd).get_mutable_value()
        x[:] = self._x0
        x[_SOURCE] = self._pose_source(context)

    def continue_counters(self, context, counter: np.ndarray) -> None:
        """Go on from each segment's last sent frame counter ``counter`` (N values in
        0..15): the next frame of a segment carries ``counter + 1`` (mod 16).  For
        a skin whose bus carried someone else's frames first (the emulator's
        keep-alives before the start), so that the mapper sees no counter gap."""
        n = self._layout.num_segments
        counter = np.asarray(counter, dtype=float)
        if counter.shape != (n,) or not np.all((counter >= 0) & (counter <= 15)):
            raise ValueError(f"continue_counters: needs {n} counters in 0..15, got {counter}")
        x = context.get_mutable_discrete_state(self._xd).get_mutable_value()
        x[_HEADER + _COUNTER * n:_HEADER + (_COUNTER + 1) * n] = counter

    # ------------------------------------------------------------- the sensor

    def _hits(self, contact_results: ContactResults) -> list:
        """The contacts on segments: ``(segment, sign, world force on the B/N side,
        world point)`` each (two for a contact between two segments)."""
        hits = []
        seg_of = self._segment_of_geometry
        for c in range(contact_results.num_point_pair_contacts()):
            info = contact_results.point_pair_contact_info(c)
            pair = info.point_pair()
            a, b = seg_of.get(pair.id_A.get_value()), seg_of.get(pair.id_B.get_value())
            if a is None and b is None:
                continue
            f, p = info.contact_force(), info.contact_point()
            if a is not None:
                hits.append((a, -1.0, f, p))
            if b is not None:
                hits.append((b, 1.0, f, p))
        for c in range(contact_results.num_hydroelastic_contacts()):
            info = contact_results.hydroelastic_contact_info(c)
            surface = info.contact_surface()
            m, n = seg_of.get(surface.id_M().get_value()), seg_of.get(surface.id_N().get_value())
            if m is None and n is None:
                continue
            f, p = info.F_Ac_W().translational(), surface.centroid()
            if m is not None:
                hits.append((m, -1.0, f, p))
            if n is not None:
                hits.append((n, 1.0, f, p))
        return hits

    def feel(self, contact_results: ContactResults, poses) -> SkinTruth:
        """Per-segment normal force and force-weighted spot (link frame) of the contacts."""
        truth = self._empty_truth()
        hits = self._hits(contact_results)
        if not hits:
            return truth
        n = self._layout.num_segments
        segment = np.array([h[0] for h in hits], np.int64)
        X_WB = np.zeros((n, 3, 4))
        for i in set(segment.tolist()):
            X_WB[i] = poses[self._body_of[i]].GetAsMatrix34()
        locate_touches(segment, np.array([h[1] for h in hits]),
                       np.array([h[2] for h in hits], float).reshape(-1, 3),
                       np.array([h[3] for h in hits], float).reshape(-1, 3), X_WB,
                       *self._patches, self._press_threshold, truth.force, truth.point_link,
                       truth.lam_alpha, truth.pressed)
        return truth

    def _on_tick(self, context, state):
        # The update's state starts as a copy of the context's: skin_tick works on it.
        results = self.contact_input.Eval(context)
        x = state.get_mutable_discrete_state(self._xd).get_mutable_value()
        hits = (self._hits(results) if results.num_point_pair_contacts()
                or results.num_hydroelastic_contacts() else None)
        if hits:
            seg0, sign0, f0, p0 = hits[0]
            if len(hits) > 1:
                self._stage_extra(hits)
            source = x[_SOURCE]
            if source == _SOURCE_UNKNOWN:
                source = x[_SOURCE] = self._pose_source(context)
            if source == _SOURCE_FK:
                q = self.robot_state_input.Eval(context)
            else:
                q = self._q0
                poses, X_WB, body_of = self.poses_input.Eval(context), self._X_WB, self._body_of
                for h in hits:
                    X_WB[h[0]] = poses[body_of[h[0]]].GetAsMatrix34()
            if skin_tick(x, context.get_time(), len(hits), seg0, sign0, f0, p0, self._extra, q,
                         self._work, self._cf, self._ci):
                self._raise_encode_error(x)
        elif skin_tick(x, context.get_time(), 0, 0, 0.0, self._zero3, self._zero3, self._extra,
                       self._q0, self._work, self._cf, self._ci):
            self._raise_encode_error(x)

    def _stage_extra(self, hits: list) -> None:
        """Rows ``[segment, sign, force, point]`` of the contacts after the first."""
        if len(hits) - 1 > len(self._extra):
            self._extra = np.zeros((2 * len(hits), 8))
        extra = self._extra
        for r, (segment, sign, f, p) in enumerate(hits[1:]):
            extra[r, 0], extra[r, 1] = segment, sign
            extra[r, 2:5] = f
            extra[r, 5:8] = p

    def _raise_encode_error(self, x) -> None:
        """The codec's ``ValueError`` for the frames skin_tick could not encode."""
        n = self._layout.num_segments
        k = int(x[_COUNT])
        w = 12 * n + 18 * int(self._ci[1])
        rows = self._work[w:w + 6 * n].reshape(6, n)[:, :k]
        idx = rows[0].astype(np.int64)
        self._codec.encode_batch(np.asarray(self._layout.can_ids)[idx], rows[1], rows[2],
                                 rows[3], rows[5].astype(np.int64), rows[4].astype(np.int64),
                                 x[_TIME])
        raise AssertionError("skin_tick rejected frames the codec encodes")

    # ---------------------------------------------------------------- outputs

    def frames_of_state(self, x: np.ndarray) -> FrameList:
        """The frames of the tick whose state vector is ``x``."""
        k = int(x[_COUNT])
        if not k:
            return self._no_frames
        n = self._layout.num_segments
        ids = x[_HEADER + _IDS * n:_HEADER + _IDS * n + k].astype(np.int64).tolist()
        return FrameList(messages_from_halves(ids, float(x[_TIME]),
                                              x[_HEADER + _DATA * n:_HEADER + _DATA * n + 2 * k]))

    def _calc_frames(self, context, output):
        output.set_value(self.frames_of_state(context.get_discrete_state(self._xd).get_value()))

    def _calc_truth(self, context, output):
        x = context.get_discrete_state(self._xd).get_value()
        output.set_value(SkinTruth(*truth_arrays(x, self._layout.num_segments))
                         if x[_TOUCHED] else self._untouched)
