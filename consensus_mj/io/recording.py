"""Rerun recordings of runs. The only module that imports rerun.

Everything is logged from the recorded arrays with ``send_columns`` (in
chunks for long runs), never one ``rr.log`` per step. Timelines:
``sim_time`` (duration, s) and ``step`` (control step). What is drawn
(graph layout and edges, the camera's path, plot markers) is computed in
:mod:`consensus_mj.io.scene`.

Each run is logged with its own certificate (:class:`RecordedRun`): in a
comparison the DOBC run shows the DOBC's verdict and the open run the
verdict of law (7), each rendered from the typed facts
(:mod:`consensus_mj.io.markdown`).

Entity layout under a run's root (``""`` for one run, ``dobc/`` and
``open/`` in a comparison):

* ``world/``: ``agents`` (translucent shells, one colour per agent, with
  ``outlines``; wheeled robots add ``wheels`` and ``front``), ``trails`` (the
  last seconds of each path), ``leader`` (a silver sphere) on
  ``leader_pin`` with ``leader_ring`` on the floor, ``leader_path``,
  ``wind`` (arrows, 3 robot radii = the run's strongest wind), ``heading``,
  ``floor``, and the cameras ``eye_wide`` / ``eye_narrow`` (pinholes that
  follow the team; the 3D view looks through the one fitting its pane);
* ``plots/``: ``position/<axis>`` (x0 first, then the agents: Figures 2, 3,
  5), ``error/<axis>`` (agents, team rms, team max, the settling band),
  ``error_log10`` (per agent |x_i - x0|, team rms, band, window start and
  switches), ``disturbance/<axis>`` (d once when the team shares it, d_hat
  per agent: Figure 4), ``estimation_error/<axis>`` and
  ``estimation_error_log10`` (with the modelled floor where there is one),
  ``leader_velocity/<axis>``, ``error_norms`` (p50 / p95 / max over all
  agents) and ``error_norms_log10``, ``control_effort/`` (``speed``: |u| per
  agent and team max, ``wheels``: wheel-speed targets against their limit,
  ``at_limit``: robots at an actuator limit);
* ``comm/``: the communication graph (``nodes``, ``edges``, ``pins``,
  ``arrows``, ``mode``) for teams up to GRAPH_MAX_DRAWN agents, and
  ``summary`` (pinned count, in-degree, spanning-tree depth, the schedule);
* ``events``: switches, warnings (saturation), divergence, interruption;
* ``summary``: status, results and the run's verdict as markdown;
  ``conditions``: gains, bounds, every fact of the run's certificate;
* ``video``: the MuJoCo camera (``consensus-mj run --render``).

A comparison adds ``compare/summary`` (the improvement and both rms),
``compare/error/<axis>`` and ``compare/error_log10`` (both runs in one plot).
"""

from __future__ import annotations

import dataclasses
import socket
import subprocess
import sys
import tempfile
import urllib.parse
import uuid
import xml.etree.ElementTree as ET
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..colors import (AXIS_COLORS, BAND_COLOR, WINDOW_COLOR, FLOOR_COLOR, LEADER_COLOR, LIMIT_COLOR, PERCENTILE_COLORS, PLOTTED_AGENTS, SWITCH_COLOR,
                      TEAM_MAX_COLOR, TEAM_RMS_COLOR, WIND_COLOR, agent_colors)
from ..core.enums import EventKind, LawKind, PlantKind, Robot
from ..core.errors import BadInput, WriteFault
from ..model.certificate import Certificate
from ..model.formation import nearest_pairs
from ..plants.drive import WHEEL_SPEED_LIMIT, wheel_speed_targets
from ..sim.pipeline import Prepared
from ..sim.results import RunResult, rms_ratio
from ..spec.setup import Setup
from .markdown import (LAW_NAMES, SweepRank, compare_markdown, conditions_markdown, estimates_disturbance, graph_markdown,
                       summary_markdown)
from .outputs import write_bytes
from .recording_network import WORST_LINKS, loss_series
from .runread import StoredRun, load_run_dir
from .scene import (CAMERA_FOV_Y, GRAPH_MAX_DRAWN, dashes, follow_camera, graph_facts, graph_layout, look_rotation,
                    mode_edges, vertical_markers)

__all__ = [
    "RecordedRun",
    "write_recording",
    "add_videos",
    "read_recording",
    "log_run",
    "log_video",
    "build_blueprint",
    "viewer_reachable",
    "recorded_runs",
    "run_name",
    "robot_shape",
    "RobotShape",
    "estimation_floor",
    "wind_scale",
    "WORLD_RATE_HZ",
    "CHUNK_ROWS",
]

# 3D views are sampled at this rate (smooth playback, small files).
WORLD_RATE_HZ = 50.0
# Trails: the last TRAIL_SECONDS of each path, redrawn at TRAIL_RATE_HZ, with
# at most TRAIL_POINTS points per frame over the team (large teams get
# coarser trails, so the file grows with n only up to that budget).
TRAIL_SECONDS, TRAIL_RATE_HZ, TRAIL_POINTS = 3.0, 10.0, 1200
# Rows per send_columns call (time series), and points per chunk of 3D frames.
CHUNK_ROWS = 20_000
FRAME_CHUNK_ITEMS = 20_000
# Robots are drawn translucent, each a little higher than the one before (no
# z-fighting when they overlap), with an opaque outline up to OUTLINED_AGENTS.
SHELL_ALPHA = 0.55
STAGGER_M = 0.002
OUTLINED_AGENTS = GRAPH_MAX_DRAWN
# Wind arrows: the run's strongest wind is WIND_ARROW_RADII robot radii long.
WIND_ARROW_RADII = 3.0
# The camera frames the team and the leader plus CAMERA_MARGIN_RADII robot
# radii on each side, and at least CAMERA_MIN_RADII radii across.
CAMERA_MARGIN_RADII, CAMERA_MIN_RADII = 3.0, 8.0
# Pane aspects (width / height) the two cameras are made for: the 3D view
# alone in the left column, or half of it (beside the video, or a compare).
WIDE_ASPECT, NARROW_ASPECT = 1.7, 0.85
# Legends are shown up to this many lines (more cover the data; colours are the agents' everywhere).
LEGEND_SERIES = 14
LOG10_FLOOR = 1e-12  # log10 plots: values below this are drawn at -12
# The bundled puck, drawn when a robot template cannot be read.
FALLBACK_SHAPE_M = (0.15, 0.05, 0.051)  # radius, half height, centre height

Rgba = list[int]


class RecordedRun(NamedTuple):
    """One run to log: its entity root, display name, result and its own certificate.

    Attributes
    ----------
    root : str
        ``""`` for a single run, ``"dobc/"`` / ``"open/"`` in a comparison.
    name : str
        Display name (:func:`run_name`); titles and view names use it.
    result : RunResult
    certificate : Certificate
        Of the law this run executed (a comparison's open run: law (7)'s).
    """

    root: str
    name: str
    result: RunResult
    certificate: Certificate


def run_name(label: str, law: LawKind) -> str:
    """Display name of a run: ``"DOBC"`` alone, else the law (``label`` ``""``, ``"dobc"`` or ``"open"``)."""
    return "DOBC" if not label and law == LawKind.DOBC else LAW_NAMES[law]


def _short(name: str) -> str:
    """Tab prefix of a compared run: ``DOBC`` or ``open``."""
    return "DOBC" if name == "DOBC" or name.startswith("DOBC") else "open"


def recorded_runs(results: Mapping[str, RunResult], certificates: Mapping[str, Certificate]) -> list[RecordedRun]:
    """The :class:`RecordedRun` list of a run (label ``""``) or a comparison (``"dobc"``, ``"open"``).

    ``certificates`` holds, by the same labels, the certificate of each run's
    law (``Prepared.certificate`` of the DOBC run and of the open run).
    """
    return [RecordedRun(f"{label}/" if label else "", run_name(label, result.metrics.law), result, certificates[label])
            for label, result in results.items()]


# -------------------------------------------------------------------- shapes --


@dataclass(frozen=True)
class RobotShape:
    """A robot's drawn shape, read from its MJCF template: its shell geom, a cylinder or (wheeled) a box.

    For a box, ``half_sizes`` are its half extents and ``offset`` the (x, y)
    of its centre from the controlled point in the robot's own frame (the
    differential-drive robot is controlled at a handle point ahead of its
    axle); ``radius`` is then the box's half diagonal (for scaling arrows).
    ``wheels`` (wheel radius, half width, half track) and ``axle`` (the
    axle midpoint's x from the controlled point, its height) for wheeled robots.
    """

    radius: float  # m
    half_height: float  # m
    z: float  # m, shell centre above the floor
    heading: bool  # has a yaw joint or a free joint (planar and wheeled robots)
    half_sizes: tuple[float, float, float] | None = None
    offset: tuple[float, float] = (0.0, 0.0)
    wheels: tuple[float, float, float] | None = None
    axle: tuple[float, float] = (0.0, 0.0)

    @property
    def top(self) -> float:
        """Height of the shell's top face [m]."""
        return self.z + self.half_height


def _template_path(robot: str) -> Path:
    from ..resources import models_dir

    # The bundled templates are <name>_robot.xml (plants.mujoco.ROBOT_FILES; not imported: it imports mujoco).
    return models_dir() / f"{Robot(robot).value}_robot.xml" if robot in set(Robot) else Path(robot)


def _wheels(root: Any, body: Any, handle_offset: float) -> dict[str, Any]:
    """A wheeled template's wheel geometry (rim class size, wheel body offset), or nothing."""
    wheel = body.find("body[@name='robot_wheel_left']")
    rim = root.find(".//default[@class='rim']/geom")
    if wheel is None or rim is None:
        return {}
    radius, half_width = (float(v) for v in rim.get("size").split()[:2])
    half_track = abs(float(wheel.get("pos", "0 0 0").split()[1]))
    return dict(wheels=(radius, half_width, half_track), axle=(-handle_offset, float(body.get("pos", "0 0 0").split()[2])))


