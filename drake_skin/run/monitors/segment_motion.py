"""The segment-motion monitor: how the touched point of a segment moves along its normal.

:class:`SegmentMotionMonitor` and its compiled sample :func:`segment_motion_sample`
(one state row per tracked spot), the spots it tracks (:class:`TrackedSpot`,
:func:`hand_spots`: those a hand script touches) and :func:`patch_normal`.
The touch comes from the simulated skin's truth (``sim.skin_truth``) or, without
it (``truth=False``: a hardware run), from the mapper's contacts
(``skin.contacts``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, DiscreteValues

from drake_skin.controller.jacobian_torque import kinematic_tree
from drake_skin.jit import kernel
from drake_skin.run.monitors.monitor import Monitor, _float
from drake_skin.signals import (
    PORT_SIM_BODY_POSES,
    PORT_SKIN_CONTACTS,
    PORT_SKIN_TRUTH,
    SkinContacts,
)
from drake_skin.skin.layout import SkinLayout
from drake_skin.skin.segments import contact_points
from drake_skin.station.sim_skin import SkinTruth

__all__ = [
    "SegmentMotionMonitor", "TrackedSpot", "hand_spots", "patch_normal", "segment_motion_sample",
]


class TrackedSpot:
    """A material point on a segment (id, λ, α): where a touch is expected."""

    __slots__ = ("alpha", "lam", "segment")

    def __init__(self, segment: int, lam: float = 0.5, alpha: float = 0.5):
        self.segment, self.lam, self.alpha = int(segment), float(lam), float(alpha)

    def __repr__(self) -> str:
        return f"TrackedSpot({self.segment}, {self.lam}, {self.alpha})"


def hand_spots(hand_config) -> list[TrackedSpot]:
    """The spots a hand script touches: the first (λ, α) named for each segment."""
    spots: dict[int, TrackedSpot] = {}
    if not getattr(hand_config, "enabled", False):
        return []
    for step in hand_config.script:
        if step.segment and step.segment not in spots and step.action in (
                "approach", "slide", "tap"):
            spots[step.segment] = TrackedSpot(step.segment, step.lam, step.alpha)
    return list(spots.values())


# SegmentMotionMonitor state per spot: one row of _M_WIDTH numbers.
_M_HAS_PREV = 0
_M_POSE = slice(1, 13)  # the link's pose X_WB at the previous sample, 3 x 4 row-major
_M_START = slice(13, 16)  # the spot's world position at the first sample
_M_NORMAL = slice(16, 19)  # ... and its outward normal
_M_TRAVEL, _M_SAMPLES, _M_VMAX, _M_VMIN = 19, 20, 21, 22
_M_WIDTH = 23


def patch_normal(normals: np.ndarray, lam: float, alpha: float) -> np.ndarray:
    """Outward unit normal of a patch at (λ, α): the normalized bilinear blend of the
    four corner normals (4, 3), as :func:`~drake_skin.skin.segments.contact_points`."""
    a, b = 1.0 - lam, 1.0 - alpha
    n = np.dot((a * b, a * alpha, lam * alpha, lam * b), normals)
    return n / math.sqrt(n @ n)


@kernel
def segment_motion_sample(rows: np.ndarray, X_WB: np.ndarray, c_B: np.ndarray,
                          n_B: np.ndarray, corner_normals: np.ndarray, segment: np.ndarray,
                          pressed: np.ndarray, point_link: np.ndarray, lam_alpha: np.ndarray,
                          period: float) -> None:
    """One :class:`SegmentMotionMonitor` sample on its state ``rows`` (K, _M_WIDTH), in place.

    ``X_WB`` (K, 3, 4): the tracked links' poses now; ``c_B``/``n_B`` (K, 3) the
    tracked spots and normals, ``corner_normals`` (K, 4, 3), ``segment`` (K,) the
    segments' indices into ``pressed``/``point_link``/``lam_alpha`` (the truth's
    press, spot and patch parameters, or the mapper's ``active``, ``point`` and
    ``lam_alpha``).
    """
    for j in range(rows.shape[0]):
        row = rows[j]
        m = X_WB[j]
        i = segment[j]
        if row[_M_HAS_PREV] < 0.5:
            for a in range(3):
                row[13 + a] = (m[a, 0] * c_B[j, 0] + m[a, 1] * c_B[j, 1]
                               + m[a, 2] * c_B[j, 2] + m[a, 3])  # _M_START
                row[16 + a] = m[a, 0] * n_B[j, 0] + m[a, 1] * n_B[j, 1] + m[a, 2] * n_B[j, 2]
            row[_M_HAS_PREV] = 1.0
        elif pressed[i]:
            # The material point c moved by Δp = X(t) c − X(t − Δt) c; the normal at c
            # (patch_normal), in the world now.
            lam, alpha = lam_alpha[i, 0], lam_alpha[i, 1]
            wa, wb = 1.0 - lam, 1.0 - alpha
            w0, w1, w2, w3 = wa * wb, wa * alpha, lam * alpha, lam * wb
            nl = np.empty(3)
            for a in range(3):
                nl[a] = (w0 * corner_normals[j, 0, a] + w1 * corner_normals[j, 1, a]
                         + w2 * corner_normals[j, 2, a] + w3 * corner_normals[j, 3, a])
            norm = math.sqrt(nl[0] * nl[0] + nl[1] * nl[1] + nl[2] * nl[2])
            dot = 0.0
            for a in range(3):
                step = 0.0
                nw = 0.0
                for b in range(3):
                    step += (m[a, b] - row[1 + 4 * a + b]) * point_link[i, b]
                    nw += m[a, b] * (nl[b] / norm)
                step += m[a, 3] - row[1 + 4 * a + 3]
                dot += step * nw
            v = dot / period
            row[_M_TRAVEL] += v * period
            row[_M_SAMPLES] += 1.0
            row[_M_VMAX] = v if v > row[_M_VMAX] else row[_M_VMAX]
            row[_M_VMIN] = v if v < row[_M_VMIN] else row[_M_VMIN]
        for a in range(3):  # _M_POSE: X_WB, 3 x 4 row-major
            for b in range(4):
                row[1 + 4 * a + b] = m[a, b]


class SegmentMotionMonitor(Monitor):
    """How the touched point of a segment moves along its outward normal.

    .. code-block:: text

                          ┌──────────────────────┐
      sim.body_poses ────►│ SegmentMotionMonitor │
      sim.skin_truth ────►│                      │   (skin.contacts with truth=False)
                          └──────────────────────┘

    For each tracked segment, while its true force is above the press
    threshold, the *material point of the link under the touch* (the true
    contact spot ``c``, link frame) is followed from the previous sample to this
    one: ``Δp = X_WB(t) c − X_WB(t − Δt) c``, and ``Δp·n`` (``n`` the outward
    normal at ``c``, world) is its *contact travel*.  A Push that evades has
    negative travel and a normal velocity ``Δp·n / Δt`` that is ≤ 0 (up to the
    compliance of the drives).  This is the point's own motion, not the
    finger sliding over the patch.  The tracked spot (λ, α) (the script's, by
    default the centre) gives the link's net displacement along the start normal.

    ``truth=False`` (no simulated skin, e.g. on the hardware station): the
    segment is in contact while the mapper reports it ``active``, at the mapped
    contact point and (λ, α) (``skin.contacts``), the link poses still from
    ``sim.body_poses`` or, in a
    :class:`~drake_skin.run.monitors.sampler.MonitorSampler`, from the measured q.

    State (discrete, one row per segment): has-previous, the link pose of the
    previous sample, the spot's start position and normal, contact travel,
    contact samples, max and min normal velocity in contact.
    """

    def __init__(self, plant: MultibodyPlant, layout: SkinLayout,
                 spots: Sequence[TrackedSpot], *, period: float = 1e-3,
                 instance_name: str = "robot", truth: bool = True):
        super().__init__()
        self.spots = tuple(spots)
        self.period = float(period)
        #: Whether the touch comes from the simulated skin's truth or the mapper's contacts.
        self.truth = bool(truth)
        self._k = k = len(self.spots)
        robot = plant.GetModelInstanceByName(instance_name)
        index = np.array([layout.index_of_id(s.segment) for s in self.spots], int)
        self._segment_index = index
        self._body_index = [int(plant.GetBodyByName(layout.links[i], robot).index())
                            for i in index]
        #: The tracked links' kinematics from the robot's q (None: a joint the compiled
        #: forward kinematics does not handle); a MonitorSampler needs it.
        self.tree = kinematic_tree(plant, robot, [layout.links[i] for i in index])
        self._corner_normals = layout.normals[index]
        c, n = contact_points(layout.corners[index], layout.normals[index],
                              np.array([s.lam for s in self.spots]),
                              np.array([s.alpha for s in self.spots]), layout.bulge[index])
        self._c_B, self._n_B = c.reshape(k, 3), n.reshape(k, 3)
        self._X_WB = np.zeros((k, 3, 4))  # scratch: the tracked links' poses
        initial = np.zeros((k, _M_WIDTH))
        initial[:, _M_VMAX], initial[:, _M_VMIN] = -np.inf, np.inf
        self.poses_input = self.DeclareAbstractInputPort(
            PORT_SIM_BODY_POSES, plant.get_body_poses_output_port().Allocate())
        self._num_segments = nseg = layout.num_segments
        self.truth_input = self.contacts_input = None
        if self.truth:
            self.truth_input = self.DeclareAbstractInputPort(
                PORT_SKIN_TRUTH, AbstractValue.Make(SkinTruth(
                    np.zeros(nseg, bool), np.zeros(nseg), np.zeros((nseg, 3)),
                    np.zeros((nseg, 2)))))
        else:
            self.contacts_input = self.DeclareAbstractInputPort(
                PORT_SKIN_CONTACTS, AbstractValue.Make(SkinContacts.zeros(nseg)))
        self._initial = initial.reshape(-1)
        self._state_index = self.DeclareDiscreteState(self._initial)
        if k:
            self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._on_sample)

    def spot_in_world(self, poses) -> tuple[np.ndarray, np.ndarray]:
        """World positions (K, 3) and outward normals (K, 3) of the spots for body poses."""
        p = np.empty((self._k, 3))
        n = np.empty((self._k, 3))
        for j, b in enumerate(self._body_index):
            m = poses[b].GetAsMatrix34()
            p[j] = m[:, :3] @ self._c_B[j] + m[:, 3]
            n[j] = m[:, :3] @ self._n_B[j]
        return p, n

    def _on_sample(self, context: Context, discrete_state: DiscreteValues) -> None:
        poses = self.poses_input.Eval(context)
        if self.truth_input is not None:
            truth: SkinTruth = self.truth_input.Eval(context)
            pressed, point, lam_alpha = truth.pressed, truth.point_link, truth.lam_alpha
        else:
            contacts: SkinContacts = self.contacts_input.Eval(context)
            pressed, point, lam_alpha = contacts.active, contacts.point, contacts.lam_alpha
        X_WB = self._X_WB
        for j, b in enumerate(self._body_index):
            X_WB[j] = poses[b].GetAsMatrix34()
        segment_motion_sample(
            discrete_state.get_mutable_value(self._state_index).reshape(self._k, _M_WIDTH),
            X_WB, self._c_B, self._n_B, self._corner_normals, self._segment_index,
            pressed, point, lam_alpha, self.period)

    def metrics(self, context: Context) -> dict:
        """Per tracked segment id: contact time, contact travel along n, net displacement."""
        rows = self._state(context).reshape(self._k, _M_WIDTH)
        out = {}
        for j, spot in enumerate(self.spots):
            row = rows[j]
            samples = row[_M_SAMPLES]
            contact_time = samples * self.period
            m = row[_M_POSE].reshape(3, 4)
            moved = (m[:, :3] @ self._c_B[j] + m[:, 3]) - row[_M_START]
            out[str(spot.segment)] = {
                "spot": [spot.lam, spot.alpha],
                "contact_time_s": float(contact_time),
                "normal_travel_in_contact_m": float(row[_M_TRAVEL]),
                "mean_normal_velocity_in_contact_mps":
                    float(row[_M_TRAVEL] / contact_time) if samples else None,
                "max_normal_velocity_in_contact_mps": _float(row[_M_VMAX]),
                "min_normal_velocity_in_contact_mps": _float(row[_M_VMIN]),
                "displacement_m": float(np.linalg.norm(moved)),
                "normal_displacement_m": float(moved @ row[_M_NORMAL]),
            }
        return out
