"""Scenario files (TOML) loaded into frozen dataclasses, and validated.

Every problem is reported as one :class:`ScenarioError` line naming the
file, the key path (arrays indexed from 0) and what was expected, e.g.
``paper.toml: topology.graphs[2].edges[3]: agent 7 does not exist (agents are 1..4)``.

Random elements (``{ uniform = [low, high] }`` values and generated graphs)
are drawn by :meth:`Scenario.realize` from one ``numpy.random.Generator``
seeded with the scenario's seed, in a fixed order (graphs, positions,
reference offsets), so a scenario and a seed fix every number of a run.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model import analysis
from ..model.exosystem import Exosystem
from ..resources import bundled_scenario, bundled_scenario_names

__all__ = [
    "ScenarioError",
    "Scenario",
    "PlantConfig",
    "load_scenario",
    "parse_scenario",
]

AXIS_NAMES = ("x", "y", "z")
MAX_AGENTS = 2000
# Recorded arrays (x, v, u, d, d_hat) above this are refused before a run.
MAX_RECORD_BYTES = 8 * 2**30
PLANT_KINDS = ("ideal", "mujoco")
ROBOT_MODELS = ("point_mass", "planar")
WIND_TARGETS = ("xfrc_applied", "qfrc_applied")


class ScenarioError(ValueError):
    """An invalid scenario: the message is one line, file and key first."""


# ---------------------------------------------------------------- helpers ---


class _Reader:
    """Typed access to one TOML table, with errors naming file and key path."""

    def __init__(self, source: str, table: Any, path: str, allowed: tuple[str, ...]) -> None:
        self.source = source
        self.path = path
        if not isinstance(table, dict):
            self.fail(path, f"expected a table, got {_kind(table)}")
        self.table = table
        for key in table:
            if key not in allowed:
                self.fail(self.key(key), f"unknown key (expected one of: {', '.join(allowed)})")

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def fail(self, key: str, message: str) -> None:
        raise ScenarioError(f"{self.source}: {key or '(top level)'}: {message}")

    def has(self, name: str) -> bool:
        return name in self.table

    def sub(self, name: str, allowed: tuple[str, ...]) -> "_Reader":
        return _Reader(self.source, self.table.get(name, {}), self.key(name), allowed)

    def number(
        self,
        name: str,
        default: float | None = None,
        *,
        positive: bool = False,
        nonnegative: bool = False,
        required: bool = False,
    ) -> float:
        if name not in self.table:
            if required or default is None:
                self.fail(self.key(name), "missing (expected a number)")
            return float(default)
        return _number(self, self.key(name), self.table[name], positive=positive, nonnegative=nonnegative)

    def integer(self, name: str, default: int | None = None, *, minimum: int | None = None) -> int:
        if name not in self.table:
            if default is None:
                self.fail(self.key(name), "missing (expected an integer)")
            return int(default)
        value = self.table[name]
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(self.key(name), f"expected an integer, got {_kind(value)}")
        if minimum is not None and value < minimum:
            self.fail(self.key(name), f"expected an integer >= {minimum}, got {value}")
        return int(value)

    def boolean(self, name: str, default: bool) -> bool:
        if name not in self.table:
            return default
        value = self.table[name]
        if not isinstance(value, bool):
            self.fail(self.key(name), f"expected true or false, got {_kind(value)}")
        return value

    def string(self, name: str, default: str | None = None, *, choices: tuple[str, ...] | None = None) -> str:
        if name not in self.table:
            if default is None:
                self.fail(self.key(name), "missing (expected a string)")
            return default
        value = self.table[name]
        if not isinstance(value, str):
            self.fail(self.key(name), f"expected a string, got {_kind(value)}")
        if choices is not None and value not in choices:
            self.fail(self.key(name), f"expected one of {', '.join(choices)}, got {value!r}")
        return value

    def array(self, name: str, *, ndim: int | tuple[int, ...], key: str | None = None, value: Any = None) -> np.ndarray:
        """A numeric array of the given rank(s); rejects ragged, bool, NaN and inf."""
        key = key or self.key(name)
        value = self.table[name] if value is None else value
        return _array(self, key, value, ndim)


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, (int, float)):
        return f"a number ({value})"
    if isinstance(value, str):
        return f"a string ({value!r})"
    if isinstance(value, list):
        return f"an array of {len(value)}"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__


def _number(reader: _Reader, key: str, value: Any, *, positive: bool = False, nonnegative: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        reader.fail(key, f"expected a number, got {_kind(value)}")
    value = float(value)
    if not math.isfinite(value):
        reader.fail(key, f"expected a finite number, got {value}")
    if positive and value <= 0:
        reader.fail(key, f"expected a number > 0, got {value}")
    if nonnegative and value < 0:
        reader.fail(key, f"expected a number >= 0, got {value}")
    return value


def _array(reader: _Reader, key: str, value: Any, ndim: int | tuple[int, ...]) -> np.ndarray:
    ranks = (ndim,) if isinstance(ndim, int) else ndim
    want = " or ".join(f"{r}-D" for r in ranks)

    def shape_of(v: Any, where: str) -> tuple[int, ...]:
        if isinstance(v, list):
            if not v:
                return (0,)
            shapes = [shape_of(item, f"{where}[{i}]") for i, item in enumerate(v)]
            if any(s != shapes[0] for s in shapes):
                reader.fail(where, f"expected a rectangular {want} numeric array, rows differ in length")
            return (len(v),) + shapes[0]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            reader.fail(where, f"expected a number, got {_kind(v)}")
        if not math.isfinite(float(v)):
            reader.fail(where, f"expected a finite number, got {v}")
        return ()

    if not isinstance(value, list):
        reader.fail(key, f"expected a {want} numeric array, got {_kind(value)}")
    shape = shape_of(value, key)
    if len(shape) not in ranks:
        reader.fail(key, f"expected a {want} numeric array, got a {len(shape)}-D one of shape {shape}")
    return np.array(value, dtype=float).reshape(shape)


@dataclass(frozen=True)
class Uniform:
    """A value drawn uniformly from ``[low, high]`` at realization."""

    low: float
    high: float


def _value_or_uniform(reader: _Reader, name: str, default: float) -> float | Uniform:
    if name not in reader.table:
        return float(default)
    value = reader.table[name]
    if isinstance(value, dict):
        return _uniform(reader, reader.key(name), value)
    return _number(reader, reader.key(name), value)


def _uniform(reader: _Reader, key: str, value: dict) -> Uniform:
    inner = _Reader(reader.source, value, key, ("uniform",))
    if "uniform" not in value:
        reader.fail(key, "expected a number or a table { uniform = [low, high] }")
    bounds = inner.array("uniform", ndim=1)
    if bounds.shape != (2,) or not bounds[0] <= bounds[1]:
        reader.fail(inner.key("uniform"), f"expected [low, high] with low <= high, got {value['uniform']}")
    return Uniform(float(bounds[0]), float(bounds[1]))


# ------------------------------------------------------------ dataclasses ---


@dataclass(frozen=True)
class PlantConfig:
    """How the team is simulated (``[plant]``).

    Attributes
    ----------
    kind : {"ideal", "mujoco"}
        ``ideal`` integrates the paper's model (3) exactly; ``mujoco`` steps
        MJCF robots.
    robot : str
        ``"point_mass"``, ``"planar"`` or the absolute path of an MJCF robot
        template (a body ``robot`` with joints ``robot_x``, ``robot_y``).
    kv : float
        Velocity-servo gain [N s/m].
    mass : float
        Robot mass [kg].
    timestep : float
        Physics timestep [s]; the control period must be a multiple.
    contacts : bool
        Robot-robot contacts (off: the paper has no collision avoidance).
    wind : {"xfrc_applied", "qfrc_applied"}
        Where the wind force goes: a world-frame force at each body's centre
        of mass (default), or the same force as generalized forces on the
        slide joints. For these robots (world-aligned slides, centre of mass
        on the yaw axis) the two are the same physics, ``qfrc = J^T f``;
        MuJoCo's handling of ``xfrc_applied`` costs about a third of a bare
        step for large teams, ``qfrc_applied`` almost nothing.
    """

    kind: str = "ideal"
    robot: str = "point_mass"
    kv: float = 200.0
    mass: float = 1.0
    timestep: float = 0.002
    contacts: bool = False
    wind: str = "xfrc_applied"


@dataclass(frozen=True)
class GraphSpec:
    """An explicit topology mode, agents 0-based."""

    name: str
    edges: tuple[tuple[int, int, float], ...]
    pinning: tuple[tuple[int, float], ...]


@dataclass(frozen=True)
class GeneratedTopology:
    """``[topology.generate]``: random graphs each with a spanning tree."""

    modes: int
    extra_edges: int
    pin_gain: float
    pinned: int = 1


@dataclass(frozen=True)
class Scenario:
    """A validated scenario file. See README.md for every key.

    Arrays that depend on the seed are drawn by :meth:`realize`.
    """

    name: str
    source: str
    description: str
    seed: int
    duration: float
    transient: float
    n_agents: int
    axes: tuple[str, ...]
    initial_positions: np.ndarray | Uniform
    reference_offsets: tuple[float | Uniform, ...]
    reference_velocities: tuple[float, ...]
    reference_sines: tuple[tuple[tuple[float, float, float], ...], ...]
    graphs: tuple[GraphSpec, ...]
    generated: GeneratedTopology | None
    switch_period: float | None
    switch_times: tuple[float, ...]
    switch_sequence: tuple[str, ...]
    gamma: float
    control_period: float
    disturbance: bool
    W: np.ndarray
    C: np.ndarray
    xi0: np.ndarray
    observer: bool
    K: np.ndarray
    observer_poles: np.ndarray | None
    plant: PlantConfig
    settling_tolerance: float
    divergence_limit: float
    regression: dict = field(default_factory=dict)
    recording_rate: float | None = None
    source_bytes: bytes = field(default=b"", repr=False, compare=False)

    @property
    def record_stride(self) -> int:
        """Control samples per stored sample (``recording.rate``; 1 = every sample)."""
        if self.recording_rate is None:
            return 1
        return int(round(1.0 / (self.recording_rate * self.control_period)))

    @property
    def n_axes(self) -> int:
        return len(self.axes)

    @property
    def exosystem(self) -> Exosystem:
        return Exosystem(self.W, self.C)

    def n_control_steps(self) -> int:
        """Number of hold intervals ``round(duration / control_period)``."""
        return int(round(self.duration / self.control_period))

    def replace(self, **changes: Any) -> "Scenario":
        """A copy with fields changed (``--seed``, ``--duration``, ``--no-dobc``)."""
        if "duration" in changes and "transient" not in changes:
            # Keep the evaluation window at the same fraction of the run.
            changes["transient"] = self.transient * changes["duration"] / self.duration
        new = dataclasses.replace(self, **changes)
        _check_timing(new)
        return new

    def realize(self) -> "Setup":
        """Draw the seeded values: see :func:`consensus_mj.spec.setup.realize`."""
        from .setup import realize  # same layer; setup builds on this module

        return realize(self)


# ---------------------------------------------------------------- loading ---


_TOP_KEYS = (
    "name",
    "description",
    "seed",
    "duration",
    "transient",
    "agents",
    "axes",
    "initial",
    "reference",
    "topology",
    "controller",
    "disturbance",
    "observer",
    "plant",
    "metrics",
    "recording",
    "regression",
)


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Load a scenario file, or a bundled scenario by name.

    Parameters
    ----------
    path_or_name : str or Path
        A path to a ``.toml`` file, or the stem of a file in ``scenarios/``.

    Raises
    ------
    ScenarioError
        Unreadable file, invalid TOML or any invalid key (one line).
    """
    path = Path(path_or_name)
    if not path.exists() and path.suffix == "" and len(path.parts) == 1:
        bundled = bundled_scenario(str(path_or_name))
        if bundled is None:
            names = bundled_scenario_names()
            raise ScenarioError(
                f"{path_or_name}: no such file and no bundled scenario of that name "
                f"(bundled: {', '.join(names)})"
            )
        path = bundled
    try:
        raw = path.read_bytes()
        text = raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as error:
        reason = error.strerror if isinstance(error, OSError) and error.strerror else str(error)
        raise ScenarioError(f"{path.name}: cannot read file ({reason})") from None
    scenario = parse_scenario(text, source=path.name, default_name=path.stem, base_dir=path.parent)
    return dataclasses.replace(scenario, source_bytes=raw)


