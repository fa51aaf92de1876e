"""Outcome monitors: the pure helpers, each monitor on fixed inputs, and the wiring."""

import json

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from drake_skin.controller.p_controller import NUM_STATUS, Status
from drake_skin.controller.skin_diagnostics import SkinDiagnostics
from drake_skin.run.builder import make_controller_plant
from drake_skin.run.monitors.base_motion import BaseMotionMonitor, lateral_slip
from drake_skin.run.monitors.contact import ContactMonitor
from drake_skin.run.monitors.counters import CounterMonitor
from drake_skin.run.monitors.joint_limits import (
    JointLimitMonitor,
    limit_excess,
    robot_joint_limits,
)
from drake_skin.run.monitors.sampler import MonitorSampler
from drake_skin.run.monitors.segment_motion import (
    SegmentMotionMonitor,
    TrackedSpot,
    hand_spots,
    patch_normal,
)
from drake_skin.scenario import Scenario, load_layout, load_scenario
from drake_skin.signals import NUM_ROBOT_DOFS, ROBOT_JOINTS, SkinContacts
from drake_skin.skin.frames import FaultKind
from drake_skin.skin.segments import contact_points
from drake_skin.station.build import initial_robot_positions
from drake_skin.station.config import HandConfig, HandStep
from drake_skin.station.sim_skin import SkinTruth

NQ = NUM_ROBOT_DOFS


@pytest.fixture(scope="module")
def layout():
    return load_layout(Scenario())


@pytest.fixture(scope="module")
def plant():
    return make_controller_plant(Scenario())


def _truth(n: int, forces: dict[int, float]) -> SkinTruth:
    force = np.zeros(n)
    for i, f in forces.items():
        force[i] = f
    return SkinTruth(force > 0.1, force, np.zeros((n, 3)), np.zeros((n, 2)))


def _contacts(n: int, pressures: dict[int, float]) -> SkinContacts:
    c = SkinContacts.zeros(n)
    for i, p in pressures.items():
        c.pressure[i] = p
        c.active[i] = p > 0.5
    return c


# --------------------------------------------------------------------------- pure helpers


def test_limit_excess_is_the_distance_outside_the_range():
    lo, hi = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    np.testing.assert_allclose(limit_excess(np.array([-1.5, 0.3, 1.25]), lo, hi),
                               [0.5, 0.0, 0.25])


def test_lateral_slip_of_a_unicycle_is_zero_and_of_a_sideways_motion_its_speed():
    yaw = 0.7
    assert lateral_slip(0.3 * np.cos(yaw), 0.3 * np.sin(yaw), yaw) == pytest.approx(0.0, abs=1e-15)
    # Moving 2 cm/s toward the base's left (+90 degrees from the heading).
    assert lateral_slip(-0.02 * np.sin(yaw), 0.02 * np.cos(yaw), yaw) == pytest.approx(0.02)


def test_patch_normal_matches_contact_points(layout):
    i = layout.index_of_id(24)
    for lam, alpha in ((0.5, 0.5), (0.1, 0.9), (1.0, 0.0)):
        expected = contact_points(layout.corners[i], layout.normals[i], lam, alpha,
                                  layout.bulge[i])[1]
        np.testing.assert_allclose(patch_normal(layout.normals[i], lam, alpha), expected,
                                   atol=1e-12)


def test_robot_joint_limits_follow_the_model(plant):
    q_min, q_max, v_max = robot_joint_limits(plant)
    k = ROBOT_JOINTS.index("arm_joint1")
    assert (q_min[k], q_max[k], v_max[k]) == (-2.9, 2.9, 1.5)
    assert q_min.shape == q_max.shape == v_max.shape == (NQ,)


def test_hand_spots_are_the_segments_the_script_names_first():
    hand = HandConfig(enabled=True, script=[
        HandStep(action="approach", segment=24, lam=0.3, alpha=0.6),
        HandStep(action="press"),
        HandStep(action="slide", segment=24, lam=0.9, alpha=0.9),
        HandStep(action="tap", segment=3, taps=[0.1]),
    ])
    spots = hand_spots(hand)
    assert [(s.segment, s.lam, s.alpha) for s in spots] == [(24, 0.3, 0.6), (3, 0.5, 0.5)]
    hand.enabled = False
    assert hand_spots(hand) == []


# --------------------------------------------------------------------------- monitors


