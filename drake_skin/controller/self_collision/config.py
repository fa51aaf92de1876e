"""The self-collision avoidance's settings: :class:`SelfCollisionConfig` and its check.

A dataclass only (no Drake systems, no compiled kernels), so that
:mod:`drake_skin.scenario` composes it (``Scenario.self_collision``) without
importing the systems.
"""

# No ``from __future__ import annotations``: yaml_load_typed needs real field types.

from dataclasses import dataclass, field

from drake_skin.checks import NON_NEGATIVE, POSITIVE, POSITIVE_INT, check_config, checked
from drake_skin.errors import ConfigError


def _default_ignored_pairs() -> list[list[str]]:
    return [["arm_link8", "finger_left"], ["arm_link8", "finger_right"],
            ["finger_left", "finger_right"]]


@dataclass
class SelfCollisionConfig:
    """Self-collision avoidance: repulsive wrenches and the pre-command guard.

    YAML-loadable (``Scenario.self_collision``); see the package docstring
    (:mod:`drake_skin.controller.self_collision`) for the force law and for why
    the defaults are what they are.
    """

    # Add self-collision avoidance to the controller at all (false: the
    # controller is exactly the skin pipeline).
    enabled: bool = True
    # Add the repulsive wrenches (an input of the J^T system).
    repulsion: bool = True
    # Add the pre-command guard between the P-controller and the station.
    guard: bool = True
    # [m] link pairs closer than this feel a repulsive force.
    d_influence: float = checked(POSITIVE, default=0.04)
    # [N m] gain k of f = k (1/d - 1/d_influence).
    gain: float = checked(NON_NEGATIVE, default=0.5)
    # [N] saturation of the repulsive force of one link pair.
    force_max: float = checked(POSITIVE, default=40.0)
    # [s] period of the repulsion's distance query (result held in between).
    query_period: float = checked(POSITIVE, default=2e-3)
    # [m] the guard keeps every link pair at least this far apart.
    d_min: float = checked(POSITIVE, default=0.02)
    # [m] extra distance the guard keeps on the *set-point*, so that an external
    # push deflecting the arm through its drive's stiffness (about 0.1 mm per
    # 10 N m on arm_joint2) does not bring the measured configuration below d_min.
    compliance_margin: float = checked(NON_NEGATIVE, default=0.001)
    # [s] horizon of the guard's prediction: the set-point's motion of a tick is
    # extrapolated this far beyond the tick.
    lookahead: float = checked(POSITIVE, default=0.01)
    # Bisection steps of the guard's scale factor (resolution 2^-steps).
    bisection_steps: int = checked(POSITIVE_INT, default=4)
    # [rad/s] after the guard has held the command back, the issued set-point
    # rejoins the controller's at most this much faster than the command moves.
    recovery_speed: float = checked(POSITIVE, default=0.5)
    # Query one convex hull per link (its core + skin patches) instead of the
    # detailed geometry: the same distances here, several times cheaper.
    link_hulls: bool = True
    # Link pairs never considered (pairs inside the gripper, see the package docstring).
    ignored_pairs: list[list[str]] = field(default_factory=_default_ignored_pairs)


def validate_self_collision_config(config: SelfCollisionConfig, *,
                                   where: str = "self_collision") -> None:
    """Raise :class:`ConfigError` for a value that cannot work (sign, order, size)."""

    def need(ok: bool, fld: str, message: str) -> None:
        if not ok:
            raise ConfigError(message, where=where, field=fld)

    check_config(config, where=where)
    need(config.d_min <= config.d_influence, "d_min",
         f"must not exceed d_influence ({config.d_influence}), got {config.d_min}")
    for i, pair in enumerate(config.ignored_pairs):
        need(len(pair) == 2, "ignored_pairs", f"entry {i} needs 2 link names, got {pair}")


__all__ = ["SelfCollisionConfig", "validate_self_collision_config"]
