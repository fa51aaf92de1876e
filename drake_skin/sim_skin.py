"""The simulated skin: plant contacts → the CAN frames the real segments would send.

.. code-block:: text

                          ┌───────────────┐
    sim.contact_results ─►│ SimulatedSkin ├─► skin.frames (list[can.Message])
    sim.body_poses ──────►│               ├─► sim.skin_truth (per-segment truth)
                          └───────────────┘

Every tick (the control period) it finds the contacts on each segment's
collision geometry (point contact and hydroelastic); a segment with several
reports one pressure spot, their force-weighted mean, and one pressure, the
normal force, as the resistive foam does.  The spot is mapped to (λ, α) on the
segment's patch and then to voltages through the segment's *true* voltage quad,
which differs from the nominal calibration by a seeded per-segment distortion;
noise and 12-bit ADC quantization are added.  Frames leave by the skin's
event-driven protocol (:class:`drake_skin.skin_protocol.SkinTransmitter`):
pressed segments at their maximum rate, idle ones as keep-alives.

Cost: a tick with nothing on the skin reads the contact results and stops
(the body poses are read only when a segment is touched); the per-segment
math (locating the spot, the readings) runs in compiled kernels
(:func:`locate_touches`, :func:`readings`), tested against the numpy
reference (``segments.locate_on_patch`` / ``contact_points``).
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.systems.framework import LeafSystem

from drake_skin.can_frames import FrameList, SkinFrameCodec, Status
from drake_skin.jit import kernel
from drake_skin.segments import DELTA_RTOL, quad_is_valid
from drake_skin.skin_layout import SkinLayout
from drake_skin.skin_protocol import SkinTransmitter, TransmitConfig, transmit_due

V_MIN, V_MAX = 0.0, 5.0


@dataclass
class SimSkinConfig:
    """How the simulated skin differs from the nominal layout, and how it sends."""

    # Standard deviation [V] of the seeded per-corner distortion of the true
    # voltage quads against the nominal calibration (0: the nominal is true).
    quad_distortion: float = 0.15
    # Relative spread of the true pressure gains (0.05 = ±5 % one sigma).
    k_press_spread: float = 0.0
    # Standard deviation [V] of the true zero-pressure baselines (the tare).
    tare_spread: float = 0.0
    # Reading noise [V] (one sigma) on u_x, u_y and on the pressure channel.
    voltage_noise: float = 0.002
    pressure_noise: float = 0.002
    # A segment counts as pressed (sends at its fast rate) above this force [N].
    press_threshold: float = 0.1
    # Tick of the skin's electronics [s].
    period: float = 0.001
    # Shortest interval between frames of a pressed segment [s]; 10 ms keeps 45
    # pressed segments at 61 % of a 1 Mbit/s bus (docs/can_protocol.md).
    min_interval: float = 0.010
    # Keep-alive period of an idle segment [s].
    keepalive_period: float = 0.1
    # Segment ids that never send (dead electronics), for fault tests.
    dead_segments: list[int] = field(default_factory=list)


@dataclass
class SkinTruth:
    """What the skin really felt this tick (simulation only, for tests)."""

    pressed: np.ndarray  # (N,) bool
    force: np.ndarray  # (N,) normal force [N]
    point_link: np.ndarray  # (N, 3) force-weighted contact spot, link frame
    lam_alpha: np.ndarray  # (N, 2)


NOISE_TABLE_SIZE = 1 << 16
_SATURATED, _IDLE = int(Status.SATURATED), int(Status.IDLE)


class _NoiseStream:
    """Seeded standard-normal samples read in order from a fixed table (cheap to copy).

    :func:`readings` reads them from ``position`` on and returns the new position.
    """

    __slots__ = ("position", "table")

    def __init__(self, table: np.ndarray, position: int = 0):
        self.table, self.position = table, position


class _SkinState:
    """The simulated skin's abstract state; Drake copies it twice a tick, so keep that cheap.

    Copy-on-write: a stored member is never changed, the tick replaces it (the
    transmitter and the noise position only on ticks that send), so a copy
    shares all four members.
    """

    __slots__ = ("frames", "noise", "transmitter", "truth")

    def __init__(self, transmitter, noise, frames, truth):
        self.transmitter, self.noise, self.frames, self.truth = transmitter, noise, frames, truth

    def __deepcopy__(self, memo) -> "_SkinState":
        return _SkinState(self.transmitter, self.noise, self.frames, self.truth)


# --------------------------------------------------------------------------- the sensor's math
#
# ``feel`` maps each touched segment's force-weighted contact spot (link frame)
# to (λ, α) on its patch as ``segments.locate_on_patch`` (the tested reference)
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
        # Geometry id → segment index, and each segment's body index.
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
                    self._segment_of_geometry[gid] = i
        missing = sorted(set(range(n)) - set(self._segment_of_geometry.values()))
        if missing:
            raise ValueError(f"{layout.source}: no collision geometry for segment ids "
                             f"{layout.ids[missing].tolist()}")
        self._dead = np.isin(layout.ids, config.dead_segments)
        self._any_dead = bool(self._dead.any())
        self._transmit = TransmitConfig(min_interval=config.min_interval,
                                        keepalive_period=config.keepalive_period)
        self._intervals = (float(self._transmit.min_interval),
                           float(self._transmit.keepalive_period))
        self._patches = patch_tables(layout.corners, layout.normals)
        self._X_WB = np.zeros((n, 3, 4))  # scratch: body poses of the touched segments
        self._grow_hit_buffers(16)
        self._press_threshold = float(config.press_threshold)
        self._body_of = self._body_index.tolist()
        # What an untouched skin feels (shared: a stored truth is never changed).
        self._untouched = self._empty_truth()
        self._no_frames = FrameList()
        self.contact_input = self.DeclareAbstractInputPort(
            "sim.contact_results", AbstractValue.Make(ContactResults()))
        self.poses_input = self.DeclareAbstractInputPort(
            "sim.body_poses", plant.get_body_poses_output_port().Allocate())
        self._state = self.DeclareAbstractState(AbstractValue.Make(self._initial_state()))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._on_initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period, 0.0, self._on_tick)
        self.frames_output = self.DeclareAbstractOutputPort(
            "skin.frames", lambda: AbstractValue.Make(FrameList()), self._calc_frames,
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.truth_output = self.DeclareAbstractOutputPort(
            "sim.skin_truth", lambda: AbstractValue.Make(self._empty_truth()), self._calc_truth,
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    # ----------------------------------------------------------------- state

    def _empty_truth(self) -> SkinTruth:
        n = self._layout.num_segments
        return SkinTruth(np.zeros(n, bool), np.zeros(n), np.zeros((n, 3)), np.zeros((n, 2)))

    def _initial_state(self) -> _SkinState:
        return _SkinState(SkinTransmitter(self._layout.num_segments, self._transmit),
                          _NoiseStream(self._noise_table), FrameList(), self._empty_truth())

    def _on_initialize(self, context, state):
        state.get_mutable_abstract_state(self._state).set_value(self._initial_state())

    # ------------------------------------------------------------- the sensor

    def feel(self, contact_results: ContactResults, poses) -> SkinTruth:
        """Per-segment normal force and force-weighted spot (link frame) of the contacts."""
        truth = self._sense(contact_results, lambda: poses)
        return self._empty_truth() if truth is self._untouched else truth

    def _sense(self, contact_results: ContactResults, get_poses) -> SkinTruth:
        """:meth:`feel`, reading the body poses (``get_poses()``) only if a segment is
        touched; ``self._untouched`` (shared) if none is."""
        n_point = contact_results.num_point_pair_contacts()
        n_hydro = contact_results.num_hydroelastic_contacts()
        if n_point + n_hydro == 0:
            return self._untouched
        seg_of = self._segment_of_geometry
        # Each contact on a segment: (segment, sign, world force on the B/N side, point).
        if 2 * (n_point + n_hydro) > len(self._hit_segment):
            self._grow_hit_buffers(2 * (n_point + n_hydro))
        segment, sign, force, point = (self._hit_segment, self._hit_sign, self._hit_force,
                                       self._hit_point)
        k = 0
        bodies = set()  # the touched segments (their body poses are needed)
        for c in range(n_point):
            info = contact_results.point_pair_contact_info(c)
            pair = info.point_pair()
            a, b = seg_of.get(pair.id_A), seg_of.get(pair.id_B)
            if a is None and b is None:
                continue
            f, p = info.contact_force(), info.contact_point()
            if a is not None:
                segment[k], sign[k], force[k], point[k] = a, -1.0, f, p
                bodies.add(a)
                k += 1
            if b is not None:
                segment[k], sign[k], force[k], point[k] = b, 1.0, f, p
                bodies.add(b)
                k += 1
        for c in range(n_hydro):
            info = contact_results.hydroelastic_contact_info(c)
            surface = info.contact_surface()
            m, n = seg_of.get(surface.id_M()), seg_of.get(surface.id_N())
            if m is None and n is None:
                continue
            f, p = info.F_Ac_W().translational(), surface.centroid()
            if m is not None:
                segment[k], sign[k], force[k], point[k] = m, -1.0, f, p
                bodies.add(m)
                k += 1
            if n is not None:
                segment[k], sign[k], force[k], point[k] = n, 1.0, f, p
                bodies.add(n)
                k += 1
        if k == 0:
            return self._untouched
        poses = get_poses()
        X_WB, body_of = self._X_WB, self._body_of
        for i in bodies:
            X_WB[i] = poses[body_of[i]].GetAsMatrix34()
        truth = self._empty_truth()
        touched = locate_touches(segment[:k], sign[:k], force[:k], point[:k], X_WB,
                                 *self._patches, self._press_threshold, truth.force,
                                 truth.point_link, truth.lam_alpha, truth.pressed)
        return truth if touched else self._untouched

    def _grow_hit_buffers(self, size: int) -> None:
        """Scratch arrays for the contacts on segments of one tick (rows 0..k-1 used)."""
        self._hit_segment = np.zeros(size, np.int64)
        self._hit_sign = np.zeros(size)
        self._hit_force = np.zeros((size, 3))
        self._hit_point = np.zeros((size, 3))

    def _on_tick(self, context, state):
        # The update's state is Drake's scratch copy of the context's: replace its
        # members (copy-on-write, see _SkinState), never change them in place.
        s = state.get_mutable_abstract_state(self._state).get_mutable_value()
        t = context.get_time()
        truth = self._sense(self.contact_input.Eval(context),
                            lambda: self.poses_input.Eval(context))
        pressed = truth.pressed
        if self._any_dead:
            pressed = pressed & ~self._dead
        frames = self._no_frames
        tx: SkinTransmitter = s.transmitter
        if transmit_due(t, pressed, tx.last_sent, tx.idle, *self._intervals):
            tx = s.transmitter = tx.copy()
            idx = tx.step(t, pressed)
            if self._any_dead:
                idx = idx[~self._dead[idx]]
            if len(idx):
                s.noise = _NoiseStream(s.noise.table, s.noise.position)
                frames = self._encode(idx, truth, pressed, s.noise, tx, t)
        s.frames, s.truth = frames, truth

    def _encode(self, idx, truth, pressed, noise: _NoiseStream, transmitter, t) -> FrameList:
        cfg = self._config
        k = len(idx)
        ux, uy, up, status = np.empty(k), np.empty(k), np.empty(k), np.empty(k, np.int64)
        noise.position = readings(
            idx, pressed, truth.lam_alpha, truth.force, transmitter.idle, self.true_voltages,
            self.true_tare, self.true_k_press, noise.table, noise.position,
            float(cfg.voltage_noise), float(cfg.pressure_noise), ux, uy, up, status)
        return FrameList(self._codec.encode_batch(
            self._layout.can_ids[idx], ux, uy, up, transmitter.counter[idx], status, t))

    # ---------------------------------------------------------------- outputs

    def _calc_frames(self, context, output):
        output.set_value(context.get_abstract_state(self._state).get_value().frames)

    def _calc_truth(self, context, output):
        output.set_value(context.get_abstract_state(self._state).get_value().truth)
