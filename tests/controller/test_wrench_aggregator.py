"""Tests of drake_skin.controller.wrench_aggregator: force laws, Pull latch, per-link wrenches."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from oracles.wrench_aggregator_reference import (
    aggregate_link_wrenches,
    motion_forces,
    onset_weights,
    pull_latch_step,
    usable_segments,
)
from pydrake.common.yaml import yaml_load_typed

from drake_skin.controller.config import ForceLawConfig, ForceLawOverride
from drake_skin.controller.stage import StageSystem
from drake_skin.controller.wrench_aggregator import (
    LinkWrenchAggregator,
    PullPhase,
    cross3,
    link_incidence,
    resolve_force_laws,
    shift_wrench,
)
from drake_skin.errors import ConfigError
from drake_skin.signals import (
    PORT_LINK_WRENCHES,
    PORT_SKIN_CONTACTS,
    PORT_SKIN_MODES,
    LinkWrenches,
    Mode,
    SkinContacts,
)
from drake_skin.skin.layout import SkinLayout

LINKS = ("arm_link1", "arm_link1", "arm_link2", "arm_link3", "arm_link2")


def make_layout(links=LINKS) -> SkinLayout:
    n = len(links)
    return SkinLayout(
        ids=np.arange(100, 100 + n), can_ids=np.arange(0x100, 0x100 + n), links=tuple(links),
        geometry_names=tuple(f"segment_{i}" for i in range(n)), corners=np.zeros((n, 4, 3)),
        normals=np.tile([0.0, 0.0, 1.0], (n, 4, 1)), bulge=np.zeros((n, 2)),
        voltages=np.zeros((n, 4, 2)), k_press=np.ones(n), tare=np.zeros(n),
        source="test_layout.yaml")


def make_contacts(n: int, touches: dict[int, tuple]) -> SkinContacts:
    """``touches``: segment -> (point, outward normal, pressure)."""
    contacts = SkinContacts.zeros(n)
    contacts.stale[:] = False
    for i, (point, normal, pressure) in touches.items():
        normal = np.asarray(normal, float) / np.linalg.norm(normal)
        contacts.active[i] = True
        contacts.point[i] = point
        contacts.normal[i] = normal
        contacts.pressure[i] = pressure
        contacts.force[i] = -pressure * normal
        contacts.stamp[i] = 0.0
    return contacts


class Harness:
    """An aggregator with a context; ``tick`` applies the periodic update."""

    def __init__(self, config: ForceLawConfig | None = None, links=LINKS):
        self.layout = make_layout(links)
        self.system = StageSystem(LinkWrenchAggregator(self.layout, config))
        self.context = self.system.CreateDefaultContext()
        self.n = self.layout.num_segments

    def set(self, touches: dict[int, tuple], modes, contacts: SkinContacts | None = None):
        contacts = contacts or make_contacts(self.n, touches)
        self.system.GetInputPort(PORT_SKIN_CONTACTS).FixValue(self.context, contacts)
        modes = np.broadcast_to(np.asarray(modes, float), (self.n,))
        self.system.GetInputPort(PORT_SKIN_MODES).FixValue(self.context, modes)

    def output(self) -> LinkWrenches:
        return self.system.GetOutputPort(PORT_LINK_WRENCHES).Eval(self.context)

    def tick(self) -> LinkWrenches:
        """Output for the current inputs, then store the latch update."""
        out = self.output()
        result = LinkWrenches(out.body_names, out.point.copy(), out.wrench.copy(),
                              out.active.copy())
        update = self.system.EvalUniquePeriodicDiscreteUpdate(self.context)
        self.context.get_mutable_discrete_state().SetFrom(update)
        np.testing.assert_array_equal(self.output().wrench, result.wrench)  # idempotent
        self.context.SetTime(self.context.get_time() + self.system.stage.period)
        return result

    def row(self, out: LinkWrenches, link: str) -> int:
        return out.body_names.index(link)


def test_output_is_over_layout_links():
    h = Harness()
    h.set({}, Mode.PUSH)
    out = h.output()
    assert out.body_names == ("arm_link1", "arm_link2", "arm_link3")
    assert out.wrench.shape == (3, 6) and not out.active.any()


def test_one_push_contact_has_zero_moment_at_the_contact_point():
    h = Harness(ForceLawConfig(g_push=1.5))
    c, n, p = np.array([0.1, -0.02, 0.3]), np.array([0.0, 0.6, 0.8]), 4.0
    h.set({2: (c, n, p)}, Mode.PUSH)
    out = h.output()
    row = h.row(out, "arm_link2")
    np.testing.assert_allclose(out.point[row], c)
    np.testing.assert_allclose(out.wrench[row, :3], 0.0, atol=1e-15)
    np.testing.assert_allclose(out.wrench[row, 3:], -1.5 * 4.0 * n)
    assert out.wrench[row, 3:] @ n < 0.0  # Push points into the link, against n_out
    assert out.active.tolist() == [False, True, False]


def test_two_opposite_pushes_give_a_pure_moment_with_the_right_sign():
    h = Harness()
    # Segment 0 at +x pushed toward -y, segment 1 at -x pushed toward +y: clockwise
    # about +z seen from above, so M_z < 0.
    h.set({0: ([0.1, 0.05, 0.0], [0, 1, 0], 2.0), 1: ([-0.1, -0.05, 0.0], [0, -1, 0], 2.0)},
          Mode.PUSH)
    out = h.output()
    row = h.row(out, "arm_link1")
    np.testing.assert_allclose(out.point[row], 0.0, atol=1e-15)
    np.testing.assert_allclose(out.wrench[row, 3:], 0.0, atol=1e-15)
    np.testing.assert_allclose(out.wrench[row, :3], [0.0, 0.0, -0.4], atol=1e-15)


def test_pull_sign_below_at_and_above_p_ref():
    config = ForceLawConfig(g_pull=2.0, p_ref=3.0, p_min=0.5)
    n = np.array([1.0, 0.0, 0.0])
    for pressure, expected in [(1.0, 4.0), (3.0, 0.0), (5.0, -4.0)]:
        h = Harness(config)
        h.set({3: ([0.0, 0.0, 0.1], n, pressure)}, Mode.PULL)
        out = h.tick()
        # Below p_ref the force is outward (toward the finger), above inward.
        np.testing.assert_allclose(out.wrench[h.row(out, "arm_link3"), 3:], expected * n)


def test_pull_goes_silent_after_contact_loss_until_the_next_touch():
    h = Harness(ForceLawConfig(g_pull=1.0, p_ref=2.0, p_min=0.5))
    n, c = [0.0, 1.0, 0.0], [0.0, 0.05, 0.2]
    row = h.layout.link_names.index("arm_link3")

    def force(pressure: float | None, mode=Mode.PULL) -> float:
        h.set({} if pressure is None else {3: (c, n, pressure)}, mode)
        return h.tick().wrench[row, 4]

    assert force(1.0) == pytest.approx(1.0)  # new touch, engaged
    assert force(1.5) == pytest.approx(0.5)
    assert force(0.4) == 0.0  # below p_min: contact lost
    assert force(1.0) == 0.0  # pressure back, same touch: latched silent
    assert force(1.9) == 0.0
    assert force(None) == 0.0  # finger leaves
    assert force(0.3) == 0.0  # new touch, still ramping: armed
    assert force(1.0) == pytest.approx(1.0)  # engaged again
    phase = h.context.get_discrete_state(0).value()[3]
    assert phase == PullPhase.ENGAGED


def test_mode_change_during_a_touch_does_not_start_pull():
    h = Harness()
    n, c = [0.0, 0.0, 1.0], [0.0, 0.0, 0.1]
    h.set({3: (c, n, 1.0)}, Mode.PUSH)
    assert h.tick().active.any()
    h.set({3: (c, n, 1.0)}, Mode.PULL)  # switched while touched
    assert not h.tick().active.any()
    h.set({}, Mode.PULL)
    h.tick()
    h.set({3: (c, n, 1.0)}, Mode.PULL)  # a new touch in Pull mode
    assert h.tick().active.any()


@pytest.mark.parametrize("mode", [Mode.OFF, Mode.OBSTACLE, Mode.EXPLORE, Mode.GRASP,
                                  Mode.CALIBRATE])
def test_non_motion_modes_contribute_nothing(mode):
    h = Harness()
    h.set({i: ([0.1, 0.0, 0.0], [0, 0, 1], 3.0) for i in range(5)}, mode)
    out = h.tick()
    assert not out.active.any()
    np.testing.assert_array_equal(out.wrench, 0.0)


@pytest.mark.parametrize("flag", ["stale", "fault", "nan"])
def test_stale_faulted_or_non_finite_segments_contribute_nothing(flag):
    h = Harness()
    touches = {0: ([0.1, 0.0, 0.0], [0, 0, 1], 3.0), 1: ([-0.1, 0.0, 0.0], [0, 0, 1], 1.0)}
    contacts = make_contacts(h.n, touches)
    if flag == "nan":
        contacts.point[0] = np.nan
    else:
        getattr(contacts, flag)[0] = True
    h.set({}, Mode.PUSH, contacts)
    out = h.output()
    row = h.row(out, "arm_link1")
    np.testing.assert_allclose(out.point[row], [-0.1, 0.0, 0.0])  # only segment 1
    np.testing.assert_allclose(out.wrench[row], [0, 0, 0, 0, 0, -1.0])


def test_modes_mix_per_segment_and_links_are_separate():
    h = Harness(ForceLawConfig(g_push=1.0, g_pull=1.0, p_ref=2.0, p_min=0.5))
    touches = {0: ([0.0, 0.0, 0.1], [0, 0, 1], 3.0),  # push on link1
               1: ([0.0, 0.0, -0.1], [0, 0, -1], 1.0),  # off on link1
               2: ([0.2, 0.0, 0.0], [1, 0, 0], 1.0),  # pull on link2: +0.1 outward
               4: ([0.0, 0.1, 0.0], [0, 1, 0], 1.0)}  # push on link2
    h.set(touches, [Mode.PUSH, Mode.OFF, Mode.PULL, Mode.PUSH, Mode.PUSH])
    out = h.tick()
    np.testing.assert_allclose(out.wrench[0], [0, 0, 0, 0, 0, -3.0])
    np.testing.assert_allclose(out.point[1], [0.1, 0.05, 0.0])
    np.testing.assert_allclose(out.wrench[1, 3:], [1.0, -1.0, 0.0])
    # M = sum (c - p) x F about p = (0.1, 0.05, 0).
    expected = (np.cross([0.1, -0.05, 0.0], [1.0, 0.0, 0.0])
                + np.cross([-0.1, 0.05, 0.0], [0.0, -1.0, 0.0]))
    np.testing.assert_allclose(out.wrench[1, :3], expected)
    assert out.active.tolist() == [True, True, False]


def test_pull_latch_step_table():
    f, t = False, True
    phase = pull_latch_step(np.array([0, 0, 1, 2, 2, 2, 0]),
                            touching_prev=np.array([f, f, t, t, t, t, t]),
                            touching=np.array([t, t, t, t, t, f, t]),
                            in_contact=np.array([t, f, t, t, f, f, t]),
                            is_pull=np.array([t, t, t, t, t, t, t]))
    assert phase.tolist() == [PullPhase.ENGAGED, PullPhase.ARMED, PullPhase.ENGAGED,
                              PullPhase.ENGAGED, PullPhase.SILENT, PullPhase.SILENT,
                              PullPhase.SILENT]


def test_force_law_resolution_precedence_and_yaml():
    layout = make_layout()
    config = yaml_load_typed(schema=ForceLawConfig, data="""