def test_contact_monitor_keeps_per_segment_peaks_and_the_overall_peak(layout):
    n = layout.num_segments
    monitor = ContactMonitor(layout, period=0.001)
    sim = Simulator(monitor)
    ctx = sim.get_mutable_context()
    i, j = layout.index_of_id(24), layout.index_of_id(3)
    monitor.truth_input.FixValue(ctx, AbstractValue.Make(_truth(n, {})))
    monitor.contacts_input.FixValue(ctx, AbstractValue.Make(_contacts(n, {})))
    sim.AdvanceTo(0.0095)  # samples at 0, 1, ..., 9 ms: nothing touches
    monitor.truth_input.FixValue(ctx, AbstractValue.Make(_truth(n, {i: 12.0, j: 3.0})))
    monitor.contacts_input.FixValue(ctx, AbstractValue.Make(_contacts(n, {i: 11.5, j: 2.5})))
    sim.AdvanceTo(0.0195)  # 10 samples in contact, 10..19 ms
    monitor.truth_input.FixValue(ctx, AbstractValue.Make(_truth(n, {i: 4.0})))
    monitor.contacts_input.FixValue(ctx, AbstractValue.Make(_contacts(n, {i: 4.5})))
    sim.AdvanceTo(0.0295)  # 10 more samples on segment 24 only
    m = monitor.metrics(ctx)
    json.dumps(m)
    assert set(m["segments"]) == {"24", "3"}
    s24, s3 = m["segments"]["24"], m["segments"]["3"]
    assert (s24["peak_contact_force"], s24["peak_pressure"]) == (12.0, 11.5)
    assert (s3["peak_contact_force"], s3["peak_pressure"]) == (3.0, 2.5)
    assert s24["contact_time_s"] == pytest.approx(0.020)
    assert s3["contact_time_s"] == pytest.approx(0.010)
    assert s24["first_contact_s"] == pytest.approx(0.010)
    assert s24["last_contact_s"] == pytest.approx(0.029)
    assert s3["last_contact_s"] == pytest.approx(0.019)
    assert m["peak_contact_force"] == {"segment": 24, "time_s": pytest.approx(0.010),
                                       "value": 12.0}
    assert m["peak_pressure"]["segment"] == 24 and m["peak_pressure"]["value"] == 11.5


def test_contact_monitor_reports_no_segment_before_any_touch(layout):
    monitor = ContactMonitor(layout)
    ctx = monitor.CreateDefaultContext()
    m = monitor.metrics(ctx)
    assert m["segments"] == {}
    assert m["peak_contact_force"] == {"segment": None, "time_s": None, "value": 0.0}


def test_contact_monitor_without_truth_is_in_contact_while_the_mapper_is_active(layout):
    """truth=False (a hardware run): no sim.skin_truth input, contact from ``active``,
    the peaks of the mapped pressure, no true force in the metrics."""
    n = layout.num_segments
    monitor = ContactMonitor(layout, period=0.001, truth=False)
    assert monitor.truth_input is None
    assert [monitor.get_input_port(k).get_name() for k in range(monitor.num_input_ports())] \
        == ["skin.contacts"]
    sim = Simulator(monitor)
    ctx = sim.get_mutable_context()
    i, j = layout.index_of_id(24), layout.index_of_id(3)
    for t_end, pressures in ((0.0095, {}),  # samples at 0..9 ms: nothing touches
                             (0.0195, {i: 11.5, j: 2.5}),  # 10..19 ms: both active
                             (0.0295, {i: 4.5, j: 0.3})):  # 20..29 ms: 3 below active
        monitor.contacts_input.FixValue(ctx, AbstractValue.Make(_contacts(n, pressures)))
        sim.AdvanceTo(t_end)
    m = monitor.metrics(ctx)
    json.dumps(m)
    assert list(m) == ["segments", "peak_pressure"]
    s24, s3 = m["segments"]["24"], m["segments"]["3"]
    assert "peak_contact_force" not in s24 and "peak_contact_force" not in s3
    assert (s24["peak_pressure"], s3["peak_pressure"]) == (11.5, 2.5)
    assert s24["contact_time_s"] == pytest.approx(0.020)
    assert s3["contact_time_s"] == pytest.approx(0.010)  # 0.3 N: a pressure, not active
    assert (s24["first_contact_s"], s24["last_contact_s"]) == (pytest.approx(0.010),
                                                              pytest.approx(0.029))
    assert s3["last_contact_s"] == pytest.approx(0.019)
    assert m["peak_pressure"] == {"segment": 24, "time_s": pytest.approx(0.010), "value": 11.5}


