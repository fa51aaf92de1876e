"""Autonomous motion, Obstacle Detection and Exploration (paper 4.3).

Pure parts first (the math, then the supervisor driven tick by tick against a
kinematic robot that integrates its own command), then closed-loop runs of the
bundled scenarios in the full diagram (station + skin + controller).
"""

import json
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from support.refusal import assert_refused

from drake_skin.controller.autonomy.config import (
    AutonomyConfig,
    BaseDrive,
    CartesianMove,
    EnvironmentModelConfig,
    Explore,
    JointMove,
    ObstacleConfig,
    Probe,
    Wriggle,
)
from drake_skin.controller.autonomy.environment_model import EnvironmentModelSystem, read_ply
from drake_skin.controller.autonomy.kinematics import (
    dls_velocity,
    generalized_velocity,
    prioritized_velocity,
)
from drake_skin.controller.autonomy.motions import trapezoid_step
from drake_skin.controller.autonomy.state import DONE, PAUSED, REVERSING, RUNNING, STOPPED
from drake_skin.controller.autonomy.summary import autonomy_summary, export_environment_model
from drake_skin.controller.autonomy.supervisor import AutonomyMachine, in_direction_of_motion
from drake_skin.controller.autonomy.system import AutonomousMotion
from drake_skin.controller.stage import StageSystem
from drake_skin.errors import ConfigError
from drake_skin.run.builder import build_controller, build_diagram, make_controller_plant
from drake_skin.scenario import Scenario, load_layout, load_scenario
from drake_skin.signals import ARM_SLICE, NUM_ROBOT_DOFS, Mode, SkinContacts
from drake_skin.skin.segments import contact_points
from drake_skin.station.build import initial_robot_positions

DT = 1e-3


@pytest.fixture(scope="module")
def robot():
    scenario = Scenario()
    return make_controller_plant(scenario), load_layout(scenario), initial_robot_positions(scenario)


# --------------------------------------------------------------------------- math


def test_generalized_velocity_maps_the_platform_twist_at_its_heading():
    auto = np.zeros(10)
    auto[:8] = np.arange(1, 9)
    auto[8:] = (0.5, 0.2)
    v = generalized_velocity(auto, math.pi / 2)
    np.testing.assert_allclose(v[:3], (0.0, 0.5, 0.2), atol=1e-12)
    np.testing.assert_allclose(v[ARM_SLICE], np.arange(1, 9))
    assert v.shape == (NUM_ROBOT_DOFS,) and not v[11:].any()


@pytest.mark.parametrize("velocity, expected", [
    ((0.0, 0.1, 0.0), True),  # straight into the touching body
    ((0.1, 0.1, 0.0), True),  # 45 degrees
    ((0.1, 0.0, 0.0), False),  # across the normal
    ((0.1, 0.02, 0.0), False),  # 79 degrees: outside the 75 degree cone
    ((0.0, -0.1, 0.0), False),  # away from it
    ((0.0, 0.001, 0.0), False),  # too slow to count
])
def test_in_direction_of_motion(velocity, expected):
    assert in_direction_of_motion(np.array([0.0, 1.0, 0.0]), np.array(velocity),
                                  cos_cone=math.cos(math.radians(75)),
                                  min_speed=0.002) is expected


def test_dls_follows_the_point_velocity_and_keeps_the_posture_out_of_it():
    rng = np.random.default_rng(3)
    J = rng.standard_normal((3, 8))
    v = np.array([0.01, -0.02, 0.03])
    qd = dls_velocity(J, v, 1e-4)
    np.testing.assert_allclose(J @ qd, v, atol=1e-6)
    with_posture = dls_velocity(J, v, 1e-4, posture=rng.standard_normal(8))
    np.testing.assert_allclose(J @ with_posture, v, atol=1e-6)
    assert np.linalg.norm(with_posture - qd) > 0.1


def test_prioritized_velocity_meets_the_first_task_and_the_feasible_second():
    rng = np.random.default_rng(4)
    J1, J2 = rng.standard_normal((3, 8)), rng.standard_normal((3, 8))
    v1, v2 = rng.standard_normal(3), rng.standard_normal(3)
    qd = prioritized_velocity(J1, v1, J2, v2, 1e-5, damping2=1e-5)
    np.testing.assert_allclose(J1 @ qd, v1, atol=1e-6)
    np.testing.assert_allclose(J2 @ qd, v2, atol=1e-4)  # 8 joints: room for both
    # An infeasible second task (5 joints, 6 constraints) stays bounded.
    J1, J2 = J1[:, :5], J2[:, :5]
    qd = prioritized_velocity(J1, v1, J2, 100 * v2, 1e-5, damping2=0.3)
    np.testing.assert_allclose(J1 @ qd, v1, atol=1e-5)
    assert np.all(np.isfinite(qd))