def robot_shape(robot: str, *, handle_offset: float = 0.0) -> RobotShape:
    """Shell size and height of a robot template (bundled name or MJCF path).

    Read with ElementTree (no mujoco import): the ``robot_shell`` geom's
    ``size`` (or the ``robot`` default class's geom size) and ``pos``, the
    ``robot`` body's ``pos``; a box shell (the wheeled robot) is drawn as a
    box turning with the heading, ``handle_offset`` [m] ahead of its axle
    being the controlled point, with its wheels. Falls back to the bundled puck
    (r 0.15 m, h 0.1 m) when the file cannot be read.
    """
    try:
        root = ET.parse(_template_path(robot)).getroot()
        body: Any = root.find("worldbody/body[@name='robot']")
        shell: Any = body.find("geom[@name='robot_shell']")
        default: Any = root.find("default/default[@class='robot']/geom")
        size = [float(v) for v in (shell.get("size") or default.get("size")).split()]
        kind = shell.get("type") or default.get("type") or "sphere"
        body_z = float(body.get("pos", "0 0 0").split()[2])
        shell_pos = [float(v) for v in shell.get("pos", "0 0 0").split()]
        heading = body.find(".//joint[@name='robot_yaw']") is not None or body.find("freejoint") is not None
        if kind == "box":
            half = (size[0], size[1], size[2])
            return RobotShape(float(np.hypot(half[0], half[1])), half[2], body_z + shell_pos[2], heading,
                              half_sizes=half, offset=(shell_pos[0] - handle_offset, shell_pos[1]),
                              **_wheels(root, body, handle_offset))
        return RobotShape(size[0], size[1], body_z + shell_pos[2], heading)
    except (OSError, ET.ParseError, AttributeError, ValueError, IndexError):
        return RobotShape(*FALLBACK_SHAPE_M, heading=False)


def _log10(values: np.ndarray) -> np.ndarray:
    return np.log10(np.maximum(values, LOG10_FLOOR))


def wind_scale(result: RunResult, shape: RobotShape) -> tuple[float, float]:
    """(arrow length per m/s of wind d [m per m/s], the run's strongest |d| [m/s]).

    One convention for every robot and scenario: the strongest wind of the
    run is drawn WIND_ARROW_RADII robot radii long, weaker winds in proportion.
    """
    magnitude = np.linalg.norm(result.d, axis=-1)
    peak = float(magnitude.max()) if magnitude.size else 0.0
    return (WIND_ARROW_RADII * shape.radius / peak if peak > 0 else 0.0), peak


def _xyz(positions: np.ndarray, axes: Sequence[str], height: float) -> np.ndarray:
    """(..., A) positions on the named axes -> (..., 3) points in the plane z = height."""
    out = np.zeros(positions.shape[:-1] + (3,))
    out[..., 2] = height
    for a, axis in enumerate(axes):
        out[..., "xyz".index(axis)] = positions[..., a]
    return out


