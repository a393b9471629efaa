"""The scenario: one frozen, nested, typed pydantic model, one table per TOML table.

:class:`Scenario` is both the file format and what the package reads at run
time: the file key ``controller.gamma`` is the attribute
``scenario.controller.gamma``, the ``--set controller.gamma=...`` key and
the key path of its error messages. Defaults live here and nowhere else.

Every table forbids unknown keys, every scalar is strict (no string to number
coercion, a boolean is not a number, an integer is required where the format
counts things), every number is finite and within a stated range (see each
field's description). The checks that relate tables to each other (shapes
against ``W``, agents in range, switching rules, timing, memory) are the
model validator of :class:`Scenario`; it also *settles* the values a file may
leave implicit (the run name, ``transient``, ``C``, ``xi0`` as an
``(agents, axes, m)`` array, ``K`` from ``poles``, graph names, the robot
file's absolute path), so that code reads one resolved value per key.

Validators raise :class:`pydantic_core.PydanticCustomError` of type
``"scenario"`` whose context holds the one-line ``message`` and the key path
``sub`` below the error's location; :func:`consensus_mj.spec.scenario.translate`
turns it into the project's ``"{file}: {key path}: {expected}, got {found}"`` line.

Nothing here imports scipy at import time: the observability and
pole-placement checks import :mod:`consensus_mj.model.analysis` when they run.
"""

from __future__ import annotations

import math
import os
import re
import stat
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, NoReturn, Optional, TypeAlias, Union

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    PlainSerializer,
    PlainValidator,
    PrivateAttr,
    Tag,
    ValidationInfo,
    WithJsonSchema,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from ..core.enums import Intersample, LawKind, PlantKind, Robot, WindKind, WindTarget

if TYPE_CHECKING:
    from ..model.exosystem import Exosystem

__all__ = [
    "Scenario",
    "UniformTable",
    "AxisReference",
    "scenario_json_schema",
    "describe",
    "fmt",
    "one_line",
    "fail",
    "AXIS_NAMES",
    "MUJOCO_AXES",
    "MAX_AGENTS",
    "MAX_RECORD_BYTES",
    "MAX_FILE_BYTES",
    "MAX_DEPTH",
    "MAX_ARRAY_DEPTH",
    "PAPER_W",
    "FORCE_LIMIT_SPEED",
    "MUJOCO_MAX_ACCELERATION",
]

AXIS_NAMES = ("x", "y", "z")
MUJOCO_AXES = ("x", "y")  # the robots move in the floor plane
MAX_AGENTS = 2000
# Recorded arrays (x, v, u, d, d_hat) above this are refused before a run.
MAX_RECORD_BYTES = 8 * 2**30
# Scenario files and robot models larger than this are refused unread.
MAX_FILE_BYTES = 16 * 2**20
MAX_SAMPLES = 50_000_000
MAX_SWITCHES = 1_000_000
MAX_ORDER = 16
MAX_SINES = 64
MAX_MODES = 64
MAX_EDGES = MAX_AGENTS * (MAX_AGENTS - 1)
# Deepest nesting the format uses: top > topology > graphs > graph > edges >
# edge (6 containers); arrays nest at most 3 deep (xi0 of shape (n, A, m)).
MAX_DEPTH = 6
MAX_ARRAY_DEPTH = 3
# The paper's exosystem (Case 2, eq. (4)): a rotation at 2 rad/s (docs/theory.md, erratum 4).
PAPER_W = ((0.0, 2.0), (-2.0, 0.0))
# The velocity servo's force limit, as a speed: forcerange = kv x 25 m/s (above any command of the bundled
# scenarios; a saturating servo leaves the certified linear loop).
FORCE_LIMIT_SPEED = 25.0
# MuJoCo resets the state when an acceleration exceeds this (mjMAXVAL, mjWARN_BADQACC).
MUJOCO_MAX_ACCELERATION = 1e10
# Initial positions when the file gives none: the paper's Case 1, uniform in [0, 5] m.
DEFAULT_POSITIONS = (0.0, 5.0)

BIG = 1e6  # bound on positions, offsets, amplitudes, gains, matrix entries
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$"
GRAPH_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
KEY_PATTERN = r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*|\[\d+\])*"
MAX_DESCRIPTION = 10_000
_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f\u2028\u2029]")


# ------------------------------------------------------------ messages ---


def fail(sub: str, message: str) -> NoReturn:
    """Raise a validation error ``message`` at ``sub`` below the current location."""
    raise PydanticCustomError("scenario", "{message}", {"message": message, "sub": sub})


def one_line(text: str) -> str:
    """``text`` with every control or line-separator character escaped."""
    return _CONTROL.sub(lambda m: repr(m.group())[1:-1], text.replace("\n", "\\n").replace("\t", "\\t"))


def fmt(value: Any) -> str:
    """A number as written in messages: ``1e6``, ``0.01``, ``1e-5``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    if isinstance(value, int):
        return str(value)
    text = f"{value:.6g}" if value != 0 and not 1e-3 <= abs(value) < 1e5 else f"{value:.12g}"
    return re.sub(r"e([+-])0*(\d)", lambda m: "e" + ("-" if m.group(1) == "-" else "") + m.group(2), text)


def describe(value: Any) -> str:
    """What was found, for a message: ``a string ('two')``, ``an array of 3``."""
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, (int, float)):
        return f"a number ({value})"
    if isinstance(value, str):
        shown = value if len(value) <= 40 else value[:40] + "..."
        return f"a string ({one_line(repr(shown))}{'' if len(value) <= 40 else f', {len(value)} characters'})"
    if isinstance(value, list):
        return f"an array of {len(value)}"
    if isinstance(value, dict):
        return "a table"
    if hasattr(value, "isoformat"):
        return f"a date or time ({value.isoformat()})"
    return type(value).__name__


def _settle(model: BaseModel, name: str, value: Any) -> None:
    """Set a resolved value on a (frozen) model while it is being validated."""
    object.__setattr__(model, name, value)


# ------------------------------------------------------------- types ---


def _schema_number(lo: float | None, hi: float | None) -> dict:
    schema: dict = {"type": "number"}
    if lo is not None:
        schema["minimum"] = lo
    if hi is not None:
        schema["maximum"] = hi
    return schema


def _array_schema(ranks: tuple[int, ...], bound: float) -> dict:
    def nested(rank: int) -> dict:
        return _schema_number(-bound, bound) if rank == 0 else {"type": "array", "items": nested(rank - 1)}

    options = [nested(r) for r in ranks]
    return options[0] if len(options) == 1 else {"anyOf": options}


def _readonly(array: np.ndarray) -> np.ndarray:
    """A float copy over an immutable bytes object: read-only for good (``setflags(write=True)`` raises)."""
    array = np.ascontiguousarray(array, dtype=float)
    return np.frombuffer(array.tobytes(), dtype=float).reshape(array.shape)


def _frozen(value: np.ndarray) -> bool:
    """One of this module's own arrays (:func:`_readonly`): checked when it was made and unchangeable since."""
    return not value.flags.writeable and isinstance(value.base, bytes) and value.dtype == np.float64