def parse_scenario(
    text: str, *, source: str = "<string>", default_name: str = "scenario", base_dir: Path | None = None
) -> Scenario:
    """Parse and validate scenario TOML text; see :func:`load_scenario`.

    ``base_dir`` resolves relative paths in the file (``plant.robot``).
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{source}: invalid TOML ({' '.join(str(error).split())})") from None
    top = _Reader(source, data, "", _TOP_KEYS)

    name = top.string("name", default_name)
    n_agents = top.integer("agents", minimum=1)
    if n_agents > MAX_AGENTS:
        # The checks of Theorem 4 need eig(L + B), dense O(n^3): 2.4 s at n = 2000.
        top.fail("agents", f"expected at most {MAX_AGENTS} agents, got {n_agents}")
    axes = _axes(top)
    duration = top.number("duration", 60.0, positive=True)
    if duration > 1e6:
        top.fail("duration", f"expected at most 1e6 s, got {duration}")

    controller = top.sub("controller", ("gamma", "control_period"))
    gamma = controller.number("gamma", required=True, positive=True)
    control_period = controller.number("control_period", 0.01, positive=True)

    initial = top.sub("initial", ("positions",))
    initial_positions = _initial_positions(initial, n_agents, len(axes))

    offsets, velocities, sines = _reference(top, axes)
    graphs, generated, period, times, sequence = _topology(top, n_agents)
    W, C, xi0, disturbance = _disturbance(top, n_agents, axes)
    observer, K, poles = _observer(top, W, C)
    plant = _plant(top, base_dir)

    metrics = top.sub("metrics", ("settling_tolerance", "divergence_limit"))
    recording = top.sub("recording", ("rate",))
    scenario = Scenario(
        name=name,
        source=source,
        description=top.string("description", ""),
        seed=top.integer("seed", 0, minimum=0),
        duration=duration,
        transient=top.number("transient", duration / 2.0, nonnegative=True),
        n_agents=n_agents,
        axes=axes,
        initial_positions=initial_positions,
        reference_offsets=offsets,
        reference_velocities=velocities,
        reference_sines=sines,
        graphs=graphs,
        generated=generated,
        switch_period=period,
        switch_times=times,
        switch_sequence=sequence,
        gamma=gamma,
        control_period=control_period,
        disturbance=disturbance,
        W=W,
        C=C,
        xi0=xi0,
        observer=observer,
        K=K,
        observer_poles=poles,
        plant=plant,
        settling_tolerance=metrics.number("settling_tolerance", 0.05, positive=True),
        divergence_limit=metrics.number("divergence_limit", 1e3, positive=True),
        regression=_regression(top),
        recording_rate=recording.number("rate", positive=True) if recording.has("rate") else None,
    )
    _check_timing(scenario)
    return scenario


def _check_timing(s: Scenario) -> None:
    def fail(key: str, message: str) -> None:
        raise ScenarioError(f"{s.source}: {key}: {message}")

    steps = s.duration / s.control_period
    if abs(steps - round(steps)) > 1e-6 * max(1.0, steps) or round(steps) < 1:
        fail("duration", f"expected a whole number of control periods ({s.control_period} s), got {s.duration} s")
    if round(steps) > 50_000_000:
        fail("controller.control_period", f"{round(steps)} control steps is more than 5e7")
    if s.recording_rate is not None:
        per_sample = s.recording_rate * s.control_period  # stored samples per control sample
        stride = 1.0 / per_sample
        if per_sample > 1 + 1e-9 or abs(stride - round(stride)) > 1e-6 * stride:
            fail(
                "recording.rate",
                f"expected the control rate {1 / s.control_period:g} Hz divided by a whole number, got {s.recording_rate:g} Hz",
            )
    record_bytes = 5 * 8 * (round(steps) // s.record_stride + 2) * s.n_agents * s.n_axes
    if record_bytes > MAX_RECORD_BYTES:
        fail(
            "duration",
            f"the recorded arrays would take {record_bytes / 2**30:.1f} GiB (limit {MAX_RECORD_BYTES / 2**30:.0f} GiB): "
            "shorten the run, lower recording.rate or lengthen controller.control_period",
        )
    if not s.transient < s.duration:
        fail("transient", f"expected a time in [0, duration = {s.duration}) s, got {s.transient}")
    ratio = s.control_period / s.plant.timestep
    if s.plant.kind == "mujoco" and (abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1):
        fail(
            "controller.control_period",
            f"expected an integer multiple of plant.timestep = {s.plant.timestep} s, got {s.control_period} s "
            f"(ratio {ratio:.6g})",
        )


def _axes(top: _Reader) -> tuple[str, ...]:
    if not top.has("axes"):
        return ("x", "y")
    value = top.table["axes"]
    if not isinstance(value, list) or not value or not all(isinstance(a, str) for a in value):
        top.fail("axes", f"expected a non-empty array of axis names from x, y, z, got {_kind(value)}")
    if any(a not in AXIS_NAMES for a in value) or len(set(value)) != len(value):
        top.fail("axes", f"expected distinct axis names from x, y, z, got {value}")
    if list(value) != [a for a in AXIS_NAMES if a in value]:
        top.fail("axes", f"expected axes in the order x, y, z, got {value}")
    return tuple(value)


def _initial_positions(initial: _Reader, n_agents: int, n_axes: int) -> np.ndarray | Uniform:
    if not initial.has("positions"):
        return Uniform(0.0, 5.0)
    value = initial.table["positions"]
    key = initial.key("positions")
    if isinstance(value, dict):
        return _uniform(initial, key, value)
    positions = initial.array("positions", ndim=2)
    if positions.shape != (n_agents, n_axes):
        initial.fail(key, f"expected shape ({n_agents}, {n_axes}) (agents, axes), got {positions.shape}")
    return positions


def _reference(top: _Reader, axes: tuple[str, ...]):
    reference = top.sub("reference", axes)
    offsets, velocities, sines = [], [], []
    for axis in axes:
        table = reference.sub(axis, ("offset", "velocity", "sines"))
        offsets.append(_value_or_uniform(table, "offset", 0.0))
        velocities.append(table.number("velocity", 0.0))
        terms = []
        if table.has("sines"):
            raw = table.table["sines"]
            if not isinstance(raw, list):
                table.fail(table.key("sines"), f"expected an array of tables, got {_kind(raw)}")
            if len(raw) > 64:
                table.fail(table.key("sines"), f"expected at most 64 sine terms, got {len(raw)}")
            for j, item in enumerate(raw):
                term = _Reader(top.source, item, f"{table.key('sines')}[{j}]", ("amplitude", "frequency", "phase"))
                terms.append(
                    (
                        term.number("amplitude", required=True),
                        term.number("frequency", required=True, nonnegative=True),
                        term.number("phase", 0.0),
                    )
                )
        sines.append(tuple(terms))
    return tuple(offsets), tuple(velocities), tuple(sines)


def _topology(top: _Reader, n_agents: int):
    topo = top.sub("topology", ("graphs", "generate", "period", "switch_times", "sequence"))
    if topo.has("graphs") == topo.has("generate"):
        topo.fail(topo.path, "expected exactly one of 'graphs' (explicit) or 'generate' (random)")
    graphs: list[GraphSpec] = []
    generated = None
    if topo.has("graphs"):
        raw = topo.table["graphs"]
        if not isinstance(raw, list) or not raw:
            topo.fail(topo.key("graphs"), f"expected a non-empty array of tables, got {_kind(raw)}")
        for g, item in enumerate(raw):
            graphs.append(_graph(top.source, item, f"{topo.key('graphs')}[{g}]", g, n_agents))
        names = [spec.name for spec in graphs]
        for g, graph_name in enumerate(names):
            if names.index(graph_name) != g:
                topo.fail(f"{topo.key('graphs')}[{g}].name", f"duplicate graph name {graph_name!r}")
        n_modes = len(graphs)
    else:
        gen = topo.sub("generate", ("modes", "extra_edges", "pin_gain", "pinned"))
        generated = GeneratedTopology(
            modes=gen.integer("modes", 1, minimum=1),
            extra_edges=gen.integer("extra_edges", n_agents, minimum=0),
            pin_gain=gen.number("pin_gain", 1.0, positive=True),
            pinned=gen.integer("pinned", 1, minimum=1),
        )
        if generated.pinned > n_agents:
            gen.fail(gen.key("pinned"), f"expected at most {n_agents} pinned agents (agents = {n_agents}), got {generated.pinned}")
        if generated.modes > 64:
            gen.fail(gen.key("modes"), f"expected at most 64 modes, got {generated.modes}")
        names = [f"g{i + 1}" for i in range(generated.modes)]
        n_modes = generated.modes

    period = topo.number("period", positive=True) if topo.has("period") else None
    times: tuple[float, ...] = ()
    sequence: tuple[str, ...] = ()
    if topo.has("switch_times") or topo.has("sequence"):
        if period is not None:
            topo.fail(topo.key("period"), "give either 'period' or 'switch_times' with 'sequence', not both")
        if not (topo.has("switch_times") and topo.has("sequence")):
            topo.fail(topo.path, "'switch_times' and 'sequence' go together")
        times_array = topo.array("switch_times", ndim=1)
        if np.any(times_array <= 0) or np.any(np.diff(times_array) <= 0):
            topo.fail(topo.key("switch_times"), "expected strictly increasing times > 0 s")
        raw_seq = topo.table["sequence"]
        if not isinstance(raw_seq, list) or not all(isinstance(x, str) for x in raw_seq):
            topo.fail(topo.key("sequence"), f"expected an array of graph names, got {_kind(raw_seq)}")
        if len(raw_seq) != len(times_array) + 1:
            topo.fail(
                topo.key("sequence"),
                f"expected {len(times_array) + 1} graph names (one more than switch_times), got {len(raw_seq)}",
            )
        for j, graph_name in enumerate(raw_seq):
            if graph_name not in names:
                topo.fail(f"{topo.key('sequence')}[{j}]", f"no graph named {graph_name!r} (graphs: {', '.join(names)})")
        times, sequence = tuple(float(t) for t in times_array), tuple(raw_seq)
    elif period is None and n_modes > 1:
        topo.fail(topo.path, f"{n_modes} graphs need a switching rule: 'period' or 'switch_times' with 'sequence'")
    return tuple(graphs), generated, period, times, sequence


def _graph(source: str, item: Any, path: str, index: int, n_agents: int) -> GraphSpec:
    graph = _Reader(source, item, path, ("name", "edges", "pinned"))
    name = graph.string("name", f"g{index + 1}")

    def agent(value: Any, key: str) -> int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
            graph.fail(key, f"expected an agent number, got {_kind(value)}")
        if not 1 <= value <= n_agents:
            graph.fail(key, f"agent {int(value)} does not exist (agents are 1..{n_agents})")
        return int(value) - 1

    def weight(value: Any, key: str) -> float:
        w = _number(graph, key, value)
        if w <= 0:
            graph.fail(key, f"expected a weight > 0, got {w}")
        return w

    if not graph.has("edges"):
        graph.fail(graph.key("edges"), "missing (expected an array of [receiver, sender] or [receiver, sender, weight])")
    raw_edges = graph.table["edges"]
    if not isinstance(raw_edges, list):
        graph.fail(graph.key("edges"), f"expected an array of edges, got {_kind(raw_edges)}")
    edges: list[tuple[int, int, float]] = []
    seen: set[tuple[int, int]] = set()
    for e, edge in enumerate(raw_edges):
        key = f"{graph.key('edges')}[{e}]"
        if not isinstance(edge, list) or len(edge) not in (2, 3):
            graph.fail(key, f"expected [receiver, sender] or [receiver, sender, weight], got {_kind(edge)}")
        receiver = agent(edge[0], key)
        sender = agent(edge[1], key)
        if receiver == sender:
            graph.fail(key, f"self-loop on agent {receiver + 1} (a_ii must be 0)")
        if (receiver, sender) in seen:
            graph.fail(key, f"duplicate edge [{receiver + 1}, {sender + 1}]")
        seen.add((receiver, sender))
        edges.append((receiver, sender, weight(edge[2], key) if len(edge) == 3 else 1.0))

    if not graph.has("pinned"):
        graph.fail(graph.key("pinned"), "missing (expected an array of agents, or of [agent, gain])")
    raw_pins = graph.table["pinned"]
    if not isinstance(raw_pins, list) or not raw_pins:
        graph.fail(graph.key("pinned"), f"expected a non-empty array of agents or [agent, gain], got {_kind(raw_pins)}")
    pins: list[tuple[int, float]] = []
    for p, pin in enumerate(raw_pins):
        key = f"{graph.key('pinned')}[{p}]"
        if isinstance(pin, list):
            if len(pin) != 2:
                graph.fail(key, f"expected [agent, gain], got {_kind(pin)}")
            pins.append((agent(pin[0], key), weight(pin[1], key)))
        else:
            pins.append((agent(pin, key), 1.0))
        if [q for q, _ in pins].count(pins[-1][0]) > 1:
            graph.fail(key, f"agent {pins[-1][0] + 1} is pinned twice")
    return GraphSpec(name=name, edges=tuple(edges), pinning=tuple(pins))


def _disturbance(top: _Reader, n_agents: int, axes: tuple[str, ...]):
    dist = top.sub("disturbance", ("enabled", "W", "C", "xi0"))
    enabled = dist.boolean("enabled", True)
    W = dist.array("W", ndim=2) if dist.has("W") else np.array([[0.0, 2.0], [-2.0, 0.0]])
    if W.ndim != 2 or W.shape[0] != W.shape[1] or W.shape[0] == 0:
        dist.fail(dist.key("W"), f"expected a square (m, m) matrix, got shape {W.shape}")
    m = W.shape[0]
    if m > 16:
        dist.fail(dist.key("W"), f"expected an exosystem order m <= 16, got {m}")
    C = dist.array("C", ndim=1) if dist.has("C") else np.eye(m)[0]
    if C.shape != (m,):
        dist.fail(dist.key("C"), f"expected {m} entries to match W ({m}x{m}), got {C.shape[0]}")
    xi0 = np.zeros((n_agents, len(axes), m))
    if dist.has("xi0"):
        value = dist.table["xi0"]
        key = dist.key("xi0")
        if isinstance(value, dict):
            per_axis = _Reader(top.source, value, key, axes)
            for a, axis in enumerate(axes):
                if per_axis.has(axis):
                    arr = per_axis.array(axis, ndim=(1, 2))
                    if arr.shape not in ((m,), (n_agents, m)):
                        per_axis.fail(per_axis.key(axis), f"expected shape ({m},) or ({n_agents}, {m}), got {arr.shape}")
                    xi0[:, a, :] = arr
        else:
            arr = dist.array("xi0", ndim=(1, 3))
            if arr.shape not in ((m,), (n_agents, len(axes), m)):
                dist.fail(key, f"expected shape ({m},) or ({n_agents}, {len(axes)}, {m}) (agents, axes, m), got {arr.shape}")
            xi0[...] = arr
    elif enabled:
        dist.fail(dist.key("xi0"), "missing (expected the exosystem's initial state; or set enabled = false)")
    if not enabled:
        xi0 = np.zeros_like(xi0)
    W.setflags(write=False)
    C.setflags(write=False)
    xi0.setflags(write=False)
    return W, C, xi0, enabled


def _observer(top: _Reader, W: np.ndarray, C: np.ndarray):
    obs = top.sub("observer", ("enabled", "K", "poles"))
    enabled = obs.boolean("enabled", True)
    m = W.shape[0]
    if obs.has("K") and obs.has("poles"):
        obs.fail(obs.key("poles"), "give either K or poles, not both")
    poles = None
    if obs.has("poles"):
        raw = obs.array("poles", ndim=(1, 2))
        if raw.ndim == 2:
            if raw.shape[1] != 2:
                obs.fail(obs.key("poles"), f"expected {m} numbers or [re, im] pairs, got shape {raw.shape}")
            poles = raw[:, 0] + 1j * raw[:, 1]
        else:
            poles = raw.astype(complex)
        if poles.shape != (m,):
            obs.fail(obs.key("poles"), f"expected {m} poles to match W, got {poles.shape[0]}")
        if not analysis.is_observable(W, C):
            obs.fail(obs.key("poles"), "(W, C) is not observable, poles cannot be placed")
        if len(set(np.round(poles, 12))) != m:
            obs.fail(obs.key("poles"), "expected distinct poles (C has one output)")
        if not np.allclose(np.sort_complex(poles), np.sort_complex(poles.conj())):
            obs.fail(obs.key("poles"), "expected poles closed under complex conjugation")
        try:
            K = analysis.place_observer(W, C, poles)
        except (ValueError, np.linalg.LinAlgError) as error:
            obs.fail(obs.key("poles"), f"pole placement failed ({error})")
    elif obs.has("K"):
        K = obs.array("K", ndim=1)
        if K.shape != (m,):
            obs.fail(obs.key("K"), f"expected {m} entries to match W ({m}x{m}), got {K.shape[0]}")
    elif enabled:
        obs.fail(obs.key("K"), "missing (expected the observer gain K, or poles; or set enabled = false)")
    else:
        K = np.zeros(m)
    if enabled and not analysis.is_observable(W, C):
        top.fail("disturbance.C", "(W, C) is not observable: the observer (21) cannot converge")
    K.setflags(write=False)
    return enabled, K, poles


def _plant(top: _Reader, base_dir: Path | None) -> PlantConfig:
    plant = top.sub("plant", ("kind", "robot", "kv", "mass", "timestep", "contacts", "wind"))
    defaults = PlantConfig()
    robot = plant.string("robot", defaults.robot)
    if robot not in ROBOT_MODELS:
        if not robot.endswith(".xml"):
            plant.fail(plant.key("robot"), f"expected {', '.join(ROBOT_MODELS)} or a path to an MJCF robot file (.xml), got {robot!r}")
        path = Path(robot) if base_dir is None else Path(base_dir) / robot
        if not path.is_file():
            plant.fail(plant.key("robot"), f"model file {robot!r} does not exist (looked in {path.parent})")
        robot = str(path.resolve())
    config = PlantConfig(
        kind=plant.string("kind", defaults.kind, choices=PLANT_KINDS),
        robot=robot,
        kv=plant.number("kv", defaults.kv, positive=True),
        mass=plant.number("mass", defaults.mass, positive=True),
        timestep=plant.number("timestep", defaults.timestep, positive=True),
        contacts=plant.boolean("contacts", defaults.contacts),
        wind=plant.string("wind", defaults.wind, choices=WIND_TARGETS),
    )
    if config.timestep < 1e-6 or config.timestep > 0.1:
        plant.fail(plant.key("timestep"), f"expected a timestep in [1e-6, 0.1] s, got {config.timestep}")
    return config


_REGRESSION_KEYS = ("max_rms_after_transient", "max_settling_time", "max_disturbance_rms", "min_dobc_improvement")


def _regression(top: _Reader) -> dict:
    reg = top.sub("regression", _REGRESSION_KEYS)
    return {key: reg.number(key, positive=True) for key in _REGRESSION_KEYS if reg.has(key)}