def test_trapezoid_profile_reaches_the_end_without_overshoot():
    s, rate, rates = 0.0, 0.0, []
    for _ in range(5000):
        s, rate = trapezoid_step(s, rate, 0.3, 0.2, 1.0, DT)
        rates.append(rate)
        if s >= 0.3:
            break
    rates = np.array(rates)
    assert s == pytest.approx(0.3)
    assert rates.max() == pytest.approx(0.2)
    assert np.max(np.diff(rates)) <= 1.0 * DT + 1e-12  # never accelerates harder
    assert len(rates) * DT == pytest.approx(0.3 / 0.2 + 0.2 / 1.0, abs=0.02)


# --------------------------------------------------------------------------- the supervisor


class KinematicRobot:
    """Integrates the machine's own command: q' = generalized_velocity(out)."""

    def __init__(self, machine, q0, motion="swing"):
        self.machine, self.state = machine, machine.initial_state()
        self.q = np.array(q0, float)
        self.n = machine.layout.num_segments
        self.modes = np.full(self.n, int(Mode.OBSTACLE))
        self.t, self.motion, self.phase = 0.0, motion, 0
        self.touch: dict[int, float] = {}  # segment id -> pressure

    def contacts(self) -> SkinContacts:
        c = SkinContacts.zeros(self.n)
        c.stale[:] = False
        L = self.machine.layout
        for seg, pressure in self.touch.items():
            i = L.index_of_id(seg)
            c.point[i], c.normal[i] = contact_points(L.corners[i], L.normals[i], 0.5, 0.5,
                                                     L.bulge[i])
            c.active[i], c.pressure[i] = True, pressure
            c.force[i] = -pressure * c.normal[i]
        return c

    def step(self, n=1):
        for _ in range(n):
            x = np.concatenate([self.q, np.zeros(NUM_ROBOT_DOFS)])
            self.machine.advance(self.state, self.t, self.motion, self.phase, x,
                                 self.contacts(), self.modes)
            self.q = self.q + DT * generalized_velocity(self.state.velocity, self.q[2])
            self.t += DT

    def kinds(self):
        return [e.kind for e in self.state.events]

    def event(self, kind):
        return next(e for e in self.state.events if e.kind == kind)


def make_machine(robot, motion, **obstacle):
    plant, layout, _ = robot
    config = AutonomyConfig(motions={"swing": motion}, obstacle=ObstacleConfig(**obstacle))
    return AutonomyMachine(plant, layout, config, pulse_max=0.25)


SWING = JointMove(target=[0.5, 0, 0, 0, 0, 0, 0, 0], relative=True, speed=0.2)


def test_joint_move_reaches_its_target_at_its_speed(robot):
    sim = KinematicRobot(make_machine(robot, SWING), robot[2])
    peak = 0.0
    while sim.state.mode != DONE and sim.t < 5.0:
        sim.step()
        peak = max(peak, abs(sim.state.velocity[0]))
    assert sim.kinds() == ["motion_start", "motion_done"]
    assert sim.q[3] == pytest.approx(robot[2][3] + 0.5, abs=0.005)
    assert peak == pytest.approx(0.2, abs=0.005)
    assert sim.t == pytest.approx(0.5 / 0.2 + 0.2 / 1.0, abs=0.05)


def test_a_contact_in_the_direction_of_motion_stops_at_once_and_a_tap_resumes(robot):
    sim = KinematicRobot(make_machine(robot, SWING), robot[2])
    sim.step(500)
    assert sim.state.mode == RUNNING and sim.state.velocity[0] > 0.19
    sim.touch[36] = 2.0  # the forearm's left skin: it moves into the touch
    sim.step()
    assert sim.state.mode == STOPPED and not sim.state.velocity.any()
    assert sim.event("obstacle_stop").segments == (36,)
    sim.step(120)
    assert not sim.state.velocity.any()
    del sim.touch[36]  # released after 0.12 s: a tap
    sim.step()
    assert sim.state.mode == RUNNING and sim.state.velocity[0] > 0
    assert "0.12" in sim.event("tap_resume").detail
    while sim.state.mode != DONE and sim.t < 5.0:
        sim.step()
    assert sim.q[3] == pytest.approx(robot[2][3] + 0.5, abs=0.005)
    assert "collision" not in sim.kinds()


