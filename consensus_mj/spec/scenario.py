"""Scenario files (TOML) loaded into frozen dataclasses, and validated.

The file format is defined by the pydantic models of
:mod:`consensus_mj.spec.schema`; this module reads files (regular files
only, at most 16 MiB, UTF-8), parses the TOML, validates it with those
models and converts the result into the frozen :class:`Scenario` used at
run time. :func:`scenario_json_schema` gives the format as a JSON Schema.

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
import os
import re
import stat
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import ValidationError
from pydantic_core import PydanticCustomError

from ..resources import bundled_scenario, bundled_scenario_names
from . import schema
from .schema import (
    AXIS_NAMES,
    MAX_AGENTS,
    MAX_ARRAY_DEPTH,
    MAX_DEPTH,
    MAX_FILE_BYTES,
    MAX_RECORD_BYTES,
    PLANT_KINDS,
    ROBOT_MODELS,
    WIND_TARGETS,
    ScenarioFile,
    one_line,
    scenario_json_schema,
)

__all__ = [
    "ScenarioError",
    "Scenario",
    "PlantConfig",
    "Uniform",
    "GraphSpec",
    "GeneratedTopology",
    "SweepTable",
    "load_scenario",
    "parse_scenario",
    "scenario_json_schema",
    "AXIS_NAMES",
    "MAX_AGENTS",
    "MAX_RECORD_BYTES",
    "PLANT_KINDS",
    "ROBOT_MODELS",
    "WIND_TARGETS",
]

if TYPE_CHECKING:  # scipy: imported only when a scenario builds its exosystem
    from ..model.exosystem import Exosystem
    from .setup import Setup


class ScenarioError(ValueError):
    """An invalid scenario: the message is one line, file and key first."""


# ------------------------------------------------------------ dataclasses ---


@dataclass(frozen=True)
class Uniform:
    """A value drawn uniformly from ``[low, high]`` at realization."""

    low: float
    high: float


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
    handle_offset, wheel_kv, friction : float
        ``robot = "diff_drive"`` only (docs/diff_drive.md): the handle point's
        distance ahead of the axle [m], the wheel servo gain [N m s/rad] and
        the tyre friction coefficient [-].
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
    handle_offset: float = 0.08
    wheel_kv: float = 0.0033
    friction: float = 1.0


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
class SweepTable:
    """``[sweep]``: seeds (as ``--seeds``) and swept values (as ``--set``), for ``consensus-mj check``."""

    seeds: str
    set: tuple[tuple[str, tuple], ...] = ()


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
    intersample: str = "model"
    sweep: SweepTable | None = None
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
    def exosystem(self) -> "Exosystem":
        """The exosystem (4) ``xi' = W xi``, ``d = C xi``."""
        from ..model.exosystem import Exosystem  # scipy, lazily

        return Exosystem(self.W, self.C)

    def n_control_steps(self) -> int:
        """Number of hold intervals ``round(duration / control_period)``."""
        return int(round(self.duration / self.control_period))

    def replace(self, **changes: Any) -> "Scenario":
        """A copy with fields changed (``--seed``, ``--duration``, ``--no-dobc``).

        The copy is validated exactly like a file: it is written back into
        the file format and checked by the same models, so a bad value
        raises the same one-line :class:`ScenarioError`. A changed
        ``duration`` rescales ``transient`` by the same fraction unless
        ``transient`` is given too.

        Raises
        ------
        ScenarioError
            A changed value is invalid (one line).
        """
        duration = changes.get("duration")
        if "duration" in changes and "transient" not in changes and _is_finite_number(duration) and duration > 0:
            # Keep the evaluation window at the same fraction of the run.
            changes["transient"] = self.transient * duration / self.duration
        draft = dataclasses.replace(self, **changes)
        try:
            data = _to_file(draft)
        except (TypeError, ValueError, AttributeError, OverflowError) as error:
            raise ScenarioError(f"{self.source}: {' '.join(str(error).split())}") from None
        return _build(data, source=self.source, default_name=self.name, base_dir=None, source_bytes=self.source_bytes)

    def realize(self) -> "Setup":
        """Draw the seeded values: see :func:`consensus_mj.spec.setup.realize`."""
        from .setup import realize  # same layer; setup builds on this module

        return realize(self)


