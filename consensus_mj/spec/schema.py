"""The scenario file format as pydantic v2 models, one per TOML table.

The models mirror the file: :class:`ScenarioFile` is the top level, its
fields are the tables ``controller``, ``topology`` (with ``graphs`` and
``generate``), ``disturbance``, ``observer``, ``plant``, ``metrics``,
``recording``, ``regression``, ``initial`` and ``reference.<axis>``. Every
table forbids unknown keys, every scalar is strict (no string to number
coercion, a boolean is not a number, an integer is required where the
format counts things), every number is finite and within a stated range
(see each field's description), and the checks that relate tables to each
other (shapes against ``W``, agents in range, switching rules, timing,
memory) are model validators of :class:`ScenarioFile`.

Validators raise :class:`pydantic_core.PydanticCustomError` of type
``"scenario"`` whose context holds the one-line ``message`` and the key
path ``sub`` below the error's location; :func:`translate` turns the first
error of a :class:`pydantic.ValidationError` into the project's one-line
``"{file}: {key path}: {expected}, got {found}"`` form.

Nothing here imports scipy: the observability and pole-placement checks
import :mod:`consensus_mj.model.analysis` when they run.
"""

from __future__ import annotations

import math
import os
import re
import stat
from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Union

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    PlainValidator,
    PrivateAttr,
    Tag,
    ValidationError,
    ValidationInfo,
    WithJsonSchema,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

__all__ = [
    "ScenarioFile",
    "scenario_json_schema",
    "translate",
    "describe",
    "one_line",
    "AXIS_NAMES",
    "MAX_AGENTS",
    "MAX_RECORD_BYTES",
    "MAX_FILE_BYTES",
    "PLANT_KINDS",
    "ROBOT_MODELS",
    "WIND_TARGETS",
]

AXIS_NAMES = ("x", "y", "z")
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
PLANT_KINDS = ("ideal", "mujoco")
ROBOT_MODELS = ("point_mass", "planar", "diff_drive")
WIND_TARGETS = ("xfrc_applied", "qfrc_applied")

BIG = 1e6  # bound on positions, offsets, amplitudes, gains, matrix entries
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$"
GRAPH_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
MAX_DESCRIPTION = 10_000
_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f\u2028\u2029]")


# ------------------------------------------------------------ messages ---


def fail(sub: str, message: str) -> None:
    """Raise a validation error ``message`` at ``sub`` below the current location."""
    raise PydanticCustomError("scenario", "{message}", {"message": message, "sub": sub})


def one_line(text: str) -> str:
    """``text`` with every control or line-separator character escaped."""
    return _CONTROL.sub(lambda m: repr(m.group())[1:-1], text.replace("\n", "\\n").replace("\t", "\\t"))


def fmt(value: float) -> str:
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
    return type(value).__name__


def _got(value: Any) -> str:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return str(value)
    return describe(value)


def _key_path(loc: tuple) -> str:
    parts = []
    for item in loc:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        elif isinstance(item, str) and item.startswith("<"):
            continue  # a union tag, not a key
        else:
            parts.append(f".{item}")
    return "".join(parts)


def translate(error: ValidationError, source: str) -> str:
    """The first error of ``error`` as ``"{source}: {key path}: {message}"``."""
    first = error.errors(include_url=False)[0]
    kind, ctx, value = first["type"], first.get("ctx") or {}, first.get("input")
    path = _key_path(tuple(first["loc"]))
    number = "an integer" if kind.startswith("int") else "a number"
    if kind == "scenario":
        path += str(ctx.get("sub", ""))
        message = str(ctx.get("message", ""))
    elif kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op, limit = {"greater_than": (">", "gt"), "greater_than_equal": (">=", "ge"),
                     "less_than": ("<", "lt"), "less_than_equal": ("<=", "le")}[kind]
        bound = ctx.get(limit)
        number = "an integer" if isinstance(bound, int) and not isinstance(bound, bool) else "a number"
        message = f"expected {number} {op} {fmt(bound)}, got {_got(value)}"
    elif kind == "float_type":
        message = f"expected a number, got {describe(value)}"
    elif kind in ("int_type", "int_from_float"):
        message = f"expected an integer, got {describe(value)}"
    elif kind == "bool_type":
        message = f"expected true or false, got {describe(value)}"
    elif kind == "string_type":
        message = f"expected a string, got {describe(value)}"
    elif kind in ("list_type", "tuple_type"):
        message = f"expected an array, got {describe(value)}"
    elif kind in ("model_type", "dict_type", "model_attributes_type"):
        message = f"expected a table, got {describe(value)}"
    elif kind == "finite_number":
        message = f"expected a finite number, got {value}"
    elif kind == "too_long":
        message = f"expected at most {ctx.get('max_length')} entries, got {ctx.get('actual_length')}"
    elif kind == "too_short":
        message = f"expected at least {ctx.get('min_length')} entries, got {ctx.get('actual_length')}"
    elif kind == "string_too_long":
        message = f"expected at most {ctx.get('max_length')} characters, got {len(value) if isinstance(value, str) else '?'}"
    elif kind == "string_too_short":
        message = f"expected at least {ctx.get('min_length')} characters, got {describe(value)}"
    elif kind == "string_pattern_mismatch":
        message = f"expected a name matching {ctx.get('pattern')}, got {describe(value)}"
    elif kind == "literal_error":
        message = f"expected one of {ctx.get('expected')}, got {describe(value)}"
    elif kind == "missing":
        message = "missing"
    elif kind == "extra_forbidden":
        message = "unknown key"
    else:
        message = f"{first.get('msg', 'invalid value')}, got {describe(value)}"
    return one_line(f"{source}: {path.lstrip('.') or '(top level)'}: {message}")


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


