"""Rerun recordings of runs. The only module that imports rerun.

Everything is logged from the recorded arrays with ``send_columns`` (in
chunks for long runs), never one ``rr.log`` per step. Timelines:
``sim_time`` (duration, s) and ``step`` (control step).

Entity layout under a run's root (``""`` for one run, ``dobc/`` and
``open/`` in a comparison):

* ``world/``: ``agents`` (one colour per agent), ``trails`` (the last
  seconds of each path), ``leader`` (gold) and ``leader_path``, ``wind``
  (force arrows), ``heading`` (planar robots), ``floor``;
* ``plots/``: one entity per quantity and axis whose lines are the first
  agents, then the references: ``position/<axis>`` (agents, x0: Figures 2,
  3, 5), ``disturbance/<axis>`` (d and d_hat of each agent, interleaved:
  Figure 4), ``error/<axis>`` (agents, team rms, team max),
  ``leader_velocity/<axis>`` (agents, v0);
* ``comm/graph``: the directed communication graph with the leader as node
  ``0``, logged at the start and at every switch;
* ``events``: switches, warnings, divergence, interruption;
* ``summary``: status, results and the verdict as markdown; ``conditions``: gains, bounds, every condition checked.
"""

from __future__ import annotations

import socket
import urllib.parse
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .outputs import write_bytes
from ..colors import PLOTTED_AGENTS, agent_colors
from ..sim.events import EventKind
from ..sim.pipeline import Prepared
from ..sim.results import RunResult

__all__ = ["write_recording", "WORLD_RATE_HZ", "CHUNK_ROWS"]

# 3D views are sampled at this rate (smooth playback, small files).
WORLD_RATE_HZ = 50.0
# Trails: the last TRAIL_SECONDS of each path, redrawn at TRAIL_RATE_HZ, with
# at most TRAIL_POINTS points per frame over the team (large teams get
# coarser trails, so the file grows with n only up to that budget).
TRAIL_SECONDS, TRAIL_RATE_HZ, TRAIL_POINTS = 3.0, 10.0, 1200
# Rows per send_columns call (time series), and points per chunk of 3D frames.
CHUNK_ROWS = 20_000
FRAME_CHUNK_ITEMS = 20_000
ESTIMATE_ALPHA = 0.55  # estimates are drawn as a lighter shade of the agent colour
# Labels drawn in the 3D view and legends shown in plots only up to these counts
# (more overlap into noise; the agent colours are the same everywhere).
LABELLED_AGENTS = 10
LEGEND_SERIES = 6
# The leader in the recording: amber, readable on the viewer's dark and light themes
# (the MJCF and the figures use colors.LEADER_COLOR, a lighter gold).
LEADER_RGB = np.array([235, 155, 0], dtype=np.uint8)
LOG10_FLOOR = 1e-12  # log10 plots: values below this are drawn at -12


@dataclass(frozen=True)
class RobotShape:
    """A robot's drawn shape, read from its MJCF template: its shell geom, a cylinder or (wheeled) a box.

    For a box, ``half_sizes`` are its half extents and ``offset`` the (x, y)
    of its centre from the controlled point in the robot's own frame (the
    differential-drive robot is controlled at a handle point ahead of its
    axle); ``radius`` is then the box's half diagonal (for scaling arrows).
    """

    radius: float  # m
    half_height: float  # m
    z: float  # m, shell centre above the floor
    heading: bool  # has a yaw joint or a free joint (planar and wheeled robots)
    half_sizes: tuple[float, float, float] | None = None
    offset: tuple[float, float] = (0.0, 0.0)


def robot_shape(robot: str, *, handle_offset: float = 0.0) -> RobotShape:
    """Shell size and height of a robot template (bundled name or MJCF path).

    Read with ElementTree (no mujoco import): the ``robot_shell`` geom's
    ``size`` (or the ``robot`` default class's geom size) and ``pos``, the
    ``robot`` body's ``pos``; a box shell (the wheeled robot) is drawn as a
    box turning with the heading, ``handle_offset`` [m] ahead of its axle
    being the controlled point. Falls back to the bundled puck
    (r 0.15 m, h 0.1 m) when the file cannot be read.
    """
    import xml.etree.ElementTree as ET

    from ..resources import models_dir

    bundled = ("point_mass", "planar", "diff_drive")
    path = models_dir() / f"{robot}_robot.xml" if robot in bundled else Path(robot)
    try:
        root = ET.parse(path).getroot()
        body = root.find("worldbody/body[@name='robot']")
        shell = body.find("geom[@name='robot_shell']")
        default = root.find("default/default[@class='robot']/geom")
        size = [float(v) for v in (shell.get("size") or default.get("size")).split()]
        kind = shell.get("type") or default.get("type") or "sphere"
        body_z = float(body.get("pos", "0 0 0").split()[2])
        shell_pos = [float(v) for v in shell.get("pos", "0 0 0").split()]
        heading = body.find(".//joint[@name='robot_yaw']") is not None or body.find("freejoint") is not None
        if kind == "box":
            half = (size[0], size[1], size[2])
            return RobotShape(float(np.hypot(half[0], half[1])), half[2], body_z + shell_pos[2], heading,
                              half_sizes=half, offset=(shell_pos[0] - handle_offset, shell_pos[1]))
        return RobotShape(size[0], size[1], body_z + shell_pos[2], heading)
    except (OSError, ET.ParseError, AttributeError, ValueError, IndexError):
        return RobotShape(0.15, 0.05, 0.051, False)