def test_a_held_contact_is_a_collision_reversed_by_the_set_distance(robot):
    plant, layout, _ = robot
    sim = KinematicRobot(make_machine(robot, SWING, reverse_distance=0.04), robot[2])
    sim.step(500)
    v_before = sim.state.velocity.copy()
    sim.touch[36] = 3.0
    sim.step(251)  # 0.25 s: still undecided
    assert sim.state.mode == STOPPED
    sim.step()
    assert sim.kinds()[-1] == "collision"
    np.testing.assert_allclose(sim.state.velocity, -v_before, atol=0.01)
    record = sim.state.records[-1]
    assert record.source == "collision" and record.segment == 36
    assert record.normal[1] < -0.95  # the obstacle's surface faces the robot (-y)
    del sim.touch[36]
    q_at_collision = sim.q.copy()
    while sim.state.mode != PAUSED and sim.t < 5.0:
        sim.step()
    assert sim.kinds()[-2:] == ["reversed", "paused"]
    # The contact point went back by 4 cm (arm_joint1 at about 0.51 m radius).
    i = layout.index_of_id(36)
    c, _ = contact_points(layout.corners[i], layout.normals[i], 0.5, 0.5, layout.bulge[i])
    context = plant.CreateDefaultContext()

    def point(q):
        plant.SetPositions(context, q)
        return plant.EvalBodyPoseInWorld(context, plant.GetBodyByName("arm_link5")).multiply(c)

    moved = np.linalg.norm(point(sim.q) - point(q_at_collision))
    assert moved == pytest.approx(0.04, abs=0.002)
    sim.step(500)
    assert sim.state.mode == PAUSED and not sim.state.velocity.any()


def test_a_paused_motion_retries_after_resume_after_and_reverses_at_reverse_speed(robot):
    sim = KinematicRobot(make_machine(robot, SWING, reverse_distance=0.02, reverse_speed=0.05,
                                      resume_after=0.3), robot[2])
    sim.step(500)
    sim.touch[36] = 3.0
    sim.step(260)
    assert sim.state.mode == REVERSING
    # 0.05 m/s at the contact point, about 0.51 m from the arm_joint1 axis.
    assert abs(sim.state.velocity[0]) == pytest.approx(0.05 / 0.51, rel=0.1)
    del sim.touch[36]
    while sim.state.mode != PAUSED:
        sim.step()
    sim.step(301)
    assert sim.kinds()[-1] == "resume" and sim.state.mode == RUNNING
    while sim.state.mode != DONE and sim.t < 6.0:
        sim.step()
    assert sim.q[3] == pytest.approx(robot[2][3] + 0.5, abs=0.005)


def test_contacts_across_or_behind_the_motion_or_off_obstacle_mode_do_not_stop_it(robot):
    sim = KinematicRobot(make_machine(robot, SWING), robot[2])
    sim.step(300)
    sim.touch[11] = 3.0  # arm_link1 turns about its own axis under the finger
    sim.touch[38] = 3.0  # the forearm's right skin moves away from its touch
    sim.step(400)
    assert sim.state.mode == RUNNING
    sim.touch = {36: 3.0}
    sim.modes[:] = int(Mode.PUSH)  # not in OBSTACLE mode: not an obstacle
    sim.step(100)
    assert sim.state.mode == RUNNING and "obstacle_stop" not in sim.kinds()


def test_cartesian_move_follows_a_straight_line(robot):
    plant, layout, q0 = robot
    move = CartesianMove(link="gripper_palm", direction=[0, 0, 1], distance=0.05, speed=0.05)
    machine = AutonomyMachine(plant, layout, AutonomyConfig(motions={"up": move}))
    sim = KinematicRobot(machine, q0, motion="up")
    kin = machine.kinematics
    kin.set_positions(q0)
    start, R0 = kin.point("gripper_palm", [0, 0, 0]), kin.pose("gripper_palm").rotation()
    path = []
    while sim.state.mode != DONE and sim.t < 3.0:
        sim.step()
        kin.set_positions(sim.q)
        path.append(kin.point("gripper_palm", [0, 0, 0]) - start)
    path = np.array(path)
    assert sim.kinds() == ["motion_start", "motion_done"]
    assert path[-1, 2] == pytest.approx(0.05, abs=0.002)
    assert np.abs(path[:, :2]).max() < 0.002  # stays on the line
    tilt = R0.transpose().multiply(kin.pose("gripper_palm").rotation()).ToAngleAxis().angle()
    assert tilt < 0.05  # the orientation is held (8 joints: fully)