def _bulk_bounds(points: np.ndarray, path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """xy (low, high) of a path (all of it) and a cloud of points (1-99 %: outliers would shrink the scene)."""
    return (np.minimum(np.percentile(points, 1, axis=0), path.min(axis=0)),
            np.maximum(np.percentile(points, 99, axis=0), path.max(axis=0)))


def _rgba(rgb: np.ndarray | Sequence[int], alpha: float = 1.0) -> Rgba:
    return [int(c) for c in rgb] + [int(round(255 * alpha))]


def estimation_floor(setup: Setup, result: RunResult) -> float | None:
    """The rms of d - d_hat the servo's lag leaves in the evaluation window [m/s], where it is modelled; else None.

    A slide-joint servo robot (point mass, planar) obeys ``q' = u + d - (m/kv) q''``:
    the observer sees the lag term as part of the disturbance and absorbs it, so
    ``d - d_hat`` settles near ``(m/kv)`` times the rms of the team's
    acceleration, that of the leader once the team tracks it (docs/theory.md,
    section 4). The ideal plant has no lag (None: the error decays); the wheeled
    robot's drive lag and slip are not modelled here (None).
    """
    s = setup.scenario
    if result.metrics.plant != PlantKind.MUJOCO or s.plant.bundled_robot not in (Robot.POINT_MASS, Robot.PLANAR):
        return None
    window = result.t >= result.metrics.transient_s - 1e-9
    if not window.any():
        return None
    acceleration = setup.reference.acceleration(result.t[window])  # (T, A)
    return float(s.plant.mass / s.plant.kv * np.sqrt(np.mean(acceleration**2)))


# -------------------------------------------------------------------- logger --


class _Logger:
    """send_columns helpers bound to one stream, one root and one time base ``t (T,)``."""

    def __init__(self, rec: rr.RecordingStream, root: str, t: np.ndarray) -> None:
        self.rec = rec
        self.root = root
        self.t = t
        self.steps = np.arange(len(t))
        self._chunks: dict[int, list[rr.TimeColumn]] = {}

    def path(self, name: str) -> str:
        return f"{self.root}{name}"

    def static(self, name: str, archetype: Any) -> None:
        self.rec.log(self.path(name), archetype, static=True)

    def indexes(self, rows: np.ndarray | slice) -> list[rr.TimeColumn]:
        return [
            rr.TimeColumn("sim_time", duration=self.t[rows]),
            rr.TimeColumn("step", sequence=self.steps[rows]),
        ]

    def chunk_indexes(self, start: int) -> list[rr.TimeColumn]:
        """Index columns of the time-series chunk starting at ``start`` (built once, shared)."""
        if start not in self._chunks:
            self._chunks[start] = self.indexes(slice(start, start + CHUNK_ROWS))
        return self._chunks[start]

    def series(self, name: str, values: np.ndarray, *, colors: list[Rgba], labels: list[str], widths: list[float],
               aggregation: Any = None) -> None:
        """Time series ``values (T, k)`` as one entity of k lines, styled once (static)."""
        path = self.path(name)
        self.rec.log(path, rr.SeriesLines(colors=colors, names=labels, widths=widths, aggregation_policy=aggregation),
                     static=True)
        for start in range(0, len(self.t), CHUNK_ROWS):
            rows = slice(start, start + CHUNK_ROWS)
            self.rec.send_columns(path, indexes=self.chunk_indexes(start), columns=rr.Scalars.columns(scalars=values[rows]))

    def per_frame(self, name: str, frames: np.ndarray, columns_for: Callable[[np.ndarray], Any], *, items: int) -> None:
        """Columns of one batch per frame: ``columns_for(frame_rows)`` gives the column list.

        ``items`` (points per frame) sizes the chunks to about FRAME_CHUNK_ITEMS
        points: rerun's checks of a chunk grow faster than linearly with its rows
        (``rerun rrd verify`` took 14 s for one 2000-row chunk of trails, 0.4 s in
        50-row chunks).
        """
        path = self.path(name)
        per_chunk = int(np.clip(FRAME_CHUNK_ITEMS // max(items, 1), 4, CHUNK_ROWS // 10))
        for start in range(0, len(frames), per_chunk):
            rows = frames[start : start + per_chunk]
            self.rec.send_columns(path, indexes=self.indexes(rows), columns=columns_for(rows))


def _frames(t: np.ndarray, rate: float) -> np.ndarray:
    """Indices of samples at (about) ``rate`` Hz, always including the last one."""
    if len(t) < 2:
        return np.arange(len(t))
    stride = max(1, int(round(1.0 / (rate * (t[1] - t[0])))))
    frames = np.arange(0, len(t), stride)
    return frames if frames[-1] == len(t) - 1 else np.append(frames, len(t) - 1)


# ----------------------------------------------------------- graph, events --


def _mode_changes(result: RunResult) -> np.ndarray:
    """Stored sample indices at which a topology mode starts (the first sample included)."""
    return np.concatenate([[0], np.flatnonzero(np.diff(result.mode)) + 1]) if len(result.t) else np.arange(0)


def _comm(log: _Logger, setup: Setup, result: RunResult) -> None:
    """The communication graph as drawn (up to GRAPH_MAX_DRAWN agents) and its summary, both at every switch."""
    changes = _mode_changes(result)
    n = setup.scenario.agents
    facts = [graph_facts(graph) for graph in setup.graphs]
    starts = [(float(result.t[k]), int(result.mode[k])) for k in changes]
    texts = [graph_markdown(facts, starts, current=i, agents=n) for i in range(len(starts))]
    if texts:
        log.rec.send_columns(log.path("comm/summary"), indexes=log.indexes(changes),
                             columns=rr.TextDocument.columns(text=texts, media_type=["text/markdown"] * len(texts)))
    if n <= GRAPH_MAX_DRAWN:
        _comm_drawing(log, setup, result, changes)


def _comm_drawing(log: _Logger, setup: Setup, result: RunResult, changes: np.ndarray) -> None:
    """Nodes (leader outside, above the agents' circle), agent edges (grey), pinning edges (dashed, the leader's colour)."""
    n = setup.scenario.agents
    layout = graph_layout(n)
    r = layout.node_radius
    colors = [_rgba(LEADER_COLOR)] + [_rgba(c) for c in agent_colors(n)]
    labels = ["x0 (leader)"] + [str(i + 1) for i in range(n)]
    log.static("comm/nodes", rr.Points2D(layout.nodes, radii=[1.2 * r] + [r] * n, colors=colors, draw_order=30.0))
    # Labels beside the nodes (outward), in the node's colour on the viewer's dark label box.
    # (turned off the radius: a pinning edge comes in radially)
    angle = np.arctan2(layout.nodes[:, 1], layout.nodes[:, 0]) + 0.6
    outward = np.column_stack([np.cos(angle), np.sin(angle)])
    log.static("comm/labels", rr.Points2D(layout.nodes + 2.4 * r * outward, radii=[0.0] * (n + 1), colors=colors,
                                          labels=labels, show_labels=True, draw_order=40.0))
    mode_y, legend_y = layout.text_rows()
    log.static("comm/legend", rr.Points2D([[0.0, legend_y]], radii=[0.0], colors=[[200, 200, 200, 255]],
                                          labels=["grey: sender -> receiver (it reads the sender); dashed: x0 -> pinned"],
                                          show_labels=True))
    if len(changes) == 0:
        return
    agent_strips, pin_strips, tips, tip_colors, modes = [], [], [], [], []
    for k in changes:
        graph = setup.graphs[int(result.mode[k])]
        agents, pins = mode_edges(layout, graph)
        agent_strips.append(agents)
        pin_strips.append([d for path in pins for d in dashes(path, 1.0 * r, 0.6 * r)])
        tips.append([_tip(path, 1.6 * r) for path in agents + pins])
        tip_colors.append([_rgba((170, 170, 170))] * len(agents) + [_rgba(LEADER_COLOR)] * len(pins))
        pinned = [str(i + 1) for i in np.flatnonzero(graph.pinning > 0)]
        fed = f"agent(s) {', '.join(pinned)}" if len(pinned) <= 6 else f"{len(pinned)} agents ({', '.join(pinned[:5])}, ...)"
        modes.append(f"mode '{graph.name}' from t = {result.t[k]:.2f} s: x0 feeds {fed}")
    _strips(log, "comm/edges", changes, agent_strips, color=[170, 170, 170, 255], radius=0.08 * r)
    _strips(log, "comm/pins", changes, pin_strips, color=_rgba(LEADER_COLOR), radius=0.14 * r)
    log.static("comm/arrows", rr.Arrows2D.from_fields(radii=[0.12 * r], draw_order=20.0))
    counts = [len(t) for t in tips]
    origins = np.array([a for batch in tips for a, _ in batch]).reshape(-1, 2)
    vectors = np.array([b - a for batch in tips for a, b in batch]).reshape(-1, 2)
    log.rec.send_columns(log.path("comm/arrows"), indexes=log.indexes(changes), columns=rr.Arrows2D.columns(
        origins=origins, vectors=vectors, colors=[c for batch in tip_colors for c in batch]).partition(lengths=counts))
    log.static("comm/mode", rr.Points2D.from_fields(radii=[0.0], colors=[[235, 235, 235, 255]], show_labels=True))
    log.rec.send_columns(log.path("comm/mode"), indexes=log.indexes(changes), columns=rr.Points2D.columns(
        positions=[[0.0, mode_y]] * len(changes), labels=modes))


def _tip(path: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray]:
    """(origin, end) of an arrowhead ``length`` long along the end of ``path`` (P, 2)."""
    back = np.cumsum(np.linalg.norm(np.diff(path[::-1], axis=0), axis=1))
    j = min(int(np.searchsorted(back, length)) + 1, len(path) - 1)
    return path[::-1][j], path[-1]


def _strips(log: _Logger, name: str, changes: np.ndarray, batches: list[list[np.ndarray]], *, color: Rgba,
            radius: float) -> None:
    """Line strips that change at each switch (a mode without any gets an empty batch)."""
    log.static(name, rr.LineStrips2D.from_fields(colors=[color], radii=[radius], draw_order=10.0))
    log.rec.send_columns(log.path(name), indexes=log.indexes(changes), columns=rr.LineStrips2D.columns(
        strips=[s for batch in batches for s in batch]).partition(lengths=[len(b) for b in batches]))


# Viewer log levels of the events (others are INFO).
_LEVELS = {
    EventKind.DIVERGED: rr.TextLogLevel.ERROR,
    EventKind.ERROR: rr.TextLogLevel.ERROR,
    EventKind.INTERRUPTED: rr.TextLogLevel.WARN,
    EventKind.WARNING: rr.TextLogLevel.WARN,
    EventKind.UNPROVEN: rr.TextLogLevel.WARN,
}


def _events(log: _Logger, result: RunResult) -> None:
    if not result.events:
        return
    levels = [_LEVELS.get(event.kind, rr.TextLogLevel.INFO) for event in result.events]
    times = np.array([event.t for event in result.events], dtype=float)
    log.rec.send_columns(
        log.path("events"),
        indexes=[rr.TimeColumn("sim_time", duration=times)],
        columns=rr.TextLog.columns(text=[event.text for event in result.events], level=levels),
    )


# --------------------------------------------------------------------- world --


@dataclass(frozen=True)
class _Scene:
    """What the 3D entities of one run share."""

    log: _Logger
    shape: RobotShape
    frames: np.ndarray  # (F,) sample indices drawn
    points: np.ndarray  # (T, n, 3) controlled points at the shell's centre height
    colors: np.ndarray  # (n, 3)

    @property
    def n(self) -> int:
        return int(self.points.shape[1])

    def lift(self) -> np.ndarray:
        """(n, 3): each robot a little higher than the one before, so overlapping robots never z-fight."""
        out = np.zeros((self.n, 3))
        out[:, 2] = STAGGER_M * (np.arange(self.n) % 16)
        return out


def _yaw_quaternions(yaw: np.ndarray) -> np.ndarray:
    """xyzw quaternions of rotations by ``yaw`` about z, shape yaw.shape + (4,)."""
    return np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], axis=-1)


def _in_body(scene: _Scene, yaw: np.ndarray, offset: Sequence[float], height: float) -> np.ndarray:
    """(T, n, 3) points at ``offset`` (x, y) in each robot's frame (from the controlled point), at ``height``."""
    cos, sin = np.cos(yaw), np.sin(yaw)
    out = scene.points.copy()
    out[..., 0] += cos * offset[0] - sin * offset[1]
    out[..., 1] += sin * offset[0] + cos * offset[1]
    out[..., 2] = height
    return out


def _agents(scene: _Scene, result: RunResult) -> None:
    """Robots: their MJCF shell at true size and height, translucent with an outline, staggered (overlaps stay readable)."""
    shape, n, log = scene.shape, scene.n, scene.log
    mode: Any = "transparentfillmajorwireframe" if n <= OUTLINED_AGENTS else "solid"
    colors = [_rgba(c) if n <= OUTLINED_AGENTS else _rgba(c, SHELL_ALPHA) for c in scene.colors]
    if shape.half_sizes is not None and result.heading is not None:
        centers = _in_body(scene, result.heading, shape.offset, shape.z) + scene.lift()
        quaternions = _yaw_quaternions(result.heading)
        log.static("world/agents", rr.Boxes3D.from_fields(half_sizes=[shape.half_sizes] * n, colors=colors, fill_mode=mode))
        log.per_frame("world/agents", scene.frames, lambda rows: rr.Boxes3D.columns(
            centers=centers[rows].reshape(-1, 3), quaternions=quaternions[rows].reshape(-1, 4)).partition(
            lengths=[n] * len(rows)), items=n)
        _wheels_and_front(scene, result.heading)
        return
    centers = scene.points + scene.lift()
    log.static("world/agents", rr.Cylinders3D.from_fields(lengths=np.full(n, 2 * shape.half_height),
                                                          radii=np.full(n, shape.radius), colors=colors, fill_mode=mode))
    log.per_frame("world/agents", scene.frames, lambda rows: rr.Cylinders3D.columns(
        centers=centers[rows].reshape(-1, 3)).partition(lengths=[n] * len(rows)), items=n)


def _wheels_and_front(scene: _Scene, yaw: np.ndarray) -> None:
    """A wheeled robot's two wheels (dark discs on its axle) and a white front marker on its top face."""
    shape, n, log = scene.shape, scene.n, scene.log
    if shape.wheels is None:
        return
    radius, half_width, half_track = shape.wheels
    ax, az = shape.axle
    wheels = np.stack([_in_body(scene, yaw, (ax, side * half_track), az) for side in (1.0, -1.0)], axis=2)  # (T, n, 2, 3)
    # A cylinder's axis is z: turn it onto the robot's y axis (90 degrees about x), then by the yaw.
    half = np.sqrt(0.5)
    q_yaw = _yaw_quaternions(yaw)  # (T, n, 4) xyzw: (0, 0, s, c)
    s, c = q_yaw[..., 2], q_yaw[..., 3]
    axle_q = np.stack([c * half, s * half, s * half, c * half], axis=-1)  # q_yaw * q_x(90)
    axle_q = np.repeat(axle_q[:, :, None, :], 2, axis=2)
    log.static("world/wheels", rr.Cylinders3D.from_fields(lengths=np.full(2 * n, 2 * half_width), radii=np.full(2 * n, radius),
                                                          colors=[[25, 25, 25, 255]] * (2 * n), fill_mode="solid"))
    log.per_frame("world/wheels", scene.frames, lambda rows: rr.Cylinders3D.columns(
        centers=wheels[rows].reshape(-1, 3), quaternions=axle_q[rows].reshape(-1, 4)).partition(lengths=[2 * n] * len(rows)),
        items=2 * n)
    assert shape.half_sizes is not None
    front_x = shape.offset[0] + shape.half_sizes[0] * 0.7
    front = _in_body(scene, yaw, (front_x, 0.0), shape.top + 0.004) + scene.lift()
    size = [0.3 * shape.half_sizes[0], 0.25 * shape.half_sizes[1], 0.004]
    log.static("world/front", rr.Boxes3D.from_fields(half_sizes=[size] * n, colors=[[255, 255, 255, 255]] * n,
                                                     fill_mode="solid"))
    log.per_frame("world/front", scene.frames, lambda rows: rr.Boxes3D.columns(
        centers=front[rows].reshape(-1, 3), quaternions=q_yaw[rows].reshape(-1, 4)).partition(lengths=[n] * len(rows)),
        items=n)


def _leader_points(scene: _Scene, result: RunResult, axes: Sequence[str]) -> np.ndarray:
    """(T, 3): the leader's sphere, on its pin just above the robots' tops."""
    return _xyz(result.x_ref, axes, scene.shape.top + 2.0 * scene.shape.radius + STAGGER_M * 16)


def _leader(scene: _Scene, result: RunResult, axes: Sequence[str]) -> None:
    """The leader: a silver sphere on a pin above x0 and a ring on the floor around x0, so it is seen over the team."""
    shape, log = scene.shape, scene.log
    leader = _leader_points(scene, result, axes)
    log.static("world/leader", rr.Points3D.from_fields(colors=[_rgba(LEADER_COLOR)], radii=[0.45 * shape.radius],
                                                       labels=["x0"], show_labels=True))
    log.per_frame("world/leader", scene.frames, lambda rows: rr.Points3D.columns(positions=leader[rows]), items=1)
    pins = np.stack([leader * [1, 1, 0], leader], axis=1)  # (T, 2, 3): floor to sphere
    log.static("world/leader_pin", rr.LineStrips3D.from_fields(colors=[_rgba(LEADER_COLOR)], radii=[0.06 * shape.radius]))
    log.per_frame("world/leader_pin", scene.frames, lambda rows: rr.LineStrips3D.columns(strips=pins[rows]), items=2)
    angle = np.linspace(0, 2 * np.pi, 33)
    ring = 1.3 * shape.radius * np.column_stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)])
    rings = leader[:, None, :] * [1, 1, 0] + ring[None] + [0, 0, 0.008]  # (T, 33, 3)
    log.static("world/leader_ring", rr.LineStrips3D.from_fields(colors=[_rgba(LEADER_COLOR)], radii=[0.05 * shape.radius]))
    log.per_frame("world/leader_ring", scene.frames, lambda rows: rr.LineStrips3D.columns(strips=list(rings[rows])),
                  items=33)


def _ground(scene: _Scene, setup: Setup) -> None:
    """The leader's whole path on the floor, and a low-contrast floor just under the scene (+ a robot diameter)."""
    s, shape = setup.scenario, scene.shape
    path = _xyz(setup.reference.position(np.linspace(0.0, s.duration, 1200)), s.axes, 0.004)
    scene.log.static("world/leader_path", rr.LineStrips3D([path], colors=[_rgba(LEADER_COLOR, 0.6)], radii=[0.12 * shape.radius]))
    low, high = _bulk_bounds(scene.points[..., :2].reshape(-1, 2), path[:, :2])
    low, high = low - 2 * shape.radius, high + 2 * shape.radius
    scene.log.static("world/floor", rr.Boxes3D(centers=[[*(low + high) / 2, -0.003]], half_sizes=[[*(high - low) / 2, 0.002]],
                                               colors=[[38, 42, 48, 255]], fill_mode="solid"))