def _nice(value: float) -> float:
    """The largest of 1, 2, 5 x 10^k not above ``value`` (> 0)."""
    exponent = np.floor(np.log10(value))
    for mantissa in (5.0, 2.0, 1.0):
        if mantissa * 10**exponent <= value:
            return float(mantissa * 10**exponent)
    return float(10**exponent)


def _log10(values: np.ndarray) -> np.ndarray:
    return np.log10(np.maximum(values, LOG10_FLOOR))


def wind_scale(result, shape: RobotShape) -> float:
    """Arrow length per m/s of wind d [m per m/s]: the 95th percentile of |d| is drawn about 3 robot radii long."""
    magnitude = np.linalg.norm(result.d, axis=-1)
    typical = float(np.percentile(magnitude, 95)) if magnitude.size else 0.0
    return _nice(3.0 * shape.radius / typical) if typical > 0 else 1.0


def scene_bounds(runs: list, setup) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) in the xy plane of the leader path and the bulk (1-99 %) of the agents' positions."""
    s = setup.scenario
    t_path = np.linspace(0.0, s.duration, 600)
    path = _xyz(setup.reference.position(t_path), s.axes, 0.0)[:, :2]
    low, high = path.min(axis=0), path.max(axis=0)
    for result in runs:
        if len(result.t):
            points = _xyz(result.x, s.axes, 0.0)[..., :2].reshape(-1, 2)
            low = np.minimum(low, np.percentile(points, 1, axis=0))
            high = np.maximum(high, np.percentile(points, 99, axis=0))
    return low, high


def _rgba(rgb: np.ndarray, alpha: float = 1.0) -> list[int]:
    return [int(c) for c in rgb] + [int(round(255 * alpha))]


def _lighter(rgb: np.ndarray) -> np.ndarray:
    return (np.asarray(rgb, dtype=float) * ESTIMATE_ALPHA + 255 * (1 - ESTIMATE_ALPHA)).astype(np.uint8)


class _Logger:
    """send_columns helpers bound to one stream, one root and one time base."""

    def __init__(self, rec: rr.RecordingStream, root: str, t: np.ndarray) -> None:
        self.rec = rec
        self.root = root
        self.t = t
        self.steps = np.arange(len(t))
        self._chunks: dict[int, list] = {}

    def path(self, name: str) -> str:
        return f"{self.root}{name}"

    def indexes(self, rows: np.ndarray | slice) -> list:
        return [
            rr.TimeColumn("sim_time", duration=self.t[rows]),
            rr.TimeColumn("step", sequence=self.steps[rows]),
        ]

    def chunk_indexes(self, start: int) -> list:
        """Index columns of the time-series chunk starting at ``start`` (built once, shared)."""
        if start not in self._chunks:
            self._chunks[start] = self.indexes(slice(start, start + CHUNK_ROWS))
        return self._chunks[start]

    def series(self, name: str, values: np.ndarray, *, colors: list, labels: list[str], widths: list[float]) -> None:
        """Time series ``values (T, k)`` as one entity of k lines, styled once (static)."""
        path = self.path(name)
        self.rec.log(path, rr.SeriesLines(colors=colors, names=labels, widths=widths), static=True)
        for start in range(0, len(self.t), CHUNK_ROWS):
            rows = slice(start, start + CHUNK_ROWS)
            self.rec.send_columns(path, indexes=self.chunk_indexes(start), columns=rr.Scalars.columns(scalars=values[rows]))

    def per_frame(self, name: str, frames: np.ndarray, columns_for, *, items: int) -> None:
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


def _xyz(positions: np.ndarray, axes: tuple[str, ...], height: float) -> np.ndarray:
    """(..., A) positions on the named axes -> (..., 3) points in the plane z = height."""
    out = np.zeros(positions.shape[:-1] + (3,))
    out[..., 2] = height
    for a, axis in enumerate(axes):
        out[..., "xyz".index(axis)] = positions[..., a]
    return out


def _graph(log: _Logger, setup, result) -> None:
    n = setup.scenario.n_agents
    colors = agent_colors(n)
    node_ids = ["0"] + [str(i + 1) for i in range(n)]
    labels = ["leader"] + [str(i + 1) for i in range(n)]
    node_colors = [_rgba(LEADER_RGB)] + [_rgba(c) for c in colors]
    # Fixed layout: leader in the centre, agents on a circle, so switches are easy to compare.
    angle = np.pi / 2 - 2 * np.pi * np.arange(n) / max(n, 1)
    radius = 60.0 + 6.0 * n
    positions = np.vstack([[0.0, 0.0], np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])])
    log.rec.log(
        log.path("comm/graph"),
        rr.GraphNodes(node_ids, labels=labels, colors=node_colors, positions=positions, show_labels=n <= 50),
        static=True,
    )
    if len(result.t) == 0:
        return
    changes = np.concatenate([[0], np.flatnonzero(np.diff(result.mode)) + 1])
    batches = []
    for k in changes:
        graph = setup.graphs[int(result.mode[k])]
        # Information flows sender -> receiver; the leader feeds the pinned agents.
        edges = [(str(j + 1), str(i + 1)) for i, j in zip(graph.receivers.tolist(), graph.senders.tolist())]
        edges += [("0", str(i + 1)) for i in np.flatnonzero(graph.pinning > 0).tolist()]
        batches.append(edges)
    log.rec.log(log.path("comm/graph"), rr.GraphEdges.from_fields(graph_type="directed"), static=True)
    log.rec.send_columns(
        log.path("comm/graph"),
        indexes=log.indexes(changes),
        columns=rr.GraphEdges.columns(edges=[e for batch in batches for e in batch]).partition(lengths=[len(b) for b in batches]),
    )