def test_explore_probes_a_virtual_floor(robot):
    """An exploration against a plane 2 cm below segment 35, felt by a fake skin."""
    plant, layout, q0 = robot
    explore = Explore(link="arm_link5", point=[0, 0, 0.1], search_speed=0.02,
                      trace_speed=0.02, contact_force=1.0, back_off=0.01, probes=[
                          Probe(direction=[0, 0, -1], max_distance=0.05,
                                trace=[[0.02, 0, 0], [0, 0.02, 0]]),
                          Probe(via=[[0, 0.03, 0]], direction=[0, 0, -1], max_distance=0.05)])
    machine = AutonomyMachine(plant, layout, AutonomyConfig(motions={"x": explore}))
    sim = KinematicRobot(machine, q0, motion="x")
    sim.modes[:] = int(Mode.EXPLORE)
    i = layout.index_of_id(35)
    c, _ = contact_points(layout.corners[i], layout.normals[i], 0.5, 0.5, layout.bulge[i])
    kin = machine.kinematics
    kin.set_positions(q0)
    floor = kin.point("arm_link5", c)[2] - 0.02
    pressures = []
    while sim.state.mode != DONE and sim.t < 12.0:
        kin.set_positions(sim.q)
        depth = floor - kin.point("arm_link5", c)[2]
        sim.touch = {35: 5000.0 * depth} if depth > 0 else {}  # 5 N per mm
        pressures.append(sim.touch.get(35, 0.0))
        sim.step()
    kinds = sim.kinds()
    assert kinds.count("explore_contact") == 2 and kinds[-2:] == ["explore_done", "motion_done"]
    points = np.array([r.point for r in sim.state.records])
    assert len(points) >= 8 and np.abs(points[:, 2] - floor).max() < 0.001
    assert np.ptp(points[:, 0]) > 0.015 and np.ptp(points[:, 1]) > 0.015  # the L trace
    assert max(pressures) < 4.0  # stopped at the first newton or so; traced near 1.5 N
    kin.set_positions(sim.q)
    home = kin.point("arm_link5", [0, 0, 0.1])
    kin.set_positions(q0)
    assert np.linalg.norm(home - kin.point("arm_link5", [0, 0, 0.1])) < 0.005  # back home


def test_phases_start_and_end_motions(robot):
    plant, layout, q0 = robot
    config = AutonomyConfig(motions={
        "drive": BaseDrive(v=0.2, omega=0.1, duration=0.5),
        "wriggle": Wriggle(joint="arm_joint7", amplitude=0.05, frequency=2.0, cycles=2.0)})
    sim = KinematicRobot(AutonomyMachine(plant, layout, config), q0, motion="drive")
    sim.step(100)
    np.testing.assert_allclose(sim.state.velocity[8:], (0.2, 0.1))
    sim.motion, sim.phase = "wriggle", 1  # the next phase
    q7 = []
    for _ in range(1100):
        sim.step()
        q7.append(sim.q[9])
    assert sim.kinds() == ["motion_start", "motion_end", "motion_start", "motion_done"]
    assert max(q7) == pytest.approx(0.05, abs=1e-3) and min(q7) == pytest.approx(-0.05, abs=1e-3)
    assert abs(q7[-1]) < 1e-3  # back where it started
    sim.motion, sim.phase = "nope", 2
    sim.step()
    assert sim.kinds()[-1] == "unknown_motion" and not sim.state.velocity.any()


def test_bad_motion_configs_raise(robot):
    plant, layout, _ = robot
    with pytest.raises(ConfigError, match="target"):
        AutonomyMachine(plant, layout, AutonomyConfig(motions={"m": JointMove(target=[0.1])}))
    with pytest.raises(ConfigError, match="no body"):
        AutonomyMachine(plant, layout, AutonomyConfig(motions={"m": CartesianMove(link="x")}))
    with pytest.raises(ConfigError, match="direction"):
        AutonomyMachine(plant, layout, AutonomyConfig(
            motions={"m": CartesianMove(direction=[0, 0, 0])}))
    scenario = load_scenario(overrides="{modes: {phases: [{name: a, motion: missing}]}}")
    with pytest.raises(ConfigError, match="missing"):
        build_controller(scenario)