def _trails(scene: _Scene, result: RunResult, axes: Sequence[str]) -> None:
    """The last TRAIL_SECONDS of each path, as fixed-length strips redrawn at TRAIL_RATE_HZ.

    A team larger than OUTLINED_AGENTS gets the trails of its plotted agents only
    (a thousand trails converging are a hairball).
    """
    n = scene.n if scene.n <= OUTLINED_AGENTS else min(scene.n, PLOTTED_AGENTS)
    log = scene.log
    length = int(np.clip(TRAIL_POINTS // n, 4, 31)) - 1  # segments per trail
    stride = max(1, int(round(TRAIL_SECONDS / (result.t[1] - result.t[0]) / length)))
    trail_points = _xyz(result.x[:, :n], axes, 0.006)  # (T, n, 3), just above the floor
    log.static("world/trails", rr.LineStrips3D.from_fields(colors=[_rgba(c, 0.8) for c in scene.colors[:n]],
                                                           radii=np.full(n, 0.15 * scene.shape.radius)))

    def trails(rows: np.ndarray) -> Any:
        # Early frames repeat the first point: every strip has length + 1 points, gathered in one go.
        past = np.maximum(rows[:, None] - stride * np.arange(length, -1, -1)[None, :], 0)  # (F, L + 1)
        strips = trail_points[past].transpose(0, 2, 1, 3).reshape(len(rows) * n, length + 1, 3)
        return rr.LineStrips3D.columns(strips=strips).partition(lengths=[n] * len(rows))

    log.per_frame("world/trails", _frames(result.t, TRAIL_RATE_HZ), trails, items=n * (length + 1))


def _arrows(scene: _Scene, name: str, vectors: np.ndarray, *, color: Rgba, radius: float) -> None:
    """One arrow per robot from the centre of its top face; ``vectors (T, n, 3)``."""
    n = scene.n
    origins = scene.points + scene.lift() + [0.0, 0.0, scene.shape.half_height + 0.01]
    scene.log.static(name, rr.Arrows3D.from_fields(colors=[color] * n, radii=np.full(n, radius)))
    scene.log.per_frame(name, scene.frames, lambda rows: rr.Arrows3D.columns(
        vectors=vectors[rows].reshape(-1, 3), origins=origins[rows].reshape(-1, 3)).partition(lengths=[n] * len(rows)),
        items=2 * n)


BODY_RATE_HZ = 10.0  # clearance samples per second in the bodies plot (a large team's nearest pairs are not free)
TOUCHING_M = 0.005  # a clearance below this is drawn as a contact


def _discs(points: np.ndarray, radius: float, segments: int = 24) -> np.ndarray:
    """(..., segments + 1, 3) circles of ``radius`` about ``points (..., 3)`` in their horizontal plane."""
    angle = np.linspace(0.0, 2 * np.pi, segments + 1)
    ring = np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], axis=-1) * radius
    return points[..., None, :] + ring


def _bodies_world(scene: _Scene, result: RunResult, s: Any) -> None:
    """Each robot's formation place (a ghost), its safety disc (radius / 2: two discs touch at the safety distance),
    the filter's correction u - u_nom as an arrow (the motion of one second), and contacts as red points."""
    shape, n, log, axes = scene.shape, scene.n, scene.log, s.axes
    if result.target is not None:
        places = _xyz(result.target, axes, shape.z)
        log.static("world/places", rr.Cylinders3D.from_fields(lengths=np.full(n, 2 * shape.half_height),
                                                              radii=np.full(n, shape.radius), fill_mode="majorwireframe",
                                                              colors=[_rgba(c, 0.45) for c in scene.colors]))
        log.per_frame("world/places", scene.frames, lambda rows: rr.Cylinders3D.columns(
            centers=places[rows].reshape(-1, 3)).partition(lengths=[n] * len(rows)), items=n)
    if s.safety.enabled and s.safety.radius is not None:
        floor = _xyz(result.x, axes, 0.004)
        log.static("world/safety_discs", rr.LineStrips3D.from_fields(colors=[_rgba(c, 0.6) for c in scene.colors],
                                                                     radii=np.full(n, 0.02 * shape.radius)))
        log.per_frame("world/safety_discs", scene.frames, lambda rows: rr.LineStrips3D.columns(
            strips=_discs(floor[rows], s.safety.radius / 2).reshape(len(rows) * n, -1, 3)).partition(
            lengths=[n] * len(rows)), items=25 * n)
    if result.u_nominal is not None:
        _arrows(scene, "world/filter_correction", _xyz(result.u - result.u_nominal, axes, 0.0),
                color=_rgba(LIMIT_COLOR), radius=0.1 * shape.radius)
    if result.contact_t is not None and len(result.contact_t) and n > 1:
        touching = _touching_points(result, shape, axes)
        if touching is not None:
            times, points = touching
            log.rec.send_columns(log.path("world/contacts"), indexes=[rr.TimeColumn("sim_time", duration=times)],
                                 columns=rr.Points3D.columns(positions=points, colors=[[230, 40, 40, 255]] * len(points),
                                                             radii=[0.4 * shape.radius] * len(points)))


def _touching_points(result: RunResult, shape: RobotShape, axes: Sequence[str]) -> tuple[np.ndarray, np.ndarray] | None:
    """The midpoints of the closest pair at each stored sample whose clearance is below TOUCHING_M (None: none)."""
    footprint = result.metrics.safety.footprint_radius if result.metrics.safety is not None else shape.radius
    rows = np.searchsorted(result.t, np.asarray(result.contact_t)).clip(0, len(result.t) - 1)
    rows = np.unique(rows)
    distance, i, j = nearest_pairs(result.x[rows])
    near = distance - 2 * footprint < TOUCHING_M
    if not near.any():
        return None
    xyz = _xyz(result.x[rows], axes, shape.z + shape.half_height)
    mid = 0.5 * (xyz[np.arange(len(rows)), i] + xyz[np.arange(len(rows)), j])
    return result.t[rows][near], mid[near]


def _formation_frame(result: RunResult) -> RunResult:
    """What the error plots draw: a formation run's positions moved by its offsets onto the leader (``x - delta``)."""
    if result.target is None:
        return result
    return dataclasses.replace(result, x=result.x - result.target + result.x_ref[:, None, :])


def _bodies_plots(log: _Logger, result: RunResult) -> None:
    """The team's smallest clearance over time (at BODY_RATE_HZ), and when the filter acted and robots touched."""
    safety = result.metrics.safety
    if safety is None or result.metrics.agents < 2:
        return
    frames = _frames(result.t, BODY_RATE_HZ)
    distance, _, _ = nearest_pairs(result.x[frames])
    # Measured at BODY_RATE_HZ, drawn as a line through those samples (the run's own minimum is in the summary).
    clearance = np.interp(result.t, result.t[frames], distance - 2 * safety.footprint_radius)
    floor = 0.0 if safety.radius is None else safety.radius - 2 * safety.footprint_radius
    values = np.column_stack([clearance, np.zeros(len(result.t)), np.full(len(result.t), floor)])
    log.series("plots/bodies/clearance", values, colors=[_rgba(PERCENTILE_COLORS[0]), _rgba(LIMIT_COLOR), _rgba(BAND_COLOR)],
               labels=["min clearance", "touching (0)", "filter's safety distance"], widths=[1.6, 1.0, 1.0])
    marks = []
    for times in (result.filter_t, result.contact_t):
        mark = np.zeros(len(result.t))
        if times is not None and len(times):
            mark[np.unique(np.searchsorted(result.t, np.asarray(times)).clip(0, len(result.t) - 1))] = 1.0
        marks.append(mark)
    log.series("plots/bodies/activity", np.column_stack([marks[0], 1.1 * marks[1]]),
               colors=[_rgba(LIMIT_COLOR), [230, 40, 40, 255]], labels=["safety filter acted", "robot-robot contact"],
               widths=[1.2, 1.2])


def _cameras(scene: _Scene, result: RunResult, axes: Sequence[str]) -> None:
    """Pinhole cameras ``eye_wide`` and ``eye_narrow`` following the team and the leader, one per pane aspect."""
    shape, frames = scene.shape, scene.frames
    points = scene.points[frames]  # (F, n, 3)
    xy = points[..., :2]
    if scene.n > GRAPH_MAX_DRAWN:  # the bulk of a large team: a straggler must not shrink the others to dots
        low2, high2 = np.percentile(xy, 2, axis=1), np.percentile(xy, 98, axis=1)
    else:
        low2, high2 = xy.min(axis=1), xy.max(axis=1)
    leader = _leader_points(scene, result, axes)[frames]
    low = np.column_stack([np.minimum(low2, leader[:, :2]), np.zeros(len(frames))])
    high = np.column_stack([np.maximum(high2, leader[:, :2]), leader[:, 2] + 0.5 * shape.radius])
    for name, aspect in (("world/eye_wide", WIDE_ASPECT), ("world/eye_narrow", NARROW_ASPECT)):
        eye, target = follow_camera(low, high, result.t[frames], aspect=aspect, margin=CAMERA_MARGIN_RADII * shape.radius,
                                    min_extent=CAMERA_MIN_RADII * shape.radius)
        scene.log.static(name, rr.Pinhole(fov_y=CAMERA_FOV_Y, aspect_ratio=aspect, image_plane_distance=1e-3,
                                          color=[0, 0, 0, 0], line_width=0.0))
        scene.log.per_frame(name, frames, _pose_columns(frames, eye, look_rotation(eye, target)), items=1)


def _pose_columns(frames: np.ndarray, eye: np.ndarray, rotation: np.ndarray) -> Callable[[np.ndarray], Any]:
    """Transform3D columns of the camera poses (one per frame) for the frame rows of a chunk."""
    def columns(rows: np.ndarray) -> Any:
        at = np.searchsorted(frames, rows)
        return rr.Transform3D.columns(translation=eye[at], mat3x3=rotation[at])
    return columns


def _world(log: _Logger, setup: Setup, result: RunResult, shape: RobotShape, scale: float) -> None:
    """The 3D scene of one run: robots, leader, path, floor, trails, wind (and heading) arrows, the cameras."""
    s = setup.scenario
    log.static("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP)
    scene = _Scene(log=log, shape=shape, frames=_frames(result.t, WORLD_RATE_HZ), points=_xyz(result.x, s.axes, shape.z),
                   colors=agent_colors(s.agents))
    _agents(scene, result)
    _bodies_world(scene, result, s)
    _leader(scene, result, s.axes)
    _ground(scene, setup)
    _cameras(scene, result, s.axes)
    if len(result.t) > 1:
        _trails(scene, result, s.axes)
    # Wind d (m/s; the force is kv d): the run's strongest wind WIND_ARROW_RADII robot radii long (summary, view name).
    _arrows(scene, "world/wind", _xyz(result.d, s.axes, 0.0) * scale, color=_rgba(WIND_COLOR), radius=0.12 * shape.radius)
    log.static("world/wind", rr.AnyValues(arrow_scale_m_per_m_s=scale, what="wind disturbance d, the force is kv d"))
    if result.heading is not None and shape.wheels is None:
        yaw = result.heading
        heading = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=-1) * (1.3 * shape.radius)
        _arrows(scene, "world/heading", heading, color=[255, 255, 255, 255], radius=0.15 * shape.radius)


