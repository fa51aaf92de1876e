"""The body-region force limits of ISO/TS 15066 for contact between a robot and a person.

Source: ISO/TS 15066:2016, *Robots and robotic devices — Collaborative robots*,
Annex A, Table A.2 "Biomechanical limits", the maximum permissible force of
each body region for **quasi-static** contact (a clamp or crush: the body part
cannot move away), and the force multiplier for **transient** contact (an
impact the body part can recoil from).  The values come from the
pain-onset study the standard cites; ISO 10218-2:2025 Annex A carries them on.

What they mean here (docs/report.md, docs/safety.md): the limits bound the
force on a *person*; whether a robot keeps to them is a property of the whole
robot (mass, speed, padding, brakes) and its task, validated by measurement.  A
simulated run compares its peak contact force with them as a plausibility
check, nothing more.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BodyRegion:
    """One body region of ISO/TS 15066 Table A.2."""

    key: str  # the name a scenario uses (``hands_and_fingers``)
    title: str  # as the standard names it
    quasi_static_n: float  # maximum permissible force, quasi-static contact [N]
    # Transient contact: the force multiplier F_T on the quasi-static limit;
    # None where the standard allows no transient contact (the head).
    transient_factor: float | None

    @property
    def transient_n(self) -> float | None:
        """The transient-contact force limit [N] (None: no transient contact allowed)."""
        if self.transient_factor is None:
            return None
        return self.transient_factor * self.quasi_static_n


#: ISO/TS 15066:2016 Table A.2, body regions in the standard's order.
BODY_REGIONS: tuple[BodyRegion, ...] = (
    BodyRegion("skull_and_forehead", "Skull and forehead", 130.0, None),
    BodyRegion("face", "Face", 65.0, None),
    BodyRegion("neck", "Neck", 150.0, 2.0),
    BodyRegion("back_and_shoulders", "Back and shoulders", 210.0, 2.0),
    BodyRegion("chest", "Chest", 140.0, 2.0),
    BodyRegion("abdomen", "Abdomen", 110.0, 2.0),
    BodyRegion("pelvis", "Pelvis", 210.0, 2.0),
    BodyRegion("upper_arms_and_elbows", "Upper arms and elbow joints", 150.0, 2.0),
    BodyRegion("lower_arms_and_wrists", "Lower arms and wrist joints", 160.0, 2.0),
    BodyRegion("hands_and_fingers", "Hands and fingers", 140.0, 2.0),
    BodyRegion("thighs_and_knees", "Thighs and knees", 220.0, 2.0),
    BodyRegion("lower_legs", "Lower legs", 130.0, 2.0),
)

#: Region key → region.
REGIONS: dict[str, BodyRegion] = {r.key: r for r in BODY_REGIONS}

#: The region of the simulated hand's touch: a person's hand or finger on the robot.
DEFAULT_REGION = "hands_and_fingers"

#: How the report and the errors cite the table.
SOURCE = "ISO/TS 15066:2016, Annex A, Table A.2 (biomechanical limits)"


__all__ = ["BODY_REGIONS", "DEFAULT_REGION", "REGIONS", "SOURCE", "BodyRegion"]
