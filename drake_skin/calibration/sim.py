"""Calibration in simulation: a seeded virtual user presses each highlighted spot.

The calibration diagram (:func:`build_calibration_sim`) holds only what the
procedure needs: the plant (robot, scene, the fingertip hand), the robot held at
its initial configuration, the simulated skin and an online-commanded hand::

    constant set-points ──► ActuatorCommandMux ──► plant (robot desired state)
    HandDriver ── hand.desired_state ──► plant (hand desired state)
    plant hand state ──► HandDriver ── hand.force ─────────────┐
    plant contacts, body poses ──► SimulatedSkin ── skin.frames ┼─► _TickTap (every tick)
                                   SimulatedSkin ── sim.skin_truth ┘
    (+ Meshcat visualization when asked for)

:func:`run_simulated_calibration` drives a
:class:`~drake_skin.calibration.session.CalibrationSession` with it.  Every attempt
is one *episode* simulated from a fresh context (time 0, robot at rest, the
hand at its standoff above the spot it goes for), so an attempt's outcome
depends only on (seed, segment, point, attempt): an interrupted calibration
resumes to exactly the file an uninterrupted one writes.  In an episode the
:class:`VirtualUser`'s finger waits its reaction time, moves in along the
spot's inward normal, presses until its gauge reads its force (following the
spot as the robot yields), holds until the session reports, then retracts;
the session gets every tick's frames, the force gauge and the true spots.

The force gauge is the hand's own spring: the PD force ``K_p (x_d − x) +
K_d (ẋ_d − ẋ)`` of the fingertip's actuators, projected on the spot's inward
normal (in the stable window the fingertip is at rest, so this is the force
it presses with; it agrees with ``sim.skin_truth`` to 1 %).

The virtual user's imperfections (:class:`VirtualUserConfig`, seeded per
attempt): the spot is off the highlighted point by a Gaussian offset of
``offset`` per tangential direction; with ``wrong_segment_probability`` it
presses the centre of the nearest other segment instead; with
``late_probability`` it waits past the session's ``press_timeout``;
``forced_mistakes`` scripts mistakes for tests.
"""

# No `from __future__ import annotations`: the config dataclasses here are loaded
# with pydrake's yaml_load_typed, which needs the real field types.

import copy
import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from drake_skin.calibration.config import CalibrationConfig
from drake_skin.calibration.points import localisation_errors
from drake_skin.calibration.session import CalibrationSession, Prompt
from drake_skin.checks import (
    FRACTION,
    NON_NEGATIVE,
    NON_NEGATIVE_INT,
    POSITIVE,
    check_config,
    checked,
)
from drake_skin.errors import CalibrationError, ConfigError
from drake_skin.scenario import Scenario, load_layout
from drake_skin.signals import (
    PORT_HAND_DESIRED_STATE,
    PORT_HAND_FORCE,
    PORT_HAND_STATE,
    PORT_SKIN_FRAMES,
    PORT_SKIN_TRUTH,
    ROBOT_INSTANCE,
)
from drake_skin.skin.frames import FrameList
from drake_skin.skin.layout import SkinLayout, validate_against_plant
from drake_skin.skin.segments import contact_points
from drake_skin.station.build import (
    ActuatorCommandMux,
    add_robot_and_scene,
    initial_robot_positions,
)
from drake_skin.station.config import HandConfig
from drake_skin.station.sim_hand import HAND_INSTANCE, make_spot_resolver
from drake_skin.station.sim_skin import SimulatedSkin

__all__ = [
    "CalibrationSim",
    "ForcedMistake",
    "HandDriver",
    "HandPlan",
    "UserPress",
    "VirtualUser",
    "VirtualUserConfig",
    "build_calibration_sim",
    "run_simulated_calibration",
    "sim_calibration_config",
    "truth_errors",
]

MISTAKE_KINDS = ("wrong_segment", "late")
#: Per chunk, the virtual finger moves this fraction of the way to the spot's new
#: place (following a yielding link) ...
FOLLOW_GAIN = 0.3
#: ... and corrects this fraction of its force error (through the hand's spring).
FORCE_GAIN = 0.5


