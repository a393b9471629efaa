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
    stays below ``settling_tolerance`` (None: never).
    """

    rms_after_transient: float | None
    max_abs_after_transient: float | None
    max_abs_final: float | None
    settling_time: float | None
    settling_tolerance: float
    per_axis: dict[str, AxisTracking]
    per_agent_rms_after_transient: list[float | None]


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