def _to_array(value: Any, ranks: tuple[int, ...], bound: float) -> np.ndarray:
    """A finite numeric array of one of ``ranks``, entries within ``+-bound``."""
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
    return np.array(value, dtype=float).reshape(shape)


def NumericArray(*ranks: int, bound: float = BIG, description: str = "") -> Any:
    """A finite numeric array of one of ``ranks`` (validated to an ndarray)."""
    schema = _array_schema(ranks, bound)
    if description:
        schema = {**schema, "description": description}
    return Annotated[Any, PlainValidator(lambda v: _to_array(v, ranks, bound)), WithJsonSchema(schema)]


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
    if not isinstance(value, list) or len(value) not in (2, 3):
        fail("", f"expected [receiver, sender] or [receiver, sender, weight], got {describe(value)}")
    for i in (0, 1):
        if isinstance(value[i], bool) or not isinstance(value[i], int):
            fail(f"[{i}]", f"expected an agent number (an integer from 1), got {describe(value[i])}")
    return value[0], value[1], _weight(value[2], "[2]") if len(value) == 3 else 1.0


def _pin(value: Any) -> tuple[int, float]:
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
    WithJsonSchema({
        "anyOf": [_AGENT_SCHEMA, {"type": "array", "minItems": 2, "maxItems": 2, "prefixItems": [_AGENT_SCHEMA, _WEIGHT_SCHEMA]}],
        "description": "a pinned agent (from 1), or [agent, gain] with b_i = gain in (0, 1e6] (default 1)",
    }),
]


def _is_table(value: Any) -> str:
    return "<table>" if isinstance(value, dict) else "<value>"


def _either(table: Any, value: Any) -> Any:
    """A table model for TOML tables, ``value`` for anything else."""
    return Annotated[Union[Annotated[table, Tag("<table>")], Annotated[value, Tag("<value>")]], Discriminator(_is_table)]


# ------------------------------------------------------------- tables ---