# --------------------------------------------------------------------- plots --


def _common(values: np.ndarray) -> bool:
    """Whether every agent has the same values ``(T, n)`` (to 1e-9 of their scale): drawn once then."""
    scale = float(np.max(np.abs(values))) if values.size else 0.0
    return values.shape[1] > 1 and float(np.max(np.ptp(values, axis=1))) <= 1e-9 * max(scale, 1e-300)


def _markers(log: _Logger, name: str, setup: Setup, result: RunResult, low: float, high: float) -> None:
    """Vertical lines from ``low`` to ``high``: the evaluation window's start and the topology switches."""
    window = result.metrics.transient_s
    switches = result.t[_mode_changes(result)[1:]]
    for entity, times, color, label in (("window", [window] if window <= result.t[-1] else [], WINDOW_COLOR,
                                         f"evaluation window from {window:g} s"),
                                        ("switches", switches, SWITCH_COLOR, "topology switch")):
        if len(times) == 0:
            continue
        t, values = vertical_markers(times, low, high)
        path = log.path(f"{name}/{entity}")
        log.rec.log(path, rr.SeriesLines(colors=[_rgba(color)], names=[label], widths=[1.0], aggregation_policy="Off"),
                    static=True)
        log.rec.send_columns(path, indexes=[rr.TimeColumn("sim_time", duration=t)], columns=rr.Scalars.columns(scalars=values))


def _constant(log: _Logger, name: str, value: float, *, color: np.ndarray, label: str, width: float = 1.2) -> None:
    """A horizontal line over the whole run (a band edge, a limit, a modelled floor)."""
    log.series(name, np.full(len(log.t), value), colors=[_rgba(color)], labels=[label], widths=[width])


def _shown_agents(agents: int) -> tuple[list[int], list, list[str]]:
    """The agents the plots draw (the first :data:`PLOTTED_AGENTS`), their colours and legend names."""
    colors = agent_colors(agents)
    shown = list(range(min(agents, PLOTTED_AGENTS)))
    return shown, [_rgba(colors[i]) for i in shown], [f"agent {i + 1}" for i in shown]


def _axis_plots(log: _Logger, setup: Setup, result: RunResult, a: int, axis: str) -> None:
    """The time series of one axis; each entity's lines are the shown agents, with the references first."""
    s = setup.scenario
    shown, agent_rgba, names = _shown_agents(s.agents)
    thin = [1.5] * len(shown)
    error = result.x[:, :, a] - result.x_ref[:, None, a]  # (T, n)
    v0 = setup.reference.velocity_at(result.t)[:, a]
    leader = _rgba(LEADER_COLOR)
    # The reference first (drawn under the agents), wide and opaque: agents on it stay visible, its legend matches.
    log.series(f"plots/position/{axis}", np.column_stack([result.x_ref[:, a], result.x[:, shown, a]]),
               colors=[leader] + agent_rgba, labels=[f"x0 leader ({axis})"] + [f"{k} ({axis})" for k in names],
               widths=[5.0] + thin)
    log.series(f"plots/error/{axis}",
               np.column_stack([error[:, shown], np.sqrt(np.mean(error**2, axis=1)), np.max(np.abs(error), axis=1)]),
               colors=agent_rgba + [_rgba(TEAM_RMS_COLOR), _rgba(TEAM_MAX_COLOR)],
               labels=[f"{k} ({axis})" for k in names] + [f"team rms ({axis})", f"team max |x - x0| ({axis})"],
               widths=thin + [3.0, 1.5])
    tol = s.metrics.settling_tolerance
    log.series(f"plots/error/{axis}/band", np.full((len(result.t), 2), [tol, -tol]), colors=[_rgba(BAND_COLOR)] * 2,
               labels=[f"settling band +{tol:g} m", f"settling band -{tol:g} m"], widths=[1.0, 1.0])
    log.series(f"plots/leader_velocity/{axis}", np.column_stack([v0, result.v[:, shown, a]]),
               colors=[leader] + agent_rgba, labels=[f"v0 leader ({axis})"] + [f"{k} v ({axis})" for k in names],
               widths=[5.0] + thin)
    if estimates_disturbance(result):
        _observer_axis_plots(log, setup, result, a, axis)


def _observer_axis_plots(log: _Logger, setup: Setup, result: RunResult, a: int, axis: str) -> None:
    """d (once when the team shares it) and each agent's d_hat; d - d_hat per agent and the team rms (DOBC runs)."""
    s = setup.scenario
    shown, agent_rgba, names = _shown_agents(s.agents)
    colors = agent_colors(s.agents)  # d per agent, translucent
    d, d_hat = result.d[:, :, a], result.d_hat[:, :, a]
    if _common(d):
        truth, truth_colors, truth_names = d[:, :1], [_rgba(TEAM_RMS_COLOR)], [f"d, every agent ({axis})"]
    else:
        truth, truth_colors = d[:, shown], [_rgba(colors[i], 0.5) for i in shown]
        truth_names = [f"d {k} ({axis})" for k in names]
    log.series(f"plots/disturbance/{axis}", np.column_stack([truth, d_hat[:, shown]]), colors=truth_colors + agent_rgba,
               labels=truth_names + [f"d_hat {k} ({axis})" for k in names],
               widths=[5.0] * truth.shape[1] + [1.5] * len(shown))
    estimation = d - d_hat
    log.series(f"plots/estimation_error/{axis}", np.column_stack([estimation[:, shown], np.sqrt(np.mean(estimation**2, axis=1))]),
               colors=agent_rgba + [_rgba(TEAM_RMS_COLOR)], labels=[f"{k} d - d_hat ({axis})" for k in names] + [f"team rms ({axis})"],
               widths=[1.5] * len(shown) + [3.0])


def _log_range(values: np.ndarray) -> tuple[float, float]:
    """The span of finite log10 values, for markers that cross the plot."""
    finite = values[np.isfinite(values) & (values > np.log10(LOG10_FLOOR))]
    return (float(np.floor(finite.min())), float(np.ceil(finite.max()))) if finite.size else (-3.0, 1.0)


def _team_plots(log: _Logger, setup: Setup, result: RunResult) -> None:
    """Over every agent: |x_i - x0| per shown agent and team rms on a log scale; percentiles of |x_i - x0|."""
    s = setup.scenario
    norms = np.linalg.norm(result.x - result.x_ref[:, None, :], axis=2)  # (T, n)
    shown = list(range(min(s.agents, PLOTTED_AGENTS)))
    colors = agent_colors(s.agents)
    rms = np.sqrt(np.mean(norms**2, axis=1))
    values = _log10(np.column_stack([norms[:, shown], rms]))
    log.series("plots/error_log10", values, colors=[_rgba(colors[i]) for i in shown] + [_rgba(TEAM_RMS_COLOR)],
               labels=[f"log10 |x_{i + 1} - x0|" for i in shown] + ["log10 team rms |x - x0|"],
               widths=[1.2] * len(shown) + [3.0])
    tol = s.metrics.settling_tolerance
    _constant(log, "plots/error_log10/band", float(np.log10(tol)), color=BAND_COLOR, label=f"settling band {tol:g} m")
    _markers(log, "plots/error_log10", setup, result, *_log_range(values))
    small = s.agents < 20  # a 95th percentile of a few agents is their maximum: not drawn
    stats = [np.percentile(norms, 50, axis=1)] + ([] if small else [np.percentile(norms, 95, axis=1)]) + [norms.max(axis=1)]
    keys = ["p50"] + ([] if small else ["p95"]) + ["max"]
    palette = [PERCENTILE_COLORS[0]] + ([] if small else [PERCENTILE_COLORS[1]]) + [PERCENTILE_COLORS[2]]
    log.series("plots/error_norms", np.column_stack(stats), colors=[_rgba(c) for c in palette],
               labels=[f"{k} over {s.agents} agents of |x_i - x0| [m]" for k in keys], widths=[2.5] + [1.5] * (len(keys) - 1))
    log.series("plots/error_norms_log10", _log10(np.column_stack(stats)), colors=[_rgba(c) for c in palette],
               labels=[f"log10 {k} |x_i - x0|" for k in keys], widths=[2.5] + [1.5] * (len(keys) - 1))
    _constant(log, "plots/error_norms_log10/band", float(np.log10(tol)), color=BAND_COLOR, label=f"settling band {tol:g} m")
    if estimates_disturbance(result):
        _estimation_log(log, setup, result)


def _estimation_log(log: _Logger, setup: Setup, result: RunResult) -> None:
    """log10 of the team rms of d - d_hat per axis, with the modelled floor where the plant has one."""
    s = setup.scenario
    axis_colors = [_rgba(c) for c in AXIS_COLORS]
    estimation = result.d - result.d_hat
    values = _log10(np.sqrt(np.mean(estimation**2, axis=1)))
    log.series("plots/estimation_error_log10", values, colors=axis_colors[: s.n_axes],
               labels=[f"log10 team rms d - d_hat ({axis}) [m/s]" for axis in s.axes], widths=[2.0] * s.n_axes)
    floor = estimation_floor(setup, result)
    if floor is not None and floor > 0:
        _constant(log, "plots/estimation_error_log10/floor", float(np.log10(floor)), color=FLOOR_COLOR,
                  label=f"servo-lag floor (m/kv) rms x0'' = {floor:.3g} m/s")
    _markers(log, "plots/estimation_error_log10", setup, result, *_log_range(values))


