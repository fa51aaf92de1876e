"""Closed-loop scenarios of the issue "Reactive motion", through the whole pipeline.

hand -> plant contact -> simulated CAN -> mapper -> modes -> aggregator -> J^T ->
controller -> plant.  Each scenario file in ``models/scenarios/`` is simulated
once per module (a fixture samples the diagram's ports every 5 ms) and the tests
assert physical outcomes on that trace and on the monitors' metrics.  The
numbers quoted in the comments are the measured ones (drake 1.51.1).

Wall time of the module: six closed-loop runs (about 15 s of simulated time)
plus six 0.7 s runs through the CLI.
"""

import json
from dataclasses import dataclass

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from drake_skin.cli import main
from drake_skin.controller.jacobian_torque import JacobianTransposeTorque
from drake_skin.controller.p_controller import arm_limits_from_plant
from drake_skin.controller.stage import StageSystem
from drake_skin.run.builder import build_diagram, make_controller_plant
from drake_skin.run.monitors.segment_motion import patch_normal
from drake_skin.scenario import load_scenario
from drake_skin.signals import (
    ARM_SLICE,
    NUM_ROBOT_DOFS,
    PORT_JOINT_TORQUES,
    PORT_ROBOT_STATE,
    ROBOT_INSTANCE,
    LinkWrenches,
)

DT = 0.005  # trace sampling period [s]
SCENARIOS = ("push", "push_platform", "pull", "pull_lost", "two_contacts", "joint_limits")
NQ = NUM_ROBOT_DOFS
BASE_YAW = 2
ARM_JOINT1 = 3


@dataclass
class Trace:
    """Samples of one closed-loop run, every DT (rows), and the final metrics."""

    built: object  # BuiltDiagram
    metrics: dict  # BuiltDiagram.collect_metrics at the end
    t: np.ndarray  # (T,)
    q: np.ndarray  # (T, 13) robot positions
    v: np.ndarray  # (T, 13) robot velocities
    hand: np.ndarray  # (T, 3) fingertip position (world)
    force: np.ndarray  # (T, N) true normal force per segment (sim.skin_truth)
    pressure: np.ndarray  # (T, N) mapped pressure (skin.contacts)
    motion: np.ndarray  # (T, N) contact passed to the motion stage (skin.motion_contacts)
    tau: np.ndarray  # (T, 13) robot.joint_torques
    base_reference: np.ndarray  # (T, 3) the unicycle reference pose
    spot: np.ndarray  # (T, K, 3) tracked spots (the hand script's segments), world
    spot_normal: np.ndarray  # (T, K, 3) their outward normals, world
    contact_vn: np.ndarray  # (T,) velocity of the touched material point of the first
    #                         tracked segment along its outward normal (nan: no touch)
    wrenches: list  # LinkWrenches per sample (copies)
    omega: np.ndarray  # (T, 3) world angular velocity of `link`

    def index(self, segment_id: int) -> int:
        return self.built.layout.index_of_id(segment_id)

    def touching(self, segment_id: int, threshold: float = 0.1) -> np.ndarray:
        return self.force[:, self.index(segment_id)] > threshold

    def step_times(self) -> np.ndarray:
        """End times of the hand script's steps."""
        return np.cumsum([s.duration for s in self.built.scenario.hand.script])