def _run_state_monitor(monitor, states: list[np.ndarray], dt: float = 0.001):
    sim = Simulator(monitor)
    ctx = sim.get_mutable_context()
    for k, x in enumerate(states):
        monitor.state_input.FixValue(ctx, x)
        sim.AdvanceTo((k + 0.5) * dt)  # one sample per state
    return monitor.metrics(ctx)


def test_joint_limit_monitor_counts_position_and_velocity_violations(plant):
    monitor = JointLimitMonitor.from_plant(plant, period=0.001)
    q_min, q_max, v_max = robot_joint_limits(plant)
    k = ROBOT_JOINTS.index("arm_joint2")
    inside = np.zeros(2 * NQ)
    at_limit = inside.copy()
    at_limit[k] = q_max[k] + 0.9e-3  # within the 1e-3 tolerance
    beyond = inside.copy()
    beyond[k] = q_min[k] - 2e-3
    fast = inside.copy()
    fast[NQ + k] = 1.06 * v_max[k]  # over the 5 % tolerance
    m = _run_state_monitor(monitor, [inside, at_limit, beyond, beyond, fast])
    json.dumps(m)
    assert m["samples"] == 5
    assert m["position_violations"] == 2
    assert m["velocity_violations"] == 1
    joint = m["joints"]["arm_joint2"]
    assert joint["q_min_seen"] == pytest.approx(q_min[k] - 2e-3)
    assert joint["q_max_seen"] == pytest.approx(q_max[k] + 0.9e-3)
    assert joint["peak_position_excess"] == pytest.approx(2e-3)
    assert joint["min_margin"] == pytest.approx(-2e-3)
    assert joint["peak_speed"] == pytest.approx(1.06 * v_max[k])


def test_joint_limit_monitor_is_quiet_inside_the_limits(plant):
    monitor = JointLimitMonitor.from_plant(plant)
    x = np.concatenate([initial_robot_positions(Scenario()), np.full(NQ, 0.01)])
    m = _run_state_monitor(monitor, [x] * 3)
    assert (m["position_violations"], m["velocity_violations"]) == (0, 0)
    assert m["joints"]["arm_joint4"]["min_margin"] == pytest.approx(2.0 - 1.2)


def test_base_motion_monitor_measures_slip_displacement_and_yaw():
    monitor = BaseMotionMonitor(period=0.001)

    def state(x, y, yaw, xd, yd, wz):
        s = np.zeros(2 * NQ)
        s[[0, 1, 2, NQ, NQ + 1, NQ + 2]] = x, y, yaw, xd, yd, wz
        return s

    yaw = 0.5
    states = [state(1.0, 2.0, yaw, 0.0, 0.0, 0.0),
              # driving forward at 0.2 m/s, turning at 0.3 rad/s: no slip
              state(1.0 + 0.03 * np.cos(yaw), 2.0 + 0.03 * np.sin(yaw), yaw + 0.1,
                    0.2 * np.cos(yaw + 0.1), 0.2 * np.sin(yaw + 0.1), 0.3),
              # sliding sideways at 4 mm/s
              state(1.0, 2.0, yaw, -0.004 * np.sin(yaw), 0.004 * np.cos(yaw), 0.0)]
    m = _run_state_monitor(monitor, states)
    json.dumps(m)
    assert m["start_pose"] == pytest.approx([1.0, 2.0, yaw])
    assert m["peak_lateral_slip_mps"] == pytest.approx(0.004)
    assert m["peak_forward_speed_mps"] == pytest.approx(0.2)
    assert m["peak_yaw_rate_radps"] == pytest.approx(0.3)
    assert m["peak_displacement_m"] == pytest.approx(0.03)
    assert m["peak_yaw_change_rad"] == pytest.approx(0.1)
    assert m["final_displacement_m"] == pytest.approx(0.0, abs=1e-12)
    assert m["path_length_m"] == pytest.approx(0.06)