def _effort_plots(log: _Logger, setup: Setup, result: RunResult, shape: RobotShape) -> None:
    """Commanded speed |u_i| (shown agents, team max); wheel-speed targets; robots at an actuator limit."""
    s = setup.scenario
    shown = list(range(min(s.agents, PLOTTED_AGENTS)))
    colors = agent_colors(s.agents)
    speed = np.linalg.norm(result.u, axis=2)  # (T, n)
    log.series("plots/control_effort/speed", np.column_stack([speed[:, shown], speed.max(axis=1)]),
               colors=[_rgba(colors[i]) for i in shown] + [_rgba(TEAM_MAX_COLOR)],
               labels=[f"|u_{i + 1}| [m/s]" for i in shown] + [f"team max |u| over {s.agents} agents"],
               widths=[1.2] * len(shown) + [2.5])
    if shape.wheels is not None and result.heading is not None:
        radius, _, half_track = shape.wheels
        T, n = result.heading.shape
        yaw = result.heading.reshape(-1)
        targets = wheel_speed_targets(result.u.reshape(T * n, 2), np.cos(yaw), np.sin(yaw), handle_offset=-shape.axle[0],
                                      track=2 * half_track, wheel_radius=radius)  # the plant's own map, every sample
        fastest = np.abs(targets).max(axis=1).reshape(T, n)
        log.series("plots/control_effort/wheels", np.column_stack([fastest[:, shown], fastest.max(axis=1)]),
                   colors=[_rgba(colors[i]) for i in shown] + [_rgba(TEAM_MAX_COLOR)],
                   labels=[f"faster wheel of {i + 1} [rad/s]" for i in shown] + ["team max [rad/s]"],
                   widths=[1.2] * len(shown) + [2.5])
        _constant(log, "plots/control_effort/wheels/limit", WHEEL_SPEED_LIMIT, color=LIMIT_COLOR,
                  label=f"wheel-speed limit {WHEEL_SPEED_LIMIT:g} rad/s")
    hits, saturation = result.limit_hits, result.metrics.saturation
    if hits is None or saturation is None:
        return
    # Robots at each limit per stored sample: the largest count over the periods it stands for.
    at = np.zeros((len(result.t), len(saturation.limits)))
    rows = np.clip(np.searchsorted(result.t, hits.t + 1e-9) - 1, 0, len(result.t) - 1)
    np.maximum.at(at, rows, hits.robots)
    log.series("plots/control_effort/at_limit", at, colors=[_rgba(LIMIT_COLOR), [255, 200, 60, 255], [200, 120, 255, 255]][
        : len(saturation.limits)], labels=[f"robots at the {limit.limit}" for limit in saturation.limits],
               widths=[2.0] * len(saturation.limits), aggregation="Max")  # a zoomed-out plot keeps each peak


def _compare_plots(rec: rr.RecordingStream, setup: Setup, runs: Sequence[RecordedRun]) -> None:
    """``compare/summary`` and, when both runs stored the same samples, ``compare/error/<axis>`` and ``compare/error_log10``."""
    s = setup.scenario
    rec.log("compare/summary", rr.TextDocument(compare_markdown([(run.name, run.result.metrics) for run in runs]),
                                               media_type=rr.MediaType.MARKDOWN), static=True)
    runs = [run for run in runs if len(run.result.t)]
    if len(runs) < 2 or any(len(run.result.t) != len(runs[0].result.t) for run in runs):
        return
    log = _Logger(rec, "", runs[0].result.t)
    colors = [[90, 200, 255, 255], [255, 110, 90, 255]]
    names = [run.name for run in runs]
    for a, axis in enumerate(s.axes):
        rms = np.column_stack([np.sqrt(np.mean((r.x[:, :, a] - r.x_ref[:, None, a]) ** 2, axis=1)) for r in (run.result for run in runs)])
        log.series(f"compare/error/{axis}", rms, colors=colors, labels=[f"team rms x - x0 ({axis}): {k}" for k in names],
                   widths=[2.0, 2.0])
    rms = np.column_stack([np.sqrt(np.mean(np.sum((r.x - r.x_ref[:, None, :]) ** 2, axis=2), axis=1))
                           for r in (run.result for run in runs)])
    values = _log10(rms)
    log.series("compare/error_log10", values, colors=colors, labels=[f"log10 team rms |x - x0|: {k}" for k in names],
               widths=[2.0, 2.0])
    _markers(log, "compare/error_log10", setup, runs[0].result, *_log_range(values))


# ---------------------------------------------------------------------- runs --


def _decay_note(setup: Setup, result: RunResult) -> str:
    """What the log10 views show, measured: the tracking error's decay and the estimation error's floor or decay."""
    s, m = setup.scenario, result.metrics
    norms = np.linalg.norm(result.x - result.x_ref[:, None, :], axis=2)
    start = float(np.sqrt(np.mean(norms[0] ** 2)))
    window = m.tracking.rms_after_transient
    text = (f"log10 views: the team rms |x - x0| goes from {start:.3g} m at t = 0 to {window:.3g} m rms after "
            f"{m.transient_s:g} s" if window is not None else "log10 views: no samples in the evaluation window")
    if not estimates_disturbance(result):
        return text + f"; {LAW_NAMES[m.law]} estimates no disturbance (d_hat = 0)"
    rms = m.disturbance.rms_estimation_error_after_transient
    if rms is None:
        return text
    floor = estimation_floor(setup, result)
    if floor is not None:
        return (text + f"; d - d_hat does not decay to zero: it settles at {rms:.3g} m/s, the servo-lag term "
                f"(m/kv) x0'' that the observer absorbs as part of the disturbance (modelled: {floor:.3g} m/s, "
                "orange line; docs/theory.md, section 4)")
    early = np.sqrt(np.mean((result.d - result.d_hat)[result.t <= min(1.0, m.transient_s)] ** 2))
    if s.plant.kind == PlantKind.MUJOCO:
        return text + (f"; d - d_hat settles at {rms:.3g} m/s: the drive's lag and slip, which the observer absorbs "
                       "(not modelled here)")
    decays = rms < 0.1 * early
    return text + (f"; d - d_hat decays from {early:.3g} to {rms:.3g} m/s" if decays
                   else f"; d - d_hat stays near {rms:.3g} m/s (from {early:.3g} m/s in the first second)")


def _display_notes(setup: Setup, result: RunResult, shape: RobotShape, scale: float, peak: float) -> list[str]:
    """How the 3D view and the plots draw this run (the Summary's last lines)."""
    n = setup.scenario.agents
    if shape.half_sizes is not None:
        body = (f"3D: robots drawn as their MJCF chassis ({' x '.join(f'{2 * v:g}' for v in shape.half_sizes)} m) with "
                "wheels and a white front marker; trails, wind and errors are at the controlled handle point; ")
    else:
        body = f"3D: robots drawn as their MJCF cylinders (r {shape.radius:g} m, h {2 * shape.half_height:g} m), translucent; "
    body += (f"wind arrows: {WIND_ARROW_RADII:g} robot radii = the strongest wind, {peak:.3g} m/s ({scale:.3g} m per m/s); "
             "leader x0 = silver sphere and ring; the camera follows the team")
    plots = f"plots: agents 1-{min(n, PLOTTED_AGENTS)} of {n} drawn" + ("" if n <= PLOTTED_AGENTS else "; rms, max and "
                                                                         "percentiles over all agents")
    return [body, plots, _decay_note(setup, result)]


def _check_law(run: RecordedRun) -> None:
    """A run shows the verdict of the law it executed, never another's (a ValueError)."""
    if run.certificate.law != run.result.metrics.law:
        raise ValueError(f"run {run.name!r} executed {run.result.metrics.law.value} but is logged with the certificate "
                         f"of {run.certificate.law.value}")


def has_impairments(setup: Setup) -> bool:
    """The scenario's network or sensing is not perfect (the recording then has the network plots)."""
    s = setup.scenario
    return s.network.delay > 0 or s.network.loss > 0 or s.sensing.position_noise > 0


def _network_plots(log: _Logger, setup: Setup, result: RunResult) -> None:
    """``plots/network/loss_rate`` (the team's and the worst links', running) and ``plots/measured/<axis>`` (measured - true).

    Every message is late by exactly ``network.delay`` periods: the summary says so, no view draws a straight line.

    From the run's own impairment streams (the same draws as the controller's, replayed:
    :meth:`~consensus_mj.control.network.ImpairmentStreams.replay`).
    """
    from ..control.network import ImpairmentStreams
    from ..model.network import links_of

    s = setup.scenario
    links = links_of(setup.graphs)
    index = np.rint(result.t / s.controller.control_period).astype(np.int64)
    shown = min(s.agents, PLOTTED_AGENTS)
    streams = ImpairmentStreams(setup.impairment_seed, n=s.agents, axes=s.n_axes, links=links.n_all, loss=s.network.loss,
                                noise=s.sensing.position_noise)
    noise, lost = streams.replay(int(index[-1]) + 1, agents=shown)
    cumulative = np.cumsum(lost, axis=0)[index] if lost is not None else np.zeros((len(index), links.n_all))
    sent = (index + 1)[:, None] * np.ones((1, links.n_all))
    series = loss_series(cumulative, sent, links.labels())
    colors = agent_colors(10)[[0, 2, 4, 5, 6, 9, 1]]  # the palette without its red (the configured rate's) and orange
    log.series("plots/network/loss_rate", series.values,
               colors=[_rgba(TEAM_RMS_COLOR)] + [_rgba(colors[j % len(colors)]) for j in range(len(series.links))],
               labels=series.labels, widths=[3.0] + [1.5] * len(series.links))
    _constant(log, "plots/network/loss_rate/configured", s.network.loss, color=LIMIT_COLOR,
              label=f"network.loss = {s.network.loss:g} (configured)")
    agent_rgb = agent_colors(s.agents)[:shown]
    for a, axis in enumerate(s.axes):
        # The noise itself, at its own scale (0.5 mm on a 5 m path would be invisible beside the position).
        error = noise[index, :, a] if noise is not None else np.zeros((len(index), shown))
        log.series(f"plots/measured/{axis}", error, colors=[_rgba(rgb) for rgb in agent_rgb],
                   labels=[f"agent {i + 1} measured - true ({axis})" for i in range(shown)], widths=[1.0] * shown)


def log_run(rec: rr.RecordingStream, setup: Setup, run: RecordedRun, *, title: str, video: Path | None = None,
            sweep_rank: SweepRank | None = None) -> None:
    """Log one run under ``run.root``, its Summary and Conditions from ``run.certificate``.

    Parameters
    ----------
    rec : RecordingStream
    setup : Setup
        The realized scenario the run executed (graphs, reference).
    run : RecordedRun
    title : str
        Heading of the Summary and Conditions panes.
    video : Path, optional
        An MP4 of the run to show as ``<root>video``.
    sweep_rank : SweepRank, optional
        Where this run ranks in the sweep it was picked from (``sweep --record-worst``).

    Raises
    ------
    ValueError
        ``run.certificate`` is not of the law the run executed.
    """
    _check_law(run)
    result, certificate = run.result, run.certificate
    s = setup.scenario
    log = _Logger(rec, run.root, result.t)
    shape = robot_shape(s.plant.robot, handle_offset=s.plant.handle_offset)
    scale, peak = wind_scale(result, shape) if len(result.t) else (0.0, 0.0)
    notes = _display_notes(setup, result, shape, scale, peak) if len(result.t) else []
    summary = summary_markdown(s, result, certificate, title, notes=notes, sweep=sweep_rank)
    log.static("summary", rr.TextDocument(summary, media_type=rr.MediaType.MARKDOWN))
    log.static("conditions", rr.TextDocument(conditions_markdown(s, result, certificate, title), media_type=rr.MediaType.MARKDOWN))
    _events(log, result)
    _comm(log, setup, result)
    if len(result.t):
        _world(log, setup, result, shape, scale)
        tracked = _formation_frame(result)
        for a, axis in enumerate(s.axes):
            _axis_plots(log, setup, tracked, a, axis)
        _team_plots(log, setup, tracked)
        _effort_plots(log, setup, result, shape)
        _bodies_plots(log, result)
        if has_impairments(setup):
            _network_plots(log, setup, result)
    if video is not None:
        log_video(rec, log.path("video"), Path(video))