class _Table(BaseModel):
    """A TOML table: unknown keys and missing required keys are one-line errors."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, validate_default=False)

    @model_validator(mode="before")
    @classmethod
    def _keys(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            fail("", f"expected a table, got {describe(data)}")
        fields = cls.model_fields
        for key in data:
            if key not in fields:
                fail(f".{key}", f"unknown key (expected one of: {', '.join(fields)})")
        for name, info in fields.items():
            if info.is_required() and name not in data:
                extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
                expect = extra.get("expect") or {float: "a number", int: "an integer", str: "a string"}.get(info.annotation, "a value")
                fail(f".{name}", f"missing (expected {expect})")
        return data


class UniformTable(_Table):
    """``{ uniform = [low, high] }``: a value drawn uniformly at realization."""

    model_config = ConfigDict(title="uniform")
    uniform: list[Value] = Field(
        min_length=2, max_length=2, description="[low, high] with low <= high, each within +-1e6",
        json_schema_extra={"expect": "[low, high]"},
    )

    @model_validator(mode="after")
    def _ordered(self) -> "UniformTable":
        if not self.uniform[0] <= self.uniform[1]:
            fail(".uniform", f"expected [low, high] with low <= high, got {self.uniform}")
        return self


NumberOrUniform = _either(UniformTable, Value)


class Initial(_Table):
    """``[initial]``: initial positions of the agents."""

    model_config = ConfigDict(title="initial")
    positions: Optional[_either(UniformTable, NumericArray(2, description="(agents, axes) positions [m], within +-1e6"))] = Field(
        None, description="x_i(0) [m]: an (agents, axes) array, or { uniform = [low, high] } per entry "
                          "(default uniform [0, 5])")


class Sine(_Table):
    """One term ``amplitude * sin(frequency * t + phase)`` of a reference axis."""

    model_config = ConfigDict(title="sine")
    amplitude: Value = Field(description="amplitude [m], within +-1e6")
    frequency: float = Field(ge=0.0, le=1e4, description="angular frequency [rad/s] in [0, 1e4]")
    phase: Value = Field(0.0, description="phase [rad], within +-1e6")


class AxisReference(_Table):
    """``[reference.<axis>]``: ``x0 = offset + velocity t + sum of sines``."""

    model_config = ConfigDict(title="reference axis")
    offset: NumberOrUniform = Field(0.0, description="x0(0) [m] within +-1e6, or { uniform = [low, high] }")
    velocity: Value = Field(0.0, description="drift [m/s], within +-1e6")
    sines: list[Sine] = Field(default_factory=list, max_length=MAX_SINES,
                              description=f"at most {MAX_SINES} sine terms")


class Reference(_Table):
    """``[reference]``: one table per axis."""

    model_config = ConfigDict(title="reference")
    x: AxisReference | None = None
    y: AxisReference | None = None
    z: AxisReference | None = None


GraphName = Annotated[str, Field(pattern=GRAPH_NAME_PATTERN, max_length=64)]


class Graph(_Table):
    """``[[topology.graphs]]``: one explicit topology mode."""

    model_config = ConfigDict(title="graph")
    name: GraphName | None = Field(None, description="mode name: letters, digits, '.', '_', '-', at most 64 "
                                                     "characters (default g1, g2, ...)")
    edges: list[Edge] = Field(max_length=MAX_EDGES, description="edges [receiver, sender] or [receiver, sender, weight]",
                              json_schema_extra={"expect": "an array of [receiver, sender] or [receiver, sender, weight]"})
    pinned: list[Pin] = Field(min_length=1, max_length=MAX_AGENTS, description="pinned agents, or [agent, gain] pairs",
                              json_schema_extra={"expect": "an array of agents, or of [agent, gain]"})


class Generate(_Table):
    """``[topology.generate]``: random graphs, each with a spanning tree."""

    model_config = ConfigDict(title="generate")
    modes: int = Field(1, ge=1, le=MAX_MODES, description=f"number of random modes in [1, {MAX_MODES}]")
    extra_edges: int | None = Field(None, ge=0, le=MAX_EDGES,
                                    description="random edges beyond the spanning tree, at most agents (agents - 1) "
                                                "(default: agents)")
    pin_gain: Gain = Field(1.0, description="gain b_i of the pinned agents in (0, 1e6]")
    pinned: int = Field(1, ge=1, le=MAX_AGENTS, description="pinned agents per mode in [1, agents]")


class Topology(_Table):
    """``[topology]``: the modes and the switching rule."""

    model_config = ConfigDict(title="topology")
    graphs: list[Graph] | None = Field(None, min_length=1, max_length=MAX_MODES,
                                       description=f"explicit modes (at most {MAX_MODES}); one of graphs or generate")
    generate: Generate | None = Field(None, description="random modes; one of graphs or generate")
    period: float | None = Field(None, gt=0.0, le=1e6, description="cycle the modes every period [s], in "
                                 "[control_period, 1e6], at most 1e6 switches per run")
    switch_times: list[Annotated[float, Field(gt=0.0, le=1e6)]] | None = Field(
        None, max_length=MAX_SWITCHES, description="strictly increasing switching instants [s] in (0, duration)")
    sequence: list[GraphName] | None = Field(None, max_length=MAX_SWITCHES + 1,
                                             description="mode names, one more than switch_times")


class Controller(_Table):
    """``[controller]``: the DOBC law."""

    model_config = ConfigDict(title="controller")
    gamma: Gain = Field(description="coupling gain gamma of law (7), in (0, 1e6]")
    control_period: float = Field(0.01, gt=0.0, le=1.0, json_schema_extra={"minimum": 1e-5},
                                  description="hold interval h [s] in [1e-5, 1]")
    intersample: Literal["hold", "model"] = Field(
        "model", description="what law (26) holds over each interval: 'hold' its value at the sample (plain ZOH), "
        "or 'model' (default): its interval mean predicted from the controller's own models of u0 and W "
        "(docs/theory.md; within 1.05x of continuous time at h = 10 ms, against 1.5x for 'hold')")

    @field_validator("control_period")
    @classmethod
    def _period_floor(cls, value: float) -> float:
        if value < 1e-5:
            fail("", f"expected a number >= 1e-5, got {value}")
        return value


class XiPerAxis(_Table):
    """``[disturbance.xi0]`` as a table: one array per axis."""

    model_config = ConfigDict(title="xi0 per axis")
    x: NumericArray(1, 2, description="(m,) or (agents, m), within +-1e6") = None
    y: NumericArray(1, 2, description="(m,) or (agents, m), within +-1e6") = None
    z: NumericArray(1, 2, description="(m,) or (agents, m), within +-1e6") = None


class Disturbance(_Table):
    """``[disturbance]``: the exosystem (4) ``xi' = W xi``, ``d = C xi``."""

    model_config = ConfigDict(title="disturbance")
    enabled: bool = Field(True, description="false: d = 0")
    W: NumericArray(2, description=f"(m, m) exosystem matrix, m <= {MAX_ORDER}, entries within +-1e6 [1/s]") = None
    C: NumericArray(1, description="(m,) output row, entries within +-1e6 (default [1, 0, ...])") = None
    xi0: Optional[_either(XiPerAxis, NumericArray(1, 3, description="(m,) or (agents, axes, m), within +-1e6"))] = Field(
        None, description="initial exosystem state xi_i(0): (m,), (agents, axes, m) or a table per axis")