def simulate(name: str, *, link: str | None = None) -> Trace:
    scenario = load_scenario(name)
    built = build_diagram(scenario)
    diagram = built.diagram
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    port = {n: diagram.GetOutputPort(n) for n in (
        "robot.state_measured", "sim.hand_state", "sim.skin_truth", "skin.contacts",
        "skin.motion_contacts", "robot.joint_torques", "sim.base_pose_reference",
        "sim.body_poses", "skin.link_wrenches")}
    spots = built.monitors["segment_motion"]
    plant = built.plant
    plant_context = plant.GetMyContextFromRoot(context)
    robot = plant.GetModelInstanceByName(ROBOT_INSTANCE)
    body = plant.GetBodyByName(link, robot) if link else None
    layout = built.layout
    tracked = layout.index_of_id(spots.spots[0].segment)
    tracked_body = plant.GetBodyByName(layout.links[tracked], robot)
    rows = {k: [] for k in ("t", "x", "hand", "force", "pressure", "motion", "tau", "ref",
                            "spot", "normal", "vn", "wrench", "omega")}
    for k in range(1, int(round(scenario.duration / DT)) + 1):
        simulator.AdvanceTo(k * DT)
        rows["t"].append(k * DT)
        rows["x"].append(port["robot.state_measured"].Eval(context).copy())
        rows["hand"].append(port["sim.hand_state"].Eval(context)[:3].copy())
        truth = port["sim.skin_truth"].Eval(context)
        rows["force"].append(truth.force.copy())
        rows["vn"].append(_contact_normal_velocity(plant, plant_context, tracked_body, layout,
                                                   tracked, truth))
        rows["pressure"].append(port["skin.contacts"].Eval(context).pressure.copy())
        rows["motion"].append(port["skin.motion_contacts"].Eval(context).active.copy())
        rows["tau"].append(port["robot.joint_torques"].Eval(context).copy())
        rows["ref"].append(port["sim.base_pose_reference"].Eval(context).copy())
        p, n = spots.spot_in_world(port["sim.body_poses"].Eval(context))
        rows["spot"].append(p)
        rows["normal"].append(n)
        if body is not None:
            w = port["skin.link_wrenches"].Eval(context)
            rows["wrench"].append(LinkWrenches(w.body_names, w.point.copy(), w.wrench.copy(),
                                               w.active.copy()))
            rows["omega"].append(plant.EvalBodySpatialVelocityInWorld(
                plant_context, body).rotational().copy())
    x = np.array(rows["x"])
    return Trace(built=built, metrics=built.collect_metrics(context), t=np.array(rows["t"]),
                 q=x[:, :NQ], v=x[:, NQ:], hand=np.array(rows["hand"]),
                 force=np.array(rows["force"]), pressure=np.array(rows["pressure"]),
                 motion=np.array(rows["motion"]), tau=np.array(rows["tau"]),
                 base_reference=np.array(rows["ref"]), spot=np.array(rows["spot"]),
                 spot_normal=np.array(rows["normal"]), contact_vn=np.array(rows["vn"]),
                 wrenches=rows["wrench"],
                 omega=np.array(rows["omega"]) if rows["omega"] else np.zeros((0, 3)))


def _contact_normal_velocity(plant, plant_context, body, layout, i: int, truth) -> float:
    """Velocity of the link's material point under the touch along its outward normal."""
    if not truth.pressed[i]:
        return np.nan
    X = plant.EvalBodyPoseInWorld(plant_context, body)
    V = plant.EvalBodySpatialVelocityInWorld(plant_context, body)
    R = X.rotation().matrix()
    r = R @ truth.point_link[i]
    v = V.translational() + np.cross(V.rotational(), r)
    return float(v @ (R @ patch_normal(layout.normals[i], *truth.lam_alpha[i])))


def first_release(touching: np.ndarray) -> tuple[int, int]:
    """Index of the first contact sample and of the first sample after it without contact."""
    first = int(np.flatnonzero(touching)[0])
    return first, first + int(np.flatnonzero(~touching[first:])[0])


def assert_limits_respected(trace: Trace) -> None:
    limits = trace.metrics["joint_limits"]
    assert limits["position_violations"] == 0
    assert limits["velocity_violations"] == 0
    assert limits["samples"] == pytest.approx(trace.t[-1] / trace.built.scenario.controller.period,
                                              abs=1)


@pytest.fixture(scope="module")
def push() -> Trace:
    return simulate("push")


@pytest.fixture(scope="module")
def push_platform() -> Trace:
    return simulate("push_platform")


@pytest.fixture(scope="module")
def pull() -> Trace:
    return simulate("pull")