def log_video(rec: rr.RecordingStream, entity: str, path: Path) -> None:
    """An MP4 (frame i at sim time i / fps, as :mod:`consensus_mj.io.render` writes it) as an AssetVideo with frame references."""
    asset = rr.AssetVideo(path=path)
    rec.log(entity, asset, static=True)
    timestamps = asset.read_frame_timestamps_nanos()
    rec.send_columns(
        entity,
        indexes=[rr.TimeColumn("sim_time", duration=np.asarray(timestamps, dtype=np.int64) * 1e-9)],
        columns=rr.VideoFrameReference.columns_nanos(timestamps),
    )


# ----------------------------------------------------------------- blueprint --


def _legend(series: int) -> rrb.PlotLegend:
    """A small legend in a corner, hidden when it would cover the data (the colours are the agents' everywhere)."""
    return rrb.PlotLegend(corner=rrb.Corner2D.RightTop, visible=series <= LEGEND_SERIES)


def _view(origin: str, name: str, lines: int, duration: float | None = None) -> Any:
    """A time-series view over the whole run (``duration`` [s]: the markers' NaN breaks must not set the range)."""
    axis = None if duration is None else rrb.TimeAxis(view_range=rrb.TimeRange(
        start=rrb.TimeRangeBoundary.absolute(seconds=0.0), end=rrb.TimeRangeBoundary.absolute(seconds=duration)))
    return rrb.TimeSeriesView(origin=origin, name=name, plot_legend=_legend(lines), axis_x=axis)


@dataclass(frozen=True)
class _Layout:
    """What the blueprint needs to know of a run besides its root."""

    axes: tuple[str, ...]
    n_agents: int
    observed: bool  # the run has an observer (DOBC): its d_hat views are drawn
    wheeled: bool
    duration: float | None
    network: bool = False  # the run has network or sensing impairments: its message and measurement views are drawn
    bodies: bool = False  # the team has more than one robot: its clearance, filter and contact views are drawn


def _plot_tabs(root: str, prefix: str, layout: _Layout) -> list[Any]:
    """The time-series tabs of one run, the reviewer's first question first."""
    shown = min(layout.n_agents, PLOTTED_AGENTS)
    p = f"{root}plots/"
    axes = layout.axes

    def _plot(origin: str, name: str, lines: int) -> Any:
        return _view(origin, name, lines, layout.duration)
    tabs = [rrb.Vertical(
        _plot(f"{p}error_log10", f"{prefix}log10 |x_i - x0| per agent, team rms, settling band, window start, switches", shown + 6),
        *[_plot(f"{p}error/{a}", f"{prefix}x - x0 ({a}) [m], team rms, team max, band", shown + 4) for a in axes],
        row_shares=[2] + [1] * len(axes), name=f"{prefix}tracking error")]
    tabs.append(rrb.Vertical(*[_plot(f"{p}position/{a}", f"{prefix}position {a} [m] vs leader x0 (Fig. 2/3/5)", shown + 1)
                               for a in axes], name=f"{prefix}position"))
    if layout.observed:
        tabs.append(rrb.Vertical(*[_plot(f"{p}disturbance/{a}", f"{prefix}wind d and each agent's estimate d_hat ({a}) [m/s] "
                                         "(Fig. 4)", shown + 2) for a in axes], name=f"{prefix}disturbance"))
        tabs.append(rrb.Vertical(
            _plot(f"{p}estimation_error_log10", f"{prefix}log10 team rms d - d_hat [m/s], modelled floor", len(axes) + 3),
            *[_plot(f"{p}estimation_error/{a}", f"{prefix}d - d_hat ({a}) [m/s]", shown + 1) for a in axes],
            row_shares=[2] + [1] * len(axes), name=f"{prefix}estimation error"))
    effort = [_plot(f"{p}control_effort/speed", f"{prefix}commanded speed |u| [m/s] (the servo limits its force, "
                    "kv |u - q'|: below)", shown + 1)]
    if layout.wheeled:
        effort.append(_plot(f"{p}control_effort/wheels", f"{prefix}wheel-speed targets [rad/s] vs limit", shown + 2))
    effort.append(_plot(f"{p}control_effort/at_limit", f"{prefix}robots at an actuator limit (MuJoCo's servo force)", 3))
    tabs.append(rrb.Vertical(*effort, name=f"{prefix}control effort"))
    tabs.append(rrb.Vertical(*[_plot(f"{p}leader_velocity/{a}", f"{prefix}leader velocity estimate v ({a}) vs v0 [m/s]",
                                     shown + 1) for a in axes], name=f"{prefix}leader velocity"))
    if layout.n_agents > PLOTTED_AGENTS:
        tabs.append(rrb.Vertical(
            _plot(f"{p}error_norms", f"{prefix}|x_i - x0| over all {layout.n_agents} agents: p50, p95, max [m]", 3),
            _plot(f"{p}error_norms_log10", f"{prefix}log10 |x_i - x0| over all agents", 4), name=f"{prefix}whole team"))
    if layout.bodies:
        tabs.append(rrb.Vertical(
            _plot(f"{p}bodies/clearance", f"{prefix}smallest clearance (centre distance - 2 footprint radii) [m], the "
                  "filter's safety distance", 3),
            _plot(f"{p}bodies/activity", f"{prefix}safety filter acted / robots touched", 2), row_shares=[2, 1],
            name=f"{prefix}bodies"))
    if layout.network:
        tabs.append(rrb.Vertical(
            _plot(f"{p}network/loss_rate", f"{prefix}share of messages lost so far: the team and its {WORST_LINKS} most "
                  "lossy links, the configured rate", WORST_LINKS + 2),
            name=f"{prefix}network"))
        tabs.append(rrb.Vertical(*[_plot(f"{p}measured/{a}", f"{prefix}position measurement error: measured - true ({a}) [m]",
                                         shown) for a in axes], name=f"{prefix}measurement noise"))
    return tabs


def _world_view(root: str, prefix: str, *, video: bool, narrow: bool) -> Any:
    """The 3D view through the camera that fits its pane (and the MuJoCo video beside it)."""
    eye = "eye_narrow" if narrow or video else "eye_wide"
    world: Any = rrb.Spatial3DView(origin=f"{root}world", name=f"{prefix}3D: team, leader x0 (silver), wind (3 radii = max |d|)",
                                   eye_controls=rrb.EyeControls3D(tracking_entity=f"{root}world/{eye}"),
                                   line_grid=rrb.LineGrid3D(visible=False))
    if video:
        world = rrb.Horizontal(world, rrb.Spatial2DView(origin=f"{root}video", name=f"{prefix}MuJoCo camera (video.mp4)"),
                               name=f"{prefix}3D and MuJoCo")
    return world


def _graph_view(root: str, prefix: str, n_agents: int) -> Any:
    """The drawn graph (its mode and time on it), or its summary for a team too large to draw."""
    name = f"{prefix}graph: who listens to whom"
    if n_agents > GRAPH_MAX_DRAWN:
        return rrb.TextDocumentView(origin=f"{root}comm/summary", name=name)
    x_range, y_range = graph_layout(n_agents).bounds()
    return rrb.Spatial2DView(origin=f"{root}comm", name=name, visual_bounds=rrb.VisualBounds2D(x_range=x_range, y_range=y_range))