class Observer(_Table):
    """``[observer]``: the disturbance observer (21)."""

    model_config = ConfigDict(title="observer")
    enabled: bool = Field(True, description="false: law (7), d_hat = 0")
    K: NumericArray(1, description="(m,) observer gain, entries within +-1e6; one of K or poles") = None
    poles: NumericArray(1, 2, description="m poles of W + K C: numbers or [re, im] pairs, within +-1e6") = None


class Plant(_Table):
    """``[plant]``: how the team is simulated."""

    model_config = ConfigDict(title="plant")
    kind: Literal["ideal", "mujoco"] = Field("ideal", description="'ideal' (exact model (3)) or 'mujoco'")
    robot: str = Field("point_mass", max_length=4096,
                       description="'point_mass', 'planar', 'diff_drive' (wheeled, docs/diff_drive.md) or a path to an "
                                   "MJCF robot file (.xml, at most 16 MiB), relative to the scenario file")
    kv: Gain = Field(200.0, description="velocity-servo gain [N s/m] in (0, 1e6]")
    mass: Gain = Field(1.0, description="robot mass [kg] in (0, 1e6]")
    timestep: float = Field(0.002, gt=0.0, le=0.1, json_schema_extra={"minimum": 1e-6},
                            description="physics timestep [s] in [1e-6, 0.1]; control_period must be a multiple")
    contacts: bool = Field(False, description="robot-robot contacts")
    wind: Literal["xfrc_applied", "qfrc_applied"] = Field("xfrc_applied", description="where the wind force goes")
    # Differential drive only (robot = "diff_drive"; ignored by the other robots).
    handle_offset: float = Field(0.08, gt=0.0, le=1.0,
                                 description="diff_drive: distance [m] in (0, 1] of the controlled handle point ahead "
                                             "of the axle (default 0.08 = half the track)")
    wheel_kv: float = Field(0.0033, gt=0.0, le=1.0,
                            description="diff_drive: wheel velocity-servo gain [N m s/rad] in (0, 1] "
                                        "(torque = wheel_kv (w_target - w))")
    friction: float = Field(1.0, gt=0.0, le=5.0,
                            description="diff_drive: tyre sliding-friction coefficient [-] in (0, 5]")

    @field_validator("timestep")
    @classmethod
    def _timestep_floor(cls, value: float) -> float:
        if value < 1e-6:
            fail("", f"expected a timestep in [1e-6, 0.1] s, got {value}")
        return value

    @model_validator(mode="after")
    def _robot_file(self, info: ValidationInfo) -> "Plant":
        robot = self.robot
        if robot in ROBOT_MODELS:
            return self
        if _CONTROL.search(robot) or "\x00" in robot:
            fail(".robot", f"expected a file path without control characters, got {describe(robot)}")
        if not robot.endswith(".xml"):
            fail(".robot", f"expected {', '.join(ROBOT_MODELS)} or a path to an MJCF robot file (.xml), got {describe(robot)}")
        base = (info.context or {}).get("base_dir")
        path = Path(robot) if base is None else Path(base) / robot
        try:
            mode = os.stat(path).st_mode
        except (OSError, ValueError):
            fail(".robot", f"model file {robot!r} does not exist (looked in {path.parent})")
        if not stat.S_ISREG(mode):
            fail(".robot", f"model file {robot!r} is not a regular file")
        size = os.stat(path).st_size
        if size > MAX_FILE_BYTES:
            fail(".robot", f"model file {robot!r} is {size} bytes, more than {MAX_FILE_BYTES // 2**20} MiB")
        self.robot = str(path.resolve())
        return self