def test_counter_monitor_reports_fault_totals_and_saturation_counters(layout):
    n = layout.num_segments
    monitor = CounterMonitor(n)
    ctx = monitor.CreateDefaultContext()
    diagnostics = SkinDiagnostics.zeros(n)
    diagnostics.counts[int(FaultKind.COUNTER_GAP), 3] = 2
    diagnostics.counts[int(FaultKind.UNKNOWN_ID), n] = 1
    diagnostics.frames, diagnostics.readings = 40, 37
    status = np.zeros(NUM_STATUS)
    status[Status.ARM_POSITION_SATURATED] = 12
    status[Status.BASE_VELOCITY_SATURATED] = 3
    monitor.diagnostics_input.FixValue(ctx, AbstractValue.Make(diagnostics))
    monitor.status_input.FixValue(ctx, status)
    m = monitor.metrics(ctx)
    json.dumps(m)
    assert m["skin_faults"] == {"frames": 40, "readings": 37, "total": 3,
                                "by_kind": {"COUNTER_GAP": 2, "UNKNOWN_ID": 1}}
    assert m["controller"]["arm_position_saturated"] == 12
    assert m["controller"]["base_velocity_saturated"] == 3
    assert m["controller"]["fault_ticks"] == 0


def _slide_base(plant, monitor, touch, samples: int = 6):
    """Sample ``monitor`` ``samples`` times, 1 ms apart, the base 1 mm further along -y
    each time (its body poses fixed on ``sim.body_poses``); ``touch(k)`` fixes the
    contact input of sample k first.  Returns the plant context of the last pose and
    the monitor's context (``touch(k, context)`` fixes its inputs on it)."""
    pctx = plant.CreateDefaultContext()
    robot = plant.GetModelInstanceByName("robot")
    q0 = initial_robot_positions(Scenario())
    sim = Simulator(monitor)
    ctx = sim.get_mutable_context()
    for k in range(samples):
        q = q0.copy()
        q[1] = -0.001 * k
        plant.SetPositions(pctx, robot, q)
        poses = plant.get_body_poses_output_port().Allocate()
        poses.set_value(plant.get_body_poses_output_port().Eval(pctx))
        monitor.poses_input.FixValue(ctx, poses)
        touch(k, ctx)
        sim.AdvanceTo((k + 0.5) * 0.001)
    return pctx, ctx


def test_segment_motion_monitor_integrates_normal_travel_only_in_contact(plant, layout):
    """The base slides 1 mm per sample along -y (segment 24 faces +y)."""
    spot = TrackedSpot(24)  # the centre, for the net displacement
    monitor = SegmentMotionMonitor(plant, layout, [spot], period=0.001)
    n = layout.num_segments
    i = layout.index_of_id(24)

    def touch(k: int, ctx) -> None:
        # In contact from the third sample on (samples 2..5: 4 steps of -1 mm), at
        # the spot itself (λ = α = 0.75, on the segment's +y-facing patch).
        truth = _truth(n, {i: 5.0} if k >= 2 else {})
        truth.point_link[i] = contact_points(layout.corners[i], layout.normals[i], 0.75, 0.75,
                                             layout.bulge[i])[0]
        truth.lam_alpha[i] = 0.75
        monitor.truth_input.FixValue(ctx, AbstractValue.Make(truth))

    pctx, ctx = _slide_base(plant, monitor, touch)
    robot = plant.GetModelInstanceByName("robot")
    m = monitor.metrics(ctx)["24"]
    json.dumps(m)
    # The touched point's normal (curved sector, off centre) is not quite +y.
    link = plant.GetBodyByName(layout.links[i], robot)
    n_y = (plant.EvalBodyPoseInWorld(pctx, link).rotation().matrix()
           @ patch_normal(layout.normals[i], 0.75, 0.75))[1]
    assert 0.8 < n_y < 0.99
    assert m["contact_time_s"] == pytest.approx(0.004)
    assert m["normal_travel_in_contact_m"] == pytest.approx(-0.004 * n_y, abs=1e-9)
    assert m["mean_normal_velocity_in_contact_mps"] == pytest.approx(-n_y, abs=1e-6)
    assert m["max_normal_velocity_in_contact_mps"] == pytest.approx(-n_y, abs=1e-6)
    # The centre's net displacement along its (+y) start normal: 5 steps of -1 mm.
    assert m["normal_displacement_m"] == pytest.approx(-0.005, abs=1e-9)
    assert m["displacement_m"] == pytest.approx(0.005, abs=1e-9)
    # The spot is the segment's centre at the initial pose (sim_hand's resolver).
    p, nrm = monitor.spot_in_world(plant.get_body_poses_output_port().Eval(
        plant.CreateDefaultContext()))
    np.testing.assert_allclose(nrm[0], [0.0, 1.0, 0.0], atol=1e-9)