g_push: 2.0
per_link: {arm_link2: {g_push: 3.0, p_ref: 4.0}}
per_segment: {104: {g_push: 5.0}}
""")
    laws = resolve_force_laws(config, layout)
    np.testing.assert_array_equal(laws.g_push, [2.0, 2.0, 3.0, 2.0, 5.0])
    np.testing.assert_array_equal(laws.p_ref, [2.0, 2.0, 4.0, 2.0, 4.0])
    np.testing.assert_array_equal(laws.g_pull, ForceLawConfig().g_pull)  # the default


@pytest.mark.parametrize("config, message", [
    (ForceLawConfig(per_link={"nowhere": ForceLawOverride(g_push=1.0)}), "nowhere"),
    (ForceLawConfig(per_segment={"7": ForceLawOverride(g_push=1.0)}), "no segment with id"),
    (ForceLawConfig(g_pull=-1.0), "g_pull"),
    (ForceLawConfig(p_ref=0.2, p_min=0.5), "p_ref"),
])
def test_force_law_errors_name_the_file_and_item(config, message):
    with pytest.raises(ConfigError, match=message) as info:
        resolve_force_laws(config, make_layout())
    assert "test_layout.yaml" in str(info.value)


# --------------------------------------------------------------------------- properties

finite = st.floats(-1.0, 1.0, allow_nan=False)
vec3 = arrays(float, 3, elements=finite)


@settings(derandomize=True, max_examples=200, deadline=None)
@given(points=arrays(float, (6, 3), elements=finite),
       forces=arrays(float, (6, 3), elements=st.floats(-10, 10)),
       mask=arrays(bool, 6), seg_link=arrays(np.int64, 6, elements=st.integers(0, 2)),
       omega=vec3, v_origin=vec3, q_shift=vec3)
def test_power_is_invariant_to_the_control_point(points, forces, mask, seg_link, omega,
                                                 v_origin, q_shift):
    """J(p)^T [M; F] = sum J_v(c_n)^T F_n, checked as power for any rigid motion.

    For every generalized velocity the links move rigidly; with twist (omega,
    v_origin) a point x moves at v_origin + omega x x.  Equal power for all
    velocities is exactly equal generalized forces.  The same holds after
    shifting the wrench to an arbitrary other point.
    """
    links = tuple(f"link{i}" for i in range(3))
    incidence = link_incidence(tuple(links[i] for i in seg_link), links)
    p, wrench, active = aggregate_link_wrenches(incidence, points, forces, mask)
    velocity = v_origin + np.cross(omega, points)
    per_contact = np.array([np.sum(np.einsum("nj,nj->n", forces, velocity)
                                   * mask * (seg_link == i)) for i in range(3)])
    v_p = v_origin + np.cross(omega, p)
    aggregated = wrench[:, :3] @ omega + np.einsum("lj,lj->l", wrench[:, 3:], v_p)
    np.testing.assert_allclose(aggregated, per_contact, atol=1e-10)
    shifted = shift_wrench(wrench, p, q_shift)
    v_q = v_origin + np.cross(omega, q_shift)
    np.testing.assert_allclose(shifted[:, :3] @ omega + shifted[:, 3:] @ v_q, per_contact,
                               atol=1e-10)
    counts = incidence @ mask
    assert active.tolist() == (counts > 0).tolist()
    np.testing.assert_allclose(np.sum(wrench[:, 3:], axis=0), np.sum(forces[mask], axis=0),
                               atol=1e-10)


@settings(derandomize=True, max_examples=100, deadline=None)
@given(modes=arrays(np.int64, 5, elements=st.sampled_from(list(Mode))),
       pressure=arrays(float, 5, elements=st.floats(0.0, 6.0)),
       active=arrays(bool, 5), stale=arrays(bool, 5), fault=arrays(bool, 5),
       points=arrays(float, (5, 3), elements=finite),
       normals=arrays(float, (5, 3), elements=finite).filter(
           lambda a: np.all(np.linalg.norm(a, axis=1) > 0.1)))
def test_system_matches_a_per_segment_reference(modes, pressure, active, stale, fault,
                                                points, normals):
    config = ForceLawConfig(g_push=1.3, g_pull=0.7, p_ref=2.5, p_min=0.5)
    h = Harness(config)
    contacts = SkinContacts.zeros(5)
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    contacts.active[:], contacts.stale[:], contacts.fault[:] = active, stale, fault
    contacts.point[:], contacts.normal[:], contacts.pressure[:] = points, normals, pressure
    h.set({}, modes, contacts)
    out = h.output()  # first tick: every touch is new
    expected = {name: [] for name in out.body_names}
    for i in range(5):
        if not active[i] or stale[i] or fault[i]:
            continue
        if modes[i] == Mode.PUSH:
            expected[LINKS[i]].append((points[i], -1.3 * pressure[i] * normals[i]))
        elif modes[i] == Mode.PULL and pressure[i] > 0.5:
            expected[LINKS[i]].append((points[i], 0.7 * (2.5 - pressure[i]) * normals[i]))
    for row, name in enumerate(out.body_names):
        items = expected[name]
        assert out.active[row] == bool(items)
        if not items:
            np.testing.assert_array_equal(out.wrench[row], 0.0)
            continue
        p = np.mean([c for c, _ in items], axis=0)
        force = np.sum([f for _, f in items], axis=0)
        moment = np.sum([np.cross(c - p, f) for c, f in items], axis=0)
        np.testing.assert_allclose(out.point[row], p, atol=1e-12)
        np.testing.assert_allclose(out.wrench[row], np.hstack([moment, force]), atol=1e-12)


# --------------------------------------------------------------------------- per-tick shortcuts


def test_cross3_is_the_cross_product():
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(2, 7, 4, 3))
    np.testing.assert_array_equal(cross3(a, b), np.cross(a, b))
    np.testing.assert_array_equal(cross3(a[0, 0], b[0, 0]), np.cross(a[0, 0], b[0, 0]))
    np.testing.assert_array_equal(cross3([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]), [0.0, 0.0, 1.0])


def test_usable_segments_checks_every_value_even_when_sums_overflow():
    contacts = make_contacts(5, {i: ([0.1, 0.0, 0.0], [0, 0, 1], 1.0) for i in range(5)})
    contacts.point[1] = [1e308, 1e308, 1e308]  # finite: usable, though the sum is inf
    contacts.normal[2] = [0.0, np.inf, 0.0]
    contacts.pressure[3] = np.nan
    assert usable_segments(contacts).tolist() == [True, True, False, False, True]


def test_the_system_matches_the_pure_functions_tick_by_tick():
    """Random touches and mode switches (Push, Pull, Off): the output and the latch equal
    the pure functions applied step by step (whatever shortcut the system takes)."""
    rng = np.random.default_rng(8)
    h = Harness(ForceLawConfig(g_push=1.3, g_pull=0.7, p_ref=2.0, p_min=0.5,
                               onset_time=0.004, onset_gain=0.25))
    laws = h.system.stage.laws
    n = h.n
    period = h.system.stage.period
    phase, touching_prev = np.zeros(n, int), np.zeros(n, bool)
    start = np.full(n, -1.0)  # since when each segment's law acts (-1: none)
    modes = np.full(n, float(Mode.PUSH))
    for k in range(300):
        if k % 40 == 0:
            modes = rng.choice([float(Mode.PUSH), float(Mode.PULL), float(Mode.OFF)], n,
                               p=[0.5, 0.3, 0.2]) if k else modes
        touches = {i: (rng.normal(0, 0.1, 3), rng.normal(size=3), rng.uniform(0.0, 4.0))
                   for i in range(n) if rng.random() < 0.6}
        h.set(touches, modes)
        contacts = make_contacts(n, touches)
        touching = usable_segments(contacts)
        in_contact = touching & (contacts.pressure > laws.p_min)
        phase = pull_latch_step(phase, touching_prev, touching, in_contact,
                                modes == Mode.PULL)
        acting = touching & (modes == Mode.PUSH) | (phase == PullPhase.ENGAGED)
        start = np.where(acting, np.where(start >= 0, start, k * period), -1.0)
        forces, mask = motion_forces(contacts.pressure, contacts.normal, modes, touching,
                                     phase == PullPhase.ENGAGED, laws,
                                     onset_weights(k * period - start, laws))
        p, wrench, active = aggregate_link_wrenches(h.system.stage._incidence, contacts.point,
                                                    forces, mask)
        touching_prev = touching
        out = h.tick()
        # (the context's time is a sum of periods, the reference's k * period)
        np.testing.assert_allclose(out.wrench, wrench, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(out.point, p, rtol=0, atol=1e-15)
        assert out.active.tolist() == active.tolist()
        np.testing.assert_allclose(h.context.get_discrete_state(0).value(),
                                   np.concatenate([phase, touching, start]), rtol=0,
                                   atol=1e-12)


some_floats = st.one_of(st.floats(-2.0, 2.0), st.sampled_from([np.nan, np.inf, -np.inf]))


@settings(derandomize=True, max_examples=200, deadline=None)
@given(modes=arrays(float, 5, elements=st.one_of(
           st.sampled_from([float(m) for m in Mode]), st.floats(-1.0, 7.0),
           st.sampled_from([np.nan, np.inf]))),
       pressure=arrays(float, 5, elements=st.one_of(st.floats(0.0, 6.0),
                                                    st.sampled_from([np.nan]))),
       active=arrays(bool, 5), stale=arrays(bool, 5), fault=arrays(bool, 5),
       points=arrays(float, (5, 3), elements=some_floats),
       normals=arrays(float, (5, 3), elements=some_floats),
       phase=arrays(np.int64, 5, elements=st.integers(0, 2)),
       touching_prev=arrays(bool, 5),
       start=arrays(float, 5, elements=st.one_of(st.floats(0.0, 0.5),
                                                 st.sampled_from([-1.0]))))
def test_tick_kernel_matches_the_pure_functions(modes, pressure, active, stale, fault, points,
                                                normals, phase, touching_prev, start):
    from drake_skin.controller.wrench_aggregator import aggregator_tick_kernel

    layout = make_layout()
    laws = resolve_force_laws(ForceLawConfig(
        g_push=1.3, g_pull=0.7, p_ref=2.5, p_min=0.5, onset_time=0.2, onset_gain=0.3,
        per_segment={"101": ForceLawOverride(g_pull=2.0, onset_time=0.0)}), layout)
    t = 0.5
    contacts = SkinContacts.zeros(5)
    contacts.active[:], contacts.stale[:], contacts.fault[:] = active, stale, fault
    contacts.point[:], contacts.normal[:], contacts.pressure[:] = points, normals, pressure
    # The reference, as the system computed it before the kernel.
    rounded = np.where(np.isfinite(modes), np.rint(modes), float(Mode.OFF))
    touching = usable_segments(contacts)
    in_contact = touching & (contacts.pressure > laws.p_min)
    new_phase = pull_latch_step(phase, touching_prev, touching, in_contact,
                                rounded == Mode.PULL)
    acting = touching & (rounded == Mode.PUSH) | (new_phase == PullPhase.ENGAGED)
    with np.errstate(invalid="ignore"):  # 0 times a non-finite normal
        forces, mask = motion_forces(contacts.pressure, contacts.normal, rounded, touching,
                                     new_phase == PullPhase.ENGAGED, laws,
                                     onset_weights(np.where(start >= 0, t - start, 0.0),
                                                   laws))
    links = tuple(dict.fromkeys(LINKS))
    incidence = link_incidence(LINKS, links)
    p, wrench, link_active = aggregate_link_wrenches(incidence, contacts.point, forces, mask)
    # The kernel.
    latch = np.concatenate([phase, touching_prev, start]).astype(float)
    rows = np.array([laws.g_push, laws.g_pull, laws.p_ref, laws.p_min, laws.onset_time,
                     laws.onset_gain])
    out = (np.zeros(15), np.zeros((5, 3)), np.zeros(5, bool), np.zeros((3, 3)),
           np.zeros((3, 6)), np.zeros(3, bool))
    count = aggregator_tick_kernel(active, stale, fault, contacts.point, contacts.normal,
                                   contacts.pressure, modes, latch, rows,
                                   np.argmax(incidence, axis=0), t, *out)
    next_start = np.where(acting, np.where(start >= 0, start, t), -1.0)
    np.testing.assert_array_equal(out[0], np.concatenate([new_phase, touching, next_start]))
    np.testing.assert_array_equal(out[2], mask)
    assert count == np.count_nonzero(mask)
    np.testing.assert_array_equal(out[1][mask], forces[mask])
    np.testing.assert_allclose(out[3], p, rtol=0, atol=1e-15)
    np.testing.assert_allclose(out[4], wrench, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(out[5], link_active)


def test_the_onset_grows_the_push_over_a_touch_and_restarts_with_the_next():
    """The onset's response curve in Push: a constant 4 N push on one segment, with
    onset_time 0.1 s from 0.2 of g_push; the force at each 1 ms tick is
    -g_push (0.2 + 0.8 min(1, t / 0.1)) p, and a new touch starts again at 0.2."""
    h = Harness(ForceLawConfig(g_push=1.5, onset_time=0.1, onset_gain=0.2))
    touch = {0: ([0.1, 0.0, 0.0], [0.0, 0.0, 1.0], 4.0)}
    seen = []
    for _ in range(150):
        h.set(touch, float(Mode.PUSH))
        seen.append(-h.tick().wrench[0, 5])  # the link's force along the normal, inward
    t = np.arange(150) * 1e-3
    expected = 1.5 * (0.2 + 0.8 * np.minimum(1.0, t / 0.1)) * 4.0
    np.testing.assert_allclose(seen, expected, rtol=1e-12)
    h.set({}, float(Mode.PUSH))
    h.tick()  # released
    h.set(touch, float(Mode.PUSH))
    assert -h.tick().wrench[0, 5] == pytest.approx(1.5 * 0.2 * 4.0)  # from the start again
    # Off by default: the full gain at once.
    h = Harness(ForceLawConfig(g_push=1.5))
    h.set(touch, float(Mode.PUSH))
    assert -h.tick().wrench[0, 5] == pytest.approx(6.0)


def test_the_onset_grows_the_pull_from_its_engagement():
    """The onset's response curve in Pull: a touch starts in Pull below p_min (armed,
    no force), engages at 1 N, and from then the force is g_pull (0.0 + 1.0 t / 0.05)
    (p_ref - p) up to the whole law at 50 ms; a per-segment override turns it off."""
    laws = ForceLawConfig(g_pull=0.5, p_ref=2.0, p_min=0.5, onset_time=0.05,
                          onset_gain=0.0)
    h = Harness(laws)
    at = ([0.1, 0.0, 0.0], [0.0, 0.0, 1.0])
    for _ in range(10):  # armed: in contact below p_min, no force yet
        h.set({0: (*at, 0.2)}, float(Mode.PULL))
        assert h.tick().wrench[0, 5] == 0.0
    seen = []
    for _ in range(80):
        h.set({0: (*at, 1.0)}, float(Mode.PULL))
        seen.append(h.tick().wrench[0, 5])  # toward the finger: along the normal
    t = np.arange(80) * 1e-3
    np.testing.assert_allclose(seen, 0.5 * np.minimum(1.0, t / 0.05) * (2.0 - 1.0),
                               rtol=1e-12, atol=1e-15)
    segment = str(h.system.stage.layout.ids[0])
    h = Harness(ForceLawConfig(**{**vars(laws), "per_segment": {
        segment: ForceLawOverride(onset_time=0.0)}}))
    h.set({0: (*at, 0.2)}, float(Mode.PULL))
    h.tick()
    h.set({0: (*at, 1.0)}, float(Mode.PULL))
    assert h.tick().wrench[0, 5] == pytest.approx(0.5)


def test_an_onset_gain_above_one_is_refused_naming_the_segment():
    layout = make_layout()
    segment = str(layout.ids[2])
    with pytest.raises(ConfigError, match=f"segment {segment}.*onset_gain"):
        resolve_force_laws(ForceLawConfig(per_segment={segment: ForceLawOverride(
            onset_gain=1.5)}), layout)