class Metrics(_Table):
    """``[metrics]``."""

    model_config = ConfigDict(title="metrics")
    settling_tolerance: float = Field(0.05, gt=0.0, le=1e9, description="settling band [m] in (0, 1e9]")
    divergence_limit: float = Field(1e3, gt=0.0, le=1e9, description="|x_i - x0| [m] in (0, 1e9] that stops a run")


class Recording(_Table):
    """``[recording]``."""

    model_config = ConfigDict(title="recording")
    rate: float | None = Field(None, gt=0.0, le=1e5, description="stored samples per second [Hz]: the control rate "
                               "divided by a whole number (default: the control rate)")


class Regression(_Table):
    """``[regression]``: bounds for ``consensus-mj check``."""

    model_config = ConfigDict(title="regression")
    max_rms_after_transient: float | None = Field(None, gt=0.0, le=1e9, description="[m], in (0, 1e9]")
    max_settling_time: float | None = Field(None, gt=0.0, le=1e9, description="[s], in (0, 1e9]")
    max_disturbance_rms: float | None = Field(None, gt=0.0, le=1e9, description="[m/s], in (0, 1e9]")
    min_dobc_improvement: float | None = Field(None, gt=0.0, le=1e9, description="ratio, in (0, 1e9]")
    max_p95_rms_after_transient: float | None = Field(
        None, gt=0.0, le=1e9, description="[m], in (0, 1e9]: 95th percentile of rms_after_transient over the [sweep] runs")
    max_failed_runs: int | None = Field(None, ge=0, le=10_000_000,
                                        description="runs of the [sweep] whose status is not ok, in [0, 1e7]")


SEEDS_PATTERN = r"^\s*\d+(\s*-\s*\d+)?(\s*,\s*\d+(\s*-\s*\d+)?)*\s*$"
SweepValue = Union[bool, int, float, str]


class Sweep(_Table):
    """``[sweep]``: the Monte-Carlo sweep ``consensus-mj check`` runs for the sweep bounds of ``[regression]``."""

    model_config = ConfigDict(title="sweep")
    seeds: str = Field(pattern=SEEDS_PATTERN, max_length=10_000,
                       description="seeds as in --seeds: '1-64', '1,5,9' or '3'",
                       json_schema_extra={"expect": "a string such as '1-64'"})
    set: dict[str, list[SweepValue]] = Field(
        default_factory=dict, max_length=16,
        description="key path of the file format -> values, as --set KEY=V1,V2 (e.g. { \"controller.gamma\" = [1.0, 2.0] })")

    @field_validator("set")
    @classmethod
    def _set_values(cls, value: dict) -> dict:
        for key, values in value.items():
            if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*|\[\d+\])*", key):
                fail(f".{key}", "expected a dotted key path such as controller.gamma")
            if not 1 <= len(values) <= 10_000:
                fail(f".{key}", f"expected 1 to 10000 values, got {len(values)}")
            for v in values:
                if isinstance(v, float) and not math.isfinite(v):
                    fail(f".{key}", f"expected finite values, got {v}")
        return value


