"""Scenarios: everything one run needs, as YAML loaded into dataclasses.

A scenario names the robot model and skin layout, the plant settings, the
initial configuration, obstacles, the duration and seed, and (grown by later
stages) the skin source, the simulated hand, the controller gains and limits,
the modes and alphabet.  Defaults are embedded, so ``Scenario()`` runs as is.

Loading goes in layers, each through ``pydrake.common.yaml.yaml_load_typed``
with unknown fields rejected: the embedded defaults, then a file (optionally
one named scenario inside it), then a YAML string of overrides::

    scenario = load_scenario("push", overrides="{duration: 1.0}")

A caller's scenario is never mutated: every layer starts from a deep copy.
A relative file name in a scenario (``robot.model``, ``robot.skin_layout``,
``mapper.dbc_path``) is taken from the folder of the layer that set it: the
package's ``models/`` for the embedded defaults, the scenario file's own folder
for a file, the current folder for overrides.
"""

# No `from __future__ import annotations` here: yaml_load_typed reads the real
# field types of these dataclasses.

import contextlib
import copy
import dataclasses
import math
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path

from pydrake.common.yaml import yaml_load, yaml_load_file, yaml_load_typed
from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.systems.analysis import SimulatorConfig

from drake_skin.checks import NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE, check_config, checked
from drake_skin.controller.autonomy.config import AutonomyConfig
from drake_skin.controller.config import (
    ControllerConfig,
    ForceLawConfig,
    MapperConfig,
    ModeManagerConfig,
    TaskConfig,
    validate_controller_config,
)
from drake_skin.controller.self_collision.config import (
    SelfCollisionConfig,
    validate_self_collision_config,
)
from drake_skin.errors import ConfigError, config_error_from, first_line
from drake_skin.expectations import Expectation, validate_checks
from drake_skin.resources import MODELS_DIR, SCENARIOS_DIR
from drake_skin.signals import NUM_ARM_JOINTS
from drake_skin.skin.layout import SkinLayout, load_skin_layout
from drake_skin.station.config import HandConfig, SimSkinConfig, check_hand_script
from drake_skin.station.hardware_config import HardwareConfig

#: Scenario fields that name a file (dotted paths); see the module docstring.
PATH_FIELDS = ("robot.model", "robot.skin_layout", "mapper.dbc_path")


def _default_plant_config() -> MultibodyPlantConfig:
    # 1 ms discrete plant; "lagged" runs the SAP solver, which the implicit PD
    # actuators and the finger coupler constraint need.  Point contact is about
    # twice as fast as hydroelastic here (the 13-DOF plant with a few contacts ran
    # ~7x real time with point contact, ~4x hydroelastic) and is what the skin maps.
    return MultibodyPlantConfig(time_step=1e-3, discrete_contact_approximation="lagged",
                                contact_model="point")


def _default_simulator_config() -> SimulatorConfig:
    # As fast as possible.  No forced publish at each step or at initialization:
    # the Simulator no longer does those (SimulatorConfig.publish_every_time_step
    # is deprecated in Drake 1.51 and gone in 1.58; False was its default), our
    # systems declare their own periodic / initialization publish events.
    return SimulatorConfig(target_realtime_rate=0.0)


@dataclass
class RobotConfig:
    """The robot: its model, its skin, and where it starts."""

    # SDF of the robot; a relative path is taken from the folder of the file
    # that sets it (the embedded default: the package's bundled models/).
    model: str = "sdf/robot.sdf"
    # Skin layout (and calibration) YAML; relative paths as for `model`.
    skin_layout: str = "skin/layout.yaml"
    # Initial platform pose [x (m), y (m), yaw (rad)] in the world.
    base_pose: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Initial arm joint angles [rad], arm_joint1..8.
    arm_positions: list[float] = field(
        default_factory=lambda: [0.0, 0.6, 0.0, 1.2, 0.0, 0.6, 0.0, 0.0])
    # Initial gap between the gripper fingers [m].
    gripper_opening: float = checked(NON_NEGATIVE, default=0.06)