def _mapped(n: int, i: int, lam: float, alpha: float, layout, pressure: float) -> SkinContacts:
    """The mapper's contacts: segment ``i`` at (λ, α) with ``pressure`` (active > 0.5 N)."""
    c = _contacts(n, {i: pressure})
    c.point[i] = contact_points(layout.corners[i], layout.normals[i], lam, alpha,
                                layout.bulge[i])[0]
    c.lam_alpha[i] = lam, alpha
    return c


def test_segment_motion_monitor_without_truth_follows_the_mapped_contact(plant, layout):
    """truth=False: in contact while the mapper is active, at the mapped point and (λ, α);
    the base slides 1 mm per sample along -y as in the test with the truth: the same
    travel and displacement."""
    monitor = SegmentMotionMonitor(plant, layout, [TrackedSpot(24)], period=0.001, truth=False)
    assert monitor.truth_input is None
    assert [monitor.get_input_port(k).get_name() for k in range(monitor.num_input_ports())] \
        == ["sim.body_poses", "skin.contacts"]
    n = layout.num_segments
    i = layout.index_of_id(24)

    def touch(k: int, ctx) -> None:
        # Active from the third sample on; a pressure below the threshold before.
        contacts = _mapped(n, i, 0.75, 0.75, layout, 6.0 if k >= 2 else 0.3)
        monitor.contacts_input.FixValue(ctx, AbstractValue.Make(contacts))

    pctx, ctx = _slide_base(plant, monitor, touch)
    robot = plant.GetModelInstanceByName("robot")
    m = monitor.metrics(ctx)["24"]
    link = plant.GetBodyByName(layout.links[i], robot)
    n_y = (plant.EvalBodyPoseInWorld(pctx, link).rotation().matrix()
           @ patch_normal(layout.normals[i], 0.75, 0.75))[1]
    assert m["contact_time_s"] == pytest.approx(0.004)
    assert m["normal_travel_in_contact_m"] == pytest.approx(-0.004 * n_y, abs=1e-9)
    assert m["max_normal_velocity_in_contact_mps"] == pytest.approx(-n_y, abs=1e-6)
    assert m["normal_displacement_m"] == pytest.approx(-0.005, abs=1e-9)


# --------------------------------------------------------------------------- one sampler


def _state(q=None, v=None) -> np.ndarray:
    x = np.zeros(2 * NQ)
    if q is not None:
        x[:NQ] = q
    if v is not None:
        x[NQ:] = v
    return x


def test_monitor_sampler_gives_the_separate_monitors_metrics(plant, layout):
    """Contact, joint limits and base sampled by one MonitorSampler on the same inputs
    as each monitor on its own: the same metrics, bit for bit."""
    n = layout.num_segments
    i, j = layout.index_of_id(24), layout.index_of_id(3)
    q_min, q_max, v_max = robot_joint_limits(plant)
    k = ROBOT_JOINTS.index("arm_joint2")
    rng = np.random.default_rng(4)
    steps = []
    for step in range(12):
        q = rng.uniform(q_min, q_max)
        q[:3] = rng.normal(size=3)
        if step == 5:
            q[k] = q_min[k] - 2e-3  # a position violation
        v = rng.normal(size=NQ)
        forces = {i: float(rng.uniform(0, 20))} if 3 <= step < 9 else {}
        if step == 7:
            forces[j] = 30.0
        pressures = {s: f - 0.3 for s, f in forces.items()}
        if step == 9:
            pressures = {i: 1.0}  # mapped contact after the true one ended
        steps.append((_state(q, v), _truth(n, forces), _contacts(n, pressures)))

    def run(monitors, sampler=None):
        system = sampler if sampler is not None else monitors[0]
        sim = Simulator(system)
        ctx = sim.get_mutable_context()
        for step, (x, truth, contacts) in enumerate(steps):
            ports = {"robot.state_measured": x, "sim.skin_truth": AbstractValue.Make(truth),
                     "skin.contacts": AbstractValue.Make(contacts)}
            for k in range(system.num_input_ports()):
                port = system.get_input_port(k)
                port.FixValue(ctx, ports[port.get_name()])
            sim.AdvanceTo((step + 0.5) * 0.001)
        return [m.metrics(ctx) for m in monitors]

    def make():
        return [ContactMonitor(layout), JointLimitMonitor.from_plant(plant), BaseMotionMonitor()]

    alone = [run([m])[0] for m in make()]
    members = make()
    sampler = MonitorSampler(members, period=0.001)
    assert [sampler.get_input_port(k).get_name() for k in range(sampler.num_input_ports())] \
        == ["robot.state_measured", "sim.skin_truth", "skin.contacts"]
    together = run(members, sampler)
    assert together == alone
    assert together[0]["segments"]["24"]["contact_time_s"] == pytest.approx(0.006)
    assert together[1]["position_violations"] == 1
    # A sampler with the robot's state only has that input.
    base = BaseMotionMonitor()
    only = MonitorSampler([base])
    assert only.num_input_ports() == 1
    assert only.get_input_port(0).get_name() == "robot.state_measured"