class ScenarioFile(_Table):
    """A consensus_mj scenario file (TOML). Units are SI: m, s, rad, m/s."""

    model_config = ConfigDict(title="consensus_mj scenario")
    name: str | None = Field(None, pattern=NAME_PATTERN, max_length=100,
                             description="run name (output directory): letters, digits, '.', '_', '-', at most 100 "
                                         "characters, starting with a letter or digit (default: the file stem)")
    description: str = Field("", max_length=MAX_DESCRIPTION,
                             description=f"free text, at most {MAX_DESCRIPTION} characters, no control characters "
                                         "other than newline and tab")
    seed: int = Field(0, ge=0, le=2**63 - 1, description="seeds the one numpy.random.Generator, in [0, 2^63 - 1]")
    duration: float = Field(60.0, gt=0.0, le=1e6,
                            description="run length [s] in (0, 1e6], a whole number of control periods")
    transient: float | None = Field(None, ge=0.0, le=1e6,
                                    description="start of the evaluation window [s] in [0, duration) (default duration / 2)")
    agents: int = Field(ge=1, le=MAX_AGENTS, description=f"team size n in [1, {MAX_AGENTS}]")
    axes: list[Literal["x", "y", "z"]] = Field(["x", "y"], min_length=1, max_length=3,
                                               description="distinct axes in the order x, y, z")
    initial: Initial = Field(default_factory=Initial)
    reference: Reference = Field(default_factory=Reference)
    topology: Topology
    controller: Controller
    disturbance: Disturbance = Field(default_factory=Disturbance)
    observer: Observer = Field(default_factory=Observer)
    plant: Plant = Field(default_factory=Plant)
    metrics: Metrics = Field(default_factory=Metrics)
    recording: Recording = Field(default_factory=Recording)
    regression: Regression = Field(default_factory=Regression)
    sweep: Sweep | None = Field(None, description="the sweep checked by the sweep bounds of [regression]")

    @model_validator(mode="before")
    @classmethod
    def _fill_required_tables(cls, data: Any) -> Any:
        # A missing [controller] or [topology] is reported at its first missing key.
        if isinstance(data, dict):
            data = {"topology": {}, "controller": {}, **data}
        return data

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
    def _axes_order(cls, value: list[str]) -> list[str]:
        if len(set(value)) != len(value):
            fail("", f"expected distinct axis names from x, y, z, got {value}")
        if value != [a for a in AXIS_NAMES if a in value]:
            fail("", f"expected axes in the order x, y, z, got {value}")
        return value

    _derived: dict = PrivateAttr(default_factory=dict)

    @model_validator(mode="after")
    def _cross_checks(self) -> "ScenarioFile":
        self._derived = _check(self)
        return self

    @property
    def derived(self) -> dict:
        """Arrays and values computed by the cross-table checks (W, C, xi0, K, graphs, ...)."""
        return self._derived


# ---------------------------------------------------------- cross checks ---


def _check(s: ScenarioFile) -> dict:
    """The checks that relate tables; returns what the runtime scenario needs."""
    n, axes = s.agents, tuple(s.axes)
    A = len(axes)
    out: dict = {}

    positions = s.initial.positions
    if isinstance(positions, np.ndarray) and positions.shape != (n, A):
        fail("initial.positions", f"expected shape ({n}, {A}) (agents, axes), got {positions.shape}")

    for axis in AXIS_NAMES:
        if getattr(s.reference, axis) is not None and axis not in axes:
            fail(f"reference.{axis}", f"unknown key (expected one of: {', '.join(axes)})")

    duration = s.duration
    h = s.controller.control_period
    out["transient"] = duration / 2.0 if s.transient is None else s.transient
    _check_topology(s, n, duration, h, out)
    _check_disturbance(s, n, axes, out)
    _check_observer(s, out)
    _check_timing(s, n, A, out)
    return out