@dataclass
class BoxObstacle:
    """A box in the scene: fixed to the world, free when `mass` > 0, or carried by
    the robot (`attached_to`)."""

    name: str = "box"
    # Edge lengths [x, y, z] in metres.
    size: list[float] = checked(POSITIVE, default_factory=lambda: [0.2, 0.2, 0.2])
    # Position of the box centre in the world [m] (with attached_to: in that body's frame).
    position: list[float] = field(default_factory=lambda: [1.0, 0.0, 0.1])
    # Orientation as roll, pitch, yaw [deg] (with attached_to: in that body's frame).
    rpy_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # 0 welds the box to the world; > 0 makes it a free body of that mass [kg].
    mass: float = checked(NON_NEGATIVE, default=0.0)
    # A body of the robot that carries the box, welded to it (e.g. gripper_palm; the
    # box needs a mass > 0); empty: the box is not carried.
    attached_to: str = ""
    # Coulomb friction coefficient (static = dynamic).
    friction: float = checked(NON_NEGATIVE, default=0.8)
    # RGBA colour for visualization.
    color: list[float] = field(default_factory=lambda: [0.6, 0.4, 0.2, 1.0])


@dataclass
class Scenario:
    """One run of drake_skin (simulated or on hardware)."""

    # Short name, shown in summaries.
    name: str = "default"
    # One line saying what the scenario shows.
    description: str = "The robot holds its initial pose; nothing touches it."
    # Simulated duration [s] of `drake-skin simulate`.
    duration: float = checked(POSITIVE, default=2.0)
    # Seed of every random generator of the run (sensor noise, distortions).
    random_seed: int = checked(NON_NEGATIVE_INT, default=0)
    # Drake's own plant settings (time step, contact model and approximation).
    plant_config: MultibodyPlantConfig = field(default_factory=_default_plant_config)
    # Drake's simulator settings (real-time rate, integrator for continuous parts).
    simulator_config: SimulatorConfig = field(default_factory=_default_simulator_config)
    # The robot model, skin and initial configuration.
    robot: RobotConfig = field(default_factory=RobotConfig)
    # Boxes in the scene (fixed or free).
    obstacles: list[BoxObstacle] = field(default_factory=list)
    # The simulated hand that touches the robot, and its script.
    hand: HandConfig = field(default_factory=HandConfig)
    # The simulated skin: true calibration against the nominal, noise, protocol.
    sim_skin: SimSkinConfig = field(default_factory=SimSkinConfig)
    # The segment geometry mapper: contact thresholds, staleness, reading policy.
    mapper: MapperConfig = field(default_factory=MapperConfig)
    # Per-segment modes, the task phases and the tactile alphabet.
    modes: ModeManagerConfig = field(default_factory=ModeManagerConfig)
    # The force laws of the motion modes (Push, Pull gains and reference pressures).
    force_laws: ForceLawConfig = field(default_factory=ForceLawConfig)
    # The P-controller: gains, control period and limits.
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    # The real robot: driver, drive and skin buses, control period, watchdogs
    # (used by build_station(hardware=True) and the robot emulator).
    hardware: HardwareConfig = field(default_factory=HardwareConfig)
    # Self-collision avoidance: repulsive wrenches between links and the
    # pre-command guard (influence distance, gain, d_min, lookahead, ...).
    self_collision: SelfCollisionConfig = field(default_factory=SelfCollisionConfig)
    # Autonomous motions of the task phases, Obstacle Detection, Exploration, the
    # environment model and the grasp / hand-over dialogue (drake_skin.controller.autonomy).
    autonomy: AutonomyConfig = field(default_factory=AutonomyConfig)
    # A task held while the skin moves the arm: one body's pose, the touch in the
    # null space of its Jacobian (drake_skin.controller.task_hold).
    task: TaskConfig = field(default_factory=TaskConfig)
    # What the run must show (drake_skin.expectations): metrics within bounds, events
    # in order; evaluated on the summary and shown in report.html.
    checks: list[Expectation] = field(default_factory=list)