def test_system_outputs_come_from_state_only(robot):
    plant, layout, _ = robot
    system = StageSystem(AutonomousMotion(plant, layout,
                                          AutonomyConfig(motions={"swing": SWING})))
    assert [system.get_input_port(i).get_name() for i in range(system.num_input_ports())] == [
        "modes.motion", "modes.phase", "robot.state_measured", "skin.contacts", "skin.modes"]
    assert not any(system.HasDirectFeedthrough(i, o) for i in range(system.num_input_ports())
                   for o in range(system.num_output_ports()))


def test_system_ticks_the_machine_and_mirrors_velocity_and_status(robot):
    plant, layout, q0 = robot
    config = AutonomyConfig(motions={"swing": SWING})
    system = StageSystem(AutonomousMotion(plant, layout, config))
    context = system.CreateDefaultContext()
    n = layout.num_segments
    contacts = SkinContacts.zeros(n)
    contacts.stale[:] = False
    x = np.concatenate([q0, np.zeros(NUM_ROBOT_DOFS)])
    modes = np.full(n, float(Mode.OBSTACLE))
    system.GetInputPort("robot.state_measured").FixValue(context, x)
    system.GetInputPort("skin.contacts").FixValue(context, contacts)
    system.GetInputPort("skin.modes").FixValue(context, modes)
    simulator = Simulator(system, context)
    simulator.Initialize()
    # No phase (modes.motion / modes.phase unconnected): the state stays as it is.
    initial = system.state_of(context)["autonomy"]
    simulator.AdvanceTo(0.05)
    assert system.state_of(context)["autonomy"] is initial
    # Phase 0 from t = 0.05: the machine's ticks, its velocity and status mirrored.
    system.GetInputPort("modes.motion").FixValue(context, "swing")
    system.GetInputPort("modes.phase").FixValue(context, [0.0])
    simulator.AdvanceTo(0.3)
    machine = AutonomyMachine(plant, layout, config)
    expected = machine.initial_state()
    for k in range(50, 300):
        machine.advance(expected, k * DT, "swing", 0, x, contacts, modes)
    state = system.state_of(context)
    autonomy = state["autonomy"]
    assert [e.kind for e in autonomy.events] == [e.kind for e in expected.events] == [
        "motion_start"]
    assert autonomy.events[0].time == pytest.approx(0.05, abs=1e-9)
    np.testing.assert_allclose(autonomy.velocity, expected.velocity, rtol=1e-9, atol=1e-12)
    assert autonomy.velocity[0] > 0.1
    np.testing.assert_array_equal(state["velocity"], autonomy.velocity)
    np.testing.assert_array_equal(system.GetOutputPort("autonomy.velocity").Eval(context),
                                  autonomy.velocity)
    np.testing.assert_array_equal(system.GetOutputPort("autonomy.status").Eval(context),
                                  [autonomy.mode, 0, 1, 0])
    assert system.GetOutputPort("autonomy.events").Eval(context) == autonomy.events
    assert system.GetOutputPort("autonomy.recorded_contacts").Eval(context) == ()


def test_motions_load_from_yaml_by_tag():
    scenario = load_scenario("obstacle")
    motion = scenario.autonomy.motions["swing_left"]
    assert isinstance(motion, JointMove) and motion.relative and motion.speed == 0.2
    explore = load_scenario("exploration").autonomy.motions["explore_box"]
    assert len(explore.probes) == 3 and explore.link == "arm_link5"


# --------------------------------------------------------------------------- closed loop


def run_sampled(scenario, sample):
    """Simulate ``scenario`` in 1 ms steps, calling ``sample(t, diagram, context)``."""
    built = build_diagram(scenario)
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    for t in np.arange(DT, scenario.duration + DT / 2, DT):
        simulator.AdvanceTo(t)
        sample(t, built.diagram, context)
    return built, context