@pytest.fixture(scope="module")
def pull_lost() -> Trace:
    return simulate("pull_lost")


@pytest.fixture(scope="module")
def two_contacts() -> Trace:
    return simulate("two_contacts", link="platform")


@pytest.fixture(scope="module")
def joint_limits() -> Trace:
    return simulate("joint_limits")


# --------------------------------------------------------------------------- Push


def test_push_the_link_retreats_along_the_touch(push):
    """Segment 24 (upper arm, +y side) retreats along -n while the finger advances 10 cm."""
    touching = push.touching(24)
    first, last = np.flatnonzero(touching)[[0, -1]]
    assert push.t[first] == pytest.approx(0.485, abs=0.02)
    n0 = push.spot_normal[first, 0]
    # The segment centre moved ~6.6 cm against its normal between first and last contact.
    assert (push.spot[last, 0] - push.spot[first, 0]) @ n0 < -0.05
    # The touched point of the link moves away from the finger while touched: -4 cm/s
    # on average; the 95th percentile of its speed toward the finger is 0.6 mm/s (the
    # drives' compliance as the first, held-back press is released).
    vn = push.contact_vn[touching]
    assert vn.mean() < -0.02
    assert np.percentile(vn, 95) < 0.002
    # The monitor integrates the same motion every 1 ms: -3.7 cm in 1.2 s of contact.
    motion = push.metrics["segment_motion"]["24"]
    assert motion["normal_travel_in_contact_m"] < -0.03
    assert motion["mean_normal_velocity_in_contact_mps"] < -0.01
    assert motion["contact_time_s"] > 0.8


def test_push_pressure_stays_bounded(push):
    """First touch <= 40 N (held back 250 ms), then <= 8 N while following."""
    i = push.index(24)
    first, release = first_release(push.touching(24))
    # The young press is held back 250 ms while the finger advances at 5 cm/s:
    # (2 mm press + 12.5 mm advance) x 2.6 kN/m (hand PD in series with the skin)
    # is 38 N at most; measured 31.9 N.
    assert push.force[first:release, i].max() < 40.0
    # Then the robot follows: the guided link's re-touches pass at once, 0.5-5.7 N.
    assert push.force[release:, i].max() < 8.0
    assert push.pressure[release:, i].max() < 8.0
    # Mapped pressure and true force agree on the peak (the mapper is calibrated).
    contact = push.metrics["contact"]
    peak = contact["segments"]["24"]
    assert peak["peak_pressure"] == pytest.approx(peak["peak_contact_force"], abs=2.0)
    assert contact["peak_contact_force"]["segment"] == 24
    assert contact["peak_contact_force"]["time_s"] == pytest.approx(0.77, abs=0.05)
    # The 1 ms monitor sees at least the 5 ms trace's peak.
    assert peak["peak_contact_force"] >= push.force[:, i].max() - 1e-9


def test_push_nothing_else_moves_wildly(push):
    arm_speed = np.abs(push.v[:, ARM_SLICE]).max(axis=0)
    # arm_joint1 does the evading (0.55 rad/s), the others stay slow (<= 0.1 rad/s).
    assert arm_speed[0] < 1.0
    assert arm_speed[1:].max() < 0.2
    base = push.metrics["base"]
    assert base["peak_displacement_m"] < 0.08  # 4.4 cm
    assert base["peak_yaw_change_rad"] < 0.25  # 0.14 rad
    # The finger stays on segment 24 (it grazes segment 23 with 0.6 N at the end).
    others = {k: v["peak_contact_force"] for k, v in push.metrics["contact"]["segments"].items()
              if k != "24"}
    assert max(others.values(), default=0.0) < 3.0
    assert_limits_respected(push)
    assert push.metrics["counters"]["skin_faults"]["total"] == 0
    assert push.metrics["counters"]["controller"]["fault_ticks"] == 0


# --------------------------------------------------------------------------- Push on the platform