_LEVELS = {
    EventKind.DIVERGED: "ERROR",
    EventKind.ERROR: "ERROR",
    EventKind.INTERRUPTED: "WARN",
    EventKind.WARNING: "WARN",
    EventKind.UNPROVEN: "WARN",
}


def _events(log: _Logger, result) -> None:
    if not result.events:
        return
    levels = [getattr(rr.TextLogLevel, _LEVELS.get(event.kind, "INFO")) for event in result.events]
    times = np.array([event.t for event in result.events], dtype=float)
    log.rec.send_columns(
        log.path("events"),
        indexes=[rr.TimeColumn("sim_time", duration=times)],
        columns=rr.TextLog.columns(text=[event.text for event in result.events], level=levels),
    )


def _world(log: _Logger, setup, result, shape: RobotShape, scale: float) -> None:
    s = setup.scenario
    n, axes = s.n_agents, s.axes
    colors = agent_colors(n)
    frames = _frames(result.t, WORLD_RATE_HZ)
    labelled = n <= LABELLED_AGENTS
    log.rec.log(log.path("world"), rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    # Robots: their MJCF shell, true size, at their body height (boxes turn with the heading).
    points = _xyz(result.x, axes, shape.z)  # (T, n, 3)
    labels = dict(labels=[str(i + 1) for i in range(n)] if labelled else None, show_labels=labelled)
    if shape.half_sizes is not None and result.heading is not None:
        yaw = result.heading
        cos, sin = np.cos(yaw), np.sin(yaw)
        ox, oy = shape.offset
        centers = points.copy()
        centers[..., 0] += cos * ox - sin * oy
        centers[..., 1] += sin * ox + cos * oy
        quaternions = np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], axis=-1)  # xyzw
        log.rec.log(log.path("world/agents"), rr.Boxes3D.from_fields(half_sizes=[shape.half_sizes] * n, colors=colors, fill_mode="solid", **labels), static=True)
        log.per_frame(
            "world/agents",
            frames,
            lambda rows: rr.Boxes3D.columns(centers=centers[rows].reshape(-1, 3), quaternions=quaternions[rows].reshape(-1, 4)).partition(lengths=[n] * len(rows)),
            items=n,
        )
    else:
        log.rec.log(
            log.path("world/agents"),
            rr.Cylinders3D.from_fields(lengths=np.full(n, 2 * shape.half_height), radii=np.full(n, shape.radius), colors=colors,
                                       fill_mode="solid", **labels),
            static=True,
        )
        log.per_frame(
            "world/agents",
            frames,
            lambda rows: rr.Cylinders3D.columns(centers=points[rows].reshape(-1, 3)).partition(lengths=[n] * len(rows)),
            items=n,
        )

    # The leader: a small amber sphere on a pin above x0 (robots tracking it stay visible), its path on the floor.
    top = shape.z + shape.half_height
    leader = _xyz(result.x_ref, axes, top + 4 * shape.radius)  # (T, 3)
    log.rec.log(
        log.path("world/leader"),
        rr.Points3D.from_fields(colors=[LEADER_RGB], radii=[0.45 * shape.radius], labels=["leader x0"] if labelled else None, show_labels=labelled),
        static=True,
    )
    log.per_frame("world/leader", frames, lambda rows: rr.Points3D.columns(positions=leader[rows]), items=1)
    pins = np.stack([leader * [1, 1, 0], leader], axis=1)  # (T, 2, 3)
    log.rec.log(log.path("world/leader_pin"), rr.LineStrips3D.from_fields(colors=[_rgba(LEADER_RGB)], radii=[0.06 * shape.radius]), static=True)
    log.per_frame("world/leader_pin", frames, lambda rows: rr.LineStrips3D.columns(strips=pins[rows]), items=2)
    if len(result.t):
        t_path = np.linspace(0.0, s.duration, 1200)
        path = _xyz(setup.reference.position(t_path), axes, 0.004)
        log.rec.log(log.path("world/leader_path"), rr.LineStrips3D([path], colors=[_rgba(LEADER_RGB, 0.8)], radii=[0.2 * shape.radius]), static=True)
        # A low-contrast floor just under the scene (bounds + one robot diameter).
        low = np.minimum(np.percentile(points[..., :2].reshape(-1, 2), 1, axis=0), path[:, :2].min(axis=0)) - 2 * shape.radius
        high = np.maximum(np.percentile(points[..., :2].reshape(-1, 2), 99, axis=0), path[:, :2].max(axis=0)) + 2 * shape.radius
        log.rec.log(
            log.path("world/floor"),
            rr.Boxes3D(centers=[[*(low + high) / 2, -0.003]], half_sizes=[[*(high - low) / 2, 0.002]], colors=[[38, 42, 48, 255]], fill_mode="solid"),
            static=True,
        )

    if len(result.t) > 1:
        trail_frames = _frames(result.t, TRAIL_RATE_HZ)
        length = int(np.clip(TRAIL_POINTS // n, 4, 31)) - 1  # segments per trail
        samples = TRAIL_SECONDS / (result.t[1] - result.t[0])
        stride = max(1, int(round(samples / length)))
        trail_points = _xyz(result.x, axes, 0.006)
        log.rec.log(log.path("world/trails"), rr.LineStrips3D.from_fields(colors=[_rgba(c, 0.8) for c in colors], radii=np.full(n, 0.15 * shape.radius)), static=True)

        def trails(rows):
            # Fixed-length strips (early frames repeat the first point), gathered in one go.
            past = np.maximum(rows[:, None] - stride * np.arange(length, -1, -1)[None, :], 0)  # (F, L)
            strips = trail_points[past].transpose(0, 2, 1, 3).reshape(len(rows) * n, length + 1, 3)
            return rr.LineStrips3D.columns(strips=strips).partition(lengths=[n] * len(rows))

        log.per_frame("world/trails", trail_frames, trails, items=n * (length + 1))

    def arrows(name: str, vectors: np.ndarray, *, lift: float, color: list[int], radius: float) -> None:
        """One arrow per robot from the centre of its top face; vectors (T, n, 3)."""
        origins = points + [0.0, 0.0, lift]
        log.rec.log(log.path(name), rr.Arrows3D.from_fields(colors=[color] * n, radii=np.full(n, radius)), static=True)
        log.per_frame(
            name,
            frames,
            lambda rows: rr.Arrows3D.columns(vectors=vectors[rows].reshape(-1, 3), origins=origins[rows].reshape(-1, 3)).partition(lengths=[n] * len(rows)),
            items=2 * n,
        )

    # Wind d (m/s; the force is kv d) drawn `scale` m long per m/s (summary, and AnyValues on the entity).
    lift = shape.half_height + 0.01
    arrows("world/wind", _xyz(result.d, axes, 0.0) * scale, lift=lift, color=[90, 200, 255, 255], radius=0.12 * shape.radius)
    log.rec.log(log.path("world/wind"), rr.AnyValues(arrow_scale_m_per_m_s=scale, what="wind disturbance d, the force is kv d"), static=True)
    if result.heading is not None:
        heading = np.stack([np.cos(result.heading), np.sin(result.heading), np.zeros_like(result.heading)], axis=-1) * (1.3 * shape.radius)
        arrows("world/heading", heading, lift=lift, color=[255, 255, 255, 255], radius=0.15 * shape.radius)


def _plots(log: _Logger, setup, result) -> None:
    """One entity per quantity and axis; its lines are the shown agents, then the references."""
    s = setup.scenario
    n = s.n_agents
    colors = agent_colors(n)
    shown = list(range(min(n, PLOTTED_AGENTS)))
    agent_rgba = [_rgba(colors[i]) for i in shown]
    names = [f"agent {i + 1}" for i in shown]
    thin = [1.5] * len(shown)
    error = result.x - result.x_ref[:, None, :]
    estimation = result.d - result.d_hat
    v0 = setup.reference.velocity_at(result.t)
    # References first (drawn under the agents), as a wide translucent band: agents on it stay visible.
    band, white, grey = _rgba(LEADER_RGB, 0.45), [230, 230, 230, 255], [150, 150, 150, 255]
    for a, axis in enumerate(s.axes):
        log.series(
            f"plots/position/{axis}", np.column_stack([result.x_ref[:, a], result.x[:, shown, a]]),
            colors=[band] + agent_rgba, labels=[f"x0 ({axis})"] + [f"{k} ({axis})" for k in names], widths=[6.0] + thin,
        )
        log.series(
            f"plots/error/{axis}",
            np.column_stack([error[:, shown, a], np.sqrt(np.mean(error[:, :, a] ** 2, axis=1)), np.max(np.abs(error[:, :, a]), axis=1)]),
            colors=agent_rgba + [white, grey], labels=[f"{k} x - x0 ({axis})" for k in names] + [f"team rms ({axis})", f"team max |x - x0| ({axis})"],
            widths=thin + [2.5, 1.5],
        )
        # Interleaved: agent i true (its colour, wide), then its estimate (lighter, thin).
        pairs = np.stack([result.d[:, shown, a], result.d_hat[:, shown, a]], axis=2).reshape(len(result.t), -1)
        log.series(
            f"plots/disturbance/{axis}", pairs,
            colors=[c for i in shown for c in (_rgba(colors[i], 0.6), _rgba(_lighter(colors[i])))],
            labels=[label for k in names for label in (f"{k} d ({axis})", f"{k} d_hat ({axis})")],
            widths=[w for _ in shown for w in (4.0, 1.2)],
        )
        rms = np.sqrt(np.mean(estimation[:, :, a] ** 2, axis=1))
        log.series(
            f"plots/estimation_error/{axis}", np.column_stack([estimation[:, shown, a], rms]),
            colors=agent_rgba + [white], labels=[f"{k} d - d_hat ({axis})" for k in names] + [f"team rms ({axis})"], widths=thin + [2.5],
        )
        log.series(
            f"plots/leader_velocity/{axis}", np.column_stack([v0[:, a], result.v[:, shown, a]]),
            colors=[band] + agent_rgba, labels=[f"v0 ({axis})"] + [f"{k} v ({axis})" for k in names], widths=[6.0] + thin,
        )
    # The decay on a log scale (rerun 0.41 plots have no log axis): log10 of the team rms per axis.
    axis_colors = [[120, 200, 255, 255], [255, 150, 90, 255], [160, 230, 120, 255]]
    log.series(
        "plots/estimation_error_log10", _log10(np.sqrt(np.mean(estimation**2, axis=1))),
        colors=axis_colors[: s.n_axes], labels=[f"log10 team rms d - d_hat ({axis}) [m/s]" for axis in s.axes], widths=[2.0] * s.n_axes,
    )
    # Every agent, not only the plotted ones: percentiles of |x_i - x0| over the team.
    norms = np.linalg.norm(error, axis=2)  # (T, n)
    stats = np.column_stack([np.percentile(norms, 50, axis=1), np.percentile(norms, 95, axis=1), norms.max(axis=1)])
    stat_names = ["p50", "p95", "max"]
    stat_colors = [[120, 200, 255, 255], [255, 190, 90, 255], [255, 100, 100, 255]]
    log.series("plots/error_norms", stats, colors=stat_colors, labels=[f"{k} over {n} agents of |x_i - x0| [m]" for k in stat_names], widths=[2.0, 2.0, 1.5])
    log.series("plots/error_norms_log10", _log10(stats), colors=stat_colors, labels=[f"log10 {k} |x_i - x0|" for k in stat_names], widths=[2.0, 2.0, 1.5])


def _compare_plots(rec: rr.RecordingStream, setup, runs: list[tuple[str, str, RunResult]]) -> None:
    """``compare/error/<axis>`` (team rms |x - x0| of each run) and ``compare/error_log10``: one plot, both runs."""
    s = setup.scenario
    runs = [(root, name, r) for root, name, r in runs if len(r.t)]
    if len(runs) < 2 or any(len(r.t) != len(runs[0][2].t) for _, _, r in runs):
        return
    log = _Logger(rec, "", runs[0][2].t)
    colors = [[90, 200, 255, 255], [255, 110, 90, 255]]
    labels = [name for _, name, _ in runs]
    for a, axis in enumerate(s.axes):
        rms = np.column_stack([np.sqrt(np.mean((r.x[:, :, a] - r.x_ref[:, None, a]) ** 2, axis=1)) for _, _, r in runs])
        log.series(f"compare/error/{axis}", rms, colors=colors, labels=[f"team rms x - x0 ({axis}): {k}" for k in labels], widths=[2.0, 2.0])
    rms = np.column_stack([np.sqrt(np.mean(np.sum((r.x - r.x_ref[:, None, :]) ** 2, axis=2), axis=1)) for _, _, r in runs])
    log.series("compare/error_log10", _log10(rms), colors=colors, labels=[f"log10 team rms |x - x0|: {k}" for k in labels], widths=[2.0, 2.0])


def _coverage(report: dict) -> str:
    """A warning when the sampled-data numbers do not model this robot (e.g. planar, wheeled, user MJCF)."""
    plant = (report.get("sampled_data") or {}).get("plant", "")
    return f"; **{plant}**" if plant.startswith("not covered") else ""


def _summary_markdown(setup, result, report: dict, title: str, *, notes: list[str] = ()) -> str:
    s = setup.scenario
    metrics = result.metrics
    tr, dist = metrics.tracking, metrics.disturbance

    def fmt(value, spec=".4g"):
        return "—" if value is None else format(value, spec)

    lines = [
        f"### {title}",
        "",
        s.description,
        "",
        f"**Status:** {metrics.status} · plant **{metrics.plant}** · DOBC **{'on' if metrics.dobc else 'off'}** · seed {s.seed} · {s.n_agents} agents · axes {', '.join(s.axes)}",
        "",
        "| result | value |",
        "| --- | --- |",
        f"| rms x - x0 after {metrics.transient_s:g} s | {fmt(tr.rms_after_transient)} m |",
        f"| max x - x0 at the end | {fmt(tr.max_abs_final)} m |",
        f"| settling time ({tr.settling_tolerance:g} m) | {fmt(tr.settling_time, '.2f')} s |",
        f"| rms d - d_hat after {metrics.transient_s:g} s | {fmt(dist.rms_estimation_error_after_transient)} m/s |",
        "",
        f"**Verdict:** {report['verdict'].split(' [', 1)[0]}{_coverage(report)} (details: Conditions)",
        "",
        *[f"- {note}" for note in notes],
    ]
    return "\n".join(lines)


def _conditions_markdown(setup, result, report: dict, title: str) -> str:
    """The gains, the plant, every condition checked and the full verdict (the Conditions tab)."""
    s = setup.scenario
    metrics = result.metrics

    def fmt(value, spec=".4g"):
        return "—" if value is None else format(value, spec)

    bound = report["theorem4_bound_exact"]
    lines = [
        f"### {title}: gains and conditions",
        "",
        f"**Verdict:** {report['verdict']}",
        "",
        f"- gamma = {s.gamma:g}; Theorem 4 bound (10), exact: **{fmt(None if bound == float('inf') else bound)}**; "
        f"the paper's quoted form min Re/Im^2: {fmt(None if report['theorem4_bound_paper_form'] == float('inf') else report['theorem4_bound_paper_form'])}",
        f"- control period {s.control_period:g} s" + (f", physics step {s.plant.timestep:g} s, kv {s.plant.kv:g} N s/m, mass {s.plant.mass:g} kg ({s.plant.robot})" if metrics.plant == "mujoco" else ""),
        f"- W = {np.asarray(s.W).tolist()}, C = {np.asarray(s.C).tolist()}, K = {np.asarray(s.K).tolist()}",
    ]
    obs = report["observer"]
    if obs is not None:
        poles = ", ".join(f"{re:.4g}{'' if abs(im) < 1e-9 else f'{im:+.4g}j'}" for re, im in obs["poles"])
        lines.append(
            f"- eig(W + K C) = {poles}: {'Hurwitz' if obs['hurwitz'] else 'NOT Hurwitz'}; literal Lemma 7 (symmetric part negative definite): "
            f"{'yes' if obs['lemma7_negative_definite'] else 'no'} (NOTES.md item 3)"
        )
    lines += ["", "| mode | exact bound | paper form | Theta abscissa |", "| --- | --- | --- | --- |"]
    shown_modes = 6
    for mode in report["modes"][:shown_modes]:
        lines.append(
            f"| {mode['name']} | {fmt(None if mode['theorem4_bound_exact'] == float('inf') else mode['theorem4_bound_exact'])} | "
            f"{fmt(None if mode['theorem4_bound_paper_form'] == float('inf') else mode['theorem4_bound_paper_form'])} | {mode['theta_spectral_abscissa']:.4f} |"
        )
    if len(report["modes"]) > shown_modes:
        lines.append(f"| ... {len(report['modes']) - shown_modes} more (consensus-mj analyze) | | | |")
    lines.append("")
    return "\n".join(lines)


def log_run(rec: rr.RecordingStream, root: str, setup, result: RunResult, *, report: dict, title: str, video: Path | None = None) -> None:
    """Log one run under ``root`` (``""`` or ``"name/"``); ``video``: an MP4 of the run to show as ``<root>video``."""
    log = _Logger(rec, root, result.t)
    shape = robot_shape(setup.scenario.plant.robot, handle_offset=setup.scenario.plant.handle_offset)
    scale = wind_scale(result, shape) if len(result.t) else 1.0
    n = setup.scenario.n_agents
    notes = [
        (f"3D: robots drawn as their MJCF chassis boxes ({' x '.join(f'{2 * v:g}' for v in shape.half_sizes)} m), "
         "turning with their heading; trails, wind and errors are at the controlled handle point; "
         if shape.half_sizes is not None else f"3D: robots drawn as their MJCF cylinders (r {shape.radius:g} m, h {2 * shape.half_height:g} m); ")
        + f"wind arrows **{scale:g} m per m/s** of d; leader x0 = amber sphere on its path"
        + ("" if n <= LABELLED_AGENTS else f"; no labels for {n} agents"),
        f"plots: agents 1-{min(n, PLOTTED_AGENTS)} of {n} shown" + ("" if n <= PLOTTED_AGENTS else "; team rms / percentiles over all agents")
        + "; *_log10 plots show the decay",
    ]
    rec.log(log.path("summary"), rr.TextDocument(_summary_markdown(setup, result, report, title, notes=notes), media_type=rr.MediaType.MARKDOWN), static=True)
    rec.log(log.path("conditions"), rr.TextDocument(_conditions_markdown(setup, result, report, title), media_type=rr.MediaType.MARKDOWN), static=True)
    _events(log, result)
    _graph(log, setup, result)
    if len(result.t):
        _world(log, setup, result, shape, scale)
        _plots(log, setup, result)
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


def _legend(series: int) -> rrb.PlotLegend:
    """A small legend in a corner, hidden when it would cover the data (the colours are the agents' everywhere)."""
    return rrb.PlotLegend(corner=rrb.Corner2D.RightTop, visible=series <= LEGEND_SERIES)


def _eye(bounds: tuple[np.ndarray, np.ndarray] | None) -> rrb.EyeControls3D | None:
    """A camera south of the scene, 45 degrees up, at a distance that frames ``bounds`` (xy low, high)."""
    if bounds is None:
        return None
    low, high = (np.asarray(b, dtype=float) for b in bounds)
    center = (low + high) / 2.0
    extent = max(float(np.max(high - low)), 1.0)
    target = [float(center[0]), float(center[1]), 0.0]
    position = [float(center[0]), float(center[1] - 0.6 * extent), float(0.6 * extent)]
    return rrb.EyeControls3D(position=position, look_target=target, eye_up=[0.0, 0.0, 1.0])


def _run_views(root: str, axes: tuple[str, ...], name: str, *, n_agents: int, bounds=None, video: bool = False) -> tuple:
    """3D view (and the MuJoCo video), graph, and the time-series tabs of one run."""
    prefix = f"{name}: " if name else ""
    shown = min(n_agents, PLOTTED_AGENTS)
    world = rrb.Spatial3DView(
        origin=f"{root}world", name=f"{prefix}Team and leader (3D)", eye_controls=_eye(bounds),
        line_grid=rrb.LineGrid3D(visible=False),
    )
    if video:
        world = rrb.Horizontal(world, rrb.Spatial2DView(origin=f"{root}video", name=f"{prefix}MuJoCo camera (video.mp4)"), name=f"{prefix}3D and MuJoCo")
    graph = rrb.GraphView(origin=f"{root}comm", name=f"{prefix}Communication graph")
    tabs = []
    for title, entity, series in [
        ("Position vs reference (Fig. 2/3/5)", "position", shown + 1),
        ("Tracking error x - x0", "error", shown + 2),
        ("Estimation error d - d_hat", "estimation_error", shown + 1),
        ("Disturbance d (wide) vs estimate d_hat (thin) (Fig. 4)", "disturbance", 2 * shown),
        ("Leader velocity estimate v vs v0", "leader_velocity", shown + 1),
    ]:
        views = [
            rrb.TimeSeriesView(origin=f"{root}plots/{entity}/{axis}", name=f"{prefix}{title}: {axis}", plot_legend=_legend(series))
            for axis in axes
        ]
        if entity == "estimation_error":
            views.append(rrb.TimeSeriesView(origin=f"{root}plots/estimation_error_log10", name=f"{prefix}log10 team rms d - d_hat [m/s]",
                                            plot_legend=_legend(len(axes))))
        tabs.append(rrb.Vertical(*views, name=f"{prefix}{title}"))
    tabs.append(
        rrb.Vertical(
            rrb.TimeSeriesView(origin=f"{root}plots/error_norms", name=f"{prefix}|x_i - x0| over all {n_agents} agents: p50, p95, max [m]", plot_legend=_legend(3)),
            rrb.TimeSeriesView(origin=f"{root}plots/error_norms_log10", name=f"{prefix}log10 |x_i - x0| over all agents", plot_legend=_legend(3)),
            name=f"{prefix}Error norms, whole team",
        )
    )
    return world, graph, tabs


def _panels() -> list:
    """Side panels collapsed: the views get the window (the time panel keeps its play bar)."""
    return [rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"), rrb.TimePanel(state="collapsed")]


def build_blueprint(
    runs: list[tuple[str, str]],
    axes: tuple[str, ...],
    *,
    n_agents: int = 1,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
    videos: set[str] | frozenset = frozenset(),
) -> rrb.Blueprint:
    """Layout: 3D view (beside the MuJoCo video), summary / graph / events below; plots in tabs on the right.

    Parameters
    ----------
    runs : list of (root, display name)
        One entry for a single run (root ``""``), two for a comparison (3D views side by side,
        the ``compare/`` plots first among the tabs).
    n_agents : int
        Team size (which legends fit).
    bounds : (low, high), optional
        xy region the 3D camera frames (:func:`scene_bounds`).
    videos : set of str
        Roots that have a ``<root>video``.
    """
    if len(runs) == 1:
        root, _ = runs[0]
        world, graph, tabs = _run_views(root, axes, "", n_agents=n_agents, bounds=bounds, video=root in videos)
        left = rrb.Vertical(
            world,
            rrb.Tabs(
                rrb.TextDocumentView(origin=f"{root}summary", name="Summary"),
                rrb.TextDocumentView(origin=f"{root}conditions", name="Conditions"),
                graph,
                rrb.TextLogView(origin=f"{root}events", name="Events"),
            ),
            row_shares=[1, 1],
        )
        return rrb.Blueprint(rrb.Horizontal(left, rrb.Tabs(*tabs), column_shares=[1, 1]), *_panels())
    worlds, below, plot_tabs = [], [], []
    compare = [
        rrb.TimeSeriesView(origin=f"compare/error/{axis}", name=f"DOBC vs open: team rms x - x0 ({axis}) [m]", plot_legend=_legend(2))
        for axis in axes
    ]
    compare.append(rrb.TimeSeriesView(origin="compare/error_log10", name="DOBC vs open: log10 team rms |x - x0|", plot_legend=_legend(2)))
    plot_tabs.append(rrb.Vertical(*compare, name="DOBC vs open: tracking error"))
    for root, name in runs:
        world, graph, tabs = _run_views(root, axes, name, n_agents=n_agents, bounds=bounds, video=root in videos)
        worlds.append(world)
        below += [rrb.TextDocumentView(origin=f"{root}summary", name=f"{name}: Summary"),
                  rrb.TextDocumentView(origin=f"{root}conditions", name=f"{name}: Conditions"), graph,
                  rrb.TextLogView(origin=f"{root}events", name=f"{name}: Events")]
        plot_tabs += tabs
    left = rrb.Vertical(rrb.Horizontal(*worlds) if not videos else rrb.Vertical(*worlds), rrb.Tabs(*below), row_shares=[1, 1])
    return rrb.Blueprint(rrb.Horizontal(left, rrb.Tabs(*plot_tabs), column_shares=[1, 1]), *_panels())


def viewer_reachable(url: str, *, timeout: float = 1.0) -> bool:
    """Whether something listens at the host and port of a viewer URL."""
    parsed = urllib.parse.urlsplit(url.replace("rerun+", "", 1))
    try:
        with socket.create_connection((parsed.hostname or "127.0.0.1", parsed.port or 9876), timeout=timeout):
            return True
    except OSError:
        return False


def _stream(rec: rr.RecordingStream, prepared: Prepared, runs: list[tuple[str, str, RunResult]], *, disconnect: bool = True,
            videos: dict[str, Path] | None = None) -> None:
    rec.send_recording_name(" vs ".join(name for _, name, _ in runs))
    videos = videos or {}
    for root, name, result in runs:
        log_run(rec, root, prepared.setup, result, report=prepared.proof.report, title=f"{prepared.scenario.name}: {name}",
                video=videos.get(root))
    if len(runs) > 1:
        _compare_plots(rec, prepared.setup, runs)
    rec.flush()
    if disconnect:
        rec.disconnect()


def write_recording(
    path: Path | None,
    prepared: Prepared,
    runs: list[tuple[str, str, RunResult]],
    *,
    application_id: str = "consensus_mj",
    recording_id: str | None = None,
    connect: str | None = None,
    videos: dict[str, Path] | None = None,
) -> list[str]:
    """Write runs to an ``.rrd`` file (atomically) and/or stream them to a viewer.

    The file and the viewer get separate streams, so a viewer that is slow or
    gone never costs the file.

    Parameters
    ----------
    path : Path or None
        Output file; the recording is built in memory and written to a
        temporary file, then renamed, so a crash never leaves a half-written
        recording and a write error is an OutputError. None: no file.
    prepared : Prepared
        The scenario, set-up and proof the runs share.
    runs : list of (root, display name, result)
        ``("", name, result)`` for one run; ``("dobc/", ...), ("open/", ...)`` for a comparison.
    connect : str or None
        gRPC URL of a running viewer (``rerun+http://127.0.0.1:9876/proxy``).
    videos : dict of root -> Path, optional
        MP4 files of the runs (``consensus-mj run --render``), logged as ``<root>video``.

    Returns
    -------
    list of str
        Warnings (an unreachable viewer).
    """
    recording_id = recording_id or str(uuid.uuid4())
    videos = {root: Path(p) for root, p in (videos or {}).items() if p is not None}
    blueprint = build_blueprint(
        [(root, name) for root, name, _ in runs], prepared.scenario.axes, n_agents=prepared.scenario.n_agents,
        bounds=scene_bounds([r for _, _, r in runs], prepared.setup), videos=set(videos),
    )
    warnings = []
    if path is not None:
        # Into memory, then one atomic write of ours: a full disk or an I/O
        # error is then an OutputError naming the file, never a writer thread
        # that blocks (rerun's FileSink waits forever on ENOSPC).
        rec = rr.RecordingStream(application_id, recording_id=recording_id)
        memory = rec.memory_recording()
        rec.send_blueprint(blueprint, make_active=True, make_default=True)
        _stream(rec, prepared, runs, disconnect=False, videos=videos)
        data = memory.drain_as_bytes()
        rec.disconnect()
        write_bytes(Path(path), data)
    if connect is not None:
        if viewer_reachable(connect):
            rec = rr.RecordingStream(application_id, recording_id=recording_id)
            rec.set_sinks(rr.GrpcSink(connect), default_blueprint=blueprint)
            _stream(rec, prepared, runs, videos=videos)
        else:
            warnings.append(f"no rerun viewer at {connect} (start one with `rerun`); nothing streamed")
    return warnings


def add_videos(recording: Path, videos: dict[str, Path]) -> None:
    """Add MP4s (``consensus-mj render``) to an existing recording, with a blueprint that shows them.

    The recording's data are kept as they are (same application and
    recording id); its blueprint is replaced by the default layout with the
    video views, rebuilt from the run directory's metrics.json and
    trajectories (axes, team size, scene bounds). Written atomically.
    """
    import subprocess
    import sys
    import tempfile

    from rerun.chunk import RrdReader

    from .outputs import OutputError
    from .runread import load_run_dir

    recording = Path(recording)
    run_dir = recording.parent
    reader = RrdReader(recording)
    entries = reader.recordings()
    if not entries:
        raise OutputError(f"{recording}: holds no recording")
    entry = entries[0]
    stored = load_run_dir(run_dir)  # checked: one line for a corrupt or foreign directory
    names = {"": "DOBC" if stored[0].metrics["dobc"] else "law (7), no observer", "dobc": "DOBC (26) + observer (21)",
             "open": "law (7), no observer"}
    runs = {run.label: run for run in stored}
    first = stored[0].metrics
    axes = tuple(first["axes"])
    low, high = None, None
    for run in stored:
        x, x_ref = run.arrays["x"], run.arrays["x_ref"]
        points = _xyz(np.concatenate([x.reshape(-1, x.shape[-1]), x_ref]), axes, 0.0)[:, :2]
        lo, hi = np.percentile(points, 1, axis=0), np.percentile(points, 99, axis=0)
        lo, hi = np.minimum(lo, _xyz(x_ref, axes, 0)[:, :2].min(axis=0)), np.maximum(hi, _xyz(x_ref, axes, 0)[:, :2].max(axis=0))
        low = lo if low is None else np.minimum(low, lo)
        high = hi if high is None else np.maximum(high, hi)
    blueprint = build_blueprint(
        [(f"{label}/" if label else "", names.get(label, label)) for label in runs], axes, n_agents=int(first["agents"]),
        bounds=(low, high), videos=set(videos),
    )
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
            raise OutputError(f"{recording}: cannot add the videos (rerun rrd merge: {done.stderr.strip().splitlines()[-1:]})")
        write_bytes(recording, merged.read_bytes())