def _panels() -> list[Any]:
    """Side panels collapsed: the views get the window (the time panel keeps its play bar)."""
    return [rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"), rrb.TimePanel(state="collapsed")]


def _text_views(root: str, prefix: str, graph: Any | None) -> list[Any]:
    """Summary, Conditions, the graph and the events of one run (tabs below the 3D view)."""
    views = [rrb.TextDocumentView(origin=f"{root}summary", name=f"{prefix}summary"),
             rrb.TextDocumentView(origin=f"{root}conditions", name=f"{prefix}conditions")]
    return views + ([graph] if graph is not None else []) + [rrb.TextLogView(origin=f"{root}events", name=f"{prefix}events")]


def compare_title(rms: Mapping[str, float | None]) -> str:
    """The first tab's title of a comparison: the improvement and both rms (``rms`` by run name, DOBC first)."""
    values = list(rms.values())
    ratio = rms_ratio(values[1], values[0]) if len(values) == 2 else None
    if ratio is None or values[0] is None or values[1] is None:
        return "DOBC vs open: team rms |x - x0|"
    return f"DOBC vs open: {ratio:.1f}x smaller rms ({values[0]:.3g} vs {values[1]:.3g} m after the transient)"


def build_blueprint(
    runs: Sequence[tuple[str, str]],
    axes: Sequence[str],
    *,
    n_agents: int = 1,
    videos: Collection[str] = frozenset(),
    observed: Collection[str] | None = None,
    wheeled: bool = False,
    title: str | None = None,
    duration: float | None = None,
    network: bool = False,
    bodies: bool = False,
) -> rrb.Blueprint:
    """Layout: 3D view (beside the MuJoCo video), summary / graph / events below; plots in tabs on the right.

    Parameters
    ----------
    runs : list of (root, display name)
        One entry for a single run (root ``""``), two for a comparison (3D views side by side,
        the ``compare/`` views first).
    axes : sequence of str
    n_agents : int
        Team size (which legends fit, whether the graph is drawn).
    videos : collection of str
        Roots that have a ``<root>video``.
    observed : collection of str, optional
        Roots of runs with an observer (default: every root but ``open/``); the others get no d_hat views.
    wheeled : bool
        The robots have wheels (a wheel-speed view).
    title : str, optional
        A comparison's first tab title (:func:`compare_title`).
    duration : float, optional
        The runs' length [s]: every plot shows all of it.
    network : bool
        The runs have network or sensing impairments: the network tabs are added.
    bodies : bool
        The team has more than one robot: the bodies tab (clearance, filter, contacts) is added.
    """
    observed = {root for root, _ in runs if root != "open/"} if observed is None else set(observed)

    def layout(root: str) -> _Layout:
        return _Layout(tuple(axes), n_agents, root in observed, wheeled, duration, network, bodies)

    if len(runs) == 1:
        root, _ = runs[0]
        world = _world_view(root, "", video=root in videos, narrow=False)
        left = rrb.Vertical(world, rrb.Tabs(*_text_views(root, "", _graph_view(root, "", n_agents))), row_shares=[1, 1])
        return rrb.Blueprint(rrb.Horizontal(left, rrb.Tabs(*_plot_tabs(root, "", layout(root))), column_shares=[1, 1]),
                             *_panels())
    compare = [_view(f"compare/error/{axis}", f"team rms x - x0 ({axis}) [m], both runs", 2, duration) for axis in axes]
    compare.insert(0, _view("compare/error_log10", "log10 team rms |x - x0|, both runs, window start, switches", 4, duration))
    worlds, below = [], [rrb.TextDocumentView(origin="compare/summary", name="DOBC vs open")]
    plot_tabs = [rrb.Vertical(*compare, row_shares=[2] + [1] * len(axes), name=title or compare_title({}))]
    for i, (root, name) in enumerate(runs):
        prefix = f"{_short(name)} "
        worlds.append(_world_view(root, prefix, video=root in videos, narrow=not videos))
        below += _text_views(root, prefix, _graph_view(root, "", n_agents) if i == 0 else None)
        plot_tabs += _plot_tabs(root, prefix, layout(root))
    # Side by side, unless videos make each world view two panes wide.
    left = rrb.Vertical(rrb.Horizontal(*worlds) if not videos else rrb.Vertical(*worlds), rrb.Tabs(*below), row_shares=[1, 1])
    return rrb.Blueprint(rrb.Horizontal(left, rrb.Tabs(*plot_tabs), column_shares=[1, 1]), *_panels())


# ------------------------------------------------------------------- writing --


def viewer_reachable(url: str, *, timeout: float = 1.0) -> bool:
    """Whether something listens at the host and port of a viewer URL."""
    parsed = urllib.parse.urlsplit(url.replace("rerun+", "", 1))
    try:
        with socket.create_connection((parsed.hostname or "127.0.0.1", parsed.port or 9876), timeout=timeout):
            return True
    except OSError:
        return False


def _stream(rec: rr.RecordingStream, prepared: Prepared, runs: Sequence[RecordedRun], *, videos: Mapping[str, Path],
            disconnect: bool = True, sweep_rank: SweepRank | None = None) -> None:
    rec.send_recording_name(" vs ".join(run.name for run in runs))
    for run in runs:
        log_run(rec, prepared.setup, run, title=f"{prepared.scenario.name}: {run.name}", video=videos.get(run.root),
                sweep_rank=sweep_rank)
    if len(runs) > 1:
        _compare_plots(rec, prepared.setup, runs)
    rec.flush()
    if disconnect:
        rec.disconnect()


def _blueprint_of(prepared: Prepared, recorded: Sequence[RecordedRun], videos: set[str]) -> rrb.Blueprint:
    """The layout of these runs (:func:`build_blueprint`) from what they are."""
    s = prepared.scenario
    title = compare_title({run.name: run.result.metrics.tracking.rms_after_transient for run in recorded})
    return build_blueprint([(run.root, run.name) for run in recorded], s.axes, n_agents=s.agents, videos=videos,
                           observed={run.root for run in recorded if estimates_disturbance(run.result)},
                           wheeled=s.plant.robot == Robot.DIFF_DRIVE, title=title,
                           duration=max(float(run.result.t[-1]) if len(run.result.t) else 0.0 for run in recorded) or None,
                           network=has_impairments(prepared.setup), bodies=s.agents > 1)


def write_recording(
    path: Path | None,
    prepared: Prepared,
    runs: Sequence[RecordedRun | tuple[str, str, RunResult, Certificate]],
    *,
    application_id: str = "consensus_mj",
    recording_id: str | None = None,
    connect: str | None = None,
    videos: Mapping[str, Path | None] | None = None,
    sweep_rank: SweepRank | None = None,
) -> list[str]:
    """Write runs to an ``.rrd`` file (atomically) and/or stream them to a viewer.

    The file and the viewer get separate streams, so a viewer that is slow or
    gone never costs the file.

    Parameters
    ----------
    path : Path or None
        Output file; the recording is built in memory and written to a
        temporary file, then renamed, so a crash never leaves a half-written
        recording and a write error is a WriteFault. None: no file.
    prepared : Prepared
        The scenario and set-up the runs share (a comparison's open run has the same set-up).
    runs : sequence of RecordedRun or (root, display name, result, certificate)
        ``("", name, result, certificate)`` for one run; ``("dobc/", ...), ("open/", ...)``
        for a comparison, each with the certificate of its own law (:func:`recorded_runs`).
        An empty name is replaced by :func:`run_name`.
    connect : str or None
        gRPC URL of a running viewer (``rerun+http://127.0.0.1:9876/proxy``).
    videos : mapping of root -> Path, optional
        MP4 files of the runs (``consensus-mj run --render``), logged as ``<root>video``.
    sweep_rank : SweepRank, optional
        The run is a sweep's worst (``sweep --record-worst``): its Summary says where it ranks and why.

    Returns
    -------
    list of str
        Warnings (an unreachable viewer).

    Raises
    ------
    WriteFault
        The file cannot be written (one line naming it).
    ValueError
        A run's certificate is not of the law it executed.
    """
    # An empty display name gets the default one (run_name), so titles never read "scenario: ".
    recorded = [RecordedRun(root, name or run_name(root.rstrip("/"), result.metrics.law), result, certificate)
                for root, name, result, certificate in runs]
    for run in recorded:
        _check_law(run)  # before any stream is opened
    recording_id = recording_id or str(uuid.uuid4())
    clips = {root: Path(p) for root, p in (videos or {}).items() if p is not None}
    blueprint = _blueprint_of(prepared, recorded, set(clips))
    warnings = []
    if path is not None:
        # Into memory, then one atomic write of ours: a full disk or an I/O
        # error is then a WriteFault naming the file, never a writer thread
        # that blocks (rerun's FileSink waits forever on ENOSPC).
        rec = rr.RecordingStream(application_id, recording_id=recording_id)
        memory = rec.memory_recording()
        rec.send_blueprint(blueprint, make_active=True, make_default=True)
        _stream(rec, prepared, recorded, videos=clips, disconnect=False, sweep_rank=sweep_rank)
        data = memory.drain_as_bytes()
        rec.disconnect()
        write_bytes(Path(path), data)
    if connect is not None:
        if viewer_reachable(connect):
            rec = rr.RecordingStream(application_id, recording_id=recording_id)
            rec.set_sinks(rr.GrpcSink(connect), default_blueprint=blueprint)
            _stream(rec, prepared, recorded, videos=clips, sweep_rank=sweep_rank)
        else:
            warnings.append(f"no rerun viewer at {connect} (start one with `rerun`); nothing streamed")
    return warnings


def read_recording(recording: Path) -> tuple[Any, Any]:
    """The reader of a complete ``.rrd`` file and its first recording's entry.

    Raises
    ------
    BadInput
        One line: the file cannot be read, has no footer (truncated, or not
        written whole: rerun would fall back to a scan that cannot be merged),
        or holds no recording.
    """
    import warnings

    from rerun.chunk import RrdReader

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            reader = RrdReader(Path(recording))
            entries = reader.recordings()
        except Exception as error:  # noqa: BLE001 - rerun raises its own types for unreadable files
            raise BadInput(f"{recording}: cannot read the recording ({' '.join(str(error).split())[:200]})") from None
    if any("no footer" in str(w.message) for w in caught):
        raise BadInput(f"{recording}: cannot read the recording (no footer: the file is truncated or was not written whole)")
    if not entries:
        raise BadInput(f"{recording}: holds no recording")
    return reader, entries[0]


def add_videos(recording: Path, videos: Mapping[str, Path]) -> None:
    """Add MP4s (``consensus-mj render``) to an existing recording, with a blueprint that shows them.

    The recording's data are kept as they are (same application and
    recording id); its blueprint is replaced by the default layout with the
    video views, rebuilt from the run directory's metrics.json and
    trajectories (axes, team size, the laws, the comparison's rms). Written atomically.

    Parameters
    ----------
    recording : Path
        ``RUN_DIR/recording.rrd``; ``RUN_DIR`` is read with :func:`~consensus_mj.io.runread.load_run_dir`.
    videos : mapping of root -> Path
        ``{"": video.mp4}``, or ``{"dobc/": video_dobc.mp4, "open/": video_open.mp4}``.

    Raises
    ------
    BadInput
        A corrupt run directory (:class:`~consensus_mj.io.runread.UnreadableRun`) or recording: one line.
    WriteFault
        ``rerun rrd merge`` failing, or the recording cannot be written.
    """
    recording = Path(recording)
    run_dir = recording.parent
    stored = load_run_dir(run_dir)  # checked: one line for a corrupt or foreign directory
    reader, entry = read_recording(recording)
    names = [(f"{run.label}/" if run.label else "", run_name(run.label, run.law)) for run in stored]
    model = run_dir / "model.xml"
    wheeled = model.is_file() and "_wheel_left" in model.read_text(encoding="utf-8", errors="replace")
    blueprint = build_blueprint(names, stored[0].axes, n_agents=stored[0].agents, videos=set(videos),
                                observed={root for (root, _), run in zip(names, stored, strict=True) if run.law == LawKind.DOBC},
                                wheeled=wheeled, title=compare_title({name: run.rms_after_transient
                                                                      for (_, name), run in zip(names, stored, strict=True)}),
                                duration=max(float(run.arrays["t"][-1]) for run in stored) or None,
                                network=any(run.metrics.get("network") for run in stored))
    with tempfile.TemporaryDirectory(dir=run_dir, prefix=".add-videos-") as tmp:
        old, new, merged = Path(tmp) / "old.rrd", Path(tmp) / "new.rrd", Path(tmp) / "merged.rrd"
        reader.store().write_rrd(old, application_id=entry.application_id, recording_id=entry.recording_id)  # data, not the old blueprint
        rec = rr.RecordingStream(entry.application_id, recording_id=entry.recording_id)
        memory = rec.memory_recording()
        rec.send_blueprint(blueprint, make_active=True, make_default=True)
        for root, path in videos.items():
            log_video(rec, f"{root}video", Path(path))
        rec.flush()
        new.write_bytes(memory.drain_as_bytes())
        rec.disconnect()
        done = subprocess.run([str(Path(sys.executable).with_name("rerun")), "rrd", "merge", str(old), str(new), "-o", str(merged)],
                              capture_output=True, text=True)
        if done.returncode != 0:
            raise WriteFault(f"{recording}: cannot add the videos (rerun rrd merge: {done.stderr.strip().splitlines()[-1:]})")
        write_bytes(recording, merged.read_bytes())