def test_push_platform_the_base_turns_away_from_the_finger(push_platform):
    """Segment 3 (+y side, front): the base turns clockwise, the side retreats 7 cm."""
    trace = push_platform
    touching = trace.touching(3)
    first, last = np.flatnonzero(touching)[[0, -1]]
    # A sideways push only turns a differential drive: the front swings away (-0.6 rad).
    assert trace.q[-1, BASE_YAW] < -0.3
    assert trace.metrics["base"]["peak_displacement_m"] < 0.005  # 1.2 mm: a turn in place
    # The contact spot moves against its outward normal while touched (-7.4 cm).
    motion = trace.metrics["segment_motion"]["3"]
    assert motion["normal_travel_in_contact_m"] < -0.05
    vn = trace.contact_vn[touching]
    assert vn.mean() < -0.02
    assert np.percentile(vn, 95) < 0.002
    # Bounded pressure: the held-back first touch (36 N), then at most 12 N.
    i = trace.index(3)
    first, release = first_release(touching)
    assert trace.force[first:release, i].max() < 40.0
    assert trace.force[release:, i].max() < 15.0
    assert_limits_respected(trace)


def test_push_platform_respects_the_differential_drive(push_platform):
    trace = push_platform
    # The commanded motion is a unicycle: zero sideways motion of the reference pose.
    ref = trace.base_reference
    step = np.diff(ref, axis=0)
    heading = 0.5 * (ref[1:, 2] + ref[:-1, 2])
    reference_slip = (-step[:, 0] * np.sin(heading) + step[:, 1] * np.cos(heading)) / DT
    assert np.abs(reference_slip).max() < 1e-6
    assert np.abs(step[:, 2]).sum() > 0.3  # ... and it does turn
    # The plant's platform tracks it through a stiff PD (2 MN/m on x and y, standing in
    # for wheels that do not slide): under the finger's push and the arm's reaction the
    # measured lateral slip -x' sin(yaw) + y' cos(yaw) stays below 1 mm/s (measured
    # peak 0.4 mm/s), and the sideways drift it integrates to below 0.5 mm.
    yaw = trace.q[:, BASE_YAW]
    slip = -trace.v[:, 0] * np.sin(yaw) + trace.v[:, 1] * np.cos(yaw)
    assert np.abs(slip).max() < 1e-3
    assert np.abs(np.cumsum(slip) * DT).max() < 5e-4
    assert trace.metrics["base"]["peak_lateral_slip_mps"] < 1e-3


# --------------------------------------------------------------------------- Pull


def test_pull_the_link_follows_a_slowly_retracting_finger(pull):
    """Retracting 1.5 cm at 1 cm/s, the contact holds near p_ref (1.65-1.75 N)."""
    laws = pull.built.scenario.force_laws
    i = pull.index(24)
    steps = pull.step_times()
    start, end = steps[2], steps[3]  # the slow retract
    phase = (pull.t >= start) & (pull.t < end)
    settled = (pull.t >= start + 0.1) & (pull.t < end)
    in_contact = pull.touching(24)
    assert in_contact[phase].mean() >= 0.8  # measured 100 %
    assert pull.motion[phase, i].mean() >= 0.8  # and acting on the motion
    p = pull.pressure[settled, i]
    # Between p_min and 2 p_ref all along, and close to the law's steady state
    # p_ref - v / (g m) = 1.68 N (m = 0.063 m/s per N at segment 24).
    assert p.min() > laws.p_min
    assert p.max() < 2.0 * laws.p_ref
    assert 1.4 < p.mean() < laws.p_ref
    # The link followed: the segment centre moved out along its normal by 1.3 of
    # the 1.5 cm the finger retracted.
    k0, k1 = np.flatnonzero(phase)[[0, -1]]
    n0 = pull.spot_normal[k0, 0]
    followed = (pull.spot[k1, 0] - pull.spot[k0, 0]) @ n0
    retracted = (pull.hand[k1] - pull.hand[k0]) @ n0
    assert retracted == pytest.approx(0.015, abs=0.002)
    assert followed > 0.8 * retracted
    assert_limits_respected(pull)