class Trace:
    """Per-tick samples of one segment's reported contact, the command and the truth."""

    def __init__(self, layout, segment):
        self.i = layout.index_of_id(segment)
        self.rows, self.points = [], []

    def __call__(self, t, diagram, context):
        c = diagram.GetOutputPort("skin.contacts").Eval(context)
        truth = diagram.GetOutputPort("sim.skin_truth").Eval(context)
        v = diagram.GetOutputPort("autonomy.velocity").Eval(context)
        x = diagram.GetOutputPort("robot.state_measured").Eval(context)
        self.rows.append((t, float(c.active[self.i]), float(np.abs(v).max()),
                          float(truth.force[self.i]), *x[:NUM_ROBOT_DOFS]))
        self.points.append(c.point[self.i].copy())

    def array(self):
        return np.array(self.rows)


def events(diagram, context, port="autonomy.events"):
    return list(diagram.GetOutputPort(port).Eval(context))


def test_obstacle_collision_stops_within_two_ticks_reverses_and_pauses(tmp_path):
    scenario = load_scenario("obstacle", overrides="{duration: 1.7}")
    layout = load_layout(scenario)
    trace = Trace(layout, 36)
    built, context = run_sampled(scenario, trace)
    rows = trace.array()
    t, active, speed, force = rows[:, 0], rows[:, 1] > 0, rows[:, 2], rows[:, 3]
    first = int(np.argmax(active))
    assert active[first] and 0.78 < t[first] < 0.90  # the pillar is at arm_joint1 = 0.15
    assert speed[first - 1] > 0.15  # still swinging at 0.2 rad/s
    stopped = first + int(np.argmax(speed[first:] == 0.0))
    assert stopped - first <= 2  # zero autonomy velocity within two control ticks
    # Stopping distance of the contact point (arm's braking, 4 rad/s^2), along the normal.
    plant = make_controller_plant(scenario)
    ctx = plant.CreateDefaultContext()
    body = plant.GetBodyByName("arm_link5")
    c_B = trace.points[first]

    def point(k):
        plant.SetPositions(ctx, rows[k, 4:])
        return plant.EvalBodyPoseInWorld(ctx, body).multiply(c_B)

    normal = np.array([-math.sin(0.15), math.cos(0.15), 0.0])  # the pillar's face normal
    advance = max(float((point(k) - point(first)) @ normal) for k in range(first, first + 300))
    assert 0.0 < advance < 0.004  # measured: 2.3 mm
    assert force.max() < 45.0  # measured peak (sim.skin_truth): 28.9 N
    kinds = [e.kind for e in events(built.diagram, context)]
    assert kinds == ["motion_start", "obstacle_stop", "collision", "reversed", "paused"]
    collision = next(e for e in events(built.diagram, context) if e.kind == "collision")
    assert collision.time == pytest.approx(t[first] + 0.25, abs=0.005)
    k_collision = int(np.searchsorted(t, collision.time))
    reversed_by = np.linalg.norm(point(len(rows) - 1) - point(k_collision))
    assert reversed_by == pytest.approx(0.05, rel=0.2)  # measured: 54 mm
    assert speed[-100:].max() == 0.0  # paused
    model = built.diagram.GetOutputPort("environment.model").Eval(context)
    assert model.sources == ("collision",)
    hit = model.vertices[0]
    face = np.array([0.6399, 0.1833]) - 0.05 * normal[:2]  # a point on the pillar's face
    assert abs((hit[:2] - face) @ normal[:2]) < 0.005
    assert model.normals[0] @ normal < -0.95
    # For summary.json and the PLY export after the run.
    summary = json.loads(json.dumps(autonomy_summary(built.diagram, context)))
    assert [e["kind"] for e in summary["autonomy_events"]] == kinds
    assert summary["environment_model"]["vertices"] == 1
    path = export_environment_model(built.diagram, context, tmp_path / "env.ply")
    assert len(read_ply(path)[0]) == 1


def tap_scenario():
    # No pillar; a finger waits where segment 36 will be at arm_joint1 = 0.15 rad
    # (at about 0.85 s) and pulls away at 0.98 s: a tap in the direction of motion.
    p, n = np.array([0.6473, 0.1338, 0.7835]), np.array([-0.149, 0.989, 0.0])

    def at(d, dz=0.0):
        return [round(float(v), 4) for v in (p + d * n + [0, 0, dz])]

    return load_scenario("obstacle", overrides=f"""{{
        obstacles: [], duration: 2.0,
        autonomy: {{motions: {{swing_left: !JointMove {{target: [0.3, 0, 0, 0, 0, 0, 0, 0],
                                                       relative: true, speed: 0.2}}}}}},
        hand: {{enabled: true, park: {at(0.2, 0.2)}, script: [
            {{action: move, position: {at(0.05)}, duration: 0.3}},
            {{action: move, position: {at(0.008)}, duration: 0.2}},
            {{action: hold, duration: 0.48}},
            {{action: move, position: {at(0.06)}, duration: 0.03}},
            {{action: move, position: {at(0.06, 0.2)}, duration: 0.15}}]}}}}""")