# --------------------------------------------------------------------------- hand driver


@dataclass(frozen=True)
class HandPlan:
    """Piecewise-linear fingertip path: positions ``points (K, 3)`` at ``times (K,)``.

    Before the first knot and after the last the hand holds still.
    """

    times: np.ndarray
    points: np.ndarray

    def __copy__(self) -> "HandPlan":
        return self  # immutable: Drake copies abstract state every step

    def __deepcopy__(self, memo) -> "HandPlan":
        return self

    @classmethod
    def hold(cls, position, t: float = 0.0) -> "HandPlan":
        return cls(np.array([float(t)]), np.asarray(position, float).reshape(1, 3))

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Desired position and velocity at time ``t``."""
        times, points = self.times, self.points
        if t <= times[0]:
            return points[0].copy(), np.zeros(3)
        if t >= times[-1]:
            return points[-1].copy(), np.zeros(3)
        k = int(np.searchsorted(times, t, side="right")) - 1
        dt = times[k + 1] - times[k]
        v = (points[k + 1] - points[k]) / dt
        return points[k] + (t - times[k]) * v, v

    def then(self, t: float, moves) -> "HandPlan":
        """From where this plan is at ``t``: ``moves`` = [(duration [s], position), ...]."""
        times = [float(t)]
        points = [self.sample(t)[0]]
        for duration, position in moves:
            times.append(times[-1] + max(float(duration), 1e-6))
            points.append(np.asarray(position, float))
        return HandPlan(np.array(times), np.array(points))


class HandDriver(LeafSystem):
    """An online-commanded fingertip: its desired state follows a :class:`HandPlan`.

    .. code-block:: text

                        ┌────────────┐
        hand.state (6) ►│ HandDriver ├─► hand.desired_state (6) [p; ṗ] (plant input)
                        │ (abstract  ├─► hand.force (3): the PD force on the
                        │  plan)     │   fingertip [N], world (the force gauge)
                        └────────────┘

    Set the plan between ``AdvanceTo`` calls with :meth:`set_plan` or
    :meth:`move` (the driver's own context).  ``stiffness`` and ``damping`` are
    the hand actuators' PD gains (:class:`~drake_skin.station.config.HandConfig`).
    """

    def __init__(self, park, *, stiffness: float, damping: float):
        super().__init__()
        self.stiffness = float(stiffness)
        self.damping = float(damping)
        self._plan_index = self.DeclareAbstractState(AbstractValue.Make(HandPlan.hold(park)))
        self.state_input = self.DeclareVectorInputPort(PORT_HAND_STATE, 6)
        depends = {self.time_ticket(), self.abstract_state_ticket(self._plan_index)}
        self.desired_state_output = self.DeclareVectorOutputPort(
            PORT_HAND_DESIRED_STATE, 6, self._calc_desired_state, prerequisites_of_calc=depends)
        self.force_output = self.DeclareVectorOutputPort(
            PORT_HAND_FORCE, 3, self._calc_force,
            prerequisites_of_calc=depends | {self.state_input.ticket()})

    def plan(self, context) -> HandPlan:
        return context.get_abstract_state(self._plan_index).get_value()

    def set_plan(self, context, plan: HandPlan) -> None:
        context.get_mutable_abstract_state(self._plan_index).set_value(plan)

    def move(self, context, moves) -> None:
        """From the current desired position, ``moves`` = [(duration, position), ...]."""
        self.set_plan(context, self.plan(context).then(context.get_time(), moves))

    def _calc_desired_state(self, context, output) -> None:
        p, v = self.plan(context).sample(context.get_time())
        output.SetFromVector(np.concatenate([p, v]))

    def _calc_force(self, context, output) -> None:
        p, v = self.plan(context).sample(context.get_time())
        x = self.state_input.Eval(context)
        output.SetFromVector(self.stiffness * (p - x[:3]) + self.damping * (v - x[3:]))


@dataclass
class _Tick:
    t: float
    frames: FrameList
    force: np.ndarray  # (3,) PD force on the fingertip [N]
    spot: np.ndarray  # (N, 2) true (λ, α) of every segment
    truth_force: np.ndarray  # (N,) true normal force on every segment [N]


class _TickTap(LeafSystem):
    """Keeps every tick's frames, hand force and true spots for the runner.

    .. code-block:: text

        skin.frames ────►┌──────────┐
        hand.force ─────►│ _TickTap │  (periodic publish: appends to ``ticks``)
        sim.skin_truth ─►└──────────┘
    """

    def __init__(self, skin: SimulatedSkin, period: float):
        super().__init__()
        self.ticks: list[_Tick] = []
        self._last = -math.inf
        self.frames_input = self.DeclareAbstractInputPort(PORT_SKIN_FRAMES,
                                                          AbstractValue.Make(FrameList()))
        self.force_input = self.DeclareVectorInputPort(PORT_HAND_FORCE, 3)
        self.truth_input = self.DeclareAbstractInputPort(PORT_SKIN_TRUTH,
                                                         skin.truth_output.Allocate())
        self.DeclarePeriodicPublishEvent(period, 0.0, self._on_publish)

    def _on_publish(self, context) -> None:
        t = context.get_time()
        if t <= self._last:
            return
        self._last = t
        truth = self.truth_input.Eval(context)
        self.ticks.append(_Tick(t, FrameList(self.frames_input.Eval(context)),
                                np.array(self.force_input.Eval(context)),
                                np.array(truth.lam_alpha), np.array(truth.force)))

    def drain(self) -> list[_Tick]:
        ticks, self.ticks = self.ticks, []
        return ticks

    def clear(self) -> None:
        self.ticks = []
        self._last = -math.inf


@dataclass
class CalibrationSim:
    """The calibration diagram and handles to its parts."""

    scenario: Scenario
    diagram: Diagram
    simulator: Simulator
    plant: object
    skin: SimulatedSkin
    driver: HandDriver
    tap: _TickTap
    layout: SkinLayout  # the scenario's layout (the simulated skin's nominal)
    spot_of: object  # spot_of(segment_id, lam, alpha) -> (p_W, n_W), initial configuration
    hand: HandConfig


def build_calibration_sim(scenario: Scenario, *, meshcat=None) -> CalibrationSim:
    """The calibration diagram of ``scenario`` (its hand is enabled, its script ignored)."""
    scenario = copy.deepcopy(scenario)
    scenario.hand.enabled = True
    scenario.hand.script = []
    builder = DiagramBuilder()
    # 1. Plant, scene graph, robot, obstacles and the hand; finalized, initial pose.
    plant, scene_graph, robot = add_robot_and_scene(builder, scenario)
    plant.set_name("plant")
    layout = load_layout(scenario)
    validate_against_plant(layout, plant, scene_graph)
    # 2. The robot holds its initial configuration.
    q0 = initial_robot_positions(scenario)
    actuated = [plant.get_joint(plant.get_joint_actuator(a).joint().index()).name()
                for a in plant.GetJointActuatorIndices(robot)]
    mux = builder.AddNamedSystem("command_mux", ActuatorCommandMux(actuated))
    for port, value in ((mux.base_input, np.concatenate([q0[:3], np.zeros(3)])),
                        (mux.arm_input, np.concatenate([q0[3:11], np.zeros(8)])),
                        (mux.gripper_input, [scenario.robot.gripper_opening])):
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(), port)
    builder.Connect(mux.output, plant.get_desired_state_input_port(robot))
    # 3. The simulated skin: plant contacts to CAN frames.
    skin = builder.AddNamedSystem("sim_skin", SimulatedSkin(
        plant, scene_graph, layout, scenario.sim_skin, seed=scenario.random_seed))
    builder.Connect(plant.get_contact_results_output_port(), skin.contact_input)
    builder.Connect(plant.get_body_poses_output_port(), skin.poses_input)
    builder.Connect(plant.get_state_output_port(robot), skin.robot_state_input)  # its FK
    # 4. The online-commanded hand.
    hand = plant.GetModelInstanceByName(HAND_INSTANCE)
    driver = builder.AddNamedSystem("hand_driver", HandDriver(
        scenario.hand.park, stiffness=scenario.hand.stiffness, damping=scenario.hand.damping))
    builder.Connect(driver.desired_state_output, plant.get_desired_state_input_port(hand))
    builder.Connect(plant.get_state_output_port(hand), driver.state_input)
    # 5. The tap that hands every tick to the runner.
    tap = builder.AddNamedSystem("tick_tap", _TickTap(skin, scenario.sim_skin.period))
    builder.Connect(skin.frames_output, tap.frames_input)
    builder.Connect(driver.force_output, tap.force_input)
    builder.Connect(skin.truth_output, tap.truth_input)
    # 6. Visualization, when asked for.
    if meshcat is not None:
        from pydrake.visualization import AddDefaultVisualization

        AddDefaultVisualization(builder, meshcat=meshcat)
    diagram = builder.Build()
    diagram.set_name("calibration_sim")
    simulator = Simulator(diagram)
    ApplySimulatorConfig(scenario.simulator_config, simulator)
    return CalibrationSim(scenario, diagram, simulator, plant, skin, driver, tap, layout,
                          make_spot_resolver(plant, layout, robot), scenario.hand)


# --------------------------------------------------------------------------- virtual user


def sim_calibration_config() -> CalibrationConfig:
    """Calibration settings for the virtual user: a person's timeouts, shortened.

    (A virtual user needs no 10 s to find a point; shorter waits keep the
    simulated time per point at about 0.4 s.)
    """
    return CalibrationConfig(press_timeout=1.0, stable_timeout=1.0, stable_window=0.1,
                             release_hold=0.05, tare_duration=0.35, tare_timeout=2.0)


@dataclass
class ForcedMistake:
    """A scripted mistake of the virtual user (tests)."""

    # Segment id and point index of the prompt, and which attempt (0 = the first).
    segment: int = checked(NON_NEGATIVE_INT, default=0)
    point: int = checked(NON_NEGATIVE_INT, default=0)
    attempt: int = checked(NON_NEGATIVE_INT, default=0)
    # wrong_segment or late.
    kind: str = "wrong_segment"
    # A check point rather than a calibration point.
    check: bool = False


@dataclass
class VirtualUserConfig:
    """How the virtual user presses (all random draws seeded per attempt)."""

    # Seed of the user's draws (mixed with segment, point and attempt).
    seed: int = checked(NON_NEGATIVE_INT, default=0)
    # Standard deviation [m] of the spot's offset from the highlighted point, per
    # tangential direction.
    offset: float = checked(NON_NEGATIVE, default=0.002)
    # Press force [N] and its relative spread (one sigma).
    force: float = checked(POSITIVE, default=4.0)
    force_spread: float = checked(NON_NEGATIVE, default=0.15)
    # Probability of pressing the nearest other segment instead.
    wrong_segment_probability: float = checked(FRACTION, default=0.05)
    # Probability of pressing too late (after the session's press timeout).
    late_probability: float = checked(FRACTION, default=0.05)
    # Reaction time before moving [s]: uniform in [min, max].
    reaction_time: list[float] = checked(NON_NEGATIVE, default_factory=lambda: [0.03, 0.12])
    # Time to move in from the standoff to full depth [s], and to retract [s].
    approach_time: float = checked(POSITIVE, default=0.1)
    retract_time: float = checked(POSITIVE, default=0.04)
    # Distance of the fingertip's surface from the skin before and after a press [m].
    standoff: float = checked(NON_NEGATIVE, default=0.015)
    # Scripted mistakes (besides the random ones).
    forced_mistakes: list[ForcedMistake] = field(default_factory=list)

    def validate(self, where: str = "virtual user") -> None:
        """The declared rules (:func:`~drake_skin.checks.check_config`), then the
        mistake kinds and the reaction-time window; ConfigError naming the field."""
        check_config(self, where=where)
        for i, m in enumerate(self.forced_mistakes):
            if m.kind not in MISTAKE_KINDS:
                raise ConfigError(f"must be one of {', '.join(MISTAKE_KINDS)}, got {m.kind!r}",
                                  where=where, field=f"forced_mistakes[{i}].kind")
        if len(self.reaction_time) != 2 or self.reaction_time[0] > self.reaction_time[1]:
            raise ConfigError(f"needs [min, max] with min <= max, got {self.reaction_time}",
                              where=where, field="reaction_time")


@dataclass(frozen=True)
class UserPress:
    """What the virtual user does for one attempt."""

    kind: str  # normal, wrong_segment or late
    segment_id: int  # the segment it presses
    lam: float
    alpha: float
    point_link: np.ndarray  # the spot on the skin, link frame
    normal_link: np.ndarray  # its outward normal, link frame
    start: np.ndarray  # fingertip centre at the standoff, world, initial configuration
    depth: float  # first guess of the depth [m] below the skin for the force
    force: float  # intended force [N]
    delay: float  # before moving [s]


class VirtualUser:
    """Decides where and how the simulated hand presses for a prompt (seeded)."""

    def __init__(self, config: VirtualUserConfig, sim: CalibrationSim, press_timeout: float):
        config.validate()
        self.config = config
        self.sim = sim
        self.press_timeout = float(press_timeout)
        layout = sim.layout
        centres = np.array([sim.spot_of(int(i), 0.5, 0.5)[0] for i in layout.ids])
        dist = np.linalg.norm(centres[:, None] - centres[None], axis=2)
        np.fill_diagonal(dist, np.inf)
        self._nearest = {int(layout.ids[i]): int(layout.ids[np.argmin(dist[i])])
                         for i in range(layout.num_segments)}
        self._forced = {(m.segment, m.point, m.attempt, m.check): m.kind
                        for m in config.forced_mistakes}
        hand = sim.hand
        # First guess of the depth for a force: the hand's spring in series with
        # the contact (fingertip and skin, both of stiffness skin_stiffness).
        self._compliance = 1.0 / hand.stiffness + 2.0 / hand.skin_stiffness

    def plan(self, prompt: Prompt) -> UserPress:
        cfg = self.config
        check = prompt.kind == "check"
        rng = np.random.default_rng([cfg.seed, prompt.segment_id, prompt.point, prompt.attempt,
                                     int(check)])
        draws = rng.random(3)  # wrong segment, late, reaction
        offset = rng.standard_normal(2) * cfg.offset
        force = cfg.force * max(0.5, 1.0 + cfg.force_spread * rng.standard_normal())
        late_extra = rng.uniform(0.05, 0.3)
        kind = self._forced.get((prompt.segment_id, prompt.point, prompt.attempt, check))
        if kind is None:
            kind = ("wrong_segment" if draws[0] < cfg.wrong_segment_probability else
                    "late" if draws[1] < cfg.late_probability else "normal")
        segment, lam, alpha = prompt.segment_id, prompt.lam, prompt.alpha
        if kind == "wrong_segment":
            segment, lam, alpha = self._nearest[prompt.segment_id], 0.5, 0.5
        layout = self.sim.layout
        i = layout.index_of_id(segment)
        side_l, side_a = _sides(layout, i)
        lam = float(np.clip(lam + offset[0] / side_l, 0.02, 0.98))
        alpha = float(np.clip(alpha + offset[1] / side_a, 0.02, 0.98))
        c, n = contact_points(layout.corners[i], layout.normals[i], lam, alpha, layout.bulge[i])
        p_w, n_w = self.sim.spot_of(segment, lam, alpha)
        lo, hi = cfg.reaction_time
        delay = self.press_timeout + late_extra if kind == "late" else lo + draws[2] * (hi - lo)
        start = np.asarray(p_w) + (self.sim.hand.radius + cfg.standoff) * np.asarray(n_w)
        return UserPress(kind, segment, lam, alpha, c, n, start, force * self._compliance,
                         force, delay)


def _sides(layout: SkinLayout, i: int) -> tuple[float, float]:
    s = layout.corners[i]
    return (0.5 * (np.linalg.norm(s[3] - s[0]) + np.linalg.norm(s[2] - s[1])),
            0.5 * (np.linalg.norm(s[1] - s[0]) + np.linalg.norm(s[2] - s[3])))


# --------------------------------------------------------------------------- the runner


class _Finger:
    """The user's finger during one press: where it wants the fingertip, chunk by chunk.

    It follows the spot on the skin as the robot yields (a person's finger
    stays on the spot), moves in after its delay, then presses by force: each
    chunk it deepens or eases the press until its gauge reads the intended
    force within 8 %; after the session's answer it retracts to the standoff.
    """

    def __init__(self, sim: CalibrationSim, press: UserPress, config: VirtualUserConfig):
        self.sim, self.press, self.config = sim, press, config
        layout = sim.layout
        link = layout.links[layout.index_of_id(press.segment_id)]
        self.body = sim.plant.GetBodyByName(link, sim.plant.GetModelInstanceByName(
            ROBOT_INSTANCE))
        self.depth = press.depth
        self.retract_from: tuple[float, float] | None = None  # (time, surface offset)
        self.normal = np.zeros(3)
        self._spot: np.ndarray | None = None

    def offset(self, t: float) -> float:
        """Fingertip surface's distance [m] outside the skin (negative: pressed in)."""
        cfg, press = self.config, self.press
        if self.retract_from is not None:
            t0, s0 = self.retract_from
            f = min((t - t0) / cfg.retract_time, 1.0)
            return s0 + f * (cfg.standoff - s0)
        if t <= press.delay:
            return cfg.standoff
        f = min((t - press.delay) / cfg.approach_time, 1.0)
        return cfg.standoff - f * (cfg.standoff + self.depth)

    def pressing(self, t: float) -> bool:
        return self.retract_from is None and t >= self.press.delay + self.config.approach_time

    def retract(self, t: float) -> None:
        if self.retract_from is None:
            self.retract_from = (t, self.offset(t))

    def adjust(self, gauge: float) -> None:
        error = self.press.force - gauge
        if abs(error) > 0.08 * self.press.force:
            self.depth = float(np.clip(
                self.depth + np.clip(FORCE_GAIN * error / self.sim.hand.stiffness, -0.002, 0.002),
                0.0, self.press.depth + 0.01))

    def target(self, plant_context, t: float) -> np.ndarray:
        """Where the fingertip's centre should be at ``t``.

        The spot's world position is low-pass filtered (a person follows a
        yielding surface slowly; following it at once, chunk by chunk, starts
        a limit cycle with a link that yields).
        """
        X_WB = self.sim.plant.EvalBodyPoseInWorld(plant_context, self.body)
        p = X_WB.multiply(self.press.point_link)
        n = X_WB.rotation().multiply(self.press.normal_link)
        if self._spot is None:
            self._spot, self.normal = p, n
        else:
            self._spot = self._spot + FOLLOW_GAIN * (p - self._spot)
            n = self.normal + FOLLOW_GAIN * (n - self.normal)
            self.normal = n / np.linalg.norm(n)
        return self._spot + (self.sim.hand.radius + self.offset(t)) * self.normal


def _episode(session: CalibrationSession, sim: CalibrationSim, user: VirtualUser,
             press: UserPress | None, *, chunk: float, limit: float, stats: dict) -> float:
    """One attempt (or the tare) from the initial state; returns the sim time it took."""
    simulator, diagram, plant = sim.simulator, sim.diagram, sim.plant
    # A fresh context: SetDefaultContext would keep the plant's sampled contact
    # results of the previous episode, which the skin then feels at t = 0.
    simulator.reset_context(diagram.CreateDefaultContext())
    context = simulator.get_mutable_context()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    hand = plant.GetModelInstanceByName(HAND_INSTANCE)
    start = np.asarray(sim.hand.park, float) if press is None else press.start
    plant.SetPositions(plant_context, hand, start)
    driver, driver_context = sim.driver, sim.driver.GetMyMutableContextFromRoot(context)
    driver.set_plan(driver_context, HandPlan.hold(start))
    finger = None if press is None else _Finger(sim, press, user.config)
    sim.tap.clear()
    simulator.Initialize()
    serial = session.prompt_serial
    t = 0.0
    while True:
        if finger is not None:
            driver.move(driver_context, [(chunk, finger.target(plant_context, t + chunk))])
        t += chunk
        simulator.AdvanceTo(t)
        gauges = []
        for tick in sim.tap.drain():
            gauge = None
            if finger is not None:
                gauge = max(0.0, -float(tick.force @ finger.normal))
                gauges.append(gauge)
            events = session.step(tick.t, tick.frames, force=gauge, spot=tick.spot)
            for e in events:
                if e.kind in ("recorded", "check_recorded") and e.result.force is not None:
                    i = e.result.segments[0]
                    stats["gauge_vs_truth"].append((e.result.force, float(tick.truth_force[i])))
                if finger is not None and e.kind in ("recorded", "mistake", "check_recorded"):
                    finger.retract(t)  # the user hears the answer and lets go
            if session.done or session.prompt_serial != serial:
                return t
        if finger is not None and finger.pressing(t) and gauges:
            finger.adjust(float(np.mean(gauges)))
        if t > limit:
            raise CalibrationError(
                f"simulated attempt did not finish within {limit:g} s (phase {session.phase})",
                where="virtual user",
                item=None if session.prompt is None else f"segment {session.prompt.segment_id}")


def run_simulated_calibration(session: CalibrationSession, sim: CalibrationSim,
                              user_config: VirtualUserConfig | None = None, *,
                              chunk: float = 0.01) -> dict:
    """Run ``session`` to its end with the virtual user; returns timing statistics.

    Raises whatever the session's ``on_event`` raises (progress is saved).
    """
    user = VirtualUser(user_config or VirtualUserConfig(), sim, session.config.press_timeout)
    cfg = session.config
    limit = (max(user.config.reaction_time[1], cfg.press_timeout + 0.35) + cfg.stable_timeout
             + cfg.tare_timeout + 2.0)
    wall0 = time.perf_counter()
    stats = {"episodes": 0, "sim_time_s": 0.0, "presses": {}, "gauge_vs_truth": []}
    session.start()
    while not session.done:
        press = None if session.prompt is None else user.plan(session.prompt)
        stats["sim_time_s"] += _episode(session, sim, user, press, chunk=chunk, limit=limit,
                                        stats=stats)
        stats["episodes"] += 1
        if press is not None:
            stats["presses"][press.kind] = stats["presses"].get(press.kind, 0) + 1
    stats["wall_time_s"] = time.perf_counter() - wall0
    return stats


def truth_errors(session: CalibrationSession, sim: CalibrationSim, *, presses: int = 100,
                 seed: int = 0) -> dict[int, dict[str, float]]:
    """Localisation error [mm] of random presses against the simulated skin's truth.

    For each calibrated segment, ``presses`` uniform random spots are read
    through the skin's *true* quad (plus its voltage noise) and located with
    the previous calibration (``before``) and with the fitted one (``after``).
    """
    layout = session.layout
    noise = sim.scenario.sim_skin.voltage_noise
    skin = sim.skin
    out = {}
    for sid in session.segment_ids:
        fit = session.progress.fits.get(str(sid))
        if fit is None:
            continue
        i = session.index[sid]
        rng = np.random.default_rng([seed, sid])
        la = rng.random((presses, 2))
        row = {}
        for name, quad in (("before", session.before(sid)["voltages"]),
                           ("after", fit["voltages"])):
            e = localisation_errors(layout.corners[i], layout.normals[i], layout.bulge[i],
                                    skin.true_voltages[i], quad, la, noise=noise,
                                    rng=np.random.default_rng([seed, sid, 1])) * 1e3
            row[f"{name}_mean_mm"] = float(e.mean())
            row[f"{name}_max_mm"] = float(e.max())
        out[sid] = row
    return out