def test_pull_lost_the_robot_stops_when_the_finger_is_too_fast(pull_lost):
    """Retracting at 10 cm/s (> the 4.7 cm/s follow limit): contact lost, robot stops."""
    trace = pull_lost
    i = trace.index(24)
    start = trace.step_times()[2]
    touching = trace.touching(24)
    before = (trace.t > start - 0.2) & (trace.t < start)
    assert touching[before].all()  # it was in contact, resting
    lost = int(np.flatnonzero((trace.t >= start) & ~touching)[0])
    assert trace.t[lost] - start < 0.05  # lost within 5 ms of the retraction (measured)
    assert not touching[lost:].any()
    # The mapped contact ends a frame later (the skin sends every 10 ms when pressed).
    mapped_end = trace.t >= trace.t[lost] + 0.02
    assert trace.pressure[mapped_end, i].max() == 0.0
    assert not trace.motion[mapped_end, i].any()
    # Stopped within 0.2 s of the loss, and it stays where it stopped.
    later = trace.t >= trace.t[lost] + 0.2
    assert np.abs(trace.v[later][:, :11]).max() < 2e-3  # 1.5e-4 measured
    drift = np.abs(trace.q[later][:, :11] - trace.q[later][0, :11]).max()
    assert drift < 1e-3  # 1e-5 measured
    # Nothing moved much before the loss either (the pull only acted for ~5 ms).
    assert np.abs(trace.q[:, :11] - trace.q[0, :11]).max() < 0.01
    assert_limits_respected(trace)


# --------------------------------------------------------------------------- two contacts


def test_two_contacts_the_couple_turns_the_link(two_contacts):
    """Finger on the front face (segment 2), post behind the rear face (segment 7)."""
    trace = two_contacts
    i2, i7 = trace.index(2), trace.index(7)
    both = trace.motion[:, i2] & trace.motion[:, i7]
    assert both.sum() * DT > 0.3  # 0.62 s with both contacts acting at once
    row = trace.wrenches[0].body_names.index("platform")
    moment_z = np.array([w.wrench[row, 2] for w in trace.wrenches])
    force = np.array([w.wrench[row, 3:] for w in trace.wrenches])
    # Opposite forces on the two faces: their sum is smaller than either; the
    # moment about their mean point is counter-clockwise (+z, 0.5 N m on average).
    p2, p7 = trace.pressure[both, i2], trace.pressure[both, i7]
    assert np.all(moment_z[both] > 0.0)
    assert moment_z[both].mean() > 0.3
    assert np.median(np.linalg.norm(force[both], axis=1) / np.maximum(p2, p7)) < 1.0
    # The platform turns about the moment's axis, in its sense (0.18 rad/s on average).
    yaw_rate = trace.omega[both, 2]
    assert yaw_rate.mean() > 0.1
    assert (yaw_rate > 0).mean() > 0.9
    assert trace.q[-1, BASE_YAW] > 0.15
    # Both contacts stay gentle (11 N and 10 N measured).
    segments = trace.metrics["contact"]["segments"]
    assert segments["2"]["peak_contact_force"] < 20.0
    assert segments["7"]["peak_contact_force"] < 20.0
    assert_limits_respected(trace)