def test_monitor_sampler_segment_motion_from_the_robot_state_matches_the_body_poses(
        plant, layout):
    """The sampled segment-motion monitor takes the link poses from q (compiled forward
    kinematics): the metrics of the one fed Drake's body poses, to 1e-12."""
    n = layout.num_segments
    i = layout.index_of_id(24)
    robot = plant.GetModelInstanceByName("robot")
    pctx = plant.CreateDefaultContext()
    q0 = initial_robot_positions(Scenario())
    spots = [TrackedSpot(24), TrackedSpot(3, 0.2, 0.7)]
    alone = SegmentMotionMonitor(plant, layout, spots)
    member = SegmentMotionMonitor(plant, layout, spots)
    sampler = MonitorSampler([member])
    assert member.tree is not None
    sims = {m: Simulator(system) for m, system in ((alone, alone), (member, sampler))}
    rng = np.random.default_rng(7)
    for k in range(10):
        q = q0 + rng.normal(scale=0.05, size=NQ)
        plant.SetPositions(pctx, robot, q)
        truth = _truth(n, {i: 5.0} if 2 <= k < 8 else {})
        truth.point_link[i] = contact_points(layout.corners[i], layout.normals[i], 0.3, 0.6,
                                             layout.bulge[i])[0]
        truth.lam_alpha[i] = 0.3, 0.6
        poses = plant.get_body_poses_output_port().Allocate()
        poses.set_value(plant.get_body_poses_output_port().Eval(pctx))
        actx, sctx = sims[alone].get_mutable_context(), sims[member].get_mutable_context()
        alone.poses_input.FixValue(actx, poses)
        alone.truth_input.FixValue(actx, AbstractValue.Make(truth))
        sampler.state_input.FixValue(sctx, _state(q))
        sampler.truth_input.FixValue(sctx, AbstractValue.Make(truth))
        for sim in sims.values():
            sim.AdvanceTo((k + 0.5) * 0.001)
    want = alone.metrics(sims[alone].get_context())
    got = member.metrics(sims[member].get_context())
    assert want["24"]["contact_time_s"] == pytest.approx(0.006)
    assert set(got) == set(want) == {"24", "3"}
    for segment, metrics in want.items():
        assert set(got[segment]) == set(metrics)
        for name, value in metrics.items():
            if value is None:  # undefined (a spot never in contact): undefined in both
                assert got[segment][name] is None, name
            else:
                assert got[segment][name] == pytest.approx(value, rel=0, abs=1e-12), name


def test_monitor_sampler_without_truth_gives_the_separate_monitors_metrics(plant, layout):
    """truth=False members in one sampler: inputs robot.state_measured and skin.contacts
    only; the metrics of each monitor on its own (contact bit for bit, segment motion to
    1e-12: its link poses from q, the separate one's Drake's)."""
    n = layout.num_segments
    i = layout.index_of_id(24)
    robot = plant.GetModelInstanceByName("robot")
    pctx = plant.CreateDefaultContext()
    q0 = initial_robot_positions(Scenario())
    rng = np.random.default_rng(11)

    def make():
        return [ContactMonitor(layout, truth=False),
                SegmentMotionMonitor(plant, layout, [TrackedSpot(24, 0.3, 0.6)], truth=False)]

    alone, members = make(), make()
    sampler = MonitorSampler(members)
    assert not sampler.truth
    assert [sampler.get_input_port(k).get_name() for k in range(sampler.num_input_ports())] \
        == ["robot.state_measured", "skin.contacts"]
    sims = [Simulator(m) for m in alone] + [Simulator(sampler)]
    for k in range(10):
        q = q0 + rng.normal(scale=0.05, size=NQ)
        plant.SetPositions(pctx, robot, q)
        poses = plant.get_body_poses_output_port().Allocate()
        poses.set_value(plant.get_body_poses_output_port().Eval(pctx))
        contacts = AbstractValue.Make(_mapped(n, i, 0.3, 0.6, layout,
                                              float(rng.uniform(1, 20)) if 2 <= k < 8 else 0.0))
        contact_ctx, motion_ctx, sampler_ctx = (sim.get_mutable_context() for sim in sims)
        alone[0].contacts_input.FixValue(contact_ctx, contacts)
        alone[1].poses_input.FixValue(motion_ctx, poses)
        alone[1].contacts_input.FixValue(motion_ctx, contacts)
        sampler.state_input.FixValue(sampler_ctx, _state(q))
        sampler.contacts_input.FixValue(sampler_ctx, contacts)
        for sim in sims:
            sim.AdvanceTo((k + 0.5) * 0.001)
    got = [m.metrics(sims[2].get_context()) for m in members]
    want = [m.metrics(sim.get_context()) for m, sim in zip(alone, sims, strict=False)]
    assert got[0] == want[0]
    assert got[0]["segments"]["24"]["contact_time_s"] == pytest.approx(0.006)
    assert want[1]["24"]["contact_time_s"] == pytest.approx(0.006)
    for name, value in want[1]["24"].items():
        assert got[1]["24"][name] == pytest.approx(value, rel=0, abs=1e-12), name


