"""Typed results of a run: the arrays, and :class:`RunMetrics`, which is exactly ``metrics.json``."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from ..core.enums import LawKind, PlantKind, RunStatus
from .events import Event

__all__ = [
    "AxisTracking",
    "TrackingMetrics",
    "DisturbanceMetrics",
    "RunMetrics",
    "LinkCounts",
    "NetworkMetrics",
    "LimitSaturation",
    "SaturationMetrics",
    "LimitHits",
    "ContactRecord",
    "SafetyMetrics",
    "FormationMetrics",
    "Acted",
    "VerdictMetrics",
    "CompareMetrics",
    "RunResult",
    "ARRAY_KEYS",
    "dobc_improvement",
    "rms_ratio",
    "to_json",
]

ARRAY_KEYS = ("t", "x", "x_ref", "v", "u", "d", "d_hat", "mode")


def to_json(value: Any) -> Any:
    """JSON-ready form of dataclasses, enums, numpy scalars; non-finite floats become None."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_json(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, dict):
        return {str(k): to_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


@dataclass(frozen=True)
class AxisTracking:
    """Tracking on one axis [m]."""

    rms_after_transient: float | None
    max_abs_final: float | None


@dataclass(frozen=True)
class TrackingMetrics:
    """``|x_i - x0|`` over the evaluation window (``tracking`` in ``metrics.json``) [m, s].

    ``settling_time`` is the first time after which every ``|x_i - x0|``
    stays below ``settling_tolerance`` (None: never); ``rms_after_settling``
    is the rms from then to the end (None: never settled), pooled like
    ``rms_after_transient``.
    """

    rms_after_transient: float | None
    max_abs_after_transient: float | None
    max_abs_final: float | None
    settling_time: float | None
    settling_tolerance: float
    per_axis: dict[str, AxisTracking]
    per_agent_rms_after_transient: list[float | None]
    rms_after_settling: float | None = None


@dataclass(frozen=True)
class DisturbanceMetrics:
    """``d - d_hat`` and ``d`` over the evaluation window (``disturbance``) [m/s]."""

    rms_estimation_error_after_transient: float | None
    rms_disturbance_after_transient: float | None
    per_axis_rms_estimation_error: dict[str, float | None]


@dataclass(frozen=True)
class LinkCounts:
    """Messages on one link over the run: ``link`` is ``"sender->receiver"`` (agents from 1, the leader 0)."""

    link: str
    sent: int
    lost: int
    delayed: int
    realized_loss_rate: float | None = None  # lost / sent (None: nothing sent)


@dataclass(frozen=True)
class NetworkMetrics:
    """``network`` in ``metrics.json`` (runs with impairments; docs/network.md).

    ``messages_delayed`` counts the messages delivered late (all the
    delivered ones when ``delay_steps > 0``); ``realized_loss_rate`` is
    ``messages_lost / messages_sent`` over every link.
    """

    delay_steps: int
    delay_s: float
    loss_rate: float
    position_noise: float
    messages_sent: int
    messages_lost: int
    messages_delayed: int
    realized_loss_rate: float | None
    per_link: list[LinkCounts]


@dataclass(frozen=True)
class LimitSaturation:
    """How long one kind of actuator limit was reached (``saturation.limits[i]`` in ``metrics.json``).

    ``saturated_time_s`` is ``periods`` control periods times the control period:
    the periods in which at least one robot's actuator began at this limit
    (checked on the real actuator state of the plant, in the first physics
    step of each hold, where the servo force is largest).
    """

    limit: str
    periods: int
    saturated_time_s: float
    first_t: float | None
    last_t: float | None
    max_agents: int  # most robots at the limit in one period


@dataclass(frozen=True)
class SaturationMetrics:
    """Actuator limits over the whole run (``saturation`` in ``metrics.json``; None on the ideal plant).

    ``saturated_time_s`` counts the control periods in which any limit was
    reached. The certificate models the loop without saturation: while an
    actuator is at its limit, the run is outside the certified linear loop.
    """

    saturated_time_s: float
    periods: int
    limits: list[LimitSaturation]


@dataclass(frozen=True)
class LimitHits:
    """The control periods in which robots began at an actuator limit (only those: all others had none).

    Attributes
    ----------
    t : (K,) start of each such period [s]
    robots : (K, L) robots at each of the L limits (``SaturationMetrics.limits`` order)
    """

    t: np.ndarray
    robots: np.ndarray


@dataclass(frozen=True)
class ContactRecord:
    """The first robot-robot contact of a run (agents from 1) [s]."""

    t: float
    agents: tuple[int, int]


@dataclass(frozen=True)
class SafetyMetrics:
    """``safety`` in ``metrics.json``: clearance, contacts and the safety filter over the whole run [m, s].

    ``min_clearance`` is the smallest centre distance minus twice the
    footprint radius (negative: the shells overlap), measured where
    ``measured_at`` says (every physics step on MuJoCo when a safety filter
    runs, else every control sample). ``contact_periods``
    counts the control periods with a robot-robot contact: from MuJoCo's
    contact list when ``plant.contacts`` is on, else the periods in which two
    shells overlap (no contact force then: the robots pass through each other).
    """

    footprint_radius: float
    min_clearance: float | None
    min_clearance_t: float | None
    min_clearance_agents: tuple[int, int] | None
    measured_at: str
    contact_source: str
    contact_periods: int
    first_contact: ContactRecord | None
    filter_enabled: bool
    radius: float | None = None  # the filter's safety distance between centres [m]
    filter_active_periods: int = 0
    filter_active_fraction: float | None = None
    filter_first_t: float | None = None
    filter_correction_integral: float = 0.0  # integral of sum_i |u_i - u_nom,i| dt [m]
    infeasible_steps: int = 0
    max_residual: float = 0.0  # largest constraint violation of a filtered command [m^2/s]
    deadlocks: int = 0  # robots held by the filter for more than 1 s with a formation error above the settling band
    first_deadlock_t: float | None = None


@dataclass(frozen=True)
class FormationMetrics:
    """``formation`` in ``metrics.json``: the formation-frame error ``x_i - delta_i(t) - x0(t)`` (= ``tracking``) [m, s]."""

    rotation_rate: float
    rms_after_transient: float | None
    max_abs_after_transient: float | None
    settling_time: float | None
    per_agent_rms_after_transient: list[float | None]


@dataclass(frozen=True)
class Acted:
    """An element outside the certificate that acted in the run: how often and first when (``verdict.acted``)."""

    element: str
    periods: int
    first_t: float | None


@dataclass(frozen=True)
class VerdictMetrics:
    """``verdict`` in ``metrics.json``: the claim, what it covers, and what acted outside it.

    ``claim`` is ``proven`` when the certificate proves the loop and nothing
    outside it acted, ``proven (covered loop; left by the run)`` when something
    uncovered acted, ``unproven`` otherwise.
    """

    proven: bool
    coverage: str
    uncovered: list[dict]
    acted: list[Acted]
    claim: str


@dataclass(frozen=True)
class RunMetrics:
    """Everything ``metrics.json`` holds for one run, field for field."""

    scenario: str
    source: str
    plant: PlantKind
    law: LawKind
    dobc: bool
    seed: int
    duration: float
    simulated_time: float
    status: RunStatus
    transient_s: float
    agents: int
    axes: list[str]
    gamma: float
    K: list[float]
    control_period: float
    physics_timestep: float | None
    tracking: TrackingMetrics
    disturbance: DisturbanceMetrics
    wall_time_s: float
    real_time_factor: float | None
    physics_steps: int | None  # None on the ideal plant (no physics steps)
    control_steps: int
    events: list[Event]
    provenance: dict | None = None
    # Mean over the evaluation window and the agents of |u_i|^2 [m^2/s^2] (u summed over axes): the command's effort.
    control_energy: float | None = None
    network: NetworkMetrics | None = None  # runs with network or sensing impairments
    saturation: SaturationMetrics | None = None  # None: the plant has no actuator limits (ideal)
    safety: SafetyMetrics | None = None
    formation: FormationMetrics | None = None  # runs with a [formation]
    verdict: VerdictMetrics | None = None

    def to_json(self) -> dict:
        return to_json(self)


def rms_ratio(rms_open: float | None, rms_dobc: float | None) -> float | None:
    """``rms_open / rms_dobc``: the DOBC improvement (None when undefined)."""
    if not rms_dobc or rms_open is None:
        return None
    return rms_open / rms_dobc


def dobc_improvement(on: RunMetrics, off: RunMetrics) -> float | None:
    """rms tracking error without the observer over rms with it (None if undefined)."""
    return rms_ratio(off.tracking.rms_after_transient, on.tracking.rms_after_transient)


@dataclass(frozen=True)
class CompareMetrics:
    """``metrics.json`` of ``consensus-mj compare``: both runs and the ratio."""

    scenario: str
    plant: PlantKind
    seed: int
    runs: dict[str, RunMetrics]
    dobc_improvement: float | None
    provenance: dict | None = None

    def to_json(self) -> dict:
        return to_json(self)


@dataclass
class RunResult:
    """Arrays recorded at the stored control samples, and the run's metrics.

    Attributes
    ----------
    t : (T,)  sample times [s]
    x : (T, n, A)  positions [m];  x_ref : (T, A) reference [m]
    v : (T, n, A)  leader-velocity estimates [m/s]
    u : (T, n, A)  commands held from each sample [m/s]
    d, d_hat : (T, n, A)  true and estimated disturbance [m/s]
    mode : (T,)  topology mode index
    heading : (T, n) yaw [rad] for robots with one, else None
    status : RunStatus
    interrupted_by : "SIGINT" / "SIGTERM" when interrupted
    metrics : RunMetrics
    failure : the exception that ended a run of status ``error`` (None otherwise)
    """

    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    v: np.ndarray
    u: np.ndarray
    d: np.ndarray
    d_hat: np.ndarray
    mode: np.ndarray
    status: RunStatus
    metrics: RunMetrics
    interrupted_by: str | None = None
    heading: np.ndarray | None = None
    events: list[Event] = field(default_factory=list)
    limit_hits: LimitHits | None = None  # None: the plant has no actuator limits
    target: np.ndarray | None = None  # (T, n, A) each robot's place x0 + delta_i(t) (runs with a [formation])
    u_nominal: np.ndarray | None = None  # (T, n, A) the commands before the safety filter (runs that filter)
    contact_t: np.ndarray | None = None  # (K,) start of each control period with a contact [s]
    filter_t: np.ndarray | None = None  # (K,) start of each control period in which the filter changed a command [s]
    failure: Exception | None = None  # what ended a run of status error (UserCodeError: the user's law; exit 2)

    @property
    def dobc(self) -> bool:
        return self.metrics.dobc

    @property
    def plant(self) -> PlantKind:
        return self.metrics.plant

    def arrays(self) -> dict[str, np.ndarray]:
        """The recorded arrays by name (``heading (T, n)`` too for robots with one)."""
        arrays = {key: getattr(self, key) for key in ARRAY_KEYS}
        if self.heading is not None:
            arrays["heading"] = self.heading
        return arrays