def _use_real_field_types(cls, seen: set | None = None) -> None:
    """Make every (nested) dataclass field's ``type`` a real type, not a string.

    ``yaml_load_typed`` reads ``dataclasses.fields(cls)[i].type``; a module with
    ``from __future__ import annotations`` leaves strings there.  Resolving them
    once here lets any config dataclass (ours or a user's) be embedded.
    """
    seen = set() if seen is None else seen
    if cls in seen or not dataclasses.is_dataclass(cls):
        return
    seen.add(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        f.type = hints.get(f.name, f.type)
        for inner in (f.type, *typing.get_args(f.type)):
            for leaf in (inner, *typing.get_args(inner)):
                if isinstance(leaf, type):
                    _use_real_field_types(leaf, seen)


_use_real_field_types(Scenario)


def resolve_model_path(path: str, *, relative_to: Path = MODELS_DIR) -> Path:
    """Absolute path of a model file named in a scenario (relative: the bundled models/)."""
    p = Path(path).expanduser()
    return p if p.is_absolute() else (relative_to / p)


def load_layout(scenario: Scenario) -> SkinLayout:
    """The scenario's skin layout (validated on load)."""
    return load_skin_layout(resolve_model_path(scenario.robot.skin_layout))


def bundled_scenarios() -> dict[str, Path]:
    """Name → file of every scenario shipped with the package."""
    return {p.stem: p for p in sorted(SCENARIOS_DIR.glob("*.yaml"))}


def _field(scenario: Scenario, dotted: str):
    head, name = dotted.rsplit(".", 1)
    owner = scenario
    for part in head.split("."):
        owner = getattr(owner, part)
    return owner, name


_UNSET = "\0unset"  # marks a path field that a layer has not set


def _load_layer(defaults: Scenario, *, filename: Path | None = None, data: str | None = None,
                child_name: str | None = None, name: str = "<overrides>") -> Scenario:
    """One layer over ``defaults``; the relative paths it sets anchored to its folder
    (``name``: how errors name a layer given as text)."""
    where = str(filename) if filename is not None else name
    folder = filename.resolve().parent if filename is not None else Path.cwd()
    marked = copy.deepcopy(defaults)
    for dotted in PATH_FIELDS:
        setattr(*_field(marked, dotted), _UNSET)
    try:
        loaded = yaml_load_typed(schema=Scenario, filename=str(filename) if filename else None,
                                 data=data, child_name=child_name, defaults=marked)
    except KeyError as exc:
        raise ConfigError(f"no scenario named {exc.args[0]!r}", where=where) from None
    except FileNotFoundError:
        raise ConfigError("file not found", where=where) from None
    except Exception as exc:  # YAML syntax, a value of the wrong type, Drake's checks
        raise config_error_from(exc, where=where,
                                field=_field_of_bad_value(exc, filename, data)) from None
    for dotted in PATH_FIELDS:
        owner, name = _field(loaded, dotted)
        value = getattr(owner, name)
        if value == _UNSET:
            setattr(owner, name, getattr(*_field(defaults, dotted)))
        elif value and not Path(value).expanduser().is_absolute():
            setattr(owner, name, str(folder / Path(value).expanduser()))
    return loaded


def _field_of_bad_value(exc: BaseException, filename: Path | None,
                        data: str | None) -> str | None:
    """The dotted path of the value a conversion error quotes (``could not convert
    string to float: 'abc'``), found in the layer's YAML; None if it cannot tell."""
    quoted = re.search(r": '(.*)'$", first_line(exc))
    if quoted is None:
        return None
    try:
        tree = yaml_load_file(str(filename)) if filename is not None else yaml_load(data=data)
    except Exception:  # the syntax error itself: nothing to search
        return None
    found = []

    def search(node, path: str) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                search(value, f"{path}.{key}" if path else str(key))
        elif isinstance(node, list):
            for i, value in enumerate(node):
                search(value, f"{path}[{i}]")
        elif isinstance(node, str) and node == quoted.group(1) and not found:
            found.append(path)

    search(tree, "")
    return found[0] if found else None


def load_scenario(filename: str | Path | None = None, *, scenario_name: str | None = None,
                  overrides: str | typing.Sequence[str] | None = None,
                  defaults: Scenario | None = None,
                  override_names: typing.Sequence[str] | None = None) -> Scenario:
    """Load a scenario in layers: defaults, then ``filename``, then ``overrides``.

    ``filename`` may also be the name of a bundled scenario (``"push"``).
    ``scenario_name`` picks one named scenario from a file holding several.
    ``overrides``: a YAML string, or several applied in order (each over the
    last, as repeated ``--set`` options); errors name them ``override_names``
    (default ``<overrides>``, or ``<overrides 1>``, ``<overrides 2>``, ...).
    Raises ConfigError naming the file (or the last override layer that set the
    field) and the field on any problem.
    """
    scenario = dataclasses.replace(defaults) if defaults is not None else Scenario()
    if filename is not None:
        path = Path(filename)
        if not path.exists() and path.suffix == "" and str(filename) in bundled_scenarios():
            path = bundled_scenarios()[str(filename)]
        if not path.exists():
            raise ConfigError("file not found (and not a bundled scenario name: "
                              + ", ".join(bundled_scenarios()) + ")", where=str(filename))
        scenario = _load_layer(scenario, filename=path, child_name=scenario_name)
        where = str(path)
    else:
        where = "<defaults>"
    layers = [overrides] if isinstance(overrides, str) else list(overrides or ())
    if override_names is not None:
        names = list(override_names)
        if len(names) != len(layers):
            raise ValueError(f"{len(layers)} overrides but {len(names)} override_names")
    else:
        names = ["<overrides>"] if len(layers) == 1 else [
            f"<overrides {k + 1}>" for k in range(len(layers))]
    for data, name in zip(layers, names, strict=True):
        scenario = _load_layer(scenario, data=data, name=name)
    try:
        validate_scenario(scenario, where=where)
    except ConfigError as exc:  # blame the last layer that set the field
        for data, name in reversed(list(zip(layers, names, strict=True))):
            if _sets(yaml_load(data=data) if data.strip() else None, _error_path(exc)):
                raise ConfigError(exc.message, where=name, item=exc.item,
                                  field=exc.field) from None
        raise
    return scenario


def set_option_names(overrides: typing.Sequence[str] | None) -> list[str] | None:
    """How errors name repeated ``--set`` options: ``--set`` alone, else ``--set 1``, ..."""
    if not overrides:
        return None
    return ["--set"] if len(overrides) == 1 else [f"--set {k + 1}" for k in range(len(overrides))]


def _error_path(exc: ConfigError) -> list[str | int]:
    """The keys of the field a validation error names (``obstacles[0] (box)`` + ``size``
    -> ["obstacles", 0, "size"]; a free-text item contributes its first word)."""
    text = ".".join(p for p in ((exc.item or "").split(" ")[0], exc.field or "") if p)
    return [int(key[1:-1]) if key.startswith("[") else key
            for key in re.findall(r"\[\d+\]|[^.\[\]]+", text)]


def _sets(data, path: list[str | int]) -> bool:
    """Whether the YAML ``data`` of a layer sets ``path`` (or a part of the tree above)."""
    for key in path:
        if not (isinstance(data, dict) and isinstance(key, str) and key in data):
            return isinstance(data, list)  # a list is set as a whole
        data = data[key]
    return True


@contextlib.contextmanager
def _section(name: str):
    """Re-raise a config's own ConfigError with its field under ``name`` (``mapper.x``)."""
    try:
        yield
    except ConfigError as exc:
        if exc.item is not None:
            raise
        raise ConfigError(exc.message, where=exc.where,
                          field=f"{name}.{exc.field}" if exc.field else name) from None


def _whole_multiple(period: float, tick: float) -> bool:
    ratio = period / tick
    return round(ratio) >= 1 and abs(ratio - round(ratio)) <= 1e-6 * ratio


def _check_periods(scenario: "Scenario", where: str) -> None:
    """Every period a whole multiple of the tick it runs on.

    The plant steps every ``plant_config.time_step``; the controller ticks every
    ``controller.period``, a whole number of plant steps; every other stage of
    the controller runs on whole ticks, and the simulated skin's timing on whole
    steps of its electronics.  A period between ticks would sample a stage's
    inputs at drifting phases of the loop.
    """
    step = scenario.plant_config.time_step
    tick = scenario.controller.period
    skin_tick = scenario.sim_skin.period
    auto = scenario.autonomy
    rules = [
        ("controller.period", tick, step, "plant_config.time_step"),
        ("sim_skin.period", skin_tick, step, "plant_config.time_step"),
        ("sim_skin.min_interval", scenario.sim_skin.min_interval, skin_tick, "sim_skin.period"),
        ("sim_skin.keepalive_period", scenario.sim_skin.keepalive_period, skin_tick,
         "sim_skin.period"),
        ("hardware.interface.period", scenario.hardware.interface.period, tick,
         "controller.period"),
    ]
    rules += [(name, value, tick, "controller.period") for name, value in (
        ("mapper.period", scenario.mapper.period),
        ("modes.period", scenario.modes.period),
        ("autonomy.period", auto.period),
        ("autonomy.environment.update_period", auto.environment.update_period),
        ("self_collision.query_period", scenario.self_collision.query_period))]
    for name, period, base, base_name in rules:
        if not _whole_multiple(period, base):
            raise ConfigError(f"must be a whole multiple of {base_name} ({base:g} s), got "
                              f"{period:g} s", where=where, field=name)


def validate_scenario(scenario: Scenario, *, where: str = "<scenario>") -> None:
    """Check the values the loader's types cannot: sizes, signs, finiteness."""

    def need(ok: bool, item: str, fld: str, message: str) -> None:
        if not ok:
            raise ConfigError(message, where=where, field=fld,
                              item=None if item == "scenario" else item)

    check_config(scenario, where=where)  # every declared rule, and no NaN anywhere

    need(scenario.plant_config.time_step > 0, "plant_config", "time_step",
         "must be > 0: the skin pipeline needs a discrete plant")
    need(scenario.plant_config.discrete_contact_approximation in ("lagged", "sap", "similar"),
         "plant_config", "discrete_contact_approximation",
         "must be lagged, sap or similar (the PD actuators and the finger coupler need SAP), "
         f"got {scenario.plant_config.discrete_contact_approximation!r}")
    robot = scenario.robot
    need(len(robot.base_pose) == 3, "robot", "base_pose",
         f"needs 3 numbers [x, y, yaw], got {len(robot.base_pose)}")
    need(len(robot.arm_positions) == NUM_ARM_JOINTS, "robot", "arm_positions",
         f"needs {NUM_ARM_JOINTS} joint angles, got {len(robot.arm_positions)}")
    need(all(math.isfinite(x) for x in [*robot.base_pose, *robot.arm_positions,
                                        robot.gripper_opening]),
         "robot", "arm_positions/base_pose/gripper_opening", "must be finite")
    for name in ("model", "skin_layout"):
        path = resolve_model_path(getattr(robot, name))
        need(path.exists(), "robot", name, f"file not found: {path}")
    check_hand_script(scenario.hand, where=where)
    names = set()
    for i, box in enumerate(scenario.obstacles):
        item = f"obstacles[{i}] ({box.name})"
        need(box.name not in names, item, "name", "duplicate obstacle name")
        names.add(box.name)
        need(len(box.size) == 3, item, "size", f"needs 3 edge lengths, got {box.size}")
        need(len(box.position) == 3, item, "position", "needs [x, y, z]")
        need(len(box.rpy_deg) == 3, item, "rpy_deg", "needs [roll, pitch, yaw]")
        need(len(box.color) == 4, item, "color", "needs RGBA")
    # Each config's own consistency checks, their fields named from the scenario's top.
    for section, check in (("controller", validate_controller_config),
                           ("mapper", MapperConfig.validate),
                           ("self_collision", validate_self_collision_config),
                           ("hardware", HardwareConfig.check)):
        with _section(section):
            check(getattr(scenario, section), where=where)
    _check_periods(scenario, where)
    validate_checks(scenario.checks, where=where)