def _check_topology(s: ScenarioFile, n: int, duration: float, h: float, out: dict) -> None:
    topo = s.topology
    if (topo.graphs is None) == (topo.generate is None):
        fail("topology", "expected exactly one of 'graphs' (explicit) or 'generate' (random)")
    if topo.graphs is not None:
        graphs = []
        for g, graph in enumerate(topo.graphs):
            where = f"topology.graphs[{g}]"
            if len(graph.edges) > n * (n - 1):
                fail(f"{where}.edges", f"expected at most agents (agents - 1) = {n * (n - 1)} edges, got {len(graph.edges)}")
            edges, seen = [], set()
            for e, (receiver, sender, weight) in enumerate(graph.edges):
                key = f"{where}.edges[{e}]"
                for agent in (receiver, sender):
                    if not 1 <= agent <= n:
                        fail(key, f"agent {agent} does not exist (agents are 1..{n})")
                if receiver == sender:
                    fail(key, f"self-loop on agent {receiver} (a_ii must be 0)")
                if (receiver, sender) in seen:
                    fail(key, f"duplicate edge [{receiver}, {sender}]")
                seen.add((receiver, sender))
                edges.append((receiver - 1, sender - 1, weight))
            pins, pinned = [], set()
            for p, (agent, gain) in enumerate(graph.pinned):
                key = f"{where}.pinned[{p}]"
                if not 1 <= agent <= n:
                    fail(key, f"agent {agent} does not exist (agents are 1..{n})")
                if agent in pinned:
                    fail(key, f"agent {agent} is pinned twice")
                pinned.add(agent)
                pins.append((agent - 1, gain))
            graphs.append((graph.name or f"g{g + 1}", tuple(edges), tuple(pins)))
        names = [name for name, _, _ in graphs]
        for g, name in enumerate(names):
            if names.index(name) != g:
                fail(f"topology.graphs[{g}].name", f"duplicate graph name {name!r}")
        out["graphs"] = tuple(graphs)
        out["generated"] = None
    else:
        gen = topo.generate
        extra = n if gen.extra_edges is None else gen.extra_edges
        if extra > n * (n - 1):
            fail("topology.generate.extra_edges", f"expected at most agents (agents - 1) = {n * (n - 1)}, got {extra}")
        if gen.pinned > n:
            fail("topology.generate.pinned", f"expected at most {n} pinned agents (agents = {n}), got {gen.pinned}")
        names = [f"g{i + 1}" for i in range(gen.modes)]
        out["graphs"] = ()
        out["generated"] = (gen.modes, extra, gen.pin_gain, gen.pinned)

    period = topo.period
    times: tuple[float, ...] = ()
    sequence: tuple[str, ...] = ()
    if period is not None:
        if period < h:
            fail("topology.period", f"expected a period >= controller.control_period = {fmt(h)} s, got {period} s")
        if duration / period > MAX_SWITCHES:
            fail("topology.period", f"expected at most {MAX_SWITCHES} switches in the run (duration / period), "
                                    f"got {duration / period:.3g}")
    if topo.switch_times is not None or topo.sequence is not None:
        if period is not None:
            fail("topology.period", "give either 'period' or 'switch_times' with 'sequence', not both")
        if topo.switch_times is None or topo.sequence is None:
            fail("topology", "'switch_times' and 'sequence' go together")
        raw = topo.switch_times
        for j in range(1, len(raw)):
            if not raw[j] > raw[j - 1]:
                fail(f"topology.switch_times[{j}]", "expected strictly increasing times > 0 s")
        # Times beyond the duration are allowed (never reached): a shortened
        # run (--duration) of a scenario stays valid. They are bounded (1e6 s).
        if len(topo.sequence) != len(raw) + 1:
            fail("topology.sequence", f"expected {len(raw) + 1} graph names (one more than switch_times), "
                                      f"got {len(topo.sequence)}")
        for j, name in enumerate(topo.sequence):
            if name not in names:
                shown = ", ".join(names[:10]) + (" ..." if len(names) > 10 else "")
                fail(f"topology.sequence[{j}]", f"no graph named {name!r} (graphs: {shown})")
        times, sequence = tuple(float(t) for t in raw), tuple(topo.sequence)
    elif period is None and len(names) > 1:
        fail("topology", f"{len(names)} graphs need a switching rule: 'period' or 'switch_times' with 'sequence'")
    out["switch_period"], out["switch_times"], out["switch_sequence"] = period, times, sequence


def _check_disturbance(s: ScenarioFile, n: int, axes: tuple[str, ...], out: dict) -> None:
    dist = s.disturbance
    W = dist.W if dist.W is not None else np.array([[0.0, 2.0], [-2.0, 0.0]])
    if W.ndim != 2 or W.shape[0] != W.shape[1] or W.shape[0] == 0:
        fail("disturbance.W", f"expected a square (m, m) matrix, got shape {W.shape}")
    m = W.shape[0]
    if m > MAX_ORDER:
        fail("disturbance.W", f"expected an exosystem order m <= {MAX_ORDER}, got {m}")
    C = dist.C if dist.C is not None else np.eye(m)[0]
    if C.shape != (m,):
        fail("disturbance.C", f"expected {m} entries to match W ({m}x{m}), got {C.shape[0]}")
    A = len(axes)
    xi0 = np.zeros((n, A, m))
    value = dist.xi0
    if isinstance(value, XiPerAxis):
        for axis in AXIS_NAMES:
            arr = getattr(value, axis)
            if arr is None:
                continue
            if axis not in axes:
                fail(f"disturbance.xi0.{axis}", f"unknown key (expected one of: {', '.join(axes)})")
            if arr.shape not in ((m,), (n, m)):
                fail(f"disturbance.xi0.{axis}", f"expected shape ({m},) or ({n}, {m}), got {arr.shape}")
            xi0[:, axes.index(axis), :] = arr
    elif value is not None:
        if value.shape not in ((m,), (n, A, m)):
            fail("disturbance.xi0", f"expected shape ({m},) or ({n}, {A}, {m}) (agents, axes, m), got {value.shape}")
        xi0[...] = value
    elif dist.enabled:
        fail("disturbance.xi0", "missing (expected the exosystem's initial state; or set enabled = false)")
    if not dist.enabled:
        xi0 = np.zeros_like(xi0)
    out["W"], out["C"], out["xi0"], out["disturbance"] = W, C, xi0, dist.enabled