def test_a_tap_in_the_direction_of_motion_pauses_it_only_briefly():
    scenario = tap_scenario()
    trace = Trace(load_layout(scenario), 36)
    built, context = run_sampled(scenario, trace)
    rows = trace.array()
    log = events(built.diagram, context)
    assert [e.kind for e in log] == ["motion_start", "obstacle_stop", "tap_resume",
                                     "motion_done"]
    stop, resume, done = log[1], log[2], log[3]
    pause = resume.time - stop.time
    assert 0.08 < pause <= 0.25  # measured: 0.13 s
    assert 1.7 + pause <= done.time <= 1.9 + pause  # 1.7 s: 0.3 rad at 0.2 rad/s, 1 rad/s^2
    assert rows[-1, 4 + 3] == pytest.approx(0.3, abs=0.005)  # ends at its target
    # The tap reached the alphabet too (a lone tap is no word: rejected there).
    modes_log = events(built.diagram, context, "modes.events")
    assert any(e.kind == "rejected" and 36 in e.segments for e in modes_log)


def test_a_contact_across_the_motion_does_not_stop_it():
    scenario = load_scenario("obstacle", overrides="""{
        obstacles: [], duration: 1.8,
        autonomy: {motions: {swing_left: !JointMove {target: [0.3, 0, 0, 0, 0, 0, 0, 0],
                                                     relative: true, speed: 0.2}}},
        hand: {enabled: true, park: [0.5, 0.0, 0.46], script: [
            {action: approach, segment: 11, standoff: 0.02, duration: 0.25},
            {action: press, force: 3.0, duration: 0.1},
            {action: hold, duration: 1.2},
            {action: retract, distance: 0.05, duration: 0.2}]}}""")
    trace = Trace(load_layout(scenario), 11)
    built, context = run_sampled(scenario, trace)
    rows = trace.array()
    pressed = rows[:, 1] > 0
    running = rows[:, 0] < 1.5
    assert np.sum(pressed & running) * DT > 1.0  # pressed for over a second while swinging
    assert rows[pressed & running, 2].min() > 0.15  # ... and never slowed down
    assert [e.kind for e in events(built.diagram, context)] == ["motion_start", "motion_done"]
    assert rows[-1, 4 + 3] == pytest.approx(0.3, abs=0.005)


def box_distance(points, centre, size):
    """Distance of points outside an axis-aligned box to its surface."""
    d = np.abs(np.asarray(points) - centre) - 0.5 * np.asarray(size)
    return np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(axis=1), 0.0)


