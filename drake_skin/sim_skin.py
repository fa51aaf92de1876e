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
"""

import copy
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.systems.framework import LeafSystem

from drake_skin.can_frames import FrameList, SkinFrameCodec, Status
from drake_skin.segments import bilinear, contact_points, locate_on_patch, quad_is_valid
from drake_skin.skin_layout import SkinLayout
from drake_skin.skin_protocol import SkinTransmitter, TransmitConfig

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


class _NoiseStream:
    """Seeded standard-normal samples read in order from a fixed table (cheap to copy)."""

    __slots__ = ("position", "table")

    def __init__(self, table: np.ndarray, position: int = 0):
        self.table, self.position = table, position

    def take(self, shape) -> np.ndarray:
        n = int(np.prod(shape))
        idx = (self.position + np.arange(n)) % len(self.table)
        self.position = (self.position + n) % len(self.table)
        return self.table[idx].reshape(shape)


class _SkinState:
    """The simulated skin's abstract state; Drake copies it every tick, so keep that cheap."""

    __slots__ = ("frames", "noise", "transmitter", "truth")

    def __init__(self, transmitter, noise, frames, truth):
        self.transmitter, self.noise, self.frames, self.truth = transmitter, noise, frames, truth

    def __deepcopy__(self, memo) -> "_SkinState":
        tx = copy.copy(self.transmitter)
        for name in ("last_sent", "counter", "idle", "sent_count"):
            setattr(tx, name, getattr(tx, name).copy())
        # Frames and truth are never changed once stored: share them.
        return _SkinState(tx, _NoiseStream(self.noise.table, self.noise.position),
                          self.frames, self.truth)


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
        self._transmit = TransmitConfig(min_interval=config.min_interval,
                                        keepalive_period=config.keepalive_period)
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
        truth = self._empty_truth()
        weight = np.zeros(self._layout.num_segments)
        point_w = np.zeros((self._layout.num_segments, 3))
        force_w = np.zeros((self._layout.num_segments, 3))
        seg_of = self._segment_of_geometry
        for k in range(contact_results.num_point_pair_contacts()):
            info = contact_results.point_pair_contact_info(k)
            pair = info.point_pair()
            for gid in (pair.id_A, pair.id_B):
                i = seg_of.get(gid)
                if i is not None:
                    f = np.asarray(info.contact_force())
                    w = np.linalg.norm(f)
                    weight[i] += w
                    point_w[i] += w * np.asarray(info.contact_point())
                    force_w[i] += f if gid == pair.id_B else -f
        for k in range(contact_results.num_hydroelastic_contacts()):
            info = contact_results.hydroelastic_contact_info(k)
            surface = info.contact_surface()
            for gid, sign in ((surface.id_M(), -1.0), (surface.id_N(), 1.0)):
                i = seg_of.get(gid)
                if i is not None:
                    f = np.asarray(info.F_Ac_W().translational())
                    w = np.linalg.norm(f)
                    weight[i] += w
                    point_w[i] += w * np.asarray(surface.centroid())
                    force_w[i] += sign * f
        touched = np.flatnonzero(weight > 0)
        if len(touched) == 0:
            return truth
        L = self._layout
        p_link = np.empty((len(touched), 3))
        f_link = np.empty((len(touched), 3))
        for j, i in enumerate(touched):
            X_BW = poses[int(self._body_index[i])].inverse()
            p_link[j] = X_BW.multiply(point_w[i] / weight[i])
            f_link[j] = X_BW.rotation().multiply(force_w[i])
        lam, alpha, _ = locate_on_patch(L.corners[touched], L.normals[touched],
                                        L.bulge[touched], p_link)
        lam, alpha = np.clip(lam, 0.0, 1.0), np.clip(alpha, 0.0, 1.0)
        _, n_hat = contact_points(L.corners[touched], L.normals[touched], lam, alpha,
                                  L.bulge[touched])
        # The foam feels the compressive normal force (force on the link along -n).
        normal_force = np.maximum(-np.einsum("ij,ij->i", f_link, n_hat), 0.0)
        truth.force[touched] = normal_force
        truth.point_link[touched] = p_link
        truth.lam_alpha[touched] = np.column_stack([lam, alpha])
        truth.pressed = truth.force > self._config.press_threshold
        return truth

    def _on_tick(self, context, state):
        # The update's state is Drake's scratch copy of the context's: mutate it.
        s = state.get_mutable_abstract_state(self._state).get_mutable_value()
        truth = self.feel(self.contact_input.Eval(context), self.poses_input.Eval(context))
        pressed = truth.pressed & ~self._dead
        transmitter: SkinTransmitter = s.transmitter
        idx = transmitter.step(context.get_time(), pressed)
        idx = idx[~self._dead[idx]]
        frames = FrameList()
        if len(idx):
            frames = self._encode(idx, truth, pressed, s.noise, transmitter, context.get_time())
        s.frames, s.truth = frames, truth

    def _encode(self, idx, truth, pressed, noise: _NoiseStream, transmitter, t) -> FrameList:
        cfg = self._config
        la = np.where(pressed[idx, None], truth.lam_alpha[idx], 0.5)
        u = bilinear(self.true_voltages[idx], la[:, 0], la[:, 1])
        u = u + cfg.voltage_noise * noise.take(u.shape)
        up = (self.true_tare[idx] + np.where(pressed[idx], truth.force[idx], 0.0)
              / self.true_k_press[idx] + cfg.pressure_noise * noise.take(len(idx)))
        saturated = (up >= V_MAX) | np.any(u >= V_MAX, axis=1) | np.any(u <= V_MIN, axis=1)
        u, up = np.clip(u, V_MIN, V_MAX), np.clip(up, V_MIN, V_MAX)
        status = (np.where(saturated, int(Status.SATURATED), 0)
                  | np.where(transmitter.idle[idx], int(Status.IDLE), 0))
        return FrameList(self._codec.encode_batch(
            self._layout.can_ids[idx], u[:, 0], u[:, 1], up, transmitter.counter[idx], status, t))

    # ---------------------------------------------------------------- outputs

    def _calc_frames(self, context, output):
        output.set_value(context.get_abstract_state(self._state).get_value().frames)

    def _calc_truth(self, context, output):
        output.set_value(context.get_abstract_state(self._state).get_value().truth)