def test_monitor_sampler_refuses_what_it_cannot_sample(plant, layout):
    with pytest.raises(TypeError, match="CounterMonitor"):
        MonitorSampler([CounterMonitor(layout.num_segments)])
    with pytest.raises(ValueError, match="two"):
        MonitorSampler([BaseMotionMonitor(), BaseMotionMonitor()])
    with pytest.raises(ValueError, match="period"):
        MonitorSampler([BaseMotionMonitor(period=0.002)], period=0.001)
    base = BaseMotionMonitor()
    MonitorSampler([base])
    with pytest.raises(ValueError, match="sampled already"):
        MonitorSampler([base])
    with pytest.raises(ValueError, match="both read the skin truth or both not"):
        MonitorSampler([ContactMonitor(layout), SegmentMotionMonitor(
            plant, layout, [TrackedSpot(24)], truth=False)])


def test_monitor_sampler_equals_the_separate_monitors_on_a_closed_loop_run(monkeypatch):
    """The Push closed loop with the standard monitors (one sampler) and, beside them,
    each monitor on its own: the same metrics (segment motion to 1e-12: the sampler's
    link poses are the compiled kinematics', the separate monitor's Drake's)."""
    import drake_skin.run.builder as builder_module
    from drake_skin.run.monitors.wiring import add_monitors

    separate = {}

    def with_separate(builder, *, station, controller, plant, layout, scenario):
        added = add_monitors(builder, station=station, controller=controller, plant=plant,
                             layout=layout, scenario=scenario)
        period = scenario.controller.period
        separate.update(
            contact=ContactMonitor(layout, period=period),
            joint_limits=JointLimitMonitor.from_plant(plant, period=period),
            base=BaseMotionMonitor(period=period),
            segment_motion=SegmentMotionMonitor(plant, layout, hand_spots(scenario.hand),
                                                period=period))
        for name, monitor in separate.items():
            builder.AddNamedSystem(f"separate_{name}", monitor)
            for k in range(monitor.num_input_ports()):
                port = monitor.get_input_port(k)
                source = controller if port.get_name().startswith("skin.") else station
                builder.Connect(source.GetOutputPort(port.get_name()), port)
        return added

    monkeypatch.setattr(builder_module, "add_monitors", with_separate)
    built = builder_module.build_diagram(load_scenario("push"))
    names = [s.get_name() for s in built.diagram.GetSystems()]
    assert "monitor_sampler" in names and "monitor_contact" not in names
    sampler = built.diagram.GetSubsystemByName("monitor_sampler")
    assert sampler.HasInputPort("sim.skin_state")  # the truth as numbers, no SkinTruth
    assert not sampler.HasInputPort("sim.skin_truth")
    assert isinstance(built.monitors["segment_motion"], SegmentMotionMonitor)
    sim = Simulator(built.diagram)
    sim.AdvanceTo(0.85)  # the hand pushes segment 24 from about 0.74 s on
    got = built.collect_metrics(sim.get_context())
    want = {name: m.metrics(sim.get_context()) for name, m in separate.items()}
    assert list(got) == ["contact", "joint_limits", "base", "counters", "self_collision",
                         "segment_motion"]
    assert got["contact"]["segments"]["24"]["contact_time_s"] > 0.05
    for name in ("contact", "joint_limits", "base"):
        assert got[name] == want[name], name
    motion, expected = got["segment_motion"]["24"], want["segment_motion"]["24"]
    assert motion["contact_time_s"] == expected["contact_time_s"]
    for name, value in expected.items():
        assert motion[name] == pytest.approx(value, rel=0, abs=1e-12), name


