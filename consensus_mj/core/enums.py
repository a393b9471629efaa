"""Every enumeration of the package, defined once (``StrEnum``: each member is its file and JSON string)."""

from __future__ import annotations

from enum import StrEnum

__all__ = [
    "PlantKind",
    "Robot",
    "Intersample",
    "WindTarget",
    "LawKind",
    "WindKind",
    "RunStatus",
    "EventKind",
    "ScheduleKind",
    "Omitted",
    "Coverage",
    "Element",
]


class PlantKind(StrEnum):
    """``plant.kind``: how the team is simulated."""

    IDEAL = "ideal"  # the paper's model (3), integrated exactly
    MUJOCO = "mujoco"  # MJCF robots stepped by MuJoCo


class Robot(StrEnum):
    """The bundled robot models of ``plant.robot`` (a path to an MJCF file is the other choice)."""

    POINT_MASS = "point_mass"
    PLANAR = "planar"
    DIFF_DRIVE = "diff_drive"


class Intersample(StrEnum):
    """``controller.intersample``: what the held command is over one control period."""

    HOLD = "hold"  # law (26) at the sample
    MODEL = "model"  # its interval mean, predicted from the controller's own models


class WindTarget(StrEnum):
    """``plant.wind``: where the wind force is written."""

    XFRC = "xfrc_applied"
    QFRC = "qfrc_applied"


class LawKind(StrEnum):
    """The control laws the compiled loop knows."""

    DOBC = "dobc"  # law (26) with the disturbance observer (21)
    LAW7 = "law7"  # law (7), no observer
    ESO = "eso"  # law (7) minus a linear extended-state observer's estimate (no W needed)
    PI = "pi"  # law (7) plus integral action on the consensus term (compiles to law (7) at gamma + ki)
    IMP = "imp"  # law (7) plus a distributed internal model of W driven by the consensus term
    PYTHON = "python"  # a user's Controller (controller.object): user code


class WindKind(StrEnum):
    """``kind`` of a ``[[disturbance.extra]]`` wind component (model/wind.py)."""

    TURBULENCE = "turbulence"  # frozen, advected, spatially correlated (Dryden)
    GUST = "gust"  # 1-cosine gusts
    STEPS = "steps"  # piecewise-constant values


class RunStatus(StrEnum):
    """How a run ended (``status`` in ``metrics.json``)."""

    OK = "ok"
    DIVERGED = "diverged"
    INTERRUPTED = "interrupted"
    ERROR = "error"


class EventKind(StrEnum):
    """What an event records (``kind`` of the events in ``metrics.json``)."""

    START = "start"
    SWITCH = "switch"
    UNPROVEN = "unproven"  # a law the gate refuses, run with --allow-unproven
    WARNING = "warning"
    DIVERGED = "diverged"
    INTERRUPTED = "interrupted"
    ERROR = "error"


class ScheduleKind(StrEnum):
    """The switching signal a certificate covers."""

    SINGLE = "single mode"
    PERIODIC = "periodic"
    EXPLICIT = "explicit switch times over the run"


class Omitted(StrEnum):
    """Why a quantity of a certificate was not computed (it is then None)."""

    SIZE_LIMIT = "above the size limit for dense products"
    NOT_NEEDED = "not needed by the gate (consensus-mj analyze computes it)"
    NOT_SCANNED = "not scanned; consensus-mj analyze --network scans every delay and loss rate"
    NO_SWITCHING = "one mode: no switching to certify"
    UNSTABLE_MODE = "a mode is unstable on its own: no dwell time makes the switched loop stable by this argument"
    NO_CQLF_NEEDED = "not needed"
    LAW_NOT_COVERED = "the law declares no linear map (a user's 'python' law): nothing to certify"
    UNSTABLE_LOOP = "the loop is not (mean-square) stable: nothing stationary to predict"
    NOT_LAW7 = ("this law's continuous loop is not law (7)'s loop (14) (an internal model driven by the consensus term, "
                "without separation; or a user's law): Theorem 4 and (14) say nothing about it")
    NOT_SETTLED = ("the second moment did not settle within the iteration limit (a loop near or beyond its mean-square "
                   "stability limit)")


class Coverage(StrEnum):
    """How closely the certified loop models the plant that runs."""

    EXACT = "exact"  # the ideal plant: the loop map is the run
    SERVO = "servo"  # MuJoCo point masses: velocity servo at the physics step, modelled exactly
    NOT_COVERED = "not covered"  # planar, wheeled and user robots: the ideal plant's numbers


class Element(StrEnum):
    """Something that acts in a run and that the certificate does not model (``verdict.uncovered``, ``verdict.acted``)."""

    ROBOT_DYNAMICS = "robot dynamics"  # planar, wheeled and user robots: certified as the ideal plant's kinematics
    DRIVE_LIMITS = "drive limits"  # wheel torque, wheel speed and yaw rate of the wheeled robot
    SERVO_LIMIT = "servo force limit"  # the point masses' velocity servo at its force range
    CONTACT_FORCES = "contact forces"  # robot-robot contacts (plant.contacts = true)
    SAFETY_FILTER = "safety filter"  # the barrier filter changed a command
    ABSTRACT_AGENTS = "abstract agents"  # plant.contacts = false: robots pass through each other (not bodies)
