"""Values carried on the ports between the stages, and the names shared by all.

These are the contracts between the stages.  Every array is fixed-size over
all segments (in skin-layout order) or all skin-carrying links, so ports keep one
shape and the math stays vectorised.

Robot naming (the SDF model, the sim station and the hardware station agree):

- model instance ``robot``; generalized positions in this order:
  ``base_x, base_y, base_yaw`` (the differential-drive platform, expressed as an
  actuated x / y / yaw chain), ``arm_joint1 .. arm_joint8``,
  ``finger_left_joint, finger_right_joint`` (coupled, symmetric).
  So nq = nv = 13 and the robot state is [q (13); v (13)].
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

ROBOT_INSTANCE = "robot"
BASE_JOINTS = ("base_x", "base_y", "base_yaw")
ARM_JOINTS = tuple(f"arm_joint{i}" for i in range(1, 9))
FINGER_JOINTS = ("finger_left_joint", "finger_right_joint")
ROBOT_JOINTS = BASE_JOINTS + ARM_JOINTS + FINGER_JOINTS
NUM_ARM_JOINTS = len(ARM_JOINTS)
NUM_ROBOT_DOFS = len(ROBOT_JOINTS)  # 13
# Slices into the robot's q (and v) vectors.
BASE_SLICE = slice(0, 3)
ARM_SLICE = slice(3, 11)
FINGER_SLICE = slice(11, 13)

# Exported port names.  The hardware station exposes exactly the same command
# and measured-state ports; simulation-only ports carry the ``sim.`` prefix.
PORT_ARM_DESIRED_STATE = "arm.desired_state"  # [q_d (8); v_d (8)]
PORT_BASE_TWIST = "base.twist_command"  # [v (m/s); omega (rad/s)]
PORT_GRIPPER_COMMAND = "gripper.position_command"  # [opening (m)]: finger gap
PORT_ROBOT_STATE = "robot.state_measured"  # [q (13); v (13)]
PORT_SKIN_FRAMES = "skin.frames"  # list[can.Message] of this tick
SIM_PREFIX = "sim."

# Ports between the stages, named once here and imported by every module using them.
PORT_SKIN_CONTACTS = "skin.contacts"  # abstract SkinContacts: the mapper's per-segment contacts
PORT_SKIN_MODES = "skin.modes"  # (N,) Mode values as floats
PORT_LINK_WRENCHES = "skin.link_wrenches"  # abstract LinkWrenches of the skin
PORT_CONTROLLER_STATUS = "controller.status"  # the P-controller's status vector
PORT_AUTONOMY_VELOCITY = "autonomy.velocity"  # [q̇_arm (8); v; ω]: the phase's motion
PORT_MODES_MOTION = "modes.motion"  # the current phase's motion name
PORT_MODES_PHASE = "modes.phase"  # (1,) the current phase index
PORT_RECORDED_CONTACTS = "autonomy.recorded_contacts"  # world-frame contacts found
PORT_ENVIRONMENT_MODEL = "environment.model"  # abstract EnvironmentModel
PORT_HARDWARE_SKIN_OK = "hardware.skin_ok"  # (1,) the skin watchdog's verdict

# Further ports of the stages (inputs, diagnostics, simulation-only outputs).
PORT_BUS_STATUS = "skin.bus_status"  # abstract BusStatus of a live skin bus
PORT_HANDOVER_COMMAND = "handover.command"  # BehaviourCommands (gripper_open)
PORT_HANDOVER_EVENTS = "handover.events"
PORT_HANDOVER_STATUS = "handover.status"  # [stage, load events in the window]
PORT_HANDOVER_VELOCITY = "handover.velocity"  # [q̇_arm (8); v; ω]
PORT_AUTONOMY_EVENTS = "autonomy.events"  # abstract tuple of AutonomyEvent
PORT_AUTONOMY_STATUS = "autonomy.status"  # the autonomy state machine's status vector
PORT_JOINT_TORQUES = "robot.joint_torques"  # (nv,) generalized forces of eq. 15
PORT_BEHAVIOUR_COMMAND = "behaviour.command"
PORT_MODES_COMMAND = "modes.command"
PORT_MODES_EVENTS = "modes.events"  # abstract tuple of ModeEvent
PORT_MOTION_CONTACTS = "skin.motion_contacts"
PORT_CONTROLLER_ENABLE = "controller.enable"
PORT_GRIPPER_REQUEST = "gripper.request"
PORT_SKIN_DIAGNOSTICS = "skin.diagnostics"
PORT_SELF_COLLISION_STATUS = "self_collision.status"
PORT_TASK_TORQUES = "task.joint_torques"  # (nv,) the joint torques with the task held
PORT_TASK_STATUS = "task.status"  # the task stage's status vector (controller.task_hold)
PORT_SELF_COLLISION_DISTANCE = "self_collision.distance"
PORT_SELF_COLLISION_WRENCHES = "self_collision.link_wrenches"
PORT_SIM_BODY_POSES = "sim.body_poses"  # the simulated station's body poses
PORT_SIM_HAND_STATE = "sim.hand_state"  # the scripted hand's plant state [p (3); ṗ (3)]
PORT_SIM_HAND_REFERENCE = "sim.hand_reference"  # the hand script's desired state [p; ṗ]
PORT_SIM_CONTACT_RESULTS = "sim.contact_results"  # the plant's ContactResults
PORT_SIM_QUERY_OBJECT = "sim.query_object"  # the scene graph's QueryObject
PORT_SIM_PLANT_STATE = "sim.plant_state"  # the whole plant's state (robot and hand)
PORT_SIM_BASE_POSE_REFERENCE = "sim.base_pose_reference"  # [x y θ] the base driver's reference
PORT_SKIN_TRUTH = "sim.skin_truth"  # the simulated skin's true contacts
PORT_HARDWARE_ENABLE = "hardware.enable"
PORT_HARDWARE_ESTOP = "hardware.estop"
PORT_HARDWARE_STATUS = "hardware.status"
PORT_HARDWARE_SKIN_STATUS = "hardware.skin_status"
PORT_SKIN_STATE = "sim.skin_state"
PORT_BODY_POSES = "body_poses"  # the skin visualizer's input: every body's pose
PORT_ENVIRONMENT_MESH = "environment.mesh"

# Ports inside the simulated station and the calibration and recording diagrams.
PORT_BASE_DESIRED_STATE = "base.desired_state"  # [x y θ ẋ ẏ θ̇]: the unicycle driver's output
PORT_BASE_POSE_REFERENCE = "base.pose_reference"  # [x y θ]
PORT_PLANT_DESIRED_STATE = "plant.desired_state"  # the robot's actuator set-points (2 × nu)
PORT_HAND_STATE = "hand.state"  # the calibration hand's state [p (3); ṗ (3)]
PORT_HAND_DESIRED_STATE = "hand.desired_state"  # [p_d (3); ṗ_d (3)]
PORT_HAND_FORCE = "hand.force"  # (3,) the hand's PD force on the fingertip [N], world
PORT_TIME_SERIES = "time_series.interval"  # the time-series recorder's interval output
PORT_TIME_SERIES_VECTORS = "time_series.vectors"  # the logged vector ports, concatenated

#: Default tolerance [parameter units] of :func:`drake_skin.skin.segments.locate`:
#: readings outside [0, 1]² by at most this much are CLAMPED, further out they are
#: OUTSIDE.  Shared by the skin's geometry and the mapper's ``outside_tol`` default.
DEFAULT_OUTSIDE_TOL = 0.05


class Mode(IntEnum):
    """The interaction mode of one skin segment (paper section 4)."""

    OFF = 0
    PUSH = 1
    PULL = 2
    OBSTACLE = 3
    EXPLORE = 4
    GRASP = 5
    CALIBRATE = 6


@dataclass
class SkinContacts:
    """Per-segment contact state: the segment geometry mapper's output.

    All arrays have the segment count N as first dimension, in layout order.
    Inactive, stale or faulted segments have zero point, normal, force, pressure.
    Frames: everything geometric is in the frame of the segment's link.
    """

    active: np.ndarray  # (N,) bool: pressure above the contact threshold (hysteresis)
    point: np.ndarray  # (N, 3) contact point c [m], link frame
    normal: np.ndarray  # (N, 3) outward unit surface normal at c, link frame
    force: np.ndarray  # (N, 3) physical force of the touch on the link, -p * normal [N]
    pressure: np.ndarray  # (N,) p >= 0 [N] (tared, scaled by k_press)
    lam_alpha: np.ndarray  # (N, 2) patch parameters (lambda, alpha) of the reading
    stale: np.ndarray  # (N,) bool: nothing received for longer than the keep-alive timeout
    fault: np.ndarray  # (N,) bool: the segment's last frame was bad or reported a fault
    stamp: np.ndarray  # (N,) time [s] of the last good frame (-inf before any)

    @classmethod
    def zeros(cls, n: int) -> SkinContacts:
        return cls(
            active=np.zeros(n, bool),
            point=np.zeros((n, 3)),
            normal=np.zeros((n, 3)),
            force=np.zeros((n, 3)),
            pressure=np.zeros(n),
            lam_alpha=np.zeros((n, 2)),
            stale=np.ones(n, bool),
            fault=np.zeros(n, bool),
            stamp=np.full(n, -np.inf),
        )

    def copy(self) -> SkinContacts:
        return SkinContacts(**{k: v.copy() for k, v in self.__dict__.items()})


@dataclass
class LinkWrenches:
    """Per-link motion wrenches: the aggregator's output, the J^T system's input.

    L is the number of links that carry skin (or receive self-collision forces).
    ``body_names`` fixes the order; ``wrench`` is ordered for Drake as
    [moment (3); force (3)] about the control point, expressed in the link frame.
    """

    body_names: tuple[str, ...]
    point: np.ndarray  # (L, 3) control point p [m], link frame
    wrench: np.ndarray  # (L, 6) [M_link; F_link], link frame
    active: np.ndarray = field(default=None)  # (L,) bool: the link has any contribution

    def __post_init__(self):
        if self.active is None:
            self.active = np.any(self.wrench != 0.0, axis=1)

    @classmethod
    def zeros(cls, body_names: tuple[str, ...]) -> LinkWrenches:
        n = len(body_names)
        return cls(tuple(body_names), np.zeros((n, 3)), np.zeros((n, 6)), np.zeros(n, bool))