@pytest.mark.slow
def test_exploration_records_three_faces_of_the_box_and_exports_a_mesh(tmp_path):
    scenario = load_scenario("exploration")
    built = build_diagram(scenario)
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    peak = 0.0
    for t in np.arange(0.05, scenario.duration + 1e-9, 0.05):
        simulator.AdvanceTo(t)
        truth = built.diagram.GetOutputPort("sim.skin_truth").Eval(context)
        peak = max(peak, float(truth.force.max()))
    box = scenario.obstacles[0]
    records = built.diagram.GetOutputPort("autonomy.recorded_contacts").Eval(context)
    points = np.array([r.point for r in records])
    normals = np.array([r.normal for r in records])
    assert len(records) >= 20 and {r.source for r in records} == {"explore"}
    assert np.abs(box_distance(points, box.position, box.size)).max() < 0.005  # measured 0.44 mm
    # Which face: top (+z), left (+y), right (-y); each gets a 2-D patch of points.
    faces = {"top": (2, 1.0), "left": (1, 1.0), "right": (1, -1.0)}
    for name, (axis, sign) in faces.items():
        plane = box.position[axis] + sign * 0.5 * box.size[axis]
        on = np.abs(points[:, axis] - plane) < 0.005
        assert on.sum() >= 3, name
        assert np.all(normals[on, axis] * sign > 0.9), name  # the surface faces outward
        spread = np.linalg.svd(points[on] - points[on].mean(axis=0), compute_uv=False)
        assert spread[1] > 0.005, name  # not all on one line
    assert peak < 20.0  # bounded force: measured 12.3 N
    kinds = [e.kind for e in built.diagram.GetOutputPort("autonomy.events").Eval(context)]
    assert kinds.count("explore_contact") == 3 and kinds[-2:] == ["explore_done",
                                                                   "motion_done"]
    # The environment model: the same points, triangulated face by face, PLY round trip.
    model = built.diagram.GetOutputPort("environment.model").Eval(context)
    assert model.num_vertices >= 20 and len(model.patches) >= 3
    path = model.write_ply(tmp_path / "exploration.ply")
    vertices, vertex_normals, faces_ = read_ply(path)
    assert len(vertices) == model.num_vertices and len(faces_) >= 3
    a, b, c = (vertices[faces_[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1)[:, None]
    assert np.all(np.einsum("ij,ij->i", n, vertex_normals[faces_[:, 0]]) > 0.8)
    assert {tuple(np.round(v)) for v in n} >= {(0.0, 0.0, 1.0), (0.0, 1.0, 0.0),
                                               (0.0, -1.0, 0.0)}


@pytest.mark.parametrize("overrides, message", [
    ("{autonomy: {period: 0}}", "autonomy.period: must be a finite number > 0, got 0.0"),
    ("{autonomy: {tracking_gain: -2}}", "autonomy.tracking_gain: must be a finite number > 0"),
    ("{autonomy: {posture_gain: .nan}}", "autonomy.posture_gain: must be a number, got nan"),
    ("{autonomy: {max_records: -1}}", "autonomy.max_records: must be a whole number >= 0"),
    ("{autonomy: {obstacle: {cone_deg: 190}}}",
     "autonomy.obstacle.cone_deg: must be a finite number in [0, 180], got 190.0"),
    ("{autonomy: {obstacle: {reverse_speed: -0.1}}}",
     "autonomy.obstacle.reverse_speed: must be a finite number > 0, got -0.1"),
    ("{autonomy: {obstacle: {resume_after: .nan}}}",
     "autonomy.obstacle.resume_after: must be a number, got nan"),
    ("{autonomy: {environment: {update_period: 0}}}",
     "autonomy.environment.update_period: must be a finite number > 0"),
    ("{autonomy: {handover: {grip_pressure: -2}}}",
     "autonomy.handover.grip_pressure: must be a finite number > 0, got -2.0"),
    ("{autonomy: {handover: {wriggle: {frequency: 0}}}}",
     "autonomy.handover.wriggle.frequency: must be a finite number > 0, got 0.0"),
    ("{autonomy: {motions: {up: !JointMove {acceleration: -1}}}}",
     "autonomy.motions.up.acceleration: must be a finite number > 0, got -1.0"),
    ("{autonomy: {motions: {m: !CartesianMove {direction: [0, 0, .nan]}}}}",
     "autonomy.motions.m.direction[2]: must be a number, got nan"),
    ("{autonomy: {motions: {x: !Explore {force_gain: 0}}}}",
     "autonomy.motions.x.force_gain: must be a finite number > 0, got 0.0"),
])
def test_bad_autonomy_settings_fail_at_load_naming_the_field(overrides, message):
    assert_refused(overrides, message)


def test_autonomy_configs_built_in_code_are_checked_by_the_same_rules(robot):
    plant, layout, _ = robot
    with pytest.raises(ConfigError, match=r"autonomy\.motions\.m\.speed: must be a finite"):
        AutonomyMachine(plant, layout, AutonomyConfig(
            motions={"m": JointMove(target=[0.0] * 8, speed=-0.2)}))
    with pytest.raises(ConfigError, match=r"autonomy\.motions\.d\.v: must be a finite number"):
        AutonomyMachine(plant, layout, AutonomyConfig(motions={"d": BaseDrive(v=math.inf)}))
    with pytest.raises(ConfigError, match=r"autonomy\.obstacle\.reverse_distance: must be"):
        AutonomyMachine(plant, layout, AutonomyConfig(
            obstacle=ObstacleConfig(reverse_distance=0.0)))
    with pytest.raises(ConfigError, match="autonomy.environment: update_period: must be a"):
        EnvironmentModelSystem(EnvironmentModelConfig(update_period=-0.01))