def _to_array(value: Any, ranks: tuple[int, ...], bound: float) -> np.ndarray:
    """A finite numeric array of one of ``ranks``, entries within ``+-bound`` (read-only).

    An array of ours (a settled value copied by ``model_copy``) is kept; any other array (the Python API's) is
    checked like the list it holds.
    """
    if isinstance(value, np.ndarray):
        if _frozen(value):
            return value
        value = value.tolist()
    want = " or ".join(f"{r}-D" for r in ranks)
    deepest = max(ranks)
    if not isinstance(value, list):
        fail("", f"expected a {want} numeric array, got {describe(value)}")

    def shape_of(v: Any, where: str, depth: int) -> tuple[int, ...]:
        if isinstance(v, list):
            if depth >= deepest:
                fail(where, f"expected a {want} numeric array, got arrays nested deeper")
            if not v:
                return (0,)
            shapes = [shape_of(item, f"{where}[{i}]", depth + 1) for i, item in enumerate(v)]
            if any(s != shapes[0] for s in shapes):
                fail(where, f"expected a rectangular {want} numeric array, rows differ in length")
            return (len(v),) + shapes[0]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            fail(where, f"expected a number, got {describe(v)}")
        if not math.isfinite(float(v)):
            fail(where, f"expected a finite number, got {v}")
        if abs(v) > bound:
            fail(where, f"expected a number in [-{fmt(bound)}, {fmt(bound)}], got {v}")
        return ()

    shape = shape_of(value, "", 0)
    if len(shape) not in ranks:
        fail("", f"expected a {want} numeric array, got a {len(shape)}-D one of shape {shape}")
    return _readonly(np.array(value, dtype=float).reshape(shape))


def NumericArray(*ranks: int, bound: float = BIG, description: str = "") -> Any:
    """A finite numeric array of one of ``ranks`` (validated to a read-only ndarray, dumped as lists)."""
    schema = _array_schema(ranks, bound)
    if description:
        schema = {**schema, "description": description}
    return Annotated[
        Any,
        PlainValidator(lambda v: _to_array(v, ranks, bound)),
        PlainSerializer(lambda a: np.asarray(a).tolist()),
        WithJsonSchema(schema),
    ]


# A finite number within +-1e6 (positions, offsets, velocities, amplitudes).
Value = Annotated[float, Field(ge=-BIG, le=BIG)]
Gain = Annotated[float, Field(gt=0.0, le=BIG)]