# --------------------------------------------------------------------------- wiring


def test_add_monitors_on_a_station_without_sim_ports_reads_the_mapped_contacts(plant, layout):
    """A hardware-like station (robot state only): the contact and segment-motion
    monitors without the truth, all but the counters in one sampler fed the robot state
    and skin.contacts, the counters on their own."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

    from drake_skin.run.monitors.wiring import add_monitors

    def exporting(ports: dict):
        b = DiagramBuilder()
        for name, value in ports.items():
            source = b.AddSystem(ConstantVectorSource(value) if isinstance(value, np.ndarray)
                                 else ConstantValueSource(AbstractValue.Make(value)))
            b.ExportOutput(source.get_output_port(), name)
        return b.Build()

    n = layout.num_segments
    i = layout.index_of_id(24)
    scenario = load_scenario("push")
    period = scenario.controller.period
    builder = DiagramBuilder()
    station = builder.AddSystem(exporting({"robot.state_measured": _state(
        initial_robot_positions(Scenario()))}))
    controller = builder.AddSystem(exporting({
        "skin.contacts": _mapped(n, i, 0.5, 0.5, layout, 7.0),
        "skin.diagnostics": SkinDiagnostics.zeros(n),
        "controller.status": np.zeros(NUM_STATUS)}))
    added = add_monitors(builder, station=station, controller=controller, plant=plant,
                         layout=layout, scenario=scenario)
    assert list(added) == ["contact", "joint_limits", "base", "counters", "segment_motion"]
    assert not added["contact"].truth and not added["segment_motion"].truth
    diagram = builder.Build()
    sampler = added["base"]._sampler
    assert sampler.get_name() == "monitor_sampler"
    assert [sampler.get_input_port(k).get_name() for k in range(sampler.num_input_ports())] \
        == ["robot.state_measured", "skin.contacts"]
    assert added["segment_motion"]._sampler is sampler
    sim = Simulator(diagram)
    sim.AdvanceTo(9.5 * period)  # samples at 0, 1, ..., 9 periods
    metrics = {name: m.metrics(m.GetMyContextFromRoot(sim.get_context()))
               for name, m in added.items()}
    assert metrics["joint_limits"]["samples"] == 10
    assert metrics["base"]["path_length_m"] == 0.0
    assert metrics["counters"]["skin_faults"]["total"] == 0
    contact = metrics["contact"]
    assert "peak_contact_force" not in contact
    assert contact["peak_pressure"] == {"segment": 24, "time_s": 0.0, "value": 7.0}
    assert contact["segments"]["24"]["contact_time_s"] == pytest.approx(10 * period)
    motion = metrics["segment_motion"]["24"]
    assert motion["contact_time_s"] == pytest.approx(9 * period)  # the first has no step
    assert motion["normal_travel_in_contact_m"] == 0.0 and motion["displacement_m"] == 0.0


def test_build_diagram_wires_the_monitors_and_run_scenario_writes_them(tmp_path):
    from drake_skin.run.builder import build_diagram
    from drake_skin.run.simulation import run_scenario

    scenario = load_scenario(overrides="{duration: 0.05}")
    assert build_diagram(scenario, monitors=False).monitors == {}
    summary = run_scenario(scenario, tmp_path)
    written = json.loads((tmp_path / "summary.json").read_text())
    metrics = written["metrics"]
    assert set(metrics) == {"contact", "joint_limits", "base", "counters", "self_collision"}
    # The self-collision guard: nothing came near in 50 ms at the start pose.
    assert metrics["self_collision"] == {"min_distance_m": None, "scaled_ticks": 0,
                                         "held_ticks": 0, "fault_ticks": 0}
    # t = 0, 1, ..., 49 ms (the update at the final time belongs to the next step)
    assert metrics["joint_limits"]["samples"] == 50
    assert metrics["joint_limits"]["position_violations"] == 0
    assert metrics["contact"]["segments"] == {}
    assert metrics["counters"]["skin_faults"]["total"] == 0
    assert summary["metrics"]["base"]["peak_displacement_m"] < 1e-4