def test_two_contacts_the_moment_term_changes_the_torques(two_contacts):
    """At the instant of the largest moment, J^T [M; F] vs J^T [0; F] on a fresh system."""
    trace = two_contacts
    row = trace.wrenches[0].body_names.index("platform")
    moments = np.array([w.wrench[row, 2] for w in trace.wrenches])
    k = int(np.argmax(moments))
    full = trace.wrenches[k]
    no_moment = LinkWrenches(full.body_names, full.point.copy(), full.wrench.copy(),
                             full.active.copy())
    no_moment.wrench[:, :3] = 0.0
    plant = make_controller_plant(trace.built.scenario)
    jt = StageSystem(JacobianTransposeTorque(plant, ROBOT_INSTANCE, wrench_input_names=["skin"]))
    context = jt.CreateDefaultContext()
    jt.GetInputPort(PORT_ROBOT_STATE).FixValue(context, np.concatenate([trace.q[k], trace.v[k]]))

    def torques(wrenches: LinkWrenches) -> np.ndarray:
        jt.GetInputPort("skin").FixValue(context, AbstractValue.Make(wrenches))
        return jt.GetOutputPort(PORT_JOINT_TORQUES).Eval(context).copy()

    tau, tau_no_moment = torques(full), torques(no_moment)
    np.testing.assert_allclose(tau, trace.tau[k], atol=1e-9)  # what the loop used
    # The control point is the mean of the two contacts, on the yaw axis: the yaw
    # torque is (almost) all moment.  The forces' share is unchanged.
    assert tau[BASE_YAW] > 0.3
    assert abs(tau_no_moment[BASE_YAW]) < 0.2 * tau[BASE_YAW]
    np.testing.assert_allclose(tau[:2], tau_no_moment[:2], atol=1e-9)


# --------------------------------------------------------------------------- joint limits


def test_joint_limits_hold_under_a_sustained_push(joint_limits):
    trace = joint_limits
    config = trace.built.scenario.controller
    limits = arm_limits_from_plant(make_controller_plant(trace.built.scenario), config)
    q1 = trace.q[:, ARM_JOINT1]
    q_min = limits.q_min[0]
    # Never past the limit, at any sample (trace and 1 ms monitor alike).
    assert np.all(q1 >= q_min) and np.all(trace.q[:, ARM_SLICE] <= limits.q_max)
    assert_limits_respected(trace)
    monitored = trace.metrics["joint_limits"]["joints"]["arm_joint1"]
    # It went to the controller's margin (-2.88) and stopped there (-2.8815 seen).
    margin_stop = q_min + config.arm_limit_margin
    assert monitored["q_min_seen"] > margin_stop - 3e-3
    assert monitored["q_min_seen"] < margin_stop + 5e-3
    # The push went on while the joint was stopped at the margin: it would have
    # driven it further, and the controller reports position saturation.
    at_stop = q1 < margin_stop + 3e-3
    pushed = trace.force[:, trace.index(24)] > 1.0
    assert (at_stop & pushed).sum() * DT > 0.1
    assert trace.metrics["counters"]["controller"]["arm_position_saturated"] > 100


# --------------------------------------------------------------------------- CLI + summary.json


def _touched_segment(name: str) -> int:
    return next(s.segment for s in load_scenario(name).hand.script if s.segment)


@pytest.mark.parametrize("name", SCENARIOS)
def test_scenario_runs_through_the_cli_and_its_summary_has_the_metrics(name, tmp_path,
                                                                       capsys):
    """The first 0.7 s of each scenario (the first touch comes at 0.485 s): the
    checks that judge the whole run fail, so they are only reported."""
    assert main(["simulate", name, "--duration", "0.7", "--out", str(tmp_path),
                 "--no-progress", "--no-checks"]) == 0
    capsys.readouterr()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["scenario"] == name
    metrics = summary["metrics"]
    touched = metrics["contact"]["segments"][str(_touched_segment(name))]
    assert touched["peak_pressure"] > 1.0
    assert touched["peak_contact_force"] > 1.0
    assert touched["first_contact_s"] == pytest.approx(0.485, abs=0.02)
    assert metrics["contact"]["peak_contact_force"]["value"] >= touched["peak_contact_force"]
    assert metrics["joint_limits"]["position_violations"] == 0
    assert metrics["joint_limits"]["velocity_violations"] == 0
    assert metrics["counters"]["skin_faults"]["total"] == 0
    assert set(metrics["counters"]["controller"]) >= {"arm_position_saturated",
                                                      "arm_velocity_saturated"}
    assert str(_touched_segment(name)) in metrics["segment_motion"]