def _agent(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        fail("", f"expected an agent number (an integer from 1), got {describe(value)}")
    return value


def _weight(value: Any, sub: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        fail(sub, f"expected a number, got {describe(value)}")
    if not math.isfinite(value):
        fail(sub, f"expected a finite number, got {value}")
    if not 0 < value <= BIG:
        fail(sub, f"expected a weight in (0, {fmt(BIG)}], got {value}")
    return float(value)


def _edge(value: Any) -> tuple[int, int, float]:
    if isinstance(value, tuple) and len(value) == 3:  # settled
        return value
    if not isinstance(value, list) or len(value) not in (2, 3):
        fail("", f"expected [receiver, sender] or [receiver, sender, weight], got {describe(value)}")
    for i in (0, 1):
        if isinstance(value[i], bool) or not isinstance(value[i], int):
            fail(f"[{i}]", f"expected an agent number (an integer from 1), got {describe(value[i])}")
    return value[0], value[1], _weight(value[2], "[2]") if len(value) == 3 else 1.0


def _pin(value: Any) -> tuple[int, float]:
    if isinstance(value, tuple) and len(value) == 2:  # settled
        return value
    if isinstance(value, list):
        if len(value) != 2:
            fail("", f"expected [agent, gain], got {describe(value)}")
        if isinstance(value[0], bool) or not isinstance(value[0], int):
            fail("[0]", f"expected an agent number (an integer from 1), got {describe(value[0])}")
        return value[0], _weight(value[1], "[1]")
    return _agent(value), 1.0


_AGENT_SCHEMA = {"type": "integer", "minimum": 1, "maximum": MAX_AGENTS}
_WEIGHT_SCHEMA = {"type": "number", "exclusiveMinimum": 0, "maximum": BIG}
Edge = Annotated[
    Any,
    PlainValidator(_edge),
    PlainSerializer(lambda e: [e[0], e[1], e[2]]),
    WithJsonSchema({
        "type": "array", "minItems": 2, "maxItems": 3,
        "prefixItems": [_AGENT_SCHEMA, _AGENT_SCHEMA, _WEIGHT_SCHEMA],
        "description": "[receiver, sender] or [receiver, sender, weight]: agent receiver reads agent sender "
                       "(agents from 1), a_ij = weight in (0, 1e6], default 1",
    }),
]
Pin = Annotated[
    Any,
    PlainValidator(_pin),
    PlainSerializer(lambda p: [p[0], p[1]]),
    WithJsonSchema({
        "anyOf": [_AGENT_SCHEMA, {"type": "array", "minItems": 2, "maxItems": 2, "prefixItems": [_AGENT_SCHEMA, _WEIGHT_SCHEMA]}],
        "description": "a pinned agent (from 1), or [agent, gain] with b_i = gain in (0, 1e6] (default 1)",
    }),
]


def _is_table(value: Any) -> str:
    return "<table>" if isinstance(value, (dict, BaseModel)) else "<value>"


def _either(table: Any, value: Any) -> Any:
    """A table model for TOML tables, ``value`` for anything else."""
    return Annotated[Union[Annotated[table, Tag("<table>")], Annotated[value, Tag("<value>")]], Discriminator(_is_table)]


def _enum(kind: Any, default: Any, description: str) -> Any:
    """A ``StrEnum`` field: its strings are accepted (strict numbers elsewhere, but not here)."""
    return Field(default, strict=False, description=description)


# ------------------------------------------------------------- tables ---


# What a missing required key of each scalar type is reported as expecting.
_EXPECT: dict[Any, str] = {float: "a number", int: "an integer", str: "a string"}


class _Table(BaseModel):
    """A TOML table: frozen; unknown keys and missing required keys are one-line errors."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, validate_default=False, frozen=True,
                              use_enum_values=False)

    @model_validator(mode="before")
    @classmethod
    def _keys(cls, data: Any) -> Any:
        if isinstance(data, BaseModel):
            return data
        if not isinstance(data, dict):
            fail("", f"expected a table, got {describe(data)}")
        fields = cls.model_fields
        for key in data:
            if key not in fields:
                fail(f".{key}", f"unknown key (expected one of: {', '.join(fields)})")
        for name, info in fields.items():
            if info.is_required() and name not in data:
                extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
                expect = extra.get("expect") or _EXPECT.get(info.annotation, "a value")
                fail(f".{name}", f"missing (expected {expect})")
        return data


class UniformTable(_Table):
    """``{ uniform = [low, high] }``: a value drawn uniformly at realization."""

    model_config = ConfigDict(title="uniform")
    uniform: tuple[Value, Value] = Field(
        description="[low, high] with low <= high, each within +-1e6", json_schema_extra={"expect": "[low, high]"},
    )

    @field_validator("uniform", mode="before")
    @classmethod
    def _pair(cls, value: Any) -> Any:
        if isinstance(value, list):
            if len(value) != 2:
                fail("", f"expected [low, high], got {describe(value)}")
            return tuple(value)
        return value

    @model_validator(mode="after")
    def _ordered(self) -> "UniformTable":
        if not self.uniform[0] <= self.uniform[1]:
            fail(".uniform", f"expected [low, high] with low <= high, got {list(self.uniform)}")
        return self

    @property
    def low(self) -> float:
        return float(self.uniform[0])

    @property
    def high(self) -> float:
        return float(self.uniform[1])


# The annotations built by calls (_either, NumericArray) are bound to names
# here: pydantic evaluates them into validators, serializers and JSON
# schemas; a type checker, which cannot evaluate a call in an annotation,
# reads the TYPE_CHECKING branch instead: what a validated field holds.
if TYPE_CHECKING:
    NumberOrUniform: TypeAlias = UniformTable | float
    _POSITIONS: TypeAlias = UniformTable | np.ndarray
else:
    NumberOrUniform = _either(UniformTable, Value)
    _POSITIONS = _either(UniformTable, NumericArray(2, description="(agents, axes) positions [m], within +-1e6"))


class Initial(_Table):
    """``[initial]``: initial positions of the agents."""

    model_config = ConfigDict(title="initial")
    positions: _POSITIONS = Field(
        default_factory=lambda: UniformTable(uniform=DEFAULT_POSITIONS),
        description="x_i(0) [m]: an (agents, axes) array, or { uniform = [low, high] } per entry "
                    "(default uniform [0, 5], the paper's Case 1)")


class Sine(_Table):
    """One term ``amplitude * sin(frequency * t + phase)`` of a reference axis."""

    model_config = ConfigDict(title="sine")
    amplitude: Value = Field(description="amplitude [m], within +-1e6")
    frequency: float = Field(ge=0.0, le=1e4, description="angular frequency [rad/s] in [0, 1e4]")
    phase: Value = Field(default=0.0, description="phase [rad], within +-1e6")


class AxisReference(_Table):
    """``[reference.<axis>]``: ``x0 = offset + velocity t + sum of sines``."""

    model_config = ConfigDict(title="reference axis")
    offset: NumberOrUniform = Field(default=0.0, description="x0(0) [m] within +-1e6, or { uniform = [low, high] }")
    velocity: Value = Field(default=0.0, description="drift [m/s], within +-1e6")
    sines: tuple[Sine, ...] = Field(default=(), max_length=MAX_SINES, description=f"at most {MAX_SINES} sine terms")

    @field_validator("sines", mode="before")
    @classmethod
    def _list(cls, value: Any) -> Any:
        return tuple(value) if isinstance(value, list) else value


class Reference(_Table):
    """``[reference]``: one table per axis (settled: every axis of the run has one)."""

    model_config = ConfigDict(title="reference")
    x: AxisReference | None = None
    y: AxisReference | None = None
    z: AxisReference | None = None

    def axis(self, name: str) -> AxisReference:
        """The table of axis ``name`` (an axis without one is at rest at 0)."""
        return getattr(self, name) or AxisReference()


GraphName = Annotated[str, Field(pattern=GRAPH_NAME_PATTERN, max_length=64)]


def _tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


class Graph(_Table):
    """``[[topology.graphs]]``: one explicit topology mode (agents from 1)."""

    model_config = ConfigDict(title="graph")
    name: GraphName | None = Field(default=None, description="mode name: letters, digits, '.', '_', '-', at most 64 "
                                                             "characters (default g1, g2, ...)")
    edges: tuple[Edge, ...] = Field(max_length=MAX_EDGES, description="edges [receiver, sender] or [receiver, sender, weight]",
                                    json_schema_extra={"expect": "an array of [receiver, sender] or [receiver, sender, weight]"})
    pinned: tuple[Pin, ...] = Field(min_length=1, max_length=MAX_AGENTS, description="pinned agents, or [agent, gain] pairs",
                                    json_schema_extra={"expect": "an array of agents, or of [agent, gain]"})

    _lists = field_validator("edges", "pinned", mode="before")(classmethod(lambda cls, v: _tuple(v)))


class Generate(_Table):
    """``[topology.generate]``: random graphs, each with a spanning tree."""

    model_config = ConfigDict(title="generate")
    modes: int = Field(default=1, ge=1, le=MAX_MODES, description=f"number of random modes in [1, {MAX_MODES}]")
    extra_edges: int | None = Field(default=None, ge=0, le=MAX_EDGES,
                                    description="random edges beyond the spanning tree, at most agents (agents - 1) "
                                                "(default: agents)")
    pin_gain: Gain = Field(default=1.0, description="gain b_i of the pinned agents in (0, 1e6]")
    pinned: int = Field(default=1, ge=1, le=MAX_AGENTS, description="pinned agents per mode in [1, agents]")


class Topology(_Table):
    """``[topology]``: the modes and the switching rule."""

    model_config = ConfigDict(title="topology")
    graphs: tuple[Graph, ...] | None = Field(default=None, min_length=1, max_length=MAX_MODES,
                                             description=f"explicit modes (at most {MAX_MODES}); one of graphs or generate")
    generate: Generate | None = Field(default=None, description="random modes; one of graphs or generate")
    period: float | None = Field(default=None, gt=0.0, le=1e6, description="cycle the modes every period [s], in "
                                 "[control_period, 1e6], at most 1e6 switches per run")
    switch_times: tuple[Annotated[float, Field(gt=0.0, le=1e6)], ...] | None = Field(
        default=None, max_length=MAX_SWITCHES, description="strictly increasing switching instants [s] in (0, 1e6]")
    sequence: tuple[GraphName, ...] | None = Field(default=None, max_length=MAX_SWITCHES + 1,
                                                   description="mode names, one more than switch_times")

    _lists = field_validator("graphs", "switch_times", "sequence", mode="before")(classmethod(lambda cls, v: _tuple(v)))

    @property
    def n_modes(self) -> int:
        return len(self.graphs) if self.graphs is not None else (self.generate.modes if self.generate else 0)

    @property
    def mode_names(self) -> tuple[str, ...]:
        if self.graphs is not None:
            return tuple(g.name or f"g{i + 1}" for i, g in enumerate(self.graphs))
        return tuple(f"g{i + 1}" for i in range(self.n_modes))


if TYPE_CHECKING:
    _IMP_POLES: TypeAlias = np.ndarray | None
else:
    _IMP_POLES = NumericArray(1, 2, description="m poles of W + G C (the internal model's injection): numbers or "
                                                "[re, im] pairs, within +-1e6")


OBJECT_PATTERN = r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*:[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$"


class Controller(_Table):
    """``[controller]``: the law and its gains (law (26) with observer (21) by default)."""

    model_config = ConfigDict(title="controller")
    law: LawKind = _enum(
        LawKind, LawKind.DOBC,
        "'dobc' (default: law (26) with observer (21); observer.enabled = false makes it law (7)), 'law7' (no "
        "observer), 'eso' (law (7) minus a linear extended-state observer's estimate, bandwidth eso_bandwidth, no W), "
        "'pi' (law (7) plus ki times the integral of the consensus term: law (7) at gamma + ki), 'imp' (law (7) "
        "plus a distributed internal model of the observer's W driven by the consensus term, poles imp_poles) or "
        "'python' (a user's Controller, controller.object: runs user code; docs/robustness.md)")
    eso_bandwidth: Gain = Field(default=10.0, description="law 'eso': observer bandwidth [rad/s] in (0, 1e6] (both "
                                "poles of the extended-state observer at -eso_bandwidth)")
    ki: Gain = Field(default=1.0, description="law 'pi': integral gain [1/s^2] in (0, 1e6] on the consensus term")
    imp_poles: _IMP_POLES = Field(default=None, description="law 'imp': the m poles of W + G C that place the "
                                  "internal model's injection G (W, C the observer's model), distinct, in the open left "
                                  "half plane; default -(2 j - 1) omega / m for j = 1..m, omega the fastest frequency "
                                  "of W (1 rad/s if none): -1, -3 for the paper's W (settled to the poles used)")
    object: str | None = Field(default=None, pattern=OBJECT_PATTERN, max_length=400,
                               description="law 'python': 'module:factory', a factory called as factory(loops, "
                                           "references) that returns a Controller (imports and runs user code)")
    gamma: Gain = Field(description="coupling gain gamma of law (7), in (0, 1e6]")
    control_period: float = Field(default=0.01, gt=0.0, le=1.0, json_schema_extra={"minimum": 1e-5},
                                  description="hold interval h [s] in [1e-5, 1]")
    intersample: Intersample = _enum(
        Intersample, Intersample.MODEL,
        "what law (26) holds over each interval: 'hold' its value at the sample (plain ZOH), "
        "or 'model' (default): its interval mean predicted from the controller's own models of u0 and W "
        "(docs/theory.md; within 1.05x of continuous time at h = 10 ms, against 1.5x for 'hold')")

    def requested_imp_poles(self) -> np.ndarray | None:
        """``imp_poles`` as complex numbers (None before they are settled)."""
        if self.imp_poles is None:
            return None
        raw = np.asarray(self.imp_poles)
        return raw[:, 0] + 1j * raw[:, 1] if raw.ndim == 2 else raw.astype(complex)

    @field_validator("control_period")
    @classmethod
    def _period_floor(cls, value: float) -> float:
        if value < 1e-5:
            fail("", f"expected a number >= 1e-5, got {value}")
        return value


if TYPE_CHECKING:
    _XI_AXIS: TypeAlias = np.ndarray | None
else:
    _XI_AXIS = NumericArray(1, 2, description="(m,) or (agents, m), within +-1e6")


class XiPerAxis(_Table):
    """``[disturbance.xi0]`` as a table: one array per axis."""

    model_config = ConfigDict(title="xi0 per axis")
    x: _XI_AXIS = None
    y: _XI_AXIS = None
    z: _XI_AXIS = None


if TYPE_CHECKING:
    _EXO_MATRIX: TypeAlias = np.ndarray
    # C, xi0 and K are settled (checks.settle): None only while a scenario is validated.
    _OUTPUT_ROW: TypeAlias = np.ndarray | None
    _XI0: TypeAlias = XiPerAxis | np.ndarray | None
    _OBSERVER_GAIN: TypeAlias = np.ndarray | None
    _POLES: TypeAlias = np.ndarray | None
else:
    _EXO_MATRIX = NumericArray(2, description=f"(m, m) exosystem matrix, m <= {MAX_ORDER}, entries within +-1e6 [1/s] "
                                              "(default the paper's [[0, 2], [-2, 0]])")
    _OUTPUT_ROW = NumericArray(1, description="(m,) output row, entries within +-1e6 (default [1, 0, ...])")
    _XI0 = Optional[_either(XiPerAxis, NumericArray(1, 3, description="(m,) or (agents, axes, m), within +-1e6"))]
    _OBSERVER_GAIN = NumericArray(1, description="(m,) observer gain, entries within +-1e6; one of K or poles")
    _POLES = NumericArray(1, 2, description="m poles of W + K C: numbers or [re, im] pairs, within +-1e6")


if TYPE_CHECKING:
    _DIRECTION: TypeAlias = np.ndarray | None
    _STEP_VALUES: TypeAlias = np.ndarray
else:
    _DIRECTION = NumericArray(1, description="(axes,) direction, not all zero (settled to a unit vector; default +x)")
    _STEP_VALUES = NumericArray(2, description="(len(times), axes) values [m/s], within +-1e6")
Time = Annotated[float, Field(ge=0.0, le=1e6)]
MAX_WIND_EVENTS = 100_000


class TurbulenceTable(_Table):
    """``[[disturbance.extra]]`` with ``kind = "turbulence"``: frozen Dryden turbulence advected by a mean wind (model/wind.py)."""

    model_config = ConfigDict(title="turbulence")
    kind: Literal["turbulence"] = Field(description="'turbulence'")
    intensity: Gain = Field(description="standard deviation of each axis of d [m/s] in (0, 1e6]")
    length_scale: float = Field(ge=1e-3, le=1e6, description="correlation length L [m] in [1e-3, 1e6]: d at two "
                                "points r apart is correlated by exp(-|r| / L) (shorter: frequencies beyond any float)")
    mean_speed: float = Field(default=0.0, ge=0.0, le=1e6, description="speed [m/s] in [0, 1e6] at which the frozen "
                              "field is advected along direction (an agent at rest sees correlation time L / mean_speed)")
    direction: _DIRECTION = None


class GustTable(_Table):
    """``[[disturbance.extra]]`` with ``kind = "gust"``: 1-cosine gusts, uniform in space."""

    model_config = ConfigDict(title="gust")
    kind: Literal["gust"] = Field(description="'gust'")
    amplitude: Value = Field(description="peak of each gust [m/s], within +-1e6")
    duration: float = Field(ge=1e-6, le=1e6, description="length of each gust [s] in [1e-6, 1e6]")
    times: tuple[Time, ...] = Field(min_length=1, max_length=MAX_WIND_EVENTS, description="start of each gust [s] in [0, 1e6]",
                                    json_schema_extra={"expect": "an array of start times"})
    direction: _DIRECTION = None

    _lists = field_validator("times", mode="before")(classmethod(lambda cls, v: _tuple(v)))


class StepsTable(_Table):
    """``[[disturbance.extra]]`` with ``kind = "steps"``: piecewise-constant values, uniform in space."""

    model_config = ConfigDict(title="steps")
    kind: Literal["steps"] = Field(description="'steps'")
    times: tuple[Time, ...] = Field(min_length=1, max_length=MAX_WIND_EVENTS,
                                    description="strictly increasing times [s] in [0, 1e6] at which d takes each value",
                                    json_schema_extra={"expect": "an array of times"})
    values: _STEP_VALUES = Field(description="(len(times), axes) values [m/s]: values[j] from times[j] on (0 before times[0])",
                                 json_schema_extra={"expect": "an array of one value per axis for each time"})

    _lists = field_validator("times", mode="before")(classmethod(lambda cls, v: _tuple(v)))


class _UnknownWind(_Table):
    """A ``[[disturbance.extra]]`` entry of no known kind: one line naming the kinds."""

    @model_validator(mode="before")
    @classmethod
    def _refuse(cls, data: Any) -> Any:
        kinds = ", ".join(repr(k.value) for k in WindKind)
        if not isinstance(data, dict):
            fail("", f"expected a table with kind = {kinds}, got {describe(data)}")
        if "kind" not in data:
            fail(".kind", f"missing (expected one of {kinds})")
        fail(".kind", f"expected one of {kinds}, got {describe(data['kind'])}")


def _wind_tag(value: Any) -> str:
    kind = value.get("kind") if isinstance(value, dict) else getattr(value, "kind", None)
    return f"<{kind}>" if kind in [k.value for k in WindKind] else "<unknown>"


if TYPE_CHECKING:
    WindComponent: TypeAlias = TurbulenceTable | GustTable | StepsTable
else:
    WindComponent = Annotated[Union[Annotated[TurbulenceTable, Tag("<turbulence>")], Annotated[GustTable, Tag("<gust>")],
                                    Annotated[StepsTable, Tag("<steps>")], Annotated[_UnknownWind, Tag("<unknown>")]],
                              Discriminator(_wind_tag)]


class Disturbance(_Table):
    """``[disturbance]``: the exosystem (4) ``xi' = W xi``, ``d = C xi`` (settled: ``C`` and ``xi0`` resolved)."""

    model_config = ConfigDict(title="disturbance")
    enabled: bool = Field(default=True, description="false: d = 0")
    W: _EXO_MATRIX = Field(default_factory=lambda: _readonly(np.array(PAPER_W)))
    C: _OUTPUT_ROW = None
    xi0: _XI0 = Field(
        default=None, description="initial exosystem state xi_i(0): (m,), (agents, axes, m) or a table per axis; "
                          "settled to (agents, axes, m)")
    extra: tuple[WindComponent, ...] = Field(
        default=(), max_length=16, description="winds added to the exosystem's (the observer does not model them): "
                                               "[[disturbance.extra]] tables of kind 'turbulence', 'gust' or 'steps'")

    _extra_list = field_validator("extra", mode="before")(classmethod(lambda cls, v: _tuple(v)))

    @property
    def order(self) -> int:
        return int(self.W.shape[0])


class Observer(_Table):
    """``[observer]``: the disturbance observer (21) (settled: ``K`` is the gain used, from ``poles`` if given)."""

    model_config = ConfigDict(title="observer")
    enabled: bool = Field(default=True, description="false: law (7), d_hat = 0")
    W: Optional[_EXO_MATRIX] = Field(default=None, description="the observer's exosystem model (m, m) (default "
                                  "disturbance.W): another W makes the observer's model differ from the true wind's")
    C: _OUTPUT_ROW = Field(default=None, description="the observer's output row (m,) (default disturbance.C)")
    K: _OBSERVER_GAIN = None
    poles: _POLES = None

    def requested_poles(self) -> np.ndarray | None:
        """``poles`` as complex numbers (None when K was given)."""
        if self.poles is None:
            return None
        raw = np.asarray(self.poles)
        return raw[:, 0] + 1j * raw[:, 1] if raw.ndim == 2 else raw.astype(complex)


class Plant(_Table):
    """``[plant]``: how the team is simulated (settled: a robot file's path is absolute)."""

    model_config = ConfigDict(title="plant")
    kind: PlantKind = _enum(PlantKind, PlantKind.IDEAL, "'ideal' (exact model (3)) or 'mujoco'")
    robot: str = Field(default=Robot.POINT_MASS.value, max_length=4096,
                       description="'point_mass', 'planar', 'diff_drive' (wheeled, docs/diff_drive.md) or a path to an "
                                   "MJCF robot file (.xml, at most 16 MiB), relative to the scenario file")
    kv: Gain = Field(default=200.0, description="velocity-servo gain [N s/m] in (0, 1e6]")
    mass: Gain = Field(default=1.0, description="robot mass [kg] in (0, 1e6]")
    timestep: float = Field(default=0.002, gt=0.0, le=0.1, json_schema_extra={"minimum": 1e-6},
                            description="physics timestep [s] in [1e-6, 0.1]; control_period must be a multiple")
    contacts: bool = Field(default=True, description="robot-robot contacts (MuJoCo): on by default, robots are bodies; "
                                                   "false lets them pass through each other (the paper's abstract "
                                                   "agents), and every run says so")
    wind: WindTarget = _enum(WindTarget, WindTarget.XFRC, "where the wind force goes: 'xfrc_applied' (a world-frame "
                             "force at each body's centre of mass) or 'qfrc_applied' (the same force on the slide joints)")
    # Differential drive only (robot = "diff_drive"; ignored by the other robots).
    handle_offset: float = Field(default=0.08, gt=0.0, le=1.0,
                                 description="diff_drive: distance [m] in (0, 1] of the controlled handle point ahead "
                                             "of the axle (default 0.08 = half the track)")
    wheel_kv: float = Field(default=0.0033, gt=0.0, le=1.0,
                            description="diff_drive: wheel velocity-servo gain [N m s/rad] in (0, 1] "
                                        "(torque = wheel_kv (w_target - w))")
    friction: float = Field(default=1.0, gt=0.0, le=5.0,
                            description="diff_drive: tyre sliding-friction coefficient [-] in (0, 5]")

    @field_validator("timestep")
    @classmethod
    def _timestep_floor(cls, value: float) -> float:
        if value < 1e-6:
            fail("", f"expected a timestep in [1e-6, 0.1] s, got {value}")
        return value

    @property
    def bundled_robot(self) -> Robot | None:
        """The bundled robot, or None for a user MJCF file."""
        return Robot(self.robot) if self.robot in Robot.__members__.values() else None

    @model_validator(mode="after")
    def _robot_file(self, info: ValidationInfo) -> "Plant":
        robot = self.robot
        if robot in [r.value for r in Robot]:
            return self
        if _CONTROL.search(robot) or "\x00" in robot:
            fail(".robot", f"expected a file path without control characters, got {describe(robot)}")
        if not robot.endswith(".xml"):
            names = ", ".join(r.value for r in Robot)
            fail(".robot", f"expected {names} or a path to an MJCF robot file (.xml), got {describe(robot)}")
        base = (info.context or {}).get("base_dir")
        path = Path(robot) if base is None or Path(robot).is_absolute() else Path(base) / robot
        try:
            info_ = os.stat(path)
        except (OSError, ValueError):
            fail(".robot", f"model file {robot!r} does not exist (looked in {path.parent})")
        if not stat.S_ISREG(info_.st_mode):
            fail(".robot", f"model file {robot!r} is not a regular file")
        if info_.st_size > MAX_FILE_BYTES:
            fail(".robot", f"model file {robot!r} is {info_.st_size} bytes, more than {MAX_FILE_BYTES // 2**20} MiB")
        from .robot import check_robot  # what the plant needs of the file, before any work

        try:
            check_robot(path)
        except ValueError as error:
            fail(".robot", one_line(" ".join(str(error).split())))
        _settle(self, "robot", str(path.resolve()))
        return self


MAX_DELAY_STEPS = 100_000


class Network(_Table):
    """``[network]``: what the communication does to the messages (docs/network.md)."""

    model_config = ConfigDict(title="network")
    delay: int = Field(default=0, ge=0, le=MAX_DELAY_STEPS,
                       description=f"control periods [-] in [0, {MAX_DELAY_STEPS}] by which every received message "
                                   "(neighbours' positions, the leader's broadcast) arrives late; an agent's own "
                                   "position is not delayed")
    loss: float = Field(default=0.0, ge=0.0, lt=1.0,
                        description="probability in [0, 1) that a message on an edge is lost at a control step "
                                    "(independent per edge and step, seeded); the receiver keeps the last value it "
                                    "received on that edge")


class Sensing(_Table):
    """``[sensing]``: how the agents measure their own positions."""

    model_config = ConfigDict(title="sensing")
    position_noise: float = Field(default=0.0, ge=0.0, le=1e3,
                                  description="standard deviation [m] in [0, 1e3] of the independent Gaussian noise on "
                                              "each agent's position measurement per axis and control step (what it "
                                              "uses and what it broadcasts), seeded")


if TYPE_CHECKING:
    _OFFSETS: TypeAlias = np.ndarray | None
else:
    _OFFSETS = NumericArray(2, description="(agents, axes) offsets [m] of each agent's place relative to the leader, "
                                           "within +-1e6")


class Formation(_Table):
    """``[formation]``: each agent tracks its own place ``x0(t) + delta_i(t)`` (docs/safety.md)."""

    model_config = ConfigDict(title="formation")
    offsets: _OFFSETS = Field(default=None, description="(agents, axes) offsets delta_i(0) [m] relative to the leader: "
                              "one row per agent, one column per axis",
                              json_schema_extra={"expect": "an (agents, axes) array of offsets"})
    rotation_rate: float = Field(default=0.0, ge=-1e3, le=1e3,
                                 description="rate [rad/s] in [-1e3, 1e3] at which the whole shape turns about the "
                                             "leader in the x-y plane (delta_i(t) = R(rotation_rate t) delta_i(0))")


class Safety(_Table):
    """``[safety]``: the control-barrier-function filter between each robot's law and its actuators (docs/safety.md).

    Settled: ``enabled`` (default on for a team with a ``[formation]``) and ``radius``.
    """

    model_config = ConfigDict(title="safety")
    enabled: bool | None = Field(default=None, description="filter every command (default: on for a team with a "
                                 "[formation], off otherwise)")
    radius: float | None = Field(default=None, gt=0.0, le=1e3,
                                 description="safety distance [m] in (0, 1e3] between robot centres: no pair closer "
                                             "(default: twice the robot's footprint radius plus margin)")
    margin: float = Field(default=0.05, ge=0.0, le=1e3,
                          description="[m] in [0, 1e3] added to twice the footprint radius for the default radius")
    gain: float = Field(default=10.0, gt=0.0, le=1e6,
                        description="class-K gain g [1/s] in (0, 1e6] of the barrier: h_ij may shrink by at most "
                                    "g h h_ij per control period (g control_period <= 1)")
    sensing_radius: float = Field(default=3.0, gt=0.0, le=1e6,
                                  description="[m] in (0, 1e6]: each robot senses the robots within this distance "
                                              "(a local sensor, independent of the communication graph)")
    max_speed: float = Field(default=2.0, gt=0.0, le=1e6,
                             description="velocity limit [m/s] in (0, 1e6] per axis of the filtered command")
    disturbance_bound: float | None = Field(
        default=None, ge=0.0, le=1e6, description="bound [m/s] on |d| the filter is robust to (default: from the "
                                                  "wind model: the exosystem's modal amplitudes plus the extra winds')")
    noise_sigmas: float = Field(default=4.0, ge=0.0, le=100.0,
                                description="position noise multiple [-] in [0, 100]: the filter is robust to sensing "
                                            "errors up to noise_sigmas standard deviations per axis")


class Metrics(_Table):
    """``[metrics]``."""

    model_config = ConfigDict(title="metrics")
    settling_tolerance: float = Field(default=0.05, gt=0.0, le=1e9, description="settling band [m] in (0, 1e9]")
    divergence_limit: float = Field(default=1e3, gt=0.0, le=1e9, description="|x_i - x0| [m] in (0, 1e9] that stops a run")


class Recording(_Table):
    """``[recording]``."""

    model_config = ConfigDict(title="recording")
    rate: float | None = Field(default=None, gt=0.0, le=1e5, description="stored samples per second [Hz]: the control rate "
                               "divided by a whole number (default: the control rate)")


class Regression(_Table):
    """``[regression]``: bounds for ``consensus-mj check``."""

    model_config = ConfigDict(title="regression")
    max_rms_after_transient: float | None = Field(default=None, gt=0.0, le=1e9, description="[m], in (0, 1e9]")
    max_settling_time: float | None = Field(default=None, gt=0.0, le=1e9, description="[s], in (0, 1e9]")
    max_disturbance_rms: float | None = Field(default=None, gt=0.0, le=1e9, description="[m/s], in (0, 1e9]")
    min_dobc_improvement: float | None = Field(default=None, gt=0.0, le=1e9, description="ratio, in (0, 1e9]")
    max_p95_rms_after_transient: float | None = Field(
        default=None, gt=0.0, le=1e9, description="[m], in (0, 1e9]: 95th percentile of rms_after_transient over the [sweep] runs")
    min_clearance: float | None = Field(default=None, ge=-1e3, le=1e3,
                                        description="[m] in [-1e3, 1e3]: the run's smallest clearance (centre distance "
                                                    "minus twice the footprint radius) is at least this")
    max_contact_periods: int | None = Field(default=None, ge=0, le=10_000_000,
                                            description="control periods with a robot-robot contact, in [0, 1e7]")
    min_p5_clearance: float | None = Field(default=None, ge=-1e3, le=1e3,
                                           description="[m] in [-1e3, 1e3]: 5th percentile of the [sweep] runs' "
                                                       "min_clearance is at least this")
    max_contact_runs: int | None = Field(default=None, ge=0, le=10_000_000,
                                         description="runs of the [sweep] with a robot-robot contact, in [0, 1e7]")
    max_failed_runs: int | None = Field(default=None, ge=0, le=10_000_000,
                                        description="runs of the [sweep] whose status is not ok, in [0, 1e7]")

    def bounds(self) -> dict[str, float]:
        """The bounds given, by key, in the file's order."""
        return {k: float(v) for k, v in self.model_dump().items() if v is not None}


SEEDS_PATTERN = r"^\s*\d+(\s*-\s*\d+)?(\s*,\s*\d+(\s*-\s*\d+)?)*\s*$"
SweepValue = Union[bool, int, float, str]


class Sweep(_Table):
    """``[sweep]``: the Monte-Carlo sweep ``consensus-mj check`` runs for the sweep bounds of ``[regression]``."""

    model_config = ConfigDict(title="sweep")
    seeds: str = Field(pattern=SEEDS_PATTERN, max_length=10_000,
                       description="seeds as in --seeds: '1-64', '1,5,9' or '3'",
                       json_schema_extra={"expect": "a string such as '1-64'"})
    set: dict[str, tuple[SweepValue, ...]] = Field(
        default_factory=dict, max_length=16,
        description="key path of the file format -> values, as --set KEY=V1,V2 (e.g. { \"controller.gamma\" = [1.0, 2.0] })")

    @field_validator("set", mode="before")
    @classmethod
    def _set_values(cls, value: Any) -> Any:
        if not isinstance(value, dict):
            return value
        for key, values in value.items():
            if not re.fullmatch(KEY_PATTERN, key):
                fail(f".{key}", "expected a dotted key path such as controller.gamma")
            if not isinstance(values, (list, tuple)):
                fail(f".{key}", f"expected an array of values, got {describe(values)}")
            if not 1 <= len(values) <= 10_000:
                fail(f".{key}", f"expected 1 to 10000 values, got {len(values)}")
            for v in values:
                if isinstance(v, float) and not math.isfinite(v):
                    fail(f".{key}", f"expected finite values, got {v}")
        return {k: tuple(v) for k, v in value.items()}


# Keys a scorecard variant may not set: they choose the law its row is labelled with.
ROW_LAW_KEYS = ("controller.law", "controller.object", "observer.enabled")


class Scorecard(_Table):
    """``[scorecard]``: what ``consensus-mj scorecard`` runs (each law against each named disturbance, the same seeds)."""

    model_config = ConfigDict(title="scorecard")
    laws: tuple[Annotated[LawKind, Field(strict=False)], ...] = Field(  # the items' strings too (strict is per value)
        default=(LawKind.DOBC, LawKind.IMP, LawKind.ESO, LawKind.PI, LawKind.LAW7), min_length=1, max_length=8,
        description="laws, as controller.law (default dobc, imp, eso, pi, law7; --laws overrides)")
    disturbances: tuple[str, ...] | None = Field(default=None, min_length=1, max_length=32,
                                                 description="variant names (default: every variant, derived ones "
                                                             "first; --disturbances overrides)")
    seeds: str = Field(default="1-16", pattern=SEEDS_PATTERN, max_length=10_000, description="as --seeds (default 1-16)")
    variants: dict[str, dict[str, Any]] = Field(
        default_factory=dict, max_length=32,
        description="named disturbances: name -> { key path = value, ... } set on the scenario (e.g. "
                    "{ \"observer.W\" = [[0, 2.4], [-2.4, 0]] }); they add to, or replace, the derived ones "
                    "(exosystem, mismatch, turbulence, gust: docs/robustness.md)")

    _lists = field_validator("disturbances", mode="before")(classmethod(lambda cls, v: _tuple(v)))

    @field_validator("laws", mode="before")
    @classmethod
    def _law_names(cls, value: Any) -> Any:
        """Law names as controller.law takes them (a tuple field's strings are not coerced to the enumeration)."""
        if not isinstance(value, (list, tuple)):
            return value
        names = [k.value for k in LawKind]
        for i, v in enumerate(value):
            if not isinstance(v, str) or v not in names:
                fail(f"[{i}]", f"expected a law among {', '.join(names)}, got {describe(v)}")
        if len(set(value)) != len(value):
            fail("", f"expected distinct laws, got {list(value)}")
        return tuple(LawKind(v) for v in value)

    @field_validator("variants", mode="before")
    @classmethod
    def _variant_keys(cls, value: Any) -> Any:
        if not isinstance(value, dict):
            return value
        for name, table in value.items():
            if not re.fullmatch(GRAPH_NAME_PATTERN, name):
                fail(f".{name}", "expected a name of letters, digits, '.', '_', '-' (at most 64 characters)")
            if not isinstance(table, dict):
                fail(f".{name}", f"expected a table of key paths and values, got {describe(table)}")
            for key in table:
                if not re.fullmatch(KEY_PATTERN, key) or key.split(".")[0] in ("seed", "scorecard"):
                    fail(f".{name}.{key}", "expected a key path of the file format such as observer.W (not seed or scorecard)")
                if key in ROW_LAW_KEYS or key == "controller" or key == "observer":
                    fail(f".{name}.{key}", "a disturbance may not change the law of its row (controller.law, "
                                           "controller.object, observer.enabled are the row's: --laws)")
        return value


class Scenario(_Table):
    """A consensus_mj scenario (a TOML file). Units are SI: m, s, rad, m/s.

    Frozen: a changed copy is :meth:`with_values` (validated like a file).
    ``source`` names the file in messages and ``source_bytes`` holds its
    exact bytes (written to a run directory's ``scenario.toml``).
    """

    model_config = ConfigDict(title="consensus_mj scenario")
    name: str | None = Field(default=None, pattern=NAME_PATTERN, max_length=100,
                             description="run name (output directory): letters, digits, '.', '_', '-', at most 100 "
                                         "characters, starting with a letter or digit (default: the file stem)")
    description: str = Field(default="", max_length=MAX_DESCRIPTION,
                             description=f"free text, at most {MAX_DESCRIPTION} characters, no control characters "
                                         "other than newline and tab")
    seed: int = Field(default=0, ge=0, le=2**63 - 1, description="seeds the one numpy.random.Generator, in [0, 2^63 - 1]")
    duration: float = Field(default=60.0, gt=0.0, le=1e6,
                            description="run length [s] in (0, 1e6], a whole number of control periods")
    transient: float | None = Field(default=None, ge=0.0, le=1e6,
                                    description="start of the evaluation window [s] in [0, duration) (default duration / 2)")
    agents: int = Field(ge=1, le=MAX_AGENTS, description=f"team size n in [1, {MAX_AGENTS}]")
    axes: tuple[Literal["x", "y", "z"], ...] = Field(default=("x", "y"), min_length=1, max_length=3,
                                                     description="distinct axes in the order x, y, z")
    initial: Initial = Field(default_factory=Initial)
    reference: Reference = Field(default_factory=Reference)
    topology: Topology
    controller: Controller
    disturbance: Disturbance = Field(default_factory=Disturbance)
    observer: Observer = Field(default_factory=Observer)
    plant: Plant = Field(default_factory=Plant)
    metrics: Metrics = Field(default_factory=Metrics)
    network: Network = Field(default_factory=Network)
    formation: Formation = Field(default_factory=Formation)
    safety: Safety = Field(default_factory=Safety)
    sensing: Sensing = Field(default_factory=Sensing)
    recording: Recording = Field(default_factory=Recording)
    regression: Regression = Field(default_factory=Regression)
    sweep: Sweep | None = Field(default=None, description="the sweep checked by the sweep bounds of [regression]")
    scorecard: Scorecard = Field(default_factory=Scorecard)

    _source: str = PrivateAttr("<scenario>")
    _source_bytes: bytes = PrivateAttr(b"")
    _data: dict = PrivateAttr(default_factory=dict)
    _base_dir: Path | None = PrivateAttr(None)

    @model_validator(mode="before")
    @classmethod
    def _fill_required_tables(cls, data: Any) -> Any:
        # A missing [controller] or [topology] is reported at its first missing key.
        if isinstance(data, dict):
            data = {"topology": {}, "controller": {}, **data}
        return data

    _axes_tuple = field_validator("axes", mode="before")(classmethod(lambda cls, v: _tuple(v)))

    @field_validator("description")
    @classmethod
    def _plain_text(cls, value: str) -> str:
        found = _CONTROL.search(value.replace("\r\n", "\n"))
        if found:
            fail("", f"expected text without control characters (other than newline and tab), "
                     f"got {repr(found.group())[1:-1]} at character {found.start()}")
        return value

    @field_validator("axes")
    @classmethod
    def _axes_order(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        if len(set(value)) != len(value):
            fail("", f"expected distinct axis names from x, y, z, got {list(value)}")
        if list(value) != [a for a in AXIS_NAMES if a in value]:
            fail("", f"expected axes in the order x, y, z, got {list(value)}")
        return value

    @model_validator(mode="after")
    def _cross_checks(self, info: ValidationInfo) -> "Scenario":
        from .checks import settle  # the cross-table checks, in their own module

        settle(self, (info.context or {}).get("default_name", "scenario"))
        return self

    # ------------------------------------------------------------ derived ---

    @property
    def source(self) -> str:
        """The file name used in messages (``paper-case2-dobc.toml``)."""
        return self._source

    @property
    def source_bytes(self) -> bytes:
        """The exact bytes of the file (a copy made by :meth:`with_values` keeps its original's)."""
        return self._source_bytes

    @property
    def data(self) -> dict:
        """The file's data as parsed (TOML), with the changes of :meth:`with_values` applied."""
        return self._data

    @property
    def n_axes(self) -> int:
        return len(self.axes)

    def n_control_steps(self) -> int:
        """Number of hold intervals ``round(duration / control_period)``."""
        return int(round(self.duration / self.controller.control_period))

    @property
    def record_stride(self) -> int:
        """Control samples per stored sample (``recording.rate``; 1 = every sample)."""
        if self.recording.rate is None:
            return 1
        return int(round(1.0 / (self.recording.rate * self.controller.control_period)))

    @property
    def physics_substeps(self) -> int:
        """Physics steps per control period (``control_period / plant.timestep``, checked to be whole on MuJoCo)."""
        return max(1, int(round(self.controller.control_period / self.plant.timestep)))

    @property
    def observer_on(self) -> bool:
        """The observer runs (``observer.enabled``) and there is a disturbance model for it."""
        return bool(self.observer.enabled)

    def exosystem(self) -> Exosystem:
        """The exosystem (4) ``xi' = W xi``, ``d = C xi`` (:class:`~consensus_mj.model.exosystem.Exosystem`)."""
        from ..model.exosystem import Exosystem  # scipy, lazily

        assert self.disturbance.C is not None  # settled by checks.settle
        return Exosystem(self.disturbance.W, self.disturbance.C)

    def with_seed(self, seed: int) -> "Scenario":
        """A copy with ``seed`` set (the one key no other check depends on: no revalidation needed).

        Raises
        ------
        ScenarioError
            ``seed`` is not an integer in [0, 2^63 - 1].
        """
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= 2**63 - 1:
            from .scenario import ScenarioError

            raise ScenarioError(f"{self.source}: seed: expected an integer in [0, 2^63 - 1], got {seed!r}",
                                where=self.source, key="seed")
        copy = self.model_copy(update={"seed": seed})
        copy._data = {**self._data, "seed": seed}  # nested tables are shared: with_values deep-copies before it edits
        return copy

    def with_values(self, values: dict[str, Any], *, labels: dict[str, str] | None = None) -> "Scenario":
        """A copy with key paths set (``{"controller.gamma": 2.0, "seed": 3}``), validated like a file.

        ``labels`` names what the user typed for each key (``"--duration"``,
        ``"--set controller.gamma=0.5"``, a keyword of the Python API): an
        error about that key is reported under that name instead of the file's.

        Raises
        ------
        ScenarioError
            One line.
        """
        from .scenario import with_values  # the reader, one module up

        return with_values(self, values, labels=labels or {})


def scenario_json_schema() -> dict:
    """The JSON Schema of the scenario file format (draft 2020-12).

    Usable by editors' TOML plug-ins (Taplo / Even Better TOML: a
    ``#:schema ./scenario.schema.json`` first line or a ``[[schema]]``
    association in ``.taplo.toml``) for completion, hovers and checks.
    """
    schema = Scenario.model_json_schema(mode="validation")
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}