# ---------------------------------------------------------------- loading ---


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Load a scenario file, or a bundled scenario by name.

    Parameters
    ----------
    path_or_name : str or Path
        A path to a ``.toml`` file, or the stem of a file in ``scenarios/``.

    Returns
    -------
    Scenario
        The validated scenario; ``source_bytes`` holds the file's bytes.

    Raises
    ------
    ScenarioError
        A missing, unreadable, non-regular (directory, FIFO, device) or
        oversized (> 16 MiB) file, non-UTF-8 text, invalid TOML or any
        invalid key (one line).
    """
    path = Path(path_or_name)
    if not os.path.lexists(path) and path.suffix == "" and len(path.parts) == 1:
        bundled = bundled_scenario(str(path_or_name))
        if bundled is None:
            names = bundled_scenario_names()
            raise ScenarioError(one_line(
                f"{path_or_name}: no such file and no bundled scenario of that name (bundled: {', '.join(names)})"
            ))
        path = bundled
    source = one_line(path.name)
    data = _read_capped(path, source)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ScenarioError(f"{source}: cannot read file (not UTF-8 text: byte {error.start} is invalid)") from None
    return parse_scenario(text, source=source, default_name=path.stem, base_dir=path.parent, source_bytes=data)


def _read_capped(path: Path, source: str) -> bytes:
    """The bytes of a regular file of at most ``MAX_FILE_BYTES``; never blocks on a FIFO."""

    def refuse(reason: str) -> ScenarioError:
        return ScenarioError(f"{source}: cannot read file ({reason})")

    def kind_of(mode: int) -> str:
        for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                           (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
            if test(mode):
                return name
        return "not a regular file"

    try:
        info = os.stat(path)
    except (OSError, ValueError) as error:
        raise refuse(getattr(error, "strerror", None) or str(error)) from None
    if not stat.S_ISREG(info.st_mode):
        raise refuse(f"{kind_of(info.st_mode)}, expected a regular file")
    if info.st_size > MAX_FILE_BYTES:
        raise refuse(f"{info.st_size} bytes, more than {MAX_FILE_BYTES // 2**20} MiB")
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except (OSError, ValueError) as error:
        raise refuse(getattr(error, "strerror", None) or str(error)) from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):  # replaced between stat and open
            raise refuse(f"{kind_of(mode)}, expected a regular file")
        chunks, size = [], 0
        while size <= MAX_FILE_BYTES:
            chunk = os.read(fd, min(1 << 20, MAX_FILE_BYTES + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > MAX_FILE_BYTES:
            raise refuse(f"more than {MAX_FILE_BYTES // 2**20} MiB")
    except OSError as error:
        raise refuse(error.strerror or str(error)) from None
    finally:
        os.close(fd)
    return b"".join(chunks)


def parse_scenario(
    text: str,
    *,
    source: str = "<string>",
    default_name: str = "scenario",
    base_dir: Path | None = None,
    source_bytes: bytes | None = None,
) -> Scenario:
    """Parse and validate scenario TOML text; see :func:`load_scenario`.

    Parameters
    ----------
    text : str
        The TOML text.
    source : str
        File name used in error messages.
    default_name : str
        ``name`` when the file has none (made safe: other characters become ``_``).
    base_dir : Path, optional
        Resolves relative paths in the file (``plant.robot``).
    source_bytes : bytes, optional
        The file's exact bytes (default: ``text`` encoded as UTF-8).

    Raises
    ------
    ScenarioError
        Invalid TOML or any invalid key (one line).
    """
    source = one_line(source)
    if not isinstance(text, str):
        raise ScenarioError(f"{source}: cannot read file (expected text, got {type(text).__name__})")
    if len(text) > MAX_FILE_BYTES:
        raise ScenarioError(f"{source}: cannot read file (more than {MAX_FILE_BYTES // 2**20} MiB)")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(one_line(f"{source}: invalid TOML ({' '.join(str(error).split())})")) from None
    except RecursionError:
        raise ScenarioError(f"{source}: invalid TOML (nested too deeply)") from None
    _check_depth(data, source)
    if source_bytes is None:
        source_bytes = text.encode("utf-8", "surrogatepass")
    return _build(data, source=source, default_name=default_name, base_dir=base_dir, source_bytes=source_bytes)


def _check_depth(data: dict, source: str) -> None:
    """Refuse tables and arrays nested deeper than the format uses (no recursion)."""
    stack: list[tuple[Any, str, int, int]] = [(data, "", 1, 0)]
    while stack:
        node, path, depth, arrays = stack.pop()
        if depth > MAX_DEPTH or arrays > MAX_ARRAY_DEPTH:
            raise ScenarioError(one_line(
                f"{source}: {path.lstrip('.') or '(top level)'}: expected tables and arrays nested at most {MAX_DEPTH} "
                f"deep (arrays at most {MAX_ARRAY_DEPTH}), got deeper nesting"
            ))
        if isinstance(node, dict):
            stack.extend((v, f"{path}.{k}", depth + 1, 0) for k, v in node.items() if isinstance(v, (dict, list)))
        else:
            stack.extend((v, f"{path}[{i}]", depth + 1, arrays + 1 if isinstance(v, list) else 0)
                         for i, v in enumerate(node) if isinstance(v, (dict, list)))


def _safe_name(stem: str) -> str:
    name = re.sub(r"[^A-Za-z0-9._-]", "_", stem)
    if not name or not name[0].isascii() or not name[0].isalnum():
        name = "scenario" + ("-" + name if name else "")
    return name[:100]


def _build(data: dict, *, source: str, default_name: str, base_dir: Path | None, source_bytes: bytes) -> Scenario:
    """Validate file-format ``data`` and convert it to a :class:`Scenario`."""
    try:
        model = ScenarioFile.model_validate(data, context={"base_dir": base_dir})
    except ValidationError as error:
        raise ScenarioError(schema.translate(error, source)) from None
    except PydanticCustomError as error:  # raised outside a validator's reach
        raise ScenarioError(one_line(f"{source}: {error.context.get('message', str(error)) if error.context else error}")) from None
    except RecursionError:
        raise ScenarioError(f"{source}: expected nesting the format allows, got deeper nesting") from None
    return _from_model(model, source=source, default_name=default_name, source_bytes=source_bytes)


def _readonly(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=array.dtype, copy=True)
    array.setflags(write=False)
    return array


def _from_model(m: ScenarioFile, *, source: str, default_name: str, source_bytes: bytes) -> Scenario:
    d = m.derived
    axes = tuple(m.axes)
    positions = m.initial.positions
    if positions is None:
        initial: np.ndarray | Uniform = Uniform(0.0, 5.0)
    elif isinstance(positions, schema.UniformTable):
        initial = Uniform(float(positions.uniform[0]), float(positions.uniform[1]))
    else:
        initial = _readonly(positions)
    offsets, velocities, sines = [], [], []
    for axis in axes:
        ref = getattr(m.reference, axis) or schema.AxisReference()
        offset = ref.offset
        offsets.append(Uniform(float(offset.uniform[0]), float(offset.uniform[1]))
                       if isinstance(offset, schema.UniformTable) else float(offset))
        velocities.append(float(ref.velocity))
        sines.append(tuple((float(t.amplitude), float(t.frequency), float(t.phase)) for t in ref.sines))
    generated = None if d["generated"] is None else GeneratedTopology(*d["generated"])
    plant = m.plant
    poles = d["observer_poles"]
    return Scenario(
        name=m.name if m.name is not None else _safe_name(default_name),
        source=source,
        description=m.description,
        seed=int(m.seed),
        duration=float(m.duration),
        transient=float(d["transient"]),
        n_agents=int(m.agents),
        axes=axes,
        initial_positions=initial,
        reference_offsets=tuple(offsets),
        reference_velocities=tuple(velocities),
        reference_sines=tuple(sines),
        graphs=tuple(GraphSpec(name=name, edges=edges, pinning=pins) for name, edges, pins in d["graphs"]),
        generated=generated,
        switch_period=None if d["switch_period"] is None else float(d["switch_period"]),
        switch_times=d["switch_times"],
        switch_sequence=d["switch_sequence"],
        gamma=float(m.controller.gamma),
        control_period=float(m.controller.control_period),
        disturbance=bool(d["disturbance"]),
        W=_readonly(d["W"]),
        C=_readonly(d["C"]),
        xi0=_readonly(d["xi0"]),
        observer=bool(d["observer"]),
        K=_readonly(d["K"]),
        observer_poles=None if poles is None else _readonly(poles),
        plant=PlantConfig(kind=plant.kind, robot=plant.robot, kv=float(plant.kv), mass=float(plant.mass),
                          timestep=float(plant.timestep), contacts=plant.contacts, wind=plant.wind,
                          handle_offset=float(plant.handle_offset), wheel_kv=float(plant.wheel_kv),
                          friction=float(plant.friction)),
        settling_tolerance=float(m.metrics.settling_tolerance),
        divergence_limit=float(m.metrics.divergence_limit),
        regression={k: float(v) for k, v in m.regression.model_dump().items() if v is not None},
        recording_rate=None if m.recording.rate is None else float(m.recording.rate),
        intersample=m.controller.intersample,
        sweep=None if m.sweep is None else SweepTable(
            seeds=m.sweep.seeds, set=tuple((k, tuple(v)) for k, v in m.sweep.set.items())),
        source_bytes=source_bytes,
    )


# ------------------------------------------------- back to the file format ---


def _is_finite_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_)) \
        and math.isfinite(float(value))


def _plain(value: Any) -> Any:
    """numpy scalars and arrays as Python values (anything else unchanged)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def _value(value: Any) -> Any:
    if isinstance(value, Uniform):
        return {"uniform": [_plain(value.low), _plain(value.high)]}
    return _plain(value)


