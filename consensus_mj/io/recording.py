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
* ``summary``: scenario, gains, bounds and verdict as markdown.
"""

from __future__ import annotations

import socket
import urllib.parse
import uuid
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .outputs import write_bytes
from ..colors import LEADER_COLOR, PLOTTED_AGENTS, agent_colors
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
ROBOT_RADIUS = 0.15  # m, models/*_robot.xml
ROBOT_HEIGHT = 0.051  # m, body centre above the floor
ESTIMATE_ALPHA = 0.55  # estimates are drawn as a lighter shade of the agent colour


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
    node_colors = [_rgba(LEADER_COLOR)] + [_rgba(c) for c in colors]
    # Fixed layout: leader in the centre, agents on a circle, so switches are easy to compare.
    angle = 2 * np.pi * np.arange(n) / max(n, 1)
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


def _world(log: _Logger, setup, result) -> None:
    s = setup.scenario
    n, axes = s.n_agents, s.axes
    colors = agent_colors(n)
    frames = _frames(result.t, WORLD_RATE_HZ)
    log.rec.log(log.path("world"), rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    points = _xyz(result.x, axes, ROBOT_HEIGHT)  # (T, n, 3)
    log.rec.log(
        log.path("world/agents"),
        rr.Points3D.from_fields(
            colors=colors, radii=np.full(n, ROBOT_RADIUS), labels=[str(i + 1) for i in range(n)], show_labels=n <= 20
        ),
        static=True,
    )
    log.per_frame(
        "world/agents",
        frames,
        lambda rows: rr.Points3D.columns(positions=points[rows].reshape(-1, 3)).partition(lengths=[n] * len(rows)),
        items=n,
    )

    leader = _xyz(result.x_ref, axes, ROBOT_HEIGHT + 0.2)  # (T, 3)
    log.rec.log(log.path("world/leader"), rr.Points3D.from_fields(colors=[LEADER_COLOR], radii=[0.09], labels=["leader"]), static=True)
    log.per_frame("world/leader", frames, lambda rows: rr.Points3D.columns(positions=leader[rows]), items=1)
    if len(result.t):
        t_path = np.linspace(0.0, s.duration, 1200)
        path = _xyz(setup.reference.position(t_path), axes, 0.005)
        log.rec.log(log.path("world/leader_path"), rr.LineStrips3D([path], colors=[_rgba(LEADER_COLOR, 0.6)], radii=[0.015]), static=True)
        low = np.minimum(points[..., :2].min(axis=(0, 1)), path[:, :2].min(axis=0)) - 1.0
        high = np.maximum(points[..., :2].max(axis=(0, 1)), path[:, :2].max(axis=0)) + 1.0
        log.rec.log(
            log.path("world/floor"),
            rr.Boxes3D(centers=[[*(low + high) / 2, -0.01]], half_sizes=[[*(high - low) / 2, 0.01]], colors=[[60, 64, 72, 255]], fill_mode="solid"),
            static=True,
        )

    if len(result.t) > 1:
        trail_frames = _frames(result.t, TRAIL_RATE_HZ)
        length = int(np.clip(TRAIL_POINTS // n, 4, 31)) - 1  # segments per trail
        samples = TRAIL_SECONDS / (result.t[1] - result.t[0])
        stride = max(1, int(round(samples / length)))
        log.rec.log(log.path("world/trails"), rr.LineStrips3D.from_fields(colors=[_rgba(c, 0.8) for c in colors], radii=np.full(n, 0.02)), static=True)

        def trails(rows):
            # Fixed-length strips (early frames repeat the first point), gathered in one go.
            past = np.maximum(rows[:, None] - stride * np.arange(length, -1, -1)[None, :], 0)  # (F, L)
            strips = points[past].transpose(0, 2, 1, 3).reshape(len(rows) * n, length + 1, 3)
            return rr.LineStrips3D.columns(strips=strips).partition(lengths=[n] * len(rows))

        log.per_frame("world/trails", trail_frames, trails, items=n * (length + 1))

    def arrows(name: str, vectors: np.ndarray, *, lift: float, color: list[int], radius: float) -> None:
        """One arrow per robot from just above its centre; vectors (T, n, 3)."""
        origins = points + [0.0, 0.0, lift]
        log.rec.log(log.path(name), rr.Arrows3D.from_fields(colors=[color] * n, radii=np.full(n, radius)), static=True)
        log.per_frame(
            name,
            frames,
            lambda rows: rr.Arrows3D.columns(vectors=vectors[rows].reshape(-1, 3), origins=origins[rows].reshape(-1, 3)).partition(lengths=[n] * len(rows)),
            items=2 * n,
        )

    # Wind: the force kv d (N) drawn as an arrow of 1 m per 1 m/s of d.
    arrows("world/wind", _xyz(result.d, axes, 0.0), lift=0.07, color=[120, 200, 255, 230], radius=0.012)
    if result.heading is not None:
        heading = np.stack([np.cos(result.heading), np.sin(result.heading), np.zeros_like(result.heading)], axis=-1) * 0.3
        arrows("world/heading", heading, lift=0.06, color=[255, 255, 255, 255], radius=0.02)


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
    v0 = setup.reference.velocity_at(result.t)
    gold, white, grey = _rgba(LEADER_COLOR), [230, 230, 230, 255], [150, 150, 150, 255]
    for a, axis in enumerate(s.axes):
        log.series(
            f"plots/position/{axis}", np.column_stack([result.x[:, shown, a], result.x_ref[:, a]]),
            colors=agent_rgba + [gold], labels=[f"{k} ({axis})" for k in names] + [f"x0 ({axis})"], widths=thin + [3.0],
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
            colors=[c for i in shown for c in (_rgba(colors[i]), _rgba(_lighter(colors[i])))],
            labels=[label for k in names for label in (f"{k} d ({axis})", f"{k} d_hat ({axis})")],
            widths=[w for _ in shown for w in (2.0, 1.0)],
        )
        log.series(
            f"plots/leader_velocity/{axis}", np.column_stack([result.v[:, shown, a], v0[:, a]]),
            colors=agent_rgba + [gold], labels=[f"{k} v ({axis})" for k in names] + [f"v0 ({axis})"], widths=thin + [3.0],
        )


def _summary_markdown(setup, result, report: dict, title: str) -> str:
    s = setup.scenario
    metrics = result.metrics
    tr, dist = metrics.tracking, metrics.disturbance

    def fmt(value, spec=".4g"):
        return "—" if value is None else format(value, spec)

    bound = report["theorem4_bound_exact"]
    lines = [
        f"# {title}",
        "",
        s.description,
        "",
        f"**Status:** {metrics.status} · plant **{metrics.plant}** · DOBC **{'on' if metrics.dobc else 'off'}** · seed {s.seed} · {s.n_agents} agents · axes {', '.join(s.axes)}",
        "",
        "## Result",
        "",
        "| quantity | value |",
        "| --- | --- |",
        f"| rms x - x0 after {metrics.transient_s:g} s | {fmt(tr.rms_after_transient)} m |",
        f"| max x - x0 at the end | {fmt(tr.max_abs_final)} m |",
        f"| settling time ({tr.settling_tolerance:g} m) | {fmt(tr.settling_time, '.2f')} s |",
        f"| rms d - d_hat after {metrics.transient_s:g} s | {fmt(dist.rms_estimation_error_after_transient)} m/s |",
        "",
        "## Gains and conditions",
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
    for mode in report["modes"][:20]:
        lines.append(
            f"| {mode['name']} | {fmt(None if mode['theorem4_bound_exact'] == float('inf') else mode['theorem4_bound_exact'])} | "
            f"{fmt(None if mode['theorem4_bound_paper_form'] == float('inf') else mode['theorem4_bound_paper_form'])} | {mode['theta_spectral_abscissa']:.4f} |"
        )
    lines += ["", f"**Verdict:** {report['verdict']}", ""]
    return "\n".join(lines)


def log_run(rec: rr.RecordingStream, root: str, setup, result: RunResult, *, report: dict, title: str) -> None:
    """Log one run under ``root`` (``""`` or ``"name/"``)."""
    log = _Logger(rec, root, result.t)
    rec.log(log.path("summary"), rr.TextDocument(_summary_markdown(setup, result, report, title), media_type=rr.MediaType.MARKDOWN), static=True)
    _events(log, result)
    _graph(log, setup, result)
    if len(result.t):
        _world(log, setup, result)
        _plots(log, setup, result)


def _run_views(root: str, axes: tuple[str, ...], name: str) -> tuple:
    """3D view, graph, and the time-series tabs of one run."""
    prefix = f"{name}: " if name else ""
    world = rrb.Spatial3DView(origin=f"{root}world", name=f"{prefix}Team and leader (3D)")
    graph = rrb.GraphView(origin=f"{root}comm", name=f"{prefix}Communication graph")
    tabs = []
    for title, entity in [
        ("Position vs reference (Fig. 2/3/5)", "position"),
        ("Tracking error x - x0", "error"),
        ("Disturbance d vs estimate (Fig. 4)", "disturbance"),
        ("Leader velocity estimate v vs v0", "leader_velocity"),
    ]:
        tabs.append(
            rrb.Vertical(
                *[rrb.TimeSeriesView(origin=f"{root}plots/{entity}/{axis}", name=f"{prefix}{title}: {axis}") for axis in axes],
                name=f"{prefix}{title}",
            )
        )
    return world, graph, tabs


def build_blueprint(runs: list[tuple[str, str]], axes: tuple[str, ...]) -> rrb.Blueprint:
    """Layout: per run, 3D view over graph and text, time series in tabs on the right.

    Parameters
    ----------
    runs : list of (root, display name)
        One entry for a single run (root ``""``), two side by side for a comparison.
    """
    columns = []
    for root, name in runs:
        world, graph, tabs = _run_views(root, axes, name if len(runs) > 1 else "")
        left = rrb.Vertical(
            world,
            rrb.Tabs(
                graph,
                rrb.TextDocumentView(origin=f"{root}summary", name=f"{name + ': ' if len(runs) > 1 else ''}Summary"),
                rrb.TextLogView(origin=f"{root}events", name=f"{name + ': ' if len(runs) > 1 else ''}Events"),
            ),
            row_shares=[3, 2],
        )
        columns.append(rrb.Horizontal(left, rrb.Tabs(*tabs), column_shares=[1, 1]) if len(runs) == 1 else rrb.Vertical(left, rrb.Tabs(*tabs), row_shares=[1, 1]))
    return rrb.Blueprint(rrb.Horizontal(*columns), collapse_panels=False)


def viewer_reachable(url: str, *, timeout: float = 1.0) -> bool:
    """Whether something listens at the host and port of a viewer URL."""
    parsed = urllib.parse.urlsplit(url.replace("rerun+", "", 1))
    try:
        with socket.create_connection((parsed.hostname or "127.0.0.1", parsed.port or 9876), timeout=timeout):
            return True
    except OSError:
        return False


def _stream(rec: rr.RecordingStream, prepared: Prepared, runs: list[tuple[str, str, RunResult]], *, disconnect: bool = True) -> None:
    rec.send_recording_name(" vs ".join(name for _, name, _ in runs))
    for root, name, result in runs:
        log_run(rec, root, prepared.setup, result, report=prepared.proof.report, title=f"{prepared.scenario.name}: {name}")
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

    Returns
    -------
    list of str
        Warnings (an unreachable viewer).
    """
    recording_id = recording_id or str(uuid.uuid4())
    blueprint = build_blueprint([(root, name) for root, name, _ in runs], prepared.scenario.axes)
    warnings = []
    if path is not None:
        # Into memory, then one atomic write of ours: a full disk or an I/O
        # error is then an OutputError naming the file, never a writer thread
        # that blocks (rerun's FileSink waits forever on ENOSPC).
        rec = rr.RecordingStream(application_id, recording_id=recording_id)
        memory = rec.memory_recording()
        rec.send_blueprint(blueprint, make_active=True, make_default=True)
        _stream(rec, prepared, runs, disconnect=False)
        data = memory.drain_as_bytes()
        rec.disconnect()
        write_bytes(Path(path), data)
    if connect is not None:
        if viewer_reachable(connect):
            rec = rr.RecordingStream(application_id, recording_id=recording_id)
            rec.set_sinks(rr.GrpcSink(connect), default_blueprint=blueprint)
            _stream(rec, prepared, runs)
        else:
            warnings.append(f"no rerun viewer at {connect} (start one with `rerun`); nothing streamed")
    return warnings