def _check_observer(s: ScenarioFile, out: dict) -> None:
    obs = s.observer
    W, C = out["W"], out["C"]
    m = W.shape[0]
    if obs.K is not None and obs.poles is not None:
        fail("observer.poles", "give either K or poles, not both")
    poles = None
    if obs.poles is not None or obs.enabled:
        from ..model import analysis  # scipy: only when a check needs it
    if obs.poles is not None:
        raw = obs.poles
        if raw.ndim == 2:
            if raw.shape[1] != 2:
                fail("observer.poles", f"expected {m} numbers or [re, im] pairs, got shape {raw.shape}")
            poles = raw[:, 0] + 1j * raw[:, 1]
        else:
            poles = raw.astype(complex)
        if poles.shape != (m,):
            fail("observer.poles", f"expected {m} poles to match W, got {poles.shape[0]}")
        if not analysis.is_observable(W, C):
            fail("observer.poles", "(W, C) is not observable, poles cannot be placed")
        if len(set(np.round(poles, 12))) != m:
            fail("observer.poles", "expected distinct poles (C has one output)")
        if not np.allclose(np.sort_complex(poles), np.sort_complex(poles.conj())):
            fail("observer.poles", "expected poles closed under complex conjugation")
        try:
            K = np.asarray(analysis.place_observer(W, C, poles), dtype=float)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as error:
            fail("observer.poles", f"pole placement failed ({' '.join(str(error).split())})")
        if not np.all(np.isfinite(K)):
            fail("observer.poles", "pole placement failed (the gain is not finite)")
    elif obs.K is not None:
        K = obs.K
        if K.shape != (m,):
            fail("observer.K", f"expected {m} entries to match W ({m}x{m}), got {K.shape[0]}")
    elif obs.enabled:
        fail("observer.K", "missing (expected the observer gain K, or poles; or set enabled = false)")
    else:
        K = np.zeros(m)
    if obs.enabled and not analysis.is_observable(W, C):
        fail("disturbance.C", "(W, C) is not observable: the observer (21) cannot converge")
    out["observer"], out["K"], out["observer_poles"] = obs.enabled, K, poles


def _check_timing(s: ScenarioFile, n: int, A: int, out: dict) -> None:
    duration, h = s.duration, s.controller.control_period
    steps = duration / h
    if steps > MAX_SAMPLES * (1 + 1e-9):
        fail("controller.control_period", f"{steps:.4g} control steps (duration / control_period) is more than 5e7")
    if abs(steps - round(steps)) > 1e-6 * max(1.0, steps) or round(steps) < 1:
        fail("duration", f"expected a whole number of control periods ({fmt(h)} s), got {fmt(duration)} s")
    steps = round(steps)
    stride = 1
    rate = s.recording.rate
    if rate is not None:
        per_sample = rate * h  # stored samples per control sample
        ratio = 1.0 / per_sample
        if per_sample > 1 + 1e-9 or abs(ratio - round(ratio)) > 1e-6 * ratio:
            fail("recording.rate", f"expected the control rate {1 / h:g} Hz divided by a whole number, got {rate:g} Hz")
        stride = int(round(ratio))
    record_bytes = 5 * 8 * (steps // stride + 2) * n * A
    if record_bytes > MAX_RECORD_BYTES:
        fail("duration",
             f"the recorded arrays would take {record_bytes / 2**30:.1f} GiB (limit {MAX_RECORD_BYTES / 2**30:.0f} GiB): "
             "shorten the run, lower recording.rate or lengthen controller.control_period")
    if not out["transient"] < duration:
        fail("transient", f"expected a time in [0, duration = {fmt(duration)}) s, got {out['transient']}")
    plant = s.plant
    ratio = h / plant.timestep
    if plant.kind == "mujoco" and (abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1):
        fail("controller.control_period",
             f"expected an integer multiple of plant.timestep = {fmt(plant.timestep)} s, got {fmt(h)} s (ratio {ratio:.6g})")


# ---------------------------------------------------------------- schema ---


def scenario_json_schema() -> dict:
    """The JSON Schema of the scenario file format (draft 2020-12).

    Usable by editors' TOML plug-ins (Taplo / Even Better TOML: a
    ``#:schema ./scenario.schema.json`` first line or a ``[[schema]]``
    association in ``.taplo.toml``) for completion, hovers and checks.
    """
    schema = ScenarioFile.model_json_schema()
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}