def _to_file(s: Scenario) -> dict:
    """``s`` written back in the file format, for :meth:`Scenario.replace`."""
    axes = list(s.axes) if isinstance(s.axes, (tuple, list)) else s.axes
    data: dict[str, Any] = {
        "name": s.name,
        "description": s.description,
        "seed": _plain(s.seed),
        "duration": _plain(s.duration),
        "transient": _plain(s.transient),
        "agents": _plain(s.n_agents),
        "axes": axes,
        "initial": {"positions": _value(s.initial_positions)},
    }
    if isinstance(axes, list) and all(isinstance(a, str) for a in axes):
        reference = {}
        for a, axis in enumerate(axes):
            table: dict[str, Any] = {}
            if a < len(s.reference_offsets):
                table["offset"] = _value(s.reference_offsets[a])
            if a < len(s.reference_velocities):
                table["velocity"] = _plain(s.reference_velocities[a])
            if a < len(s.reference_sines):
                table["sines"] = [{"amplitude": _plain(amp), "frequency": _plain(freq), "phase": _plain(phase)}
                                  for amp, freq, phase in s.reference_sines[a]]
            reference[axis] = table
        data["reference"] = reference
    topology: dict[str, Any] = {}
    if s.generated is not None:
        g = s.generated
        topology["generate"] = {"modes": _plain(g.modes), "extra_edges": _plain(g.extra_edges),
                                "pin_gain": _plain(g.pin_gain), "pinned": _plain(g.pinned)}
    else:
        topology["graphs"] = [
            {"name": spec.name,
             "edges": [[_plain(r) + 1, _plain(j) + 1, _plain(w)] for r, j, w in spec.edges],
             "pinned": [[_plain(i) + 1, _plain(b)] for i, b in spec.pinning]}
            for spec in s.graphs
        ]
    if s.switch_period is not None:
        topology["period"] = _plain(s.switch_period)
    if s.switch_sequence:
        topology["switch_times"] = [_plain(t) for t in s.switch_times]
        topology["sequence"] = list(s.switch_sequence)
    data["topology"] = topology
    data["controller"] = {"gamma": _plain(s.gamma), "control_period": _plain(s.control_period),
                          "intersample": s.intersample}
    data["disturbance"] = {"enabled": _plain(s.disturbance), "W": _plain(s.W), "C": _plain(s.C), "xi0": _plain(s.xi0)}
    observer: dict[str, Any] = {"enabled": _plain(s.observer)}
    if s.observer_poles is not None:
        poles = np.asarray(s.observer_poles, dtype=complex)
        observer["poles"] = [[float(p.real), float(p.imag)] for p in poles]
    else:
        observer["K"] = _plain(s.K)
    data["observer"] = observer
    p = s.plant
    data["plant"] = {"kind": p.kind, "robot": p.robot, "kv": _plain(p.kv), "mass": _plain(p.mass),
                     "timestep": _plain(p.timestep), "contacts": _plain(p.contacts), "wind": p.wind,
                     "handle_offset": _plain(p.handle_offset), "wheel_kv": _plain(p.wheel_kv), "friction": _plain(p.friction)}
    data["metrics"] = {"settling_tolerance": _plain(s.settling_tolerance), "divergence_limit": _plain(s.divergence_limit)}
    if s.recording_rate is not None:
        data["recording"] = {"rate": _plain(s.recording_rate)}
    data["regression"] = {k: (int(v) if k == "max_failed_runs" and _is_finite_number(v) and float(v).is_integer() else _plain(v))
                          for k, v in dict(s.regression).items()}
    if s.sweep is not None:
        data["sweep"] = {"seeds": s.sweep.seeds, "set": {k: list(v) for k, v in s.sweep.set}}
    return data
